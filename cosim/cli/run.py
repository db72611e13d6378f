"""`cosim run` (and what `hil run` shares of it), `cosim export-ssp`, `cosim plot`, `cosim compare`:
running a system and the files of its runs."""
from __future__ import annotations

import sys
from pathlib import Path

from .common import UsageError, prog_name, finite_seconds, output_folder, positive_seconds, received, start_values

FMUS_HELP = "folder to find a system file's FMU files in (default: its fmu_dir; not for an FMU or an SSP package)"


def load_run(args):
    """What `cosim run` (and `hil run`) runs: the system, the scenario, the stop time and the
    output folder, all checked."""
    from .. import api
    from ..files import scenario

    model = None
    if args.system.lower().endswith(".fmu"):
        spec = api.load(args.system, getattr(args, "fmus", None),  # an --fmus is refused
                        input=args.input, record=getattr(args, "record", None),
                        start_time=getattr(args, "start_time", None), stop_time=args.stop_time,
                        step=getattr(args, "step", None),
                        warn=lambda text: print(f"cosim run: {text}", file=sys.stderr)).spec
        model = next(iter(spec.components))
    elif (getattr(args, "step", None) or getattr(args, "input", None) or getattr(args, "record", None)
          or getattr(args, "start_time", None) is not None):
        raise UsageError("--step, --start-time, --input and --record apply to an FMU run (cosim run MODEL.fmu); a "
                         "system file has its period, starts at 0, and feeds inputs from a `source` component")
    else:
        spec = api.load(args.system, args.fmus).spec
    start_values(args, spec, model)
    sc = scenario.load(args.scenario, spec) if args.scenario else None
    stop = next((s for s in (args.stop_time, sc.stop_time if sc else None, spec.stop_time)
                 if s is not None), None)
    if stop is None:
        raise UsageError("no stop time: give --stop-time, or stop_time in the system or scenario file")
    return spec, sc, stop, output_folder(args.out)


def execute_run(args, spec, sc, stop, out, setup=None, after=None, host=None) -> int:
    """Instantiate and run the system, keep everything (see the README's "Bad input"), write
    the results, plots and summary. setup(components, sampler), before the run, may return an
    inbox for the run (hil's console); after(components, results, failure) adds what the
    caller keeps (hil's trace and timing) and returns whether the run failed after all (hil:
    an unconfirmed safe state); host (a RealTime): the priority and CPU of the thread that
    runs the samples. Returns the exit status."""
    from ..core import master
    from ..files import system

    components = system.instantiate(spec, validate=not getattr(args, "no_validate", False))
    _warn_unvalidated(args, components)
    try:
        sampler = master.Sampler(components, spec.connections, spec.period, args.algorithm)
        inbox = setup(components, sampler) if setup else None
    except Exception:
        for c in components.values():
            c.terminate()
        raise
    record = list(dict.fromkeys(spec.desired + spec.measured + spec.signals))
    desired = [f"{c}.{p}" for c, p in spec.desired]
    measured = [f"{c}.{p}" for c, p in spec.measured]
    info = {"system": str(spec.path), "name": spec.name, "algorithm": args.algorithm,
            "scenario": str(args.scenario) if args.scenario else None, "period": spec.period,
            "start_time": spec.start_time, "stop_time": stop, "desired": desired, "measured": measured, "status": "running"}

    res, failure, late_signal, kept = _run_and_keep(args, spec, sc, stop, out, sampler, record, info, inbox, host)
    if late_signal is not None and failure is None:  # after the last sample: all is written
        print(f"{prog_name(args)}: {master.Stopped.by_signal(late_signal)} after the last sample (all "
              f"{kept} samples are in {out / f'results.{args.format}'})", file=sys.stderr)
        if after is not None:
            after(components, res, master.RunError("stopped after the last sample", res, 128 + late_signal))
        return 128 + late_signal
    if res.timing is not None and len(res):
        res.timing.write_csv(out / "timing.csv", res.time)
        res.timing.plot_timeline(out / "timeline.png", f"{spec.name}: one control cycle")
    ended = failure is not None and failure.exit_status
    if ended:
        print(f"{prog_name(args)}: {failure} (the {kept} samples before it are in "
              f"{out / f'results.{args.format}'})", file=sys.stderr)
    elif failure:  # a stop that is no failure (the console's `stop`)
        print(f"{prog_name(args)}: {failure}")
    if not ended:
        print(f"{spec.name}: {len(res)} samples to {res.end_time:g} s ({args.algorithm}), "
              f"results in {out}")
    status = failure.exit_status if ended else 0
    try:
        _report(spec, res, desired, measured, out, failure if ended else None)
    except KeyboardInterrupt as e:  # Ctrl-C at the plots: the rows are all kept, and said so
        if not ended:
            print(f"{prog_name(args)}: {e} while writing the summary and the plots (all {kept} samples are "
                  f"in {out / f'results.{args.format}'})", file=sys.stderr)
        status = getattr(e, "exit_status", 130)
    if after is not None:  # what the caller keeps, whatever became of the report
        failed = after(components, res, failure)  # a fault after the last sample
        status = status or (1 if failed else 0)
    return status


