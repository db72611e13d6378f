"""The `cosim` command. Every failure a user can cause ends in a one-line message on stderr and
a non-zero exit, never a traceback."""
from __future__ import annotations

import argparse
import math
import sys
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
    try:
        paths = build.build(requests, args.out, _fmi_versions(args.fmi),
                            resources=resources)
    except (build.BuildError, SpecError) as e:
        print(f"cosim build: {e}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    return 0


def cmd_system(args) -> int:
    import os

    from . import generate, robot
    data = robot.load(args.robot, args.drives, args.fixed_base)
    _said(data, "system")
    target = Path(args.output)
    fmu_dir = os.path.relpath(Path(args.fmus).resolve(), target.resolve().parent)
    command = " ".join(["cosim system"] + sys.argv[2:]) if sys.argv[1:2] == ["system"] else "cosim system"
    start = robot.start_pose(data, args.start_pose)
    for line in robot.drive_fit(data, start) + generate.gain_notes(data, args.period, start):
        print(f"cosim system: warning: {line}", file=sys.stderr)
    text = generate.system_toml(data, args.controller, args.period, fmu_dir, int(args.fmi),
                                command=command, start=start)
    target.write_text(text)
    print(f"{target}: {data.n} joints, {args.controller}, FMUs from {args.fmus}")
    return 0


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
    from .validate import validate

    results: list[cf.Result] = []
    for path in args.fmus:
        notes: list[str] = []
        begin = time.monotonic()
        problems = validate(path, simulate=not args.no_simulate, notes=notes)
        results.append(cf.Result(str(path), "", "validate", cf.WRONG if problems else cf.PASS,
                                 problems, time.monotonic() - begin))
        for p in problems:
            print(f"{path}: {p}")
        if args.conformance and Path(path).is_file() and not any("unsafe zip entry" in p for p in problems):
            try:
                found = cf.conformance(path, args.seed, args.timeout)
            except (ValueError, OSError) as e:
                raise UsageError(str(e)) from None
            results += found
            for r in found:
                if r.verdict != cf.PASS:
                    problems.append(r.check)
                    print(f"{path} ({r.interface}): {r.check}: {r.verdict}: "
                          f"{r.findings[0] if r.findings else ''}")
            print(f"{path}: {len(found)} conformance checks, "
                  f"{sum(r.verdict != cf.PASS for r in found)} failed (seed {args.seed})")
        if not problems:
            print(f"{path}: ok" + "".join(f" ({n})" for n in notes))
    if args.junit:
        cf.junit(results, Path(args.junit))
    if args.json:
        Path(args.json).write_text(json.dumps(cf.as_json(results), indent=1) + "\n")
    failed = sorted({r.fmu for r in results if r.verdict != cf.PASS})
    if failed:
        print(f"cosim validate: {len(failed)} of {len(args.fmus)} FMUs have problems", file=sys.stderr)
    return 1 if failed else 0


def output_folder(path: str) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: a file of that name exists; give a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {path}: cannot create the folder ({e.strerror})") from None
    return out


def positive_seconds(text: str) -> float:
    """argparse type of --stop-time: a finite, positive number of seconds."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, not {text!r}")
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
    de = md.defaultExperiment
    period = args.step or (float(de.stepSize) if de is not None and de.stepSize else None)
    if period is None:
        raise UsageError(f"{path}: no DefaultExperiment stepSize: give --step")
    stop = float(de.stopTime) if de is not None and de.stopTime else None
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
    outputs = [v for v in md.modelVariables if v.causality == "output"
               and v.type not in ("String", "Binary", "Clock")]
    signals = [(name, n) for v in outputs for n in element_names(v)]
    return system.SystemSpec(path, md.modelName, period, stop, components, connections, [], [], signals,
                             path.parent)


def load_run(args):
    """What `cosim run` (and `hil run`) runs: the system, the scenario, the stop time and the
    output folder, all checked."""
    from . import scenario, system

    model = None
    if args.system.lower().endswith(".fmu"):
        spec = single_fmu(args)
        model = next(iter(spec.components))
    elif getattr(args, "step", None) or getattr(args, "input", None):
        raise UsageError("--step and --input apply to an FMU run (cosim run MODEL.fmu); a system "
                         "file has its period, and feeds inputs from a `source` component")
    elif args.system.lower().endswith(".ssp"):
        from . import ssp
        spec = ssp.load(args.system)
    else:
        spec = system.load(args.system, args.fmus)
    start_values(args, spec, model)
    sc = scenario.load(args.scenario) if args.scenario else None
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
    import json

    from . import master, results, system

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
            "stop_time": stop, "desired": desired, "measured": measured, "status": "running"}

    def write_info(**update):  # first, so that a killed run says what it was
        info.update(update)
        (out / "run.json").write_text(json.dumps(info, indent=2) + "\n")
    write_info()
    if sc:  # said once the run is set up, as it starts
        late = [c.time for c in sc.commands if c.time > stop * (1 + 1e-12)]
        if late:
            print(f"{_prog(args)}: {len(late)} scenario command(s) after the stop time {stop:g} s are "
                  f"not run (the first at {late[0]:g} s)", file=sys.stderr)
    progress = None
    if sys.stderr.isatty() and stop / spec.period >= 1000 and not args.realtime:
        progress = results.Progress(stop, sys.stderr)
    csv = results.ResultsFile(out / "results.csv", [f"{c}.{p}" for c, p in record])
    failure = None
    try:
        res = sampler.run(stop, record, sc, progress, profile=args.profile,
                          realtime=args.realtime, sink=csv.update, inbox=inbox)
    except master.RunError as e:
        res, failure = e.results, e
    except Exception as e:  # refused before the first sample
        csv.close(None, 0)
        write_info(status=f"refused: {e}", samples=0)
        raise
    finally:
        if progress:
            progress.close()
    csv.close(res.rows, len(res))
    write_info(status=f"stopped: {failure}" if failure else "completed", samples=len(res))
    if res.timing is not None and len(res):
        res.timing.write_csv(out / "timing.csv", res.time)
        res.timing.plot_timeline(out / "timeline.png", f"{spec.name}: one control cycle")
    if failure and failure.exit_status:
        print(f"{_prog(args)}: {failure} (the {len(res)} samples before it are in "
              f"{out / 'results.csv'})", file=sys.stderr)
        if after is not None:
            after(components, res, failure)
        return failure.exit_status
    if failure:  # a stop that is no failure (the console's `stop`)
        print(f"{_prog(args)}: {failure}")
    print(f"{spec.name}: {len(res)} samples to {res.time[-1] if len(res) else 0:g} s ({args.algorithm}), "
          f"results in {out}")
    if desired and len(res):
        stats = results.tracking(res, desired, measured)
        text = results.summary_text(stats)
        (out / "summary.txt").write_text(text + "\n")
        results.plot_positions(res, desired, measured, out / "positions.png", spec.name)
        results.plot_errors([(spec.name, res, desired, measured)], out / "errors.png")
        print(text)
    if res.timing is not None:
        print(res.timing.summary())
    if res.pacing is not None:
        print(res.pacing.summary())
    if after is not None:
        after(components, res, failure)
    return 0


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
    r.add_argument("--out", required=True, help="folder for results.csv, the plots and the summary")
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

    from . import sweep as sw
    out = output_folder(args.out)
    start = time.monotonic()

    def progress(done, total, row):
        if sys.stderr.isatty():
            eta = (time.monotonic() - start) / max(1, done) * (total - done)
            sys.stderr.write(f"\r{done}/{total} points, {eta:5.0f} s to go ")
            sys.stderr.flush()
    try:
        table = sw.sweep(args.system, args.scenario, args.grid or (), args.file, args.metric or (),
                         out, args.workers or os.cpu_count() or 1, args.scheduler, args.dask_local,
                         args.fmus, args.stop_time, args.algorithm, args.keep_runs, progress)
    except sw.SweepError as e:
        raise UsageError(str(e)) from None
    if sys.stderr.isatty():
        sys.stderr.write("\n")
    ok = table[table["status"] == "ok"]
    params = table.attrs["parameters"]
    lines = []
    for m in dict.fromkeys(c.split("[")[0] for c in table.columns if c.split("[")[0] in sw.METRICS):
        cols = [c for c in table.columns if c.startswith(m + "[")]
        if len(ok):
            best = ok.loc[ok[cols].mean(axis=1).idxmin()]
            lines.append(f"best {m}: point {int(best['point'])}, " +
                         ", ".join(f"{p} = {best[p]:g}" for p in params) +
                         f" ({', '.join(f'{best[c]:.3g}' for c in cols)})")
    (out / "best.txt").write_text("\n".join(lines) + "\n")
    if len(ok) and params:
        sw.plot(table, params, out / ("heatmap.png" if len(params) == 2 else "pairs.png"))
    failed = len(table) - len(ok)
    print(f"{len(table)} points, {len(ok)} ok, {failed} failed, in {time.monotonic() - start:.1f} s; "
          f"table in {out / 'sweep.csv'}")
    for line in lines:
        print(line)
    return 0


def cmd_tune(args) -> int:
    import os

    from . import sweep as sw
    out = output_folder(args.out)
    try:
        best, score, table = sw.tune(args.system, args.scenario, args.bound or (), args.metric, args.method,
                                     args.budget, out, args.workers or os.cpu_count() or 1, args.fmus,
                                     args.stop_time, args.algorithm, args.seed)
        from . import system
        names = list(system.load(args.system, args.fmus).components)
    except sw.SweepError as e:
        raise UsageError(str(e)) from None
    print(f"{len(table)} runs ({args.method}); best {args.metric} {score:.4g} (mean over the joints), "
          f"trace in {out / 'sweep.csv'}")
    print("# the best point, to merge into the system file:")
    print(sw.snippet(best, names))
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
        sc = scenario.load(args.scenario) if args.scenario else None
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


def cmd_compare(args) -> int:
    import json

    from . import results

    runs = []
    for d in (args.a, args.b):
        d = Path(d)
        try:
            info = json.loads((d / "run.json").read_text())
            res = results.Results.read_csv(d / "results.csv")
        except (OSError, ValueError) as e:
            raise UsageError(f"{d} is not the output folder of a cosim run ({e})") from None
        if not info.get("desired"):
            raise UsageError(f"{d}: the run recorded no desired/measured pairs")
        runs.append((info["name"], res, info["desired"], info["measured"]))
    out = Path(args.out) if args.out else Path(args.a).resolve().parent / "comparison.png"
    results.plot_errors(runs, out, "Position error (paper, Fig. 21)")
    stats = [results.tracking(r, d, m) for _, r, d, m in runs]
    print(f"{'joint':<6}{'RMS error A (rad)':>19}{'RMS error B (rad)':>19}{'B / A':>8}   A: {runs[0][0]}; B: {runs[1][0]}")
    for j, (a, b) in enumerate(zip(*stats), start=1):
        print(f"{j:<6}{a['rms']:>19.3e}{b['rms']:>19.3e}{b['rms'] / a['rms']:>8.3f}")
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
    b.set_defaults(func=cmd_build)

    g = sub.add_parser("system", help="the N-joint system file of a robot (the paper's Fig. 18 for any N)")
    g.add_argument("--robot", required=True, help="URDF")
    g.add_argument("--controller", choices=["pid", "pidff"], default="pid",
                   help="independent PIDs, or PID with feedforward from the RobotModel")
    g.add_argument("--drives", "--motors", dest="drives",
                   help="the drive data (default: <robot>.motors.toml, else generic drives)")
    g.add_argument("--fixed-base", action="store_true", help="weld the URDF's floating and planar joints")
    g.add_argument("--start-pose", default="inside", metavar="inside|mid|zero|FILE",
                   help="the joints at t = 0, for the Plant, the Joints and the Generator: 0 where inside the "
                        "limits else their middle (default), the middle, 0, or a TOML file of joint = position")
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

    v = sub.add_parser("validate", help="check FMUs for compliance")
    v.add_argument("fmus", nargs="+", help=".fmu files")
    v.add_argument("--no-simulate", action="store_true", help="skip the standalone simulation")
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



def _run_commands(sub) -> None:
    """run, sweep, tune, analyze: running systems."""
    r = sub.add_parser("run", help="run a system of components, or one FMU")
    add_run_options(r)
    r.add_argument("--realtime", action="store_true", help="pace the samples to the wall clock")
    r.add_argument("--input", help="with an FMU: a CSV file of its inputs over time (first column the time)")
    r.add_argument("--step", type=positive_seconds, help="with an FMU: the communication step (default: "
                   "its DefaultExperiment stepSize)")
    r.set_defaults(func=cmd_run)

    from .sweep import METRICS

    def many_runs(q, out_help):  # what sweep and tune share
        q.add_argument("system", help="system file (TOML)")
        q.add_argument("--scenario", help="scenario file of timed commands (TOML)")
        q.add_argument("--out", required=True, help=out_help)
        q.add_argument("--workers", type=int, help="processes (default: the CPU count)")
        q.add_argument("--stop-time", type=positive_seconds, help="s (default: the scenario's or the system's)")
        q.add_argument("--fmus", help="folder to find the system's FMU files in")
        q.add_argument("--algorithm", choices=["port-order", "jacobi"], default="port-order")

    w = sub.add_parser("sweep", help="run a system for many parameter values (grids, samples)")
    many_runs(w, "folder for sweep.csv, best.txt and the plot")
    w.add_argument("--grid", action="append", metavar="NAME=VALUES",
                   help="pid1.Kp=10:100:10 (first:last:step), pid*.Kd=0,0.5,1, pid1.Ki=log:1e-3:1:4")
    w.add_argument("--file", help="sweep file (TOML): [grid], [sample] (random/lhs/sobol, n, seed, bounds), metrics")
    w.add_argument("--metric", action="append", choices=METRICS, help="per joint (default rms)")
    w.add_argument("--scheduler", help="a Dask scheduler, tcp://HOST:PORT")
    w.add_argument("--dask-local", action="store_true", help="a Dask LocalCluster of --workers processes")
    w.add_argument("--keep-runs", action="store_true", help="each point's results in DIR/runs/")
    w.set_defaults(func=cmd_sweep)

    t = sub.add_parser("tune", help="search parameters for the lowest metric (scipy.optimize)")
    many_runs(t, "folder for the trace (sweep.csv)")
    t.add_argument("--bound", action="append", metavar="NAME=LOW:HIGH", help="pid1.Kp=10:100 (wildcards link)")
    t.add_argument("--metric", default="rms", choices=METRICS, help="mean over the joints")
    t.add_argument("--method", default="nelder-mead", choices=["nelder-mead", "differential-evolution"])
    t.add_argument("--budget", type=int, default=40, help="the most runs")
    t.add_argument("--seed", type=int, default=0, help="differential evolution's seed")
    t.set_defaults(func=cmd_tune)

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


def main(argv=None) -> int:
    return dispatch(parser().parse_args(argv))


def dispatch(args, prog: str = "cosim", usage_errors: tuple = ()) -> int:
    """Run args.func(args) as a command: every failure a one-line message and an exit status
    (2 bad input, 1 a failure, 130/143 a signal, 141 a closed pipe), never a traceback."""
    import os
    import signal

    from .component import ComponentError, ConfigurationError
    from .master import Stopped
    from .robot import RobotError
    from .system import SystemFileError

    args.prog = prog

    def terminate(signum, frame):  # SIGTERM as Ctrl-C: stop, keep the results, clean up
        raise Stopped.by_signal(signum)
    previous = signal.signal(signal.SIGTERM, terminate)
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
        signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
