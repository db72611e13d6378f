"""`cosim system`, `cosim drives`: the files a robot's build and runs need."""
from __future__ import annotations

import sys
from pathlib import Path

from .common import UsageError, positive_seconds


def _said(data, command: str) -> None:
    """What loading the robot decided (its base) and assumed (generic drives), on stderr."""
    for line in (data.base, data.note):
        if line:
            print(f"cosim {command}: {line}", file=sys.stderr)


def cmd_system(args) -> int:
    import os

    from ..robot import generate, urdf as robot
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
    if args.model_error and args.controller not in generate.MODEL_CONTROLLERS:
        raise UsageError(f"--model-error needs a controller with a model ({', '.join(generate.MODEL_CONTROLLERS)}), "
                         f"not {args.controller}")
    notes = generate.gain_notes(data, args.period, start) if args.controller != "computed-torque" else []
    for line in robot.drive_fit(data, start) + notes:
        print(f"cosim system: warning: {line}", file=sys.stderr)
    text = generate.system_toml(data, args.controller, args.period, fmu_dir, int(args.fmi),
                                command=command, start=start, trajectory=trajectory, model_error=args.model_error or "")
    target.write_text(text)
    print(f"{target}: {data.n} joints, {args.controller}, FMUs from {args.fmus}")
    return 0


def _model_error(text: str) -> str:
    """argparse type of --model-error: its text, if it is of generate.MODEL_ERROR_SYNTAX (the
    names in it are checked against the robot by cmd_system); "" where it says no error."""
    import argparse

    from ..robot import generate
    try:
        items = generate.parse_model_error(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return "" if all(v == 1.0 and q != "payload" for q, v, _ in items) else text


def _trajectory_start(data, path: str, start: list[float]) -> list[float]:
    """The start pose of a trajectory file: its first positions (the joints it leaves out: start),
    every position checked against the robot's limits, the file's rows and the reference
    interpolated between them (a velocity given in the wrong unit swings it out)."""
    from ..core.component import ConfigurationError
    from ..core.joints import check_trajectory_limits
    from ..robot.trajectory import read_path, tabulate
    t, q, qd, qdd = read_path(path, data.joint_names, start)
    lim = data.limits
    bounds = {j: (lim["PosMin"][j], lim["PosMax"][j]) for j in range(data.n) if lim["HasStops"][j]}
    check_trajectory_limits(path, data.joint_names, q, t, bounds)
    grid, rows = tabulate(t, q, qd, qdd)
    try:
        check_trajectory_limits(path, data.joint_names, rows[:, :data.n], grid, bounds)
    except ConfigurationError as e:
        raise ConfigurationError(f"{e}: the reference between the file's rows leaves the limits (add rows, "
                                 "or check the velocities and accelerations)") from None
    return [float(x) for x in q[0]]


def cmd_drives(args) -> int:
    from ..robot import urdf as robot
    data = robot.load(args.robot, fixed_base=args.fixed_base, generic=True)
    print(f"cosim drives: {data.base}", file=sys.stderr)
    text = robot.drives_toml(data)
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text)
        print(f"{args.output}: the drives of {data.n} joints")
    return 0


def add_parsers(sub) -> None:
    """system and drives: the files `cosim build --robot` and a run of a robot need."""
    g = sub.add_parser("system", help="the N-joint system file of a robot (the paper's Fig. 18 for any N)")
    g.add_argument("--robot", required=True, help="URDF")
    g.add_argument("--controller", choices=["pid", "pidff", "pd-gravity", "computed-torque"], default="pid",
                   help="independent PIDs; PID with feedforward from the RobotModel along the reference; PD with "
                        "the RobotModel's gravity compensation; computed torque (the RobotModel along the measured "
                        "motion, PDs on the acceleration)")
    g.add_argument("--model-error", type=_model_error, default=None, metavar="Q=V[@NAME],...",
                   help="a model that differs from the plant: factors on its mass, inertia, armature (rotor "
                        "inertia), friction, viscous or coulomb (the controller's friction), each for every body or "
                        "joint or @ one joint or link, and payload=KG@LINK, a point mass only the model carries "
                        "(mass=1.1,friction=0,payload=2kg@tool0); one number F: mass=F,inertia=F")
    g.add_argument("--drives", "--motors", dest="drives",
                   help="the drive data (default: <robot>.motors.toml, else generic drives)")
    g.add_argument("--fixed-base", action="store_true", help="weld the URDF's floating and planar joints")
    g.add_argument("--start-pose", default="inside", metavar="inside|mid|zero|FILE",
                   help="the joints at t = 0, for the Plant, the Joints and the Generator: 0 where inside the "
                        "limits else their middle (default), the middle, 0, or a TOML file of joint = position")
    g.add_argument("--trajectory", metavar="CSV",
                   help="the reference from a CSV file of time and joint positions by URDF name, in place of "
                        "the Generator's moves; it starts the robot at its first positions (cosim.robot.trajectory)")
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
