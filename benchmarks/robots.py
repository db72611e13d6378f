"""Every robot of example-robot-data (pip install 'robocosim[robots]') through what a new user
does: generic drives (`cosim drives`, read back), the FMUs (`cosim build --robot`, FMI 2), the
PID and PID+FF systems (`cosim system`, default start pose), and a run of one move of every
joint inside its limits (a quarter of its range, at most 0.5 rad or 0.05 m, in at least 1 s,
slow enough that no joint passes half its velocity limit and that its torque stays within 70 %
of every effort limit; then 1 s at rest). Prints one row per robot: N, the largest per-joint RMS tracking error of
each controller, the CPU time per sample of the PID+FF run, whether a joint entered its end
stop, and what the drive check said (cosim.robot.drive_fit) — or the exact refusal.

    python benchmarks/robots.py                      # all 69 URDFs: CPU-heavy, an hour or more
    python benchmarks/robots.py ur5_robot panda z1   # the URDFs named so, or whose name contains a word

The times are CPU times of this machine while it runs; compare them only within one run.
"""
from __future__ import annotations

import math
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from cosim.fmi import build
from cosim.robot import generate, urdf as robot
from cosim.core import master
from cosim.files import scenario, system
from cosim.core.component import ComponentError
from cosim.core.results import tracking
from cosim.cli.common import Parser

#: the quintic move's peak velocity is 1.875 times its mean
PEAK = 1.875


def urdfs() -> list[Path]:
    """The URDFs example-robot-data installs (under its cmeel prefix)."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        sys.exit("robots.py: example-robot-data is not installed (pip install 'robocosim[robots]')")
    files = [Path(dist.locate_file(f)) for f in dist.files or () if str(f).endswith(".urdf")]
    return sorted(files, key=lambda p: p.name)


def targets(r: robot.Robot, start: list[float]) -> tuple[list[float], float]:
    """One move inside the limits and its duration: a quarter of each joint's range from the
    start (at most 0.5 rad or 0.05 m), up if it fits, else down; in at least 1 s, slow enough
    that every joint stays below half its velocity limit and that the torque the move needs
    stays inside EFFORT of every effort limit (feasible)."""
    out, duration = [], 1.0
    for i, (q, lo, hi, stop, kind) in enumerate(zip(start, r.limits["PosMin"], r.limits["PosMax"],
                                                    r.limits["HasStops"], r.kinds)):
        step = min(0.25 * (hi - lo) if stop else np.inf, 0.05 if kind == 1 else 0.5)
        out.append(q + step if not stop or q + step <= hi else q - step)
        d = r.drives[i]  # generic: the no-load speed at V_max is 1.5 times the velocity limit
        v = d["V_max"] / (1.5 * d["Kb"] * abs(d["GearRatio"]))
        duration = max(duration, 2 * PEAK * step / v)
    return out, feasible(r, start, out, math.ceil(duration * 10) / 10)  # whole samples


#: the share of each effort limit the move's torque may take (the PIDs need the rest)
EFFORT = 0.7
#: the longest move feasible makes (s): beyond, the effort limit is gravity's, not the move's
LONGEST = 10.0


def feasible(r: robot.Robot, start, end, duration: float) -> float:
    """The duration, lengthened in tenths of a second where the quintic move's torque (the
    RobotModel's plus the drives' friction, at 41 points) exceeds EFFORT of an effort limit.
    Over a duration T the torque is g(q) + (tau_1 - g(q)) / T^2 plus friction, tau_1 that of
    the same path in 1 s (velocities as 1/T, accelerations and their products as 1/T^2). A
    joint whose limit gravity alone takes is the drive check's to say."""
    limit = np.array(r.limits["EffortLimit"])
    start, step = np.array(start), np.array(end) - np.array(start)
    s = np.linspace(0.0, 1.0, 41)[:, None]   # the Generator's quintic, s = t / T
    q = start + step * (10 * s**3 - 15 * s**4 + 6 * s**5)
    qd = step * (30 * s**2 - 60 * s**3 + 30 * s**4)
    qdd = step * (60 * s - 180 * s**2 + 120 * s**3)
    g = robot.gravity(r, q)
    motion = r.torque(q, qd, qdd) - g
    Fv, Fc = np.array(r.drive("Fv")), np.array(r.drive("Fc"))
    limited = (limit > 0) & (np.max(np.abs(g), axis=0) + Fc < EFFORT * limit)
    while duration < LONGEST:
        most = np.max(np.abs(g + motion / duration**2) + Fv * np.abs(qd) / duration + Fc, axis=0)
        if np.all(most[limited] <= EFFORT * limit[limited]):
            break
        duration = round(duration + 0.1, 6)
    return duration


