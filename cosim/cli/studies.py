"""`cosim sweep`, `cosim tune`, `cosim analyze`: many runs of one system, and one joint's loop."""
from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
import time

from .common import UsageError, finite, output_folder, positive, positive_seconds, positive_whole


@contextlib.contextmanager
def _notes(args):
    """What the sweep says before its rows (its log: a cluster it waits for), as this command's
    lines on stderr."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(f"{args.prog} {args.command}: %(message)s"))
    log = logging.getLogger("cosim.studies")
    log.addHandler(handler)
    log.propagate = False  # said once, here, whatever a caller of main has configured
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.propagate = True


def cmd_sweep(args) -> int:
    import os

    from ..studies import sweep as studies
    out = output_folder(args.out)
    start = time.monotonic()
    try:
        with _notes(args):  # a progress bar on a terminal (tqdm, on stderr)
            table = studies.sweep(args.system, args.scenario, args.grid or (), args.file, args.metric or (),
                                  out, args.workers or os.cpu_count() or 1, args.scheduler, args.dask_local,
                                  args.fmus, args.stop_time, args.algorithm, args.keep_runs,
                                  sys.stderr.isatty() or None, args.points or (), args.retry_failed)
        from ..files import system
        components = list(system.load(args.system, args.fmus).components)
    except studies.SweepError as e:
        raise UsageError(str(e)) from None
    params = table.attrs["parameters"]
    lines = [f"best {m}: point {int(row['point'])} " +
             f"({', '.join(f'{row[c]:.6g}' for c in table.columns if c.startswith(m + '['))}): "
             "--start-values " + " ".join(studies.start_values({p: row[p] for p in params}, components))
             for m, row in studies.best_points(table)]
    (out / "best.txt").write_text("\n".join(lines) + "\n")
    ok = table[table["status"] == "ok"]
    kind = "heatmap" if len(params) == 2 else "pairs"
    for k, m in enumerate(studies.metric_names(table) if len(ok) and params else ()):  # the first: heatmap.png
        studies.plot(table, params, out / (f"{kind}.png" if not k else f"{kind}-{m}.png"), m)
    failed = len(table) - len(ok)
    if table.attrs["resumed"]:
        print(f"resumed: {table.attrs['resumed']} of {len(table)} points from {out / 'sweep.csv'}")
    if table.attrs["unkept"]:  # a run is made by running its point: those were not run now
        print(f"{args.prog} sweep: --keep-runs: {out / 'runs'} has no run of the points taken from "
              f"{out / 'sweep.csv'} ({table.attrs['unkept']} of {len(table)}; run them again into another "
              "--out to keep theirs)", file=sys.stderr)
    print(f"{len(table)} points, {len(ok)} ok, {failed} failed, in {time.monotonic() - start:.1f} s; "
          f"table in {out / 'sweep.csv'}")
    for line in lines:
        print(line)
    if not len(ok):
        print(f"{args.prog} sweep: every point failed (the messages are in {out / 'sweep.csv'})", file=sys.stderr)
        return 1
    return 0


def cmd_tune(args) -> int:
    import os

    from ..studies import sweep as studies
    out = output_folder(args.out)
    try:
        with _notes(args):
            best, score, table = studies.tune(args.system, args.scenario, args.bound or (), args.metric,
                                              args.method, args.budget, out, args.workers or os.cpu_count() or 1,
                                              args.fmus, args.stop_time, args.algorithm, args.seed, args.scheduler,
                                              args.weights)
        from ..files import system
        names = list(system.load(args.system, args.fmus).components)
    except studies.SweepError as e:
        raise UsageError(str(e)) from None
    over = f"weighted {args.weights}" if args.weights else "mean over the joints"
    if table.attrs["resumed"]:
        kept = table.attrs["population"]
        print(f"resumed: {table.attrs['resumed']} runs taken from {out / 'sweep.csv'}"
              + (f", the search's population of {kept} per parameter kept" if kept else ""))
    print(f"{len(table)} runs ({args.method}); best {args.metric} {score:.4g} ({over}), "
          f"trace in {out / 'sweep.csv'}")
    for name in table.attrs["on_bound"]:
        print(f"note: the best {name} = {best[name]:g} lies on its bound: the optimum may be beyond it "
              "(widen --bound)")
    if not math.isfinite(score):
        print(f"{args.prog} tune: every point failed (the messages are in {out / 'sweep.csv'})", file=sys.stderr)
        return 1
    (out / "best.txt").write_text("--start-values " + " ".join(studies.start_values(best, names)) + "\n")
    print("# the best point, to merge into the system file:")
    print(studies.snippet(best, names))
    return 0


def cmd_analyze(args) -> int:
    from ..robot import analyze
    from ..files import system
    if args.damping is not None and args.wn is None:
        raise UsageError("--damping needs --wn: it is the damping ratio of the gains --wn suggests")
    spec = system.load(args.system, args.fmus)
    out = output_folder(args.out)
    damping = {} if args.damping is None else {"zeta": args.damping}
    r = analyze.analyze(spec, args.joint, args.pid, args.at, args.step, args.duration, args.wn, out=out, **damping)
    text = analyze.report(r)
    (out / "analysis.txt").write_text(text + "\n")
    print(text)
    print(f"plots: {out / 'bode.png'}, {out / 'step.png'}")
    return 0


def _positions(text: str) -> list[float]:
    """--at: finite numbers, comma-separated."""
    try:
        q = [float(x) for x in text.split(",")]
    except ValueError:
        q = [math.nan]
    if not all(map(math.isfinite, q)):
        raise argparse.ArgumentTypeError(f"one position per joint, comma-separated numbers, not {text!r}")
    return q


def _step(text: str) -> float:
    """--step: a finite number of radians, not 0 (either sign)."""
    what = "must be a finite, non-zero number of radians"
    if finite(text, what) == 0:
        raise argparse.ArgumentTypeError(f"{what}, not {text!r}")
    return float(text)


def add_parsers(sub) -> None:
    """sweep and tune: many runs of one system."""
    from ..studies.sweep import METRICS

    def many_runs(q, out_help):  # what sweep and tune share
        q.add_argument("system", help="system file (TOML)")
        q.add_argument("--scenario", help="scenario file of timed commands (TOML)")
        q.add_argument("--out", required=True, help=out_help)
        q.add_argument("--workers", type=lambda t: positive_whole(t, "must be a positive whole number of processes"),
                       help="processes (default: the CPU count)")
        q.add_argument("--stop-time", type=positive_seconds, help="s (default: the scenario's or the system's)")
        q.add_argument("--fmus", help="folder to find the system's FMU files in")
        q.add_argument("--algorithm", choices=["port-order", "jacobi"], default="port-order")
        q.add_argument("--scheduler", help="a Dask scheduler, tcp://HOST:PORT")

    w = sub.add_parser("sweep", help="run a system for many parameter values (grids, samples)")
    many_runs(w, "folder for sweep.csv, best.txt and the plot")
    w.add_argument("--grid", action="append", metavar="NAME=VALUES",
                   help="pid1.Kp=10:100:10 (first:last:step), pid*.Kd=0,0.5,1, pid1.Ki=log:1e-3:1:4")
    w.add_argument("--file", help="sweep file (TOML): [grid], [sample] (random/lhs/sobol, n, seed, bounds), metrics")
    w.add_argument("--metric", action="append", choices=METRICS, help="per joint (default rms)")
    w.add_argument("--points", action="append", metavar="FILE",
                   help="a list of points: CSV (a column per parameter, a row per point) or an SSP parameter set (.ssv)")
    w.add_argument("--dask-local", action="store_true", help="a Dask LocalCluster of --workers processes")
    w.add_argument("--keep-runs", action="store_true", help="each point's results in DIR/runs/")
    w.add_argument("--retry-failed", action="store_true", help="on a resume, run the failed points again")
    w.set_defaults(func=cmd_sweep)

    t = sub.add_parser("tune", help="search parameters for the lowest metric (scipy.optimize)")
    many_runs(t, "folder for the trace (sweep.csv)")
    t.add_argument("--bound", action="append", metavar="NAME=LOW:HIGH", help="pid1.Kp=10:100 (wildcards link)")
    t.add_argument("--metric", default="rms", choices=METRICS, help="mean over the joints")
    t.add_argument("--weights", metavar="W1,W2,...", help="the joints' weights in the objective (0 leaves one out)")
    t.add_argument("--method", default="nelder-mead", choices=["nelder-mead", "differential-evolution"])
    t.add_argument("--budget", type=int, default=40, help="the most runs")
    t.add_argument("--seed", type=int, default=0, help="differential evolution's seed")
    t.set_defaults(func=cmd_tune)


def add_analyze_parser(sub) -> None:
    a = sub.add_parser("analyze", help="one joint linearised with its PID (python-control): poles, margins, step")
    a.add_argument("system", help="system file (TOML)")
    a.add_argument("--joint", type=int, required=True, help="1-based")
    a.add_argument("--pid", help="the joint's PID component (default pid<joint>)")
    a.add_argument("--at", type=_positions,
                   help="operating point q0, one position per joint, comma-separated (default InitialPos)")
    a.add_argument("--step", type=_step, default=0.1, help="rad, the step compared with a co-simulation")
    a.add_argument("--duration", type=positive_seconds, default=2.0, help="s")
    a.add_argument("--wn", type=lambda t: positive(t, "must be a positive frequency in rad/s"),
                   help="wanted closed-loop natural frequency (rad/s): suggests gains")
    a.add_argument("--damping", type=lambda t: positive(t, "must be a positive damping ratio"),
                   help="wanted damping ratio with --wn (default 0.7)")
    a.add_argument("--fmus", help="folder to find the system's FMU files in")
    a.add_argument("--out", required=True, help="folder for bode.png, step.png, analysis.txt")
    a.set_defaults(func=cmd_analyze)