def _report(spec, res, desired, measured, out: Path, stopped) -> None:
    """summary.txt and stdout: the tracking over the rows kept, the timing's and the pacing's
    summaries (what was measured of the samples that ran is kept, also when the run stopped:
    said first, in the file); the plots of a whole run."""
    from ..core import plots, results
    lines = []
    if desired and len(res):
        lines.append(results.summary_text(results.tracking(res, desired, measured), spec.joints))
    lines += [m.summary() for m in (res.timing, res.pacing) if m is not None]
    if lines:
        said = [f"stopped: {stopped}"] if stopped else []
        (out / "summary.txt").write_text("\n".join(said + lines) + "\n")
    if desired and len(res) and not stopped:
        plots.plot_positions(res, desired, measured, out / "positions.png", spec.name, spec.joints)
        plots.plot_errors([(spec.name, res, desired, measured)], out / "errors.png")
    for text in lines:
        print(text)


def _run_and_keep(args, spec, sc, stop, out, sampler, record, info, inbox, host):
    """The run, with run.json written first (status running) and last, results.csv as the run
    goes. From run.json's first byte to its last SIGINT and SIGTERM are only noted: the Sampler
    stops between samples for one that came before or during the loop, so that the status is
    true and every computed row is kept. Returns (results, the RunError or None, a signal that
    came after the last sample or None, the rows in results.csv)."""
    from ..core import master, results

    with master.StopRequests():
        for signum in received[:1]:  # one whose Stopped Python dropped while setting up: no sample
            master.StopRequests.note(signum)
        results.write_json(out / "run.json", info)
        if sc:  # said once the run is set up, as it starts
            late = [c.time for c in sc.commands if c.time > stop * (1 + 1e-12)]
            if late:
                print(f"{prog_name(args)}: {len(late)} scenario command(s) after the stop time {stop:g} s are "
                      f"not run (the first at {late[0]:g} s)", file=sys.stderr)
        try:
            csv = results.results_file(out / f"results.{args.format}",
                                       [f"{c}.{p}" if spec.qualified else p for c, p in record],
                                       sampler.record_kinds(record))
        except results.ResultsError as e:
            _write_status(args, out, info, f"failed: {e}", 0)
            raise
        progress = None
        if sys.stderr.isatty() and stop / spec.period >= 1000 and not args.realtime:
            progress = results.Progress(stop, sys.stderr)
        failure = None
        try:
            res = sampler.run(stop, record, sc, progress, start_time=spec.start_time, profile=args.profile,
                              realtime=host or args.realtime, sink=csv, inbox=inbox)
        except master.RunError as e:
            res, failure = e.results, e
        except Exception as e:  # refused before the first sample
            csv.close()
            _write_status(args, out, info, f"refused: {e}", 0)
            raise
        finally:
            if progress:
                progress.close()
        csv.close()
        if csv.error:  # no room for the last rows: those before are kept
            failure = failure or master.RunError(csv.error, res)
        _write_status(args, out, info, f"failed: {failure}" if failure and csv.error else
                      f"stopped: {failure}" if failure else "completed", csv.written)
    return res, failure, master.StopRequests.pending, csv.written


