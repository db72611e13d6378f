"""`cosim timing`: the timing of an FMU or a system, call by call, against a period's budget,
with a verdict at a percentile (and a JUnit file for CI). Above the Sampler it runs."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.measures import Profile, cpu_times, percentiles, steal_fraction


class Budget:
    """What `cosim timing` measured: every FMI call of every sample (the compiled cycle's own
    clock where it runs, the Python loop's otherwise), per component and per sample, and the
    verdict against the period at a percentile of the samples' totals."""

    def __init__(self, target: str, period: float, profile: Profile, loop: str,
                 components: list[str], steal: float | None, percentile: float = 99.9):
        n = profile.samples - 1  # the last sample has no step
        self.target, self.period, self.loop, self.steal, self.percentile = target, period, loop, steal, percentile
        self.samples = n
        keep = [j for j, c in enumerate(profile.call_components) if c in components]
        self.calls = [(f"{profile.call_components[j]}: {profile.labels[j]}", profile.exchange_ns[:n, j] / 1e3)
                      for j in keep]
        self.calls += [(f"{c}: doStep", profile.step_ns[:n, j] / 1e3)
                       for j, c in enumerate(profile.names) if c in components]
        self.per_component = {c: sum((us for label, us in self.calls if label.startswith(c + ": ")),
                                     np.zeros(n)) for c in components}
        self.exchange_us = profile.exchange_ns[:n].sum(axis=1) / 1e3   # sensors read -> voltages out
        self.total_us = sum(self.per_component.values(), np.zeros(n))  # everything, steps too
        self.ended: str | None = None  # what a component said that asked to end the run early

    @property
    def at_percentile(self) -> float:
        return float(np.percentile(self.total_us, self.percentile))

    @property
    def fits(self) -> bool:
        return self.at_percentile <= self.period * 1e6

    @property
    def over(self) -> int:
        return int(np.sum(self.total_us > self.period * 1e6))

    def verdict(self) -> str:
        budget = self.period * 1e6
        at = f"p{self.percentile:g}"
        if self.fits:
            return (f"fits {self.period * 1e3:g} ms with {100 * (1 - self.at_percentile / budget):.1f} % headroom "
                    f"at {at} ({self.over} of {self.samples} samples over)")
        return (f"does not fit {self.period * 1e3:g} ms: {at} is {self.at_percentile:.1f} us "
                f"({self.over} of {self.samples} samples over)")

    def text(self) -> str:
        steal = "" if self.steal is None else f", host CPU steal {100 * self.steal:.1f} % during the measurement"
        lines = [f"{self.target}: {self.samples} samples at {self.period * 1e3:g} ms ({self.loop}){steal}",
                 f"{'us':<44}{'p50':>9}{'p99':>9}{'p99.9':>9}{'max':>9}"]

        def row(label, us):
            t = percentiles(us)
            return f"{label:<44}" + "".join(f"{t[k]:>9.2f}" for k in ("p50", "p99", "p99.9", "max"))
        if len(self.per_component) > 1:  # a system: per component (each call is in the JSON)
            lines += [row(f"{c} (its calls and its step)", us) for c, us in self.per_component.items()]
            lines.append(row("cycle (sensors read -> voltages out)", self.exchange_us))
        else:
            lines += [row(label, us) for label, us in self.calls]
        lines.append(row("sample (every call and step)", self.total_us))
        warm = self.total_us[1:] if self.samples > 1 else self.total_us
        lines.append(f"cold (the first sample) {self.total_us[0]:.1f} us, warm p50 {np.median(warm):.1f} us")
        if self.ended:
            lines.append(f"{self.ended}: the {self.samples} samples up to it are measured")
        lines.append(f"verdict: {self.verdict()}")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {"target": self.target, "period": self.period, "samples": self.samples, "loop": self.loop,
                "steal": self.steal, "percentile": self.percentile, "fits": self.fits, "over": self.over,
                "verdict": self.verdict(), "calls": {label: percentiles(us) for label, us in self.calls},
                "components": {c: percentiles(us) for c, us in self.per_component.items()},
                "cycle": percentiles(self.exchange_us), "sample": percentiles(self.total_us),
                "cold_us": float(self.total_us[0]), "ended": self.ended}

    def junit(self, path: str | Path) -> None:
        """One testcase: the budget at the percentile."""
        from xml.sax.saxutils import quoteattr
        seconds = self.total_us.sum() / 1e6
        case = (f'    <testcase classname={quoteattr(self.target)} name={quoteattr(f"budget of {self.period * 1e3:g} ms at p{self.percentile:g}")} '
                f'time="{seconds:.3f}"')
        body = [case + "/>"] if self.fits else [
            case + ">", f'      <failure type="budget" message={quoteattr(self.verdict())}/>', "    </testcase>"]
        Path(path).write_text("\n".join(
            ['<?xml version="1.0" encoding="UTF-8"?>', "<testsuites>",
             f'  <testsuite name={quoteattr(f"timing of {self.target}")} tests="1" failures="{0 if self.fits else 1}" '
             f'errors="0" time="{seconds:.3f}">', *body, "  </testsuite>", "</testsuites>"]) + "\n")


def measure(name: str, comps: dict, connections, step: float, samples: int, period: float,
            measured: list[str] | None = None, scenario=None, percentile: float = 99.9) -> Budget:
    """Run the components for `samples` samples of `step` with the profile on; the budget is
    `period`, the calls counted those of `measured` (default: every component)."""
    from ..core import master
    try:
        sampler = master.Sampler(comps, connections, step)
        loop = "compiled cycle" if sampler.native_cycle([]) is not None else \
            "Python loop: ctypes adds about a microsecond per call"
    except Exception:
        for c in comps.values():
            c.terminate()
        raise
    before = cpu_times()
    results, ended = _run(sampler, samples * step, scenario)
    steal = steal_fraction(before, cpu_times())
    budget = Budget(name, period, results.timing, loop, measured or list(comps), steal, percentile)
    budget.ended = ended
    return budget


def _run(sampler, stop_time: float, scenario):
    """The run's results and, where a component asked to end it (FMI's terminateSimulation,
    which ends a run as in FMPy: not a failure), what it said; the samples made are measured."""
    from ..core.master import RunError
    try:
        return sampler.run(stop_time, [], scenario, profile=True), None
    except RunError as e:
        if e.exit_status != 0 or e.results.timing is None or e.results.timing.samples < 2:
            raise
        return e.results, str(e)


def fmu_harness(path: Path, inputs: str | None = None):
    """One FMU and its environment: a table (the CSV file, or the inputs' start values) that
    feeds every input and takes every output, so that each sample makes the calls a Sampler
    makes. Returns (components, connections, the FMU's component name)."""
    from ..core.component import TYPES, ConfigurationError
    from ..core.fmu import FMU
    from ..core.source import InputFile, read_table
    fmu = FMU(path)
    name = fmu.interface.modelIdentifier
    model = fmu.instantiate(name)
    ins = [p for p in model.ports.values() if p.causality == "input" and p.type in TYPES]
    outs = [p for p in model.ports.values() if p.causality == "output" and p.type in TYPES]
    if inputs:
        t, columns = read_table(inputs)
        unknown = sorted(set(columns) - {p.name for p in ins})
        if unknown:
            model.terminate()
            raise ConfigurationError(f"--inputs {inputs}: {unknown[0]!r} is no input of {path.name}")
    else:
        t, columns = np.array([0.0]), {}
    for p in ins:  # the inputs not in the file keep their start values
        columns.setdefault(p.name, np.full(len(t), p.start if p.start is not None else 0, dtype=float))
    kinds = {p.name: (p.type, fmu.elements[p.name][0].variability != "continuous" or p.type != "Real") for p in ins}
    env = InputFile("environment", kinds=kinds, table=(t, {p.name: columns[p.name] for p in ins}),
                    absorb=tuple((p.name, p.type, p.start) for p in outs))
    connections = [("environment", p.name, name, p.name) for p in ins]
    connections += [(name, p.name, "environment", p.name) for p in outs]
    return {name: model, "environment": env}, connections, name
