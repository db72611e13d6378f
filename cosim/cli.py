"""The `cosim` command. Every failure a user can cause ends in a one-line message on stderr and
a non-zero exit, never a traceback."""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def _fmi_versions(text: str) -> tuple[int, ...]:
    return {"2": (2,), "3": (3,), "both": (2, 3)}[text]


def _said(data, command: str) -> None:
    """What loading the robot decided (its base) and assumed (generic drives), on stderr."""
    for line in (data.base, data.note):
        if line:
            print(f"cosim {command}: {line}", file=sys.stderr)


def cmd_build(args) -> int:
    from . import build
    from .fmus.codegen import SpecError

    requests = []
    resources = {}
    if args.robot:
        from . import robot
        data = robot.load(args.robot, args.motors, args.fixed_base)
        _said(data, "build")
        if args.joints is not None and args.joints != data.n:
            raise UsageError(f"--joints {args.joints} contradicts the {data.n} actuated joints of {args.robot}")
        n = data.n
        requests += [build.Request(b, n, data.starts(b)) for b in build.ROBOT_BLOCKS]
        resources = {b: {Path(args.robot).name: Path(args.robot)} for b in ("Plant", "RobotModel")}
    elif args.joints is None:
        raise UsageError("give --joints N or --robot URDF")
    else:
        n = args.joints
    if n < 1 or n > 64:
        raise UsageError(f"the number of joints must be between 1 and 64, not {n}")
    requests = [build.Request(b, n) for b in build.CONTROL_BLOCKS] + requests
    targets = _platforms(args.platforms)
    try:
        paths = build.build(requests, args.out, _fmi_versions(args.fmi),
                            resources=resources, targets=targets)
    except (build.BuildError, SpecError) as e:
        print(f"cosim build: {e}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    return 0


def _platforms(text: str) -> list:
    """--platforms: the named ones, each of which must build here; by default every known
    platform whose toolchain is installed, with one line naming the others and why."""
    from . import platforms as pf
    if text == "installed":
        targets, skipped = pf.available(list(pf.PLATFORMS.values()))
        if skipped:
            print(f"cosim build: skipped {'; '.join(skipped)}", file=sys.stderr)
        return targets
    try:
        wanted = pf.parse(text)
    except ValueError as e:
        raise UsageError(str(e)) from None
    targets, skipped = pf.available(wanted)
    if skipped:
        raise UsageError(f"cannot build for {skipped[0]}")
    return targets


def cmd_system(args) -> int:
    import os

    from . import generate, robot
    data = robot.load(args.robot, args.drives, args.fixed_base)
    _said(data, "system")
    target = Path(args.output)
    fmu_dir = os.path.relpath(Path(args.fmus).resolve(), target.resolve().parent)
    command = " ".join(["cosim system"] + sys.argv[2:]) if sys.argv[1:2] == ["system"] else "cosim system"
    start = robot.start_pose(data, args.start_pose)
    trajectory = None
    if args.trajectory:
        start = _trajectory_start(data, args.trajectory, start)
        trajectory = os.path.relpath(Path(args.trajectory).resolve(), target.resolve().parent)
    if args.model_error != 1.0 and args.controller not in generate.MODEL_CONTROLLERS:
        raise UsageError(f"--model-error needs a controller with a model ({', '.join(generate.MODEL_CONTROLLERS)}), "
                         f"not {args.controller}")
    notes = generate.gain_notes(data, args.period, start) if args.controller != "computed-torque" else []
    for line in robot.drive_fit(data, start) + notes:
        print(f"cosim system: warning: {line}", file=sys.stderr)
    text = generate.system_toml(data, args.controller, args.period, fmu_dir, int(args.fmi),
                                command=command, start=start, trajectory=trajectory, model_error=args.model_error)
    target.write_text(text)
    print(f"{target}: {data.n} joints, {args.controller}, FMUs from {args.fmus}")
    return 0


def _model_error(text: str) -> float:
    """argparse type of --model-error: a finite, positive factor."""
    return _positive(text, "a model error is a positive factor (1.2: 20% heavier)")


def _trajectory_start(data, path: str, start: list[float]) -> list[float]:
    """The start pose of a trajectory file: its first positions (the joints it leaves out: start),
    every position checked against the robot's limits."""
    from .joints import check_trajectory_limits
    from .trajectory import read
    t, q = read(path, data.joint_names, start)
    lim = data.limits
    bounds = {j: (lim["PosMin"][j], lim["PosMax"][j]) for j in range(data.n) if lim["HasStops"][j]}
    check_trajectory_limits(path, data.joint_names, q, t, bounds)
    return [float(x) for x in q[0]]


def cmd_drives(args) -> int:
    from . import robot
    data = robot.load(args.robot, fixed_base=args.fixed_base, generic=True)
    print(f"cosim drives: {data.base}", file=sys.stderr)
    text = robot.drives_toml(data)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text)
        print(f"{args.output}: the drives of {data.n} joints")
    return 0


