"""Timing of the control cycle (`cosim run --profile`, the paper's Fig. 20) and pacing to the
wall clock (`cosim run --realtime`).

The profile reads the clock once between consecutive calls, so each call's time includes the
master's work of preparing it and the calls' times add up exactly to the cycle: the cycle is
the exchange, from reading the cards' sensors to writing the voltages out (what Fig. 20
measures), and the steps follow it.
"""
from __future__ import annotations

import functools
import time
from pathlib import Path

import numpy as np


def percentiles(values_us: np.ndarray) -> dict:
    return {"p50": float(np.percentile(values_us, 50)), "p99": float(np.percentile(values_us, 99)),
            "max": float(np.max(values_us))}


class Profile:
    """Nanoseconds of every call of every sample: the exchange's calls (each naming its
    component) and each component's step."""

    def __init__(self, call_components: list[str], step_names: list[str], samples: int):
        self.call_components = call_components
        self.names = step_names
        self.exchange_ns = np.zeros((samples, len(call_components)), dtype=np.int64)
        self.step_ns = np.zeros((samples, len(step_names)), dtype=np.int64)
        self.samples = samples

    @staticmethod
    def _time(row, functions) -> None:
        """Call each function, the clock read once between consecutive calls."""
        clock = time.perf_counter_ns
        before = clock()
        for j, f in enumerate(functions):
            f()
            now = clock()
            row[j] = now - before
            before = now

    def exchange(self, k: int, calls) -> None:
        self._time(self.exchange_ns[k], (call for _, call in calls))

    def step(self, k: int, t: float, h: float, steps) -> None:
        """steps: one function f(t, h) per component, in the order of the names."""
        self._time(self.step_ns[k], (functools.partial(f, t, h) for f in steps))

    def trimmed(self, n: int) -> "Profile":
        p = Profile(self.call_components, self.names, 0)
        p.exchange_ns, p.step_ns, p.samples = self.exchange_ns[:n], self.step_ns[:n], n
        return p

    # -- what the profile says
    @property
    def cycle_us(self) -> np.ndarray:
        return self.exchange_ns.sum(axis=1) / 1e3

    def component_cycle_us(self) -> dict[str, np.ndarray]:
        """Each component's share of the cycle (its reads and writes), per sample."""
        out = {}
        for j, comp in enumerate(self.call_components):
            out.setdefault(comp, np.zeros(self.samples))
            out[comp] = out[comp] + self.exchange_ns[:, j] / 1e3
        return out

    def write_csv(self, path: str | Path, times: np.ndarray) -> None:
        shares = self.component_cycle_us()
        names = ["time", "cycle_us"] + [f"{c}_us" for c in shares] + [f"step.{c}_us" for c in self.names]
        columns = [times, self.cycle_us] + list(shares.values()) + [self.step_ns[:, j] / 1e3
                                                                  for j in range(len(self.names))]
        data = np.column_stack(columns)
        np.savetxt(path, data, delimiter=",", header=",".join(f'"{n}"' for n in names), comments="",
                   fmt="%.6g")

    def summary(self) -> str:
        s = percentiles(self.cycle_us)
        step = percentiles(self.step_ns.sum(axis=1) / 1e3)
        return (f"cycle (sensors read -> voltages out): p50 {s['p50']:.1f} us, p99 {s['p99']:.1f} us, "
                f"max {s['max']:.1f} us; steps of all components: p50 {step['p50']:.1f} us")

    def plot_timeline(self, path: str | Path, title: str = "") -> None:
        """One cycle, the one with the median cycle time, laid out by component (Fig. 20)."""
        from .results import _pyplot
        plt = _pyplot()
        k = int(np.argsort(self.cycle_us[:-1] if self.samples > 1 else self.cycle_us)[
            (self.samples - 1) // 2 if self.samples > 1 else 0])
        rows = list(dict.fromkeys(self.call_components + self.names))
        fig, ax = plt.subplots(figsize=(10, 0.45 * len(rows) + 1.5))
        t = 0.0
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for j, comp in enumerate(self.call_components):
            d = self.exchange_ns[k, j] / 1e3
            ax.broken_barh([(t, d)], (rows.index(comp) - 0.4, 0.8), color=colors[0])
            t += d
        cycle = t
        for j, comp in enumerate(self.names):
            d = self.step_ns[k, j] / 1e3
            ax.broken_barh([(t, d)], (rows.index(comp) - 0.4, 0.8), color=colors[1])
            t += d
        ax.axvline(cycle, color="k", lw=0.8, ls="--")
        ax.text(cycle, len(rows) - 0.5, f"  voltages out: {cycle:.0f} us", va="top", fontsize=8)
        ax.set_yticks(range(len(rows)), rows)
        ax.invert_yaxis()
        ax.set_xlabel("time since the sample (us): blue, the exchange in port order; orange, doStep")
        ax.set_title(title or f"One control cycle (sample {k}, the median)")
        ax.grid(True, axis="x", alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


class Pacer:
    """Starts sample k at k periods after the first on the wall clock: sleeps, then spins for
    the last part (sleep alone wakes up late by tens of microseconds). A sample whose time has
    already passed when it is due is an overrun; the schedule does not slip, later samples
    catch up."""

    def __init__(self, period: float, samples: int):
        self.period = period
        self.spin = min(1e-3, period / 2)
        self.starts = np.zeros(samples)
        self.overruns = 0
        self.origin = None

    def wait(self, k: int) -> None:
        clock = time.perf_counter
        if self.origin is None:
            self.origin = clock()
        deadline = self.origin + k * self.period
        now = clock()
        if now > deadline + 1e-6 and k:
            self.overruns += 1
        else:
            if deadline - now > self.spin:
                time.sleep(deadline - now - self.spin)
            while clock() < deadline:
                pass
        self.starts[k] = clock()

    def trimmed(self, n: int) -> "Pacer":
        p = Pacer(self.period, 0)
        p.starts, p.overruns, p.origin = self.starts[:n], self.overruns, self.origin
        return p

    @property
    def jitter_us(self) -> np.ndarray:
        """Period jitter: each sample's distance from the previous one, minus the period."""
        return (np.diff(self.starts) - self.period) * 1e6

    @property
    def wall_time(self) -> float:
        return float(self.starts[-1] - self.starts[0]) if len(self.starts) > 1 else 0.0

    def summary(self) -> str:
        j = percentiles(np.abs(self.jitter_us)) if len(self.starts) > 1 else {"p50": 0, "p99": 0, "max": 0}
        return (f"real time at {self.period * 1e3:g} ms: {len(self.starts)} samples in {self.wall_time:.3f} s "
                f"of wall time, {self.overruns} overruns; period jitter |p50| {j['p50']:.1f} us, "
                f"p99 {j['p99']:.1f} us, max {j['max']:.1f} us")