def _write_status(args, out: Path, info: dict, status: str, samples: int) -> None:
    """run.json's last word; where even that cannot be written, stderr has it."""
    from ..core.results import ResultsError, write_json
    try:
        write_json(out / "run.json", dict(info, status=status, samples=samples))
    except ResultsError as e:
        print(f"{prog_name(args)}: {e}; the run's status: {status}, {samples} samples kept", file=sys.stderr)


def _warn_unvalidated(args, components) -> None:
    """One line per FMU loaded with --no-validate whose model description fails validation."""
    for fmu in {id(c.fmu): c.fmu for c in components.values() if getattr(c, "fmu", None)}.values():
        if fmu.problems:
            print(f"{prog_name(args)}: warning: {fmu.path.name}: modelDescription.xml fails validation, "
                  f"loaded anyway (--no-validate): {'; '.join(fmu.problems)}", file=sys.stderr)


def cmd_run(args) -> int:
    loaded = load_run(args)
    return execute_run(args, *loaded, host=realtime_host(args, thread=True))


def realtime_host(args, thread: bool = False):
    """--rt-priority and --cpu of a --realtime run, as `hil run` asks for them: a bad one refused
    before the run, refused ones said in a line (the run goes on). thread: returned as a
    RealTime for the run (the compiled cycle's thread takes them, the Python loop the main
    thread's, as it starts); else applied here, to this thread and those it starts after (hil
    run's loop and its emulated cards). None where neither is asked for."""
    from ..core.realtime import RealTime, bad_request
    if args.rt_priority is None and args.cpu is None:
        return None
    if not args.realtime:
        raise UsageError("--rt-priority and --cpu apply to a --realtime run")
    if (why := bad_request(args.rt_priority, args.cpu)) is not None:
        raise UsageError(why)
    host = RealTime(args.rt_priority, args.cpu, say=lambda why: print(f"{prog_name(args)}: {why}", file=sys.stderr))
    if thread:
        return host
    host.apply()
    return None


def add_run_options(r) -> None:
    """The options `cosim run` and `hil run` share."""
    r.add_argument("system", help="system file (TOML), SSP package (.ssp) or one FMU (.fmu)")
    r.add_argument("--scenario", help="scenario file of timed commands (TOML)")
    r.add_argument("--stop-time", type=positive_seconds,
                   help="s (default: from the scenario or the system file)")
    r.add_argument("--out", required=True, help="folder for the results, the plots and the summary")
    r.add_argument("--format", choices=["csv", "parquet"], default="csv",
                   help="results.csv (default: survives a kill, one row per line) or results.parquet "
                        "(columnar, compressed: for long runs)")
    r.add_argument("--algorithm", choices=["port-order", "jacobi"], default="port-order")
    r.add_argument("--fmus", help=FMUS_HELP)
    r.add_argument("--profile", action="store_true",
                   help="time every call of every sample: timing.csv, timeline.png (Fig. 20)")
    r.add_argument("--start-values", nargs="+", metavar="NAME=VALUE",
                   help="start values of any variable FMI lets you set (COMPONENT.NAME in a system)")
    r.add_argument("--no-validate", action="store_true",
                   help="load FMUs whose modelDescription.xml fails validation (one warning line)")


def add_run_parser(sub) -> None:
    r = sub.add_parser("run", help="run a system of components, or one FMU")
    add_run_options(r)
    r.add_argument("--realtime", action="store_true", help="pace the samples to the wall clock (the compiled "
                   "cycle in C, on absolute deadlines)")
    r.add_argument("--rt-priority", type=int, metavar="P", help="with --realtime: SCHED_FIFO priority P and "
                   "mlockall, as hil run")
    r.add_argument("--cpu", type=int, metavar="N", help="with --realtime: run on CPU N alone (affinity)")
    r.add_argument("--input", help="with an FMU: a CSV file of its inputs over time (first column the time)")
    r.add_argument("--step", type=positive_seconds, help="with an FMU: the communication step (default: "
                   "its DefaultExperiment stepSize, else FMPy's choice for the run's length)")
    r.add_argument("--start-time", type=finite_seconds, help="with an FMU: s (default: its DefaultExperiment "
                   "startTime, else 0)")
    r.add_argument("--record", nargs="+", metavar="NAME", help="with an FMU: the variables to record, of any "
                   "type (default: every output but String and Binary ones, as FMPy)")
    r.set_defaults(func=cmd_run)