def cmd_validate(args) -> int:
    import json

    from . import conformance as cf

    # absolute before any FMU is opened: FMPy's failed load can leave the process elsewhere
    junit, report = (Path(p).resolve() if p else None for p in (args.junit, args.json))
    results: list[cf.Result] = []
    for path in args.fmus:
        results += _validate_one(args, path)
    if junit:
        cf.junit(results, junit)
    if report:
        report.write_text(json.dumps(cf.as_json(results), indent=1) + "\n")
    failed = sorted({r.fmu for r in results if r.verdict != cf.PASS})
    if failed:
        print(f"cosim validate: {len(failed)} of {len(args.fmus)} FMUs have problems", file=sys.stderr)
    return 1 if failed else 0


def _validate_one(args, path: str) -> list:
    """The verdicts on one FMU, printed as they come: whatever goes wrong with this FMU (it
    cannot be read, its binary cannot be loaded) is its verdict, and the batch goes on in the
    folder it started in."""
    import os

    from . import conformance as cf
    from .validate import validate

    here = os.getcwd()
    notes: list[str] = []
    begin = time.monotonic()
    try:
        problems = validate(path, simulate=not args.no_simulate, notes=notes,
                            emulate=not args.no_emulate)
    except Exception as e:  # an FMU that FMPy cannot read or run: that is what is wrong with it
        problems = [f"cannot be read: {type(e).__name__}: {e}"]
    finally:
        os.chdir(here)
    results = [cf.Result(str(path), "", "validate", cf.WRONG if problems else cf.PASS, problems,
                         time.monotonic() - begin)]
    for p in problems:
        print(f"{path}: {p}")
    if args.conformance and Path(path).is_file() and not problems:
        try:
            found = cf.conformance(path, args.seed, args.timeout)
        except Exception as e:
            found = [cf.Result(str(path), "", "conformance", cf.CRASH, [f"{type(e).__name__}: {e}"])]
        finally:
            os.chdir(here)
        results += found
        for r in found:
            if r.verdict != cf.PASS:
                print(f"{path} ({r.interface}): {r.check}: {r.verdict}: {r.findings[0] if r.findings else ''}")
            for a in r.advice[:1]:
                print(f"{path} ({r.interface}): {r.check}: advice: {a}")
        print(f"{path}: {len(found)} conformance checks, "
              f"{sum(r.verdict != cf.PASS for r in found)} failed (seed {args.seed})")
    if all(r.verdict == cf.PASS for r in results):
        print(f"{path}: ok" + "".join(f" ({n})" for n in notes))
    return results


def output_folder(path: str) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: a file of that name exists; give a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=out).close()  # an existing folder may be read-only
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write there ({e.strerror})") from None
    return out


def positive_seconds(text: str) -> float:
    """argparse type of --stop-time: a finite, positive number of seconds."""
    return _positive(text, "must be a positive number of seconds")


def _positive(text: str, what: str) -> float:
    """text as a finite, positive number; else argparse's error: what, not text."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{what}, not {text!r}")
    return value


def finite_seconds(text: str) -> float:
    """argparse type of --start-time: a finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds, not {text!r}")
    return value


