"""Real-time pacing of the Janus PID system in the compiled cycle (`cosim run --realtime`): at
10 ms (its period), 1 ms and 0.1 ms, one row each with the samples, the overruns, the lateness
of the samples' starts (p50, p99, max), each sample's own work (mean and max: the cycle's cost,
what bounds the period), the latest start with its cause where known, and the CPU steal over
that row's run beside it (of the CPU the loop runs on, with --cpu). The overruns in
parentheses began right after the Python side ran (between two of the cycle's runs of samples,
in its one thread: a console command, or a scenario command on a port the cycle does not move;
the scenario's other commands are the cycle's own writes, its rows are drained beside it).

Beside each row, run right after it with the same period, priority and CPU, the host alone:
cyclictest (Debian's rt-tests, the field's measure of a host's wake-up latency: a thread that
sleeps to absolute deadlines and does nothing else). Its latency is what a sleep leaves on this
host at that moment; our cycle sleeps to SPIN before each deadline and spins the rest, so its
lateness is what exceeds the spin, plus anything of ours. Where cyclictest is missing the row
says so (`apt install rt-tests`).

    python benchmarks/realtime.py [--fmus DIR] [--seconds S] [--periods MS ...] [--repeats R]
        [--rt-priority P] [--cpu N] [--spin US]

The issue's target: --seconds 60, 0 overruns and p99 <= 50 us at 1 ms whenever steal < 1 %.
"""
from __future__ import annotations

import functools
import math
import re
import shutil
import subprocess
from pathlib import Path

from cosim.core import master, native
from cosim.core.measures import cpu_times, steal_fraction
from cosim.cli.common import Parser, positive, positive_whole
from cosim.core.realtime import RealTime, bad_request
from cosim.files import scenario, system

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"
HEADER = ("| period | loop | samples | overruns (after the Python side) | lateness p50 | p99 | max | work mean / max "
          "| the latest start: its cause | steal |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def janus_at(fmus: str, period: float) -> tuple:
    """The Janus PID system sampled every `period` s, its integral gains kept continuous."""
    spec = system.load(JANUS / "pid.toml", fmu_dir=fmus)
    spec.components["sensor"].parameters["SamplePeriod"] = period
    for pid in ("pid1", "pid2"):  # eq. (6)'s gains are per sample: keep the continuous ones
        params = spec.components[pid].parameters
        params["Ki"] = params["Ki"] * period / spec.period
    return spec, master.Sampler(system.instantiate(spec), spec.connections, period)


def steal_text(before, after) -> str:
    steal = steal_fraction(before, after)
    return "-" if steal is None or math.isnan(steal) else f"{steal * 100:.2f} %"


def cycle_row(fmus: str, period: float, seconds: float, host: RealTime) -> str:
    """One run of the compiled cycle, its line of the table (--rt-priority and --cpu its
    thread's, as `cosim run` gives them)."""
    spec, sampler = janus_at(fmus, period)
    before = cpu_times(host.cpu)
    res = sampler.run(round(seconds / period) * period, spec.measured, scenario.load(JANUS / "table2.toml"),
                      realtime=host)
    steal, pacing = steal_text(before, cpu_times(host.cpu)), res.pacing
    if not hasattr(pacing, "lateness"):  # the Python loop's Pacer says its own summary
        return f"| {period * 1e3:g} ms | Python loop | {pacing.summary()} | {steal} |"
    d, worst = pacing.lateness.summary(), pacing.worst()
    where = (f"sample {worst['sample']} (t = {worst['time']:.4g} s): {'; '.join(worst['causes']) or '-'}"
             if worst and worst["late"] > 0 else "-")
    mean, most = pacing.work()
    return (f"| {period * 1e3:g} ms | compiled cycle, spin {pacing.spin * 1e6:.0f} µs | {pacing.samples} | {pacing.overruns} ({pacing.python_overruns}) | {d['p50']:.1f} µs | "
            f"{d['p99']:.1f} µs | {d['max']:.1f} µs | {mean * 1e6:.1f} / {most * 1e6:.0f} µs | {where} | {steal} |")


def cyclictest(period: float, seconds: float, priority: int | None, cpu: int | None) -> str:
    """cyclictest over as many periods, its line of the table: its latencies are wake-ups after
    the deadline with nothing spun; its "overruns" the wake-ups later than a whole period."""
    exe = shutil.which("cyclictest")
    label = f"| {period * 1e3:g} ms | cyclictest (the host alone) |"
    if exe is None:
        return f"{label} not installed (apt install rt-tests) |" + " |" * 7
    us = max(1, round(period * 1e6))
    limit = min(max(10 * us, 1000), 20000)  # histogram buckets of 1 us up to this
    cmd = [exe, "-q", "-i", str(us), "-l", str(round(seconds / period)), "-h", str(limit)]
    cmd += ["-m", "-p", str(priority)] if priority is not None else []
    cmd += ["-a", str(cpu)] if cpu is not None else []
    before = cpu_times(cpu)
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=2 * seconds + 60)
    steal = steal_text(before, cpu_times(cpu))
    if done.returncode != 0:
        why = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]
        return f"{label} failed: {why} |"
    counts = [(int(a), int(b)) for a, b in re.findall(r"^(\d+)\s+(\d+)\s*$", done.stdout, re.M)]
    overflows = int(re.search(r"# Histogram Overflows:\s*(\d+)", done.stdout).group(1))
    most = int(re.search(r"# Max Latencies:\s*(\d+)", done.stdout).group(1))
    total = sum(c for _, c in counts) + overflows
    late = sum(c for lat, c in counts if lat > us) + overflows

    def quantile(q: float) -> str:
        seen = 0
        for lat, c in counts:
            seen += c
            if seen >= q * total:
                return f"{lat} µs"
        return f"> {limit} µs"
    return (f"{label} {total} | {late} | {quantile(0.5)} | {quantile(0.99)} | {most} µs | - | - | {steal} |")


