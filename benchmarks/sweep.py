"""Sweep throughput: Table 2 (60 s) points per second with 1 and 2 local workers, with a Dask
LocalCluster of 2 (started by the sweep, `--dask-local`) and with a Dask cluster already running
(a scheduler and 2 workers started by hand, `--scheduler`; their CPU time is not counted: they
are not this process's children until they end), against a loop of one process per point;
the parallel efficiency, and the per-point cost beyond the simulation itself (reset,
parameters, metrics, the row), from each point's wall time against a bare Sampler.run of the
same point.

    python benchmarks/sweep.py --fmus out/fmus [--points 24] [--repeats 5]

The method, so that no variant pays for another: everything runs once untimed first (the
imports, the file cache); then each repeat runs every variant, in an order that rotates from
one repeat to the next (load drift spreads over all of them), the bare runs included; the
figures are medians over the repeats with their range (min-max), the CPU time beside the wall
time. The one-process-per-point baseline is what a shell loop of `cosim run` costs without its
two plots: a process that imports robocosim, loads the system and runs the point. Run it on an
otherwise idle machine.
"""
from __future__ import annotations

import argparse
import contextlib
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cosim.core import master
from cosim.files import scenario, system
from cosim.studies import sweep as studies
from cosim.cli.common import Parser

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"
SYSTEM, TABLE2 = JANUS / "pid.toml", JANUS / "table2.toml"
VARIANTS = {"1 worker": dict(workers=1), "2 workers": dict(workers=2),
            "Dask LocalCluster, 2 workers": dict(workers=2, dask_local=True),
            "Dask cluster already running, 2 workers": dict(workers=2)}  # scheduler= set in main


def gains(n: int) -> list[float]:
    return [10.0 + 5 * k for k in range(n)]


def cpu() -> float:
    """CPU seconds of this process and of its children that have ended."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def measured(fn):
    """fn()'s result, its wall time and its CPU time."""
    wall, used = time.perf_counter(), cpu()
    result = fn()
    return result, time.perf_counter() - wall, cpu() - used


def a_sweep(options, kps, fmus, out):
    import multiprocessing
    table = studies.sweep(SYSTEM, TABLE2, grid={"pid1.Kp": kps}, fmus=fmus, out=out, **options)
    for p in multiprocessing.active_children():  # the pool's workers end, their CPU time counted here
        p.join()
    return table


def bare(kps, fmus) -> list[float]:
    """Each point's simulation alone: a Sampler.run of fresh instances, in this process."""
    spec = system.load(SYSTEM, fmus)
    sc = scenario.load(TABLE2)
    record = list(dict.fromkeys(spec.desired + spec.measured + spec.signals))
    times = []
    for kp in kps:
        spec.components["pid1"].parameters["Kp"] = kp
        sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period)
        start = time.perf_counter()
        sampler.run(sc.stop_time, record, sc)
        times.append(time.perf_counter() - start)
    return times


def one_process_per_point(kps, fmus) -> None:
    for kp in kps:
        subprocess.run([sys.executable, __file__, "--fmus", str(fmus), "--point", repr(kp)], check=True)


@contextlib.contextmanager
def dask_cluster(workers: int):
    """A Dask scheduler and `workers` single-threaded workers, each a process of its own started
    as a user starts them by hand (not a LocalCluster of this process: a_sweep waits for this
    process's children after each sweep, to count their CPU time). Yields the scheduler's
    address."""
    import json
    dask = [sys.executable, "-m", "distributed.cli."]
    with tempfile.TemporaryDirectory() as tmp:
        info = Path(tmp) / "scheduler.json"
        procs = [subprocess.Popen([dask[0], dask[1], dask[2] + "dask_scheduler", "--port", "0", "--no-dashboard",
                                   "--scheduler-file", str(info)], cwd=tmp, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)]
        try:
            while not info.exists():
                time.sleep(0.05)
            time.sleep(0.2)
            address = json.loads(info.read_text())["address"]
            procs += [subprocess.Popen([dask[0], dask[1], dask[2] + "dask_worker", address, "--nthreads", "1",
                                        "--no-dashboard", "--no-nanny"], cwd=tmp, stdout=subprocess.DEVNULL,
                                       stderr=subprocess.DEVNULL) for _ in range(workers)]
            yield address
        finally:
            for p in procs:
                p.terminate()
                p.wait(timeout=30)


def spread(values) -> str:
    v = np.asarray(values)
    return f"{np.median(v):.2f} s ({v.min():.2f}-{v.max():.2f})"


def main(argv=None) -> int:
    ap = Parser(description=__doc__.split("\n")[0])
    ap.add_argument("--fmus", required=True, help="the Janus FMUs (cosim build --robot ... --out DIR)")
    ap.add_argument("--points", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--point", type=float, help=argparse.SUPPRESS)  # one process of the baseline
    args = ap.parse_args(argv)
    if args.point is not None:
        bare([args.point], args.fmus)
        return 0
    kps = gains(args.points)
    runs = {label: [] for label in [*VARIANTS, "one process per point"]}
    simulation = []
    with dask_cluster(2) as address, tempfile.TemporaryDirectory() as tmp:
        VARIANTS["Dask cluster already running, 2 workers"]["scheduler"] = address
        for label, options in VARIANTS.items():  # warm-up: imports, caches, a first cluster
            a_sweep(options, kps[:2], args.fmus, Path(tmp) / f"warm-{len(label)}")
        bare(kps[:2], args.fmus)
        one_process_per_point(kps[:1], args.fmus)
        steps = [*VARIANTS, "bare", "one process per point"]
        for r in range(args.repeats):
            for step in steps[r % len(steps):] + steps[:r % len(steps)]:
                if step == "bare":
                    simulation.append(bare(kps, args.fmus))
                elif step in VARIANTS:
                    table, wall, used = measured(lambda: a_sweep(VARIANTS[step], kps, args.fmus,
                                                                 Path(tmp) / f"{r}-{len(step)}"))
                    runs[step].append((wall, used, table))
                else:
                    _, wall, used = measured(lambda: one_process_per_point(kps, args.fmus))
                    runs[step].append((wall, used, None))
    report(runs, np.median(np.array(simulation), axis=0), args)
    return 0


def report(runs, bare_point, args) -> None:
    print(f"Table 2 (60 s), {args.points} points of pid1.Kp, {args.repeats} repeats (medians, min-max); "
          f"a bare Sampler.run of a point takes {np.median(bare_point) * 1e3:.0f} ms (median)")
    print("| backend | wall time | CPU time | points/s | parallel efficiency | per point (median) "
          "| beyond the simulation |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    one = np.median([w for w, _, _ in runs["1 worker"]])
    for label, rows in runs.items():
        walls = [w for w, _, _ in rows]
        wall = float(np.median(walls))
        workers = 2 if "2" in label else 1
        efficiency = f"{one / (wall * workers) * 100:.0f} %" if label != "one process per point" else ""
        if rows[0][2] is not None:
            per = np.median([t.sort_values("point")["wall_s"].values for _, _, t in rows], axis=0)
        else:
            per = np.full(len(bare_point), wall / args.points)
        print(f"| {label} | {spread(walls)} | {np.median([c for _, c, _ in rows]):.2f} s | "
              f"{args.points / wall:.1f} | {efficiency} | {np.median(per) * 1e3:.0f} ms | "
              f"{np.median(per / bare_point - 1) * 100:+.0f} % |")


if __name__ == "__main__":
    sys.exit(main())