def _start_value(text: str, kind: str | None):
    """A --start-values value: TOML's literals (3, 2.5, true, "text"), else the text itself
    (an Enumeration item's name, a String, Binary as hex digits)."""
    import tomllib
    if kind in ("String", "Binary"):
        return text
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def start_values(args, spec, model: str | None = None) -> None:
    """--start-values NAME=VALUE (COMPONENT.NAME=VALUE for a system; names of the model's
    variables for a run of one FMU) into the spec."""
    import fmpy
    for item in getattr(args, "start_values", None) or ():
        name, eq, text = item.partition("=")
        if not eq or not name:
            raise UsageError(f"--start-values {item!r}: expected NAME=VALUE")
        comp, dot, var = name.partition(".")
        if model is not None:
            comp, var = model, name
        elif not dot or comp not in spec.components:
            raise UsageError(f"--start-values {item!r}: give COMPONENT.NAME, one of "
                             f"{', '.join(spec.components)}")
        c = spec.components[comp]
        kind = None
        if c.fmu is not None and c.fmu.is_file():
            try:
                md = fmpy.read_model_description(str(c.fmu), validate=False)
                kind = next((v.type for v in md.modelVariables if v.name == var.split("[")[0]), None)
            except Exception:
                pass  # instantiating it says what is wrong
        c.parameters[var] = _start_value(text, kind)


def single_fmu(args):
    """`cosim run MODEL.fmu`: one FMU as a system, its inputs fed from --input (a CSV file,
    columns named as the inputs), every numeric output recorded."""
    import fmpy

    from . import system
    from .fmu import element_names
    from .source import read_table
    path = Path(args.system)
    if not path.is_file():
        raise UsageError(f"FMU file not found: {path}")
    try:
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as e:
        raise UsageError(f"{path}: not a readable FMU ({e})") from None
    interface = md.coSimulation or md.modelExchange
    name = interface.modelIdentifier if interface else md.modelName
    start, stop, period = _experiment(args, md)
    components = {name: system.ComponentSpec(name, path, None, {})}
    connections = []
    if args.input:
        _, columns = read_table(args.input)
        inputs = {v.name for v in md.modelVariables if v.causality == "input"}
        used = [c for c in columns if c in inputs or c.split("[")[0] in inputs]
        unused = [c for c in columns if c not in used]
        if not used:
            raise UsageError(f"--input {args.input}: no column is named as an input of {path.name} "
                             f"(its inputs: {', '.join(sorted(inputs)) or 'none'})")
        if unused:
            print(f"cosim run: --input {args.input}: columns that are no input, not used: "
                  f"{', '.join(unused)}", file=sys.stderr)
        components["input"] = system.ComponentSpec("input", None, None, {}, Path(args.input))
        connections = [("input", c, name, c) for c in used]
    signals = [(name, n) for v in _recorded(args, md) for n in element_names(v)]
    return system.SystemSpec(path, md.modelName, period, stop, components, connections, [], [], signals,
                             path.parent, start_time=start, qualified=False)


def _recorded(args, md) -> list:
    """The variables of --record (of any type but Clock), else every output a number holds."""
    if not getattr(args, "record", None):
        return [v for v in md.modelVariables if v.causality == "output"
                and v.type not in ("String", "Binary", "Clock")]
    by_name = {v.name: v for v in md.modelVariables if v.type != "Clock"}
    unknown = [n for n in args.record if n not in by_name]
    if unknown:
        raise UsageError(f"--record: {md.modelName} has no variable {unknown[0]!r}")
    return [by_name[n] for n in dict.fromkeys(args.record)]


def _experiment(args, md) -> tuple[float, float, float]:
    """Start, stop and step of a run of one FMU, as FMPy and fmusim choose them: the options,
    else the DefaultExperiment, else 0, start + 1 s and FMPy's step for that length
    (fmpy.util.auto_interval: 500 to 1000 steps)."""
    from fmpy.util import auto_interval
    de = md.defaultExperiment

    def given(name):
        value = getattr(de, name, None) if de is not None else None
        return float(value) if value is not None else None
    start = getattr(args, "start_time", None)
    start = start if start is not None else given("startTime") or 0.0
    stop = args.stop_time if args.stop_time is not None else given("stopTime")
    stop = stop if stop is not None else start + 1.0
    if not stop > start:
        raise UsageError(f"the stop time {stop:g} s is not after the start time {start:g} s")
    return start, stop, getattr(args, "step", None) or given("stepSize") or float(auto_interval(stop - start))


