"""The `cosim` command. Every failure a user can cause ends in a one-line message on stderr and
a non-zero exit, never a traceback."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


class UsageError(Exception):
    """Bad input from the user: printed as one line, exit status 2."""


def _fmi_versions(text: str) -> tuple[int, ...]:
    return {"2": (2,), "3": (3,), "both": (2, 3)}[text]


def cmd_build(args) -> int:
    from . import build
    from .fmus.codegen import SpecError

    requests = []
    resources = {}
    if args.robot:
        from . import robot
        data = robot.load(args.robot, args.motors)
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
                            log=lambda m: print(m, file=sys.stderr), resources=resources)
    except (build.BuildError, SpecError) as e:
        print(f"cosim build: {e}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    return 0


def cmd_validate(args) -> int:
    from .validate import validate

    failed = 0
    for path in args.fmus:
        problems = validate(path, simulate=not args.no_simulate)
        if problems:
            failed += 1
            for p in problems:
                print(f"{path}: {p}")
        else:
            print(f"{path}: ok")
    if failed:
        print(f"cosim validate: {failed} of {len(args.fmus)} FMUs have problems", file=sys.stderr)
    return 1 if failed else 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build", help="build the blocks' FMUs")
    b.add_argument("--joints", type=int, help="number of joints N (or take it from --robot)")
    b.add_argument("--robot", help="URDF of the robot: also builds Plant, RobotModel, ControllerPIDFF")
    b.add_argument("--motors", help="TOML file with the motor/encoder data (default: <robot>.motors.toml)")
    b.add_argument("--fmi", choices=["2", "3", "both"], default="both", help="FMI version(s)")
    b.add_argument("--out", required=True, help="folder for the .fmu files")
    b.set_defaults(func=cmd_build)

    v = sub.add_parser("validate", help="check FMUs for compliance")
    v.add_argument("fmus", nargs="+", help=".fmu files")
    v.add_argument("--no-simulate", action="store_true", help="skip the standalone simulation")
    v.set_defaults(func=cmd_validate)
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except UsageError as e:
        print(f"cosim {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cosim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