def run(r: robot.Robot, fmus: Path, tmp: Path, controller: str, start, move, duration) -> tuple[float, float, bool]:
    """(largest RMS error, CPU s per sample, whether a joint entered its stop) of one run."""
    path = tmp / f"{controller}.toml"
    path.write_text(generate.system_toml(r, controller, fmu_dir=str(fmus), start=start))
    spec = system.load(path)
    components = system.instantiate(spec)
    sampler = master.Sampler(components, spec.connections, spec.period)
    stop = round(0.1 + duration + 1.0, 6)
    sc = scenario.Scenario(None, stop, "generator", [scenario.Command(0.1, move, duration=duration)])
    record = list(dict.fromkeys(spec.desired + spec.measured + spec.signals))
    begin = time.process_time()
    try:
        res = sampler.run(stop, record, sc)
    finally:
        for c in components.values():
            c.terminate()
    cpu = (time.process_time() - begin) / (round(stop / spec.period) + 1)
    stats = tracking(res, [f"{c}.{p}" for c, p in spec.desired], [f"{c}.{p}" for c, p in spec.measured])
    lo, hi, stops = (np.array(r.limits[k]) for k in ("PosMin", "PosMax", "HasStops"))
    q = np.column_stack([res[f"plant.q[{i}]"] for i in range(1, r.n + 1)])
    depth = np.maximum(lo - q, q - hi).max(axis=0)
    in_stop = bool(np.any(stops & (depth > 1e-3 * np.maximum(hi - lo, 1e-9))))
    return max(s["rms"] for s in stats), cpu, in_stop


def row(urdf: Path, tmp: Path, name: str) -> str:
    name = name[:28]
    try:
        r = robot.load(urdf, generic=True)
        motors = tmp / f"{urdf.stem}.motors.toml"
        motors.write_text(robot.drives_toml(r))
        r = robot.load(urdf, motors)  # the drives file reads back
        start = robot.start_pose(r)
        fit = robot.drive_fit(r, start) if hasattr(robot, "drive_fit") else []
        fmus = tmp / "fmus"
        build.build([build.Request(b, r.n) for b in build.CONTROL_BLOCKS]
                    + [build.Request(b, r.n, r.starts(b)) for b in build.ROBOT_BLOCKS], fmus, (2,))
        move, duration = targets(r, start)
        pid, _, stop_a = run(r, fmus, tmp, "pid", start, move, duration)
        ff, cpu, stop_b = run(r, fmus, tmp, "pidff", start, move, duration)
    except (robot.RobotError, system.SystemFileError, ComponentError, build.BuildError) as e:
        return f"{name:<29}{'':>3}  refused: {str(e).replace(str(urdf), urdf.name)}"
    except master.RunError as e:
        return f"{name:<29}{r.n:>3}  run failed: {e}"
    said = f"{len(fit)} drive(s) do not fit: {fit[0]}" if fit else "drives fit"
    return (f"{name:<29}{r.n:>3}{pid:>12.3e}{ff:>12.3e}{cpu * 1e6:>10.0f}  "
            f"{'yes' if stop_a or stop_b else 'no':<5}{said}")


def _package(urdf: Path) -> str:
    """The robot's package in example-robot-data (anymal_b_simple for .../anymal_b_simple_description/...)."""
    return next((p.removesuffix("_description") for p in reversed(urdf.parts[:-1]) if p.endswith("_description")),
                urdf.parent.name)


def main(argv=None) -> int:
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("words", nargs="*", help="only the URDFs whose file name contains one of these")
    args = p.parse_args(argv)
    every = urdfs()
    exact = {w for w in args.words if any(w == u.stem for u in every)}
    files = [u for u in every if not args.words or u.stem in exact
             or any(w in u.name for w in set(args.words) - exact)]
    print(f"{'robot':<29}{'N':>3}{'PID RMS':>12}{'PID+FF RMS':>12}{'us/sample':>10}  {'stop':<5}drive check")
    stems = [u.stem for u in every]
    for urdf in files:  # two anymal.urdf: told apart by their package
        name = urdf.stem if stems.count(urdf.stem) == 1 else f"{urdf.stem} ({_package(urdf)})"
        with tempfile.TemporaryDirectory() as tmp:
            print(row(urdf, Path(tmp), name), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