def load_run(args):
    """What `cosim run` (and `hil run`) runs: the system, the scenario, the stop time and the
    output folder, all checked."""
    from . import scenario, system

    model = None
    if args.system.lower().endswith(".fmu"):
        spec = single_fmu(args)
        model = next(iter(spec.components))
    elif (getattr(args, "step", None) or getattr(args, "input", None) or getattr(args, "record", None)
          or getattr(args, "start_time", None) is not None):
        raise UsageError("--step, --start-time, --input and --record apply to an FMU run (cosim run MODEL.fmu); a "
                         "system file has its period, starts at 0, and feeds inputs from a `source` component")
    elif args.system.lower().endswith(".ssp"):
        from . import ssp
        spec = ssp.load(args.system)
    else:
        spec = system.load(args.system, args.fmus)
    start_values(args, spec, model)
    sc = scenario.load(args.scenario, spec) if args.scenario else None
    stop = next((s for s in (args.stop_time, sc.stop_time if sc else None, spec.stop_time)
                 if s is not None), None)
    if stop is None:
        raise UsageError("no stop time: give --stop-time, or stop_time in the system or scenario file")
    return spec, sc, stop, output_folder(args.out)


def execute_run(args, spec, sc, stop, out, setup=None, after=None) -> int:
    """Instantiate and run the system, keep everything (see the README's "Bad input"), write
    the results, plots and summary. setup(components, sampler), before the run, may return an
    inbox for the run (hil's console); after(components, results, failure) adds what the
    caller keeps (hil's trace and timing). Returns the exit status."""
    from . import master, plots, results, system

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

    res, failure, late_signal, kept = _run_and_keep(args, spec, sc, stop, out, sampler, record, info, inbox)
    if late_signal is not None and failure is None:  # after the last sample: all is written
        print(f"{_prog(args)}: {master.Stopped.by_signal(late_signal)} after the last sample (all "
              f"{kept} samples are in {out / f'results.{args.format}'})", file=sys.stderr)
        if after is not None:
            after(components, res, master.RunError("stopped after the last sample", res, 128 + late_signal))
        return 128 + late_signal
    if res.timing is not None and len(res):
        res.timing.write_csv(out / "timing.csv", res.time)
        res.timing.plot_timeline(out / "timeline.png", f"{spec.name}: one control cycle")
    if failure and failure.exit_status:
        print(f"{_prog(args)}: {failure} (the {kept} samples before it are in "
              f"{out / f'results.{args.format}'})", file=sys.stderr)
        if after is not None:
            after(components, res, failure)
        return failure.exit_status
    if failure:  # a stop that is no failure (the console's `stop`)
        print(f"{_prog(args)}: {failure}")
    print(f"{spec.name}: {len(res)} samples to {res.end_time:g} s ({args.algorithm}), "
          f"results in {out}")
    if desired and len(res):
        stats = results.tracking(res, desired, measured)
        text = results.summary_text(stats, spec.joints)
        (out / "summary.txt").write_text(text + "\n")
        plots.plot_positions(res, desired, measured, out / "positions.png", spec.name, spec.joints)
        plots.plot_errors([(spec.name, res, desired, measured)], out / "errors.png")
        print(text)
    if res.timing is not None:
        print(res.timing.summary())
    if res.pacing is not None:
        print(res.pacing.summary())
    if after is not None:
        after(components, res, failure)
    return 0