def cmd_export_ssp(args) -> int:
    from .. import api
    print(api.load(args.system, args.fmus).export_ssp(args.output))
    return 0


def cmd_plot(args) -> int:
    """`cosim plot RUN`: the drives' torque, current and voltage per joint (cosim.core.plots)."""
    from ..core import plots
    from ..files import system
    d = Path(args.run)
    info, res = _run_folder(d)
    try:
        joints = system.load(info["system"]).joints
    except (KeyError, OSError, system.SystemFileError):
        joints = []  # the system file moved or changed: the joints by number
    out = Path(args.out) if args.out else d / "drives.png"
    labels = plots.plot_drives(res, joints, out, info.get("name", ""))
    if not labels:
        raise UsageError(f"{d}: the run recorded no drive signals (plant.tau_motor[i], plant.current[i], "
                         "plant.voltage[i]: cosim system records them)")
    print(f"{out}: torque, current and voltage of {', '.join(labels)}")
    return 0


def _run_folder(d: Path):
    """A cosim run's output folder: its run.json, and its results.csv or results.parquet to
    read; UsageError if it is none."""
    import json

    from ..core import results
    try:
        info = json.loads((d / "run.json").read_text())
        found = [d / f"results.{f}" for f in results.FORMATS if (d / f"results.{f}").exists()]
        res = results.open_results(found[0] if found else d / "results.csv")
        len(res)  # reads it through: a broken file is said here
    except (OSError, ValueError) as e:
        raise UsageError(f"{d} is not the output folder of a cosim run ({e})") from None
    return info, res


def cmd_compare(args) -> int:
    from ..core import plots, results

    runs = []
    for d in (args.a, args.b):
        d = Path(d)
        info, res = _run_folder(d)
        if not info.get("desired"):
            raise UsageError(f"{d}: the run recorded no desired/measured pairs")
        runs.append((info["name"], res, info["desired"], info["measured"]))
    out = Path(args.out) if args.out else Path(args.a).resolve().parent / "comparison.png"
    plots.plot_errors(runs, out, "Position error (paper, Fig. 21)")
    stats = [results.tracking(r, d, m) for _, r, d, m in runs]
    print(f"{'joint':<6}{'RMS error A (rad)':>19}{'RMS error B (rad)':>19}{'B / A':>8}   A: {runs[0][0]}; B: {runs[1][0]}")
    for j, (a, b) in enumerate(zip(*stats), start=1):
        ratio = f"{b['rms'] / a['rms']:.3f}" if a["rms"] else "-"  # A tracked exactly: no ratio
        print(f"{j:<6}{a['rms']:>19.3e}{b['rms']:>19.3e}{ratio:>8}")
    print(f"plot: {out}")
    return 0


def add_file_parsers(sub) -> None:
    """export-ssp, compare: files for other tools and of earlier runs."""
    e = sub.add_parser("export-ssp", help="write a system as an SSP 1.0 package")
    e.add_argument("system", help="system file (TOML)")
    e.add_argument("-o", "--output", required=True, help="the .ssp file to write")
    e.add_argument("--fmus", help=FMUS_HELP)
    e.set_defaults(func=cmd_export_ssp)

    pl = sub.add_parser("plot", help="the drives' torque, current and voltage per joint of a run")
    pl.add_argument("run", help="output folder of the run")
    pl.add_argument("--out", help="plot file (default: drives.png in the run's folder)")
    pl.set_defaults(func=cmd_plot)

    c = sub.add_parser("compare", help="overlay the position errors of two runs (Fig. 21)")
    c.add_argument("a", help="output folder of the first run")
    c.add_argument("b", help="output folder of the second run")
    c.add_argument("--out", help="plot file (default: comparison.png beside the first folder)")
    c.set_defaults(func=cmd_compare)
