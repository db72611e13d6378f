"""`cosim build`, `cosim validate`, `cosim timing`: making FMUs and testing them."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from . import robot
from .common import (UsageError, fmi_versions, percentile, platforms, positive_seconds, positive_whole,
                     report_file)


def cmd_build(args) -> int:
    from .. import api
    from ..fmi.build import BuildError
    from ..fmus.codegen import SpecError

    if not args.robot and args.joints is None:
        raise UsageError("give --joints N or --robot URDF")
    targets = platforms(args.platforms)
    try:
        if args.robot:
            paths = api.build_robot(args.robot, args.out, args.motors, args.fixed_base, fmi_versions(args.fmi),
                                    targets, joints=args.joints,
                                    said=lambda line: print(f"cosim build: {line}", file=sys.stderr))
        else:
            paths = api.build_blocks(args.joints, args.out, fmi_versions(args.fmi), targets)
    except (BuildError, SpecError) as e:
        print(f"cosim build: {e}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    return 0


def cmd_validate(args) -> int:
    import json

    from ..fmi import conformance as cf

    # absolute before any FMU is opened: FMPy's failed load can leave the process elsewhere
    junit, report = report_file("--junit", args.junit), report_file("--json", args.json)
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

    from ..fmi import conformance as cf
    from ..fmi.validate import validate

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


def cmd_timing(args) -> int:
    import json

    from ..studies import timing
    from ..files.system import no_fmu_folder
    target = Path(args.target)
    no_fmu_folder(target, args.fmus)
    junit, report = report_file("--junit", args.junit), report_file("--json", args.json)
    if target.suffix.lower() == ".fmu":
        if args.scenario:
            raise UsageError("--scenario applies to a system; an FMU takes --inputs")
        from ..files.single import model_description
        model_description(target)  # a missing or unreadable file is bad input, as in cosim run
        comps, connections, name = timing.fmu_harness(target, args.inputs)
        de = comps[name].fmu.model_description.defaultExperiment
        step = args.step or args.period or (float(de.stepSize) if de is not None and de.stepSize else 1e-3)
        budget = timing.measure(target.name, comps, connections, step, args.samples, args.period or step,
                                [name], percentile=args.percentile)
    else:
        from ..files import scenario, ssp, system
        if args.inputs or args.step:
            raise UsageError("--inputs and --step apply to an FMU; a system has its period and sources")
        spec = ssp.load(target) if target.suffix.lower() == ".ssp" else system.load(target, args.fmus)
        sc = scenario.load(args.scenario, spec) if args.scenario else None
        budget = timing.measure(target.name, system.instantiate(spec), spec.connections, spec.period,
                                args.samples, args.period or spec.period, scenario=sc,
                                percentile=args.percentile)
    print(budget.text())
    if junit:
        budget.junit(junit)
    if report:
        report.write_text(json.dumps(budget.as_dict(), indent=1) + "\n")
    return 0 if budget.fits else 1


def add_parsers(sub) -> None:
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
                   help="the binaries each FMU carries, of linux64, win64, aarch64-linux, native (this "
                        "machine's) (default: every one whose cross compiler is installed)")
    b.set_defaults(func=cmd_build)

    robot.add_parsers(sub)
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
    m.add_argument("target", help="an FMU, a system file (TOML) or an SSP package")
    m.add_argument("--period", type=positive_seconds, help="the budget, s (default: the step)")
    m.add_argument("--step", type=positive_seconds,
                   help="an FMU's communication step, s (default: the period, or its DefaultExperiment's)")
    m.add_argument("--inputs", help="an FMU's inputs over time, CSV (default: held at their start values)")
    m.add_argument("--samples", type=lambda t: positive_whole(t, "must be a positive whole number"),
                   default=10000, help="samples measured (default 10000)")
    m.add_argument("--percentile", type=percentile, default=99.9, help="of the samples' totals, for the verdict")
    m.add_argument("--scenario", help="a system's scenario file (TOML), for realistic motion")
    m.add_argument("--fmus", help="folder to find a system file's FMU files in (not for an FMU or an SSP "
                                  "package)")
    m.add_argument("--junit", help="write the verdict as JUnit XML")
    m.add_argument("--json", help="write every figure as JSON")
    m.set_defaults(func=cmd_timing)