def _run_and_keep(args, spec, sc, stop, out, sampler, record, info, inbox):
    """The run, with run.json written first (status running) and last, results.csv as the run
    goes. From run.json's first byte to its last SIGINT and SIGTERM are only noted: the Sampler
    stops between samples for one that came before or during the loop, so that the status is
    true and every computed row is kept. Returns (results, the RunError or None, a signal that
    came after the last sample or None, the rows in results.csv)."""
    from . import master, results

    with master.StopRequests():
        results.write_json(out / "run.json", info)
        if sc:  # said once the run is set up, as it starts
            late = [c.time for c in sc.commands if c.time > stop * (1 + 1e-12)]
            if late:
                print(f"{_prog(args)}: {len(late)} scenario command(s) after the stop time {stop:g} s are "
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
                              realtime=args.realtime, sink=csv, inbox=inbox)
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
    from .results import ResultsError, write_json
    try:
        write_json(out / "run.json", dict(info, status=status, samples=samples))
    except ResultsError as e:
        print(f"{_prog(args)}: {e}; the run's status: {status}, {samples} samples kept", file=sys.stderr)


def _warn_unvalidated(args, components) -> None:
    """One line per FMU loaded with --no-validate whose model description fails validation."""
    for fmu in {id(c.fmu): c.fmu for c in components.values() if getattr(c, "fmu", None)}.values():
        if fmu.problems:
            print(f"{_prog(args)}: warning: {fmu.path.name}: modelDescription.xml fails validation, "
                  f"loaded anyway (--no-validate): {'; '.join(fmu.problems)}", file=sys.stderr)


def _prog(args) -> str:
    return f"{getattr(args, 'prog', 'cosim')} {args.command}"


def cmd_run(args) -> int:
    return execute_run(args, *load_run(args))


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
    r.add_argument("--fmus", help="folder to find the system's FMU files in (default: its fmu_dir)")
    r.add_argument("--profile", action="store_true",
                   help="time every call of every sample: timing.csv, timeline.png (Fig. 20)")
    r.add_argument("--start-values", nargs="+", metavar="NAME=VALUE",
                   help="start values of any variable FMI lets you set (COMPONENT.NAME in a system)")
    r.add_argument("--no-validate", action="store_true",
                   help="load FMUs whose modelDescription.xml fails validation (one warning line)")


def cmd_sweep(args) -> int:
    import os

    from . import studies
    out = output_folder(args.out)
    start = time.monotonic()
    try:  # a progress bar on a terminal (tqdm, on stderr)
        table = studies.sweep(args.system, args.scenario, args.grid or (), args.file, args.metric or (),
                              out, args.workers or os.cpu_count() or 1, args.scheduler, args.dask_local,
                              args.fmus, args.stop_time, args.algorithm, args.keep_runs,
                              sys.stderr.isatty() or None, args.points or (), args.retry_failed)
        from . import system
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

    from . import studies
    out = output_folder(args.out)
    try:
        best, score, table = studies.tune(args.system, args.scenario, args.bound or (), args.metric, args.method,
                                          args.budget, out, args.workers or os.cpu_count() or 1, args.fmus,
                                          args.stop_time, args.algorithm, args.seed, args.scheduler, args.weights)
        from . import system
        names = list(system.load(args.system, args.fmus).components)
    except studies.SweepError as e:
        raise UsageError(str(e)) from None
    over = f"weighted {args.weights}" if args.weights else "mean over the joints"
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
    from . import analyze, system
    spec = system.load(args.system, args.fmus)
    at = [float(x) for x in args.at.split(",")] if args.at else None
    out = output_folder(args.out)
    r = analyze.analyze(spec, args.joint, args.pid, at, args.step, args.duration, args.wn, args.damping, out)
    text = analyze.report(r)
    (out / "analysis.txt").write_text(text + "\n")
    print(text)
    print(f"plots: {out / 'bode.png'}, {out / 'step.png'}")
    return 0


