"""Real-time pacing of the Janus PID system in the compiled cycle (`cosim run --realtime`): at
10 ms (its period), 1 ms and 0.1 ms, one row each with the samples, the overruns, the lateness
of the samples' starts (p50, p99, max), each sample's own work (mean and max: the cycle's cost,
what bounds the period), the latest start with its cause where known, and the host's CPU steal
over that row's run beside it.

    python benchmarks/realtime.py [--fmus DIR] [--seconds S] [--periods MS ...] [--rt-priority P] [--cpu N]

The issue's target: --seconds 60, 0 overruns and p99 <= 50 us at 1 ms whenever steal < 1 %.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from cosim.core import master
from cosim.core.measures import cpu_times, steal_fraction
from cosim.core.realtime import pin_cpu, rt_priority
from cosim.files import scenario, system

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"


def janus_at(fmus: str, period: float) -> tuple:
    """The Janus PID system sampled every `period` s, its integral gains kept continuous."""
    spec = system.load(JANUS / "pid.toml", fmu_dir=fmus)
    spec.components["sensor"].parameters["SamplePeriod"] = period
    for pid in ("pid1", "pid2"):  # eq. (6)'s gains are per sample: keep the continuous ones
        params = spec.components[pid].parameters
        params["Ki"] = params["Ki"] * period / spec.period
    return spec, master.Sampler(system.instantiate(spec), spec.connections, period)


def row(period: float, pacing, steal: float | None) -> str:
    """One line of the table (the Python loop's Pacer, where the cycle is not compiled, says
    its own summary)."""
    steal_text = f"{steal * 100:.2f} %" if steal is not None else "-"
    if not hasattr(pacing, "lateness"):
        return f"| {period * 1e3:g} ms | {pacing.summary()} (Python loop) | {steal_text} |"
    d = pacing.lateness.summary()
    worst = pacing.worst()
    where = (f"sample {worst['sample']} (t = {worst['time']:.4g} s): {'; '.join(worst['causes']) or '-'}"
             if worst and worst["late"] > 0 else "-")
    mean, most = pacing.work()
    return (f"| {period * 1e3:g} ms | {pacing.samples} | {pacing.overruns} | {d['p50']:.1f} µs | "
            f"{d['p99']:.1f} µs | {d['max']:.1f} µs | {mean * 1e6:.1f} / {most * 1e6:.0f} µs | {where} | {steal_text} |")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fmus", default=str(ROOT / "out" / "fmus"))
    p.add_argument("--seconds", type=float, default=10.0, help="each row's run (the issue's target: 60)")
    p.add_argument("--periods", type=float, nargs="+", default=[10.0, 1.0, 0.1], metavar="MS")
    p.add_argument("--rt-priority", type=int, metavar="P", help="SCHED_FIFO priority P and mlockall")
    p.add_argument("--cpu", type=int, metavar="N", help="run on CPU N alone")
    args = p.parse_args()
    for why in (pin_cpu(args.cpu) if args.cpu is not None else None,
                rt_priority(args.rt_priority) if args.rt_priority is not None else None):
        if why:
            print(f"realtime.py: {why}")
    print(f"Janus PID, Table 2, {args.seconds:g} s per row, compiled cycle paced in C")
    print("| period | samples | overruns | lateness p50 | p99 | max | work mean / max | the latest start: its cause "
          "| steal |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for ms in args.periods:
        period = ms / 1e3
        spec, sampler = janus_at(args.fmus, period)
        stop = round(args.seconds / period) * period
        before = cpu_times()
        res = sampler.run(stop, spec.measured, scenario.load(JANUS / "table2.toml"), realtime=True)
        steal = steal_fraction(before, cpu_times())
        print(row(period, res.pacing, None if steal is None or math.isnan(steal) else steal), flush=True)


if __name__ == "__main__":
    main()