def _spin(text: str) -> float:
    """--spin: 0 (each sleep ends at its deadline: cyclictest's way) or a positive number of µs."""
    try:
        if float(text) == 0:
            return 0.0
    except ValueError:
        pass
    return positive(text, "must be 0 or a positive number of microseconds")


def main():
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fmus", default=str(ROOT / "out" / "fmus"))
    p.add_argument("--seconds", type=lambda t: positive(t, "must be a positive number of seconds"), default=10.0,
                   help="each row's run (the issue's target: 60)")
    p.add_argument("--periods", type=lambda t: positive(t, "must be a positive number of milliseconds"), nargs="+",
                   default=[10.0, 1.0, 0.1], metavar="MS")
    p.add_argument("--repeats", type=lambda t: positive_whole(t, "must be a positive whole number"), default=1,
                   help="rows of each period, the cycle and cyclictest in turn")
    p.add_argument("--rt-priority", type=int, metavar="P", help="SCHED_FIFO priority P and mlockall")
    p.add_argument("--cpu", type=int, metavar="N", help="run on CPU N alone")
    p.add_argument("--spin", type=_spin, metavar="US",
                   help="a fixed spin before each deadline, 0 for none (default: cosim's, learnt from the wake-ups, a quarter "
                        "period at most)")
    args = p.parse_args()
    if (why := bad_request(args.rt_priority, args.cpu)) is not None:
        p.error(why)
    if not (Path(args.fmus) / "Plant_fmi2.fmu").exists():
        p.error(f"--fmus {args.fmus}: no Janus FMUs there (cosim build --robot examples/janus/janus.urdf "
                f"--out {args.fmus})")
    if args.spin is not None:  # this benchmark's knob alone: Pacing's default, fixed
        native.Pacing = functools.partial(native.Pacing, spin=args.spin * 1e-6)
    host = RealTime(args.rt_priority, args.cpu, say=lambda why: print(f"realtime.py: {why}"))
    spin = f"a fixed spin of {args.spin:g} µs" if args.spin is not None else "the spin learnt from the wake-ups"
    print(f"Janus PID, Table 2, {args.seconds:g} s per row, compiled cycle paced in C ({spin}); "
          "cyclictest beside it")
    print(HEADER)
    for ms in args.periods:
        for _ in range(args.repeats):
            print(cycle_row(args.fmus, ms / 1e3, args.seconds, host), flush=True)
            print(cyclictest(ms / 1e3, args.seconds, args.rt_priority, args.cpu), flush=True)


if __name__ == "__main__":
    main()