def cmd_timing(args) -> int:
    import json

    from . import timing
    target = Path(args.target)
    if target.suffix.lower() == ".fmu":
        if args.scenario:
            raise UsageError("--scenario applies to a system; an FMU takes --inputs")
        if not target.is_file():
            raise UsageError(f"FMU file not found: {target}")
        comps, connections, name = timing.fmu_harness(target, args.inputs)
        de = comps[name].fmu.model_description.defaultExperiment
        step = args.step or args.period or (float(de.stepSize) if de is not None and de.stepSize else 1e-3)
        budget = timing.measure(target.name, comps, connections, step, args.samples, args.period or step,
                                [name], percentile=args.percentile)
    else:
        from . import scenario, system
        if args.inputs or args.step:
            raise UsageError("--inputs and --step apply to an FMU; a system has its period and sources")
        spec = system.load(target, args.fmus)
        sc = scenario.load(args.scenario, spec) if args.scenario else None
        budget = timing.measure(target.name, system.instantiate(spec), spec.connections, spec.period,
                                args.samples, args.period or spec.period, scenario=sc,
                                percentile=args.percentile)
    print(budget.text())
    if args.junit:
        budget.junit(args.junit)
    if args.json:
        Path(args.json).write_text(json.dumps(budget.as_dict(), indent=1) + "\n")
    return 0 if budget.fits else 1


def cmd_export_ssp(args) -> int:
    from . import ssp, system

    spec = system.load(args.system, args.fmus)
    print(ssp.export(spec, args.output))
    return 0


def cmd_plot(args) -> int:
    """`cosim plot RUN`: the drives' torque, current and voltage per joint (cosim.plots)."""
    from . import plots, system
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

    from . import results
    try:
        info = json.loads((d / "run.json").read_text())
        found = [d / f"results.{f}" for f in results.FORMATS if (d / f"results.{f}").exists()]
        res = results.open_results(found[0] if found else d / "results.csv")
        len(res)  # reads it through: a broken file is said here
    except (OSError, ValueError) as e:
        raise UsageError(f"{d} is not the output folder of a cosim run ({e})") from None
    return info, res


def cmd_compare(args) -> int:
    from . import plots, results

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


def _fmu_commands(sub) -> None:
    """build, system, drives, validate, timing: making FMUs and testing them."""
    b = sub.add_parser("build", help="build the blocks' FMUs")
    b.add_argument("--joints", type=int, help="number of joints N (or take it from --robot)")
    b.add_argument("--robot", help="URDF of the robot: also builds Plant, RobotModel, ControllerPIDFF")
    b.add_argument("--motors", help="TOML file with the motor/encoder data (default: <robot>.motors.toml)")
    b.add_argument("--fixed-base", action="store_true",
                   help="weld the URDF's floating and planar joints to their parents (else refused)")
    b.add_argument("--fmi", choices=["2", "3", "both"], default="both", help="FMI version(s)")
    b.add_argument("--out", required=True, help="folder for the .fmu files")
    b.add_argument("--platforms", default="installed", metavar="P,P,...",
                   help="the binaries each FMU carries, of linux64, win64, aarch64-linux (default: "
                        "every one whose cross compiler is installed)")
    b.set_defaults(func=cmd_build)

    _system_parsers(sub)
    v = sub.add_parser("validate", help="check FMUs for compliance")
    v.add_argument("fmus", nargs="+", help=".fmu files")
    v.add_argument("--no-simulate", action="store_true", help="skip the standalone simulation")
    v.add_argument("--no-emulate", action="store_true",
                   help="do not run the win64 and aarch64-linux binaries under Wine and qemu-aarch64")
    v.add_argument("--conformance", action="store_true",
                   help="also the FMI call-sequence conformance checks, each FMU in a child process")
    v.add_argument("--seed", type=int, default=0, help="of the random call sequences (a failure replays with it)")
    v.add_argument("--timeout", type=positive_seconds, default=10.0,
                   help="s a conformance check may take before it counts as a hang")
    v.add_argument("--junit", help="write the verdicts as JUnit XML (one testcase per check)")
    v.add_argument("--json", help="write the verdicts as JSON")
    v.set_defaults(func=cmd_validate)

    m = sub.add_parser("timing", help="the cost of every FMI call per sample, and a verdict against a period")
    m.add_argument("target", help="an FMU, or a system file (TOML)")
    m.add_argument("--period", type=positive_seconds, help="the budget, s (default: the step)")
    m.add_argument("--step", type=positive_seconds,
                   help="an FMU's communication step, s (default: the period, or its DefaultExperiment's)")
    m.add_argument("--inputs", help="an FMU's inputs over time, CSV (default: held at their start values)")
    m.add_argument("--samples", type=int, default=10000, help="samples measured (default 10000)")
    m.add_argument("--percentile", type=float, default=99.9, help="of the samples' totals, for the verdict")
    m.add_argument("--scenario", help="a system's scenario file (TOML), for realistic motion")
    m.add_argument("--fmus", help="folder to find a system's FMU files in")
    m.add_argument("--junit", help="write the verdict as JUnit XML")
    m.add_argument("--json", help="write every figure as JSON")
    m.set_defaults(func=cmd_timing)



def _system_parsers(sub) -> None:
    """system and drives: the files `cosim build --robot` and a run of a robot need."""
    g = sub.add_parser("system", help="the N-joint system file of a robot (the paper's Fig. 18 for any N)")
    g.add_argument("--robot", required=True, help="URDF")
    g.add_argument("--controller", choices=["pid", "pidff", "pd-gravity", "computed-torque"], default="pid",
                   help="independent PIDs; PID with feedforward from the RobotModel along the reference; PD with "
                        "the RobotModel's gravity compensation; computed torque (the RobotModel along the measured "
                        "motion, PDs on the acceleration)")
    g.add_argument("--model-error", type=_model_error, default=1.0, metavar="FACTOR",
                   help="the RobotModel's masses and inertias over the plant's (1.2: 20%% heavier; default 1)")
    g.add_argument("--drives", "--motors", dest="drives",
                   help="the drive data (default: <robot>.motors.toml, else generic drives)")
    g.add_argument("--fixed-base", action="store_true", help="weld the URDF's floating and planar joints")
    g.add_argument("--start-pose", default="inside", metavar="inside|mid|zero|FILE",
                   help="the joints at t = 0, for the Plant, the Joints and the Generator: 0 where inside the "
                        "limits else their middle (default), the middle, 0, or a TOML file of joint = position")
    g.add_argument("--trajectory", metavar="CSV",
                   help="the reference from a CSV file of time and joint positions by URDF name, in place of "
                        "the Generator's moves; it starts the robot at its first positions (cosim.trajectory)")
    g.add_argument("--period", type=positive_seconds, default=0.01, help="the Sampler's period, s")
    g.add_argument("--fmi", choices=["2", "3"], default="2", help="which FMUs the system uses")
    g.add_argument("--fmus", default="fmus", help="the folder `cosim build --out` wrote (default fmus)")
    g.add_argument("-o", "--output", required=True, help="the system file to write")
    g.set_defaults(func=cmd_system)

    d = sub.add_parser("drives", help="generic drive data for a URDF's joints, sized from its limits, to edit")
    d.add_argument("robot", help="URDF")
    d.add_argument("-o", "--output", required=True, help="the TOML file to write (- for stdout)")
    d.add_argument("--fixed-base", action="store_true", help="weld the URDF's floating and planar joints")
    d.set_defaults(func=cmd_drives)


def _run_commands(sub) -> None:
    """run, sweep, tune, analyze: running systems."""
    _run_parser(sub)
    _study_parsers(sub)
    _analyze_parser(sub)


def _run_parser(sub) -> None:
    r = sub.add_parser("run", help="run a system of components, or one FMU")
    add_run_options(r)
    r.add_argument("--realtime", action="store_true", help="pace the samples to the wall clock")
    r.add_argument("--input", help="with an FMU: a CSV file of its inputs over time (first column the time)")
    r.add_argument("--step", type=positive_seconds, help="with an FMU: the communication step (default: "
                   "its DefaultExperiment stepSize, else FMPy's choice for the run's length)")
    r.add_argument("--start-time", type=finite_seconds, help="with an FMU: s (default: its DefaultExperiment "
                   "startTime, else 0)")
    r.add_argument("--record", nargs="+", metavar="NAME", help="with an FMU: the variables to record, of any "
                   "type (default: every output but String and Binary ones, as FMPy)")
    r.set_defaults(func=cmd_run)


def _study_parsers(sub) -> None:
    """sweep and tune: many runs of one system."""
    from .studies import METRICS

    def many_runs(q, out_help):  # what sweep and tune share
        q.add_argument("system", help="system file (TOML)")
        q.add_argument("--scenario", help="scenario file of timed commands (TOML)")
        q.add_argument("--out", required=True, help=out_help)
        q.add_argument("--workers", type=int, help="processes (default: the CPU count)")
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


def _analyze_parser(sub) -> None:
    a = sub.add_parser("analyze", help="one joint linearised with its PID (python-control): poles, margins, step")
    a.add_argument("system", help="system file (TOML)")
    a.add_argument("--joint", type=int, required=True, help="1-based")
    a.add_argument("--pid", help="the joint's PID component (default pid<joint>)")
    a.add_argument("--at", help="operating point q0, one position per joint, comma-separated (default InitialPos)")
    a.add_argument("--step", type=float, default=0.1, help="rad, the step compared with a co-simulation")
    a.add_argument("--duration", type=positive_seconds, default=2.0, help="s")
    a.add_argument("--wn", type=float, help="wanted closed-loop natural frequency (rad/s): suggests gains")
    a.add_argument("--damping", type=float, default=0.7, help="wanted damping ratio with --wn")
    a.add_argument("--fmus", help="folder to find the system's FMU files in")
    a.add_argument("--out", required=True, help="folder for bode.png, step.png, analysis.txt")
    a.set_defaults(func=cmd_analyze)



def _file_commands(sub) -> None:
    """export-ssp, compare: files for other tools and of earlier runs."""
    e = sub.add_parser("export-ssp", help="write a system as an SSP 1.0 package")
    e.add_argument("system", help="system file (TOML)")
    e.add_argument("-o", "--output", required=True, help="the .ssp file to write")
    e.add_argument("--fmus", help="folder to find the system's FMU files in (default: its fmu_dir)")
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


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    _fmu_commands(sub)
    _run_commands(sub)
    _file_commands(sub)
    return p


def stop_on_signals() -> dict:
    """SIGINT and SIGTERM raise Stopped (an ignored one stays ignored, as a background job's
    SIGINT); returns the handlers they had."""
    import signal

    from .component import Stopped

    def stop(signum, frame):
        raise Stopped.by_signal(signum)
    return {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)
            if signal.getsignal(sig) not in (signal.SIG_IGN, None)}


def restore_signals(previous: dict) -> None:
    import signal
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def main(argv=None) -> int:
    previous = stop_on_signals()  # first: from here a signal ends in one line and its exit status
    try:
        try:
            args = parser().parse_args(argv)
        except KeyboardInterrupt as e:
            print(f"cosim: {e}", file=sys.stderr)
            return getattr(e, "exit_status", 130)
        return dispatch(args)
    finally:
        restore_signals(previous)


def dispatch(args, prog: str = "cosim", usage_errors: tuple = ()) -> int:
    """Run args.func(args) as a command: every failure a one-line message and an exit status
    (2 bad input, 1 a failure, 130/143 a signal, 141 a closed pipe), never a traceback."""
    import os

    from .component import ComponentError, ConfigurationError, Stopped
    from .robot import RobotError
    from .system import SystemFileError

    args.prog = prog
    previous = stop_on_signals()  # SIGTERM as Ctrl-C: stop, keep the results, clean up
    try:
        return args.func(args)
    except (UsageError, SystemFileError, RobotError, ConfigurationError, *usage_errors) as e:
        print(f"{prog} {args.command}: {e}", file=sys.stderr)
        return 2
    except ComponentError as e:
        print(f"{prog} {args.command}: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # the reader went away (| head): nothing more to say to it
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except KeyboardInterrupt as e:
        stopped = isinstance(e, Stopped)
        print(f"{prog} {args.command}: {e if stopped else 'interrupted'}", file=sys.stderr)
        return e.exit_status if stopped else 130
    except Exception as e:  # a bug of ours or a library's: still one line, unless debugging
        if os.environ.get("COSIM_DEBUG"):
            raise
        print(f"{prog} {args.command}: internal error: {type(e).__name__}: {e} "
              "(COSIM_DEBUG=1 shows where)", file=sys.stderr)
        return 1
    finally:
        restore_signals(previous)


if __name__ == "__main__":
    sys.exit(main())
