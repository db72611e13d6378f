"""A reference trajectory from a file, in place of the Generator's moves: a CSV table of time
and joint positions, the header naming the time column first and then joints by their URDF
names (rad, or m for a prismatic joint), and where the file has them their velocities
(NAME.velocity, rad/s or m/s) and accelerations (NAME.acceleration, rad/s2 or m/s2):

    time,shoulder_pan,elbow,elbow.velocity
    0.0,0.0,0.5,0.0
    0.5,0.1,0.6,0.3
    ...

Joints the file leaves out stay at their start pose. Between the file's rows each joint's
reference is a piecewise polynomial through what the file gives at every row (scipy's
interpolate), so that its velocity and acceleration are its derivatives:
- positions only: a clamped cubic spline (CubicSpline: twice continuously differentiable, at
  rest at the first and the last time, as the robot starts and ends);
- positions and velocities: the cubic Hermite interpolant (BPoly.from_derivatives), whose
  velocity is the file's at every row;
- positions, velocities and accelerations: the quintic Hermite interpolant, whose velocity and
  acceleration are the file's at every row (two rows at rest: the minimum-jerk move).
An acceleration without the velocity, or a velocity without the position, is refused. Before
the first and after the last time the positions are held, at rest (so a file's first and last
velocities and accelerations should be 0: the robot starts and ends at rest). The file is
checked when it is read: a header, numbers, times that increase, joints the system has,
positions within the joints' limits (HasStops, PosMin, PosMax of the Plant, checked at load by
cosim.core.joints.check_start), a start where the joints start.

In a system file (`cosim system --trajectory FILE` writes it), the component takes the
Generator's place and name and gives the same `reference` = [q_d; qd_d; qdd_d]:

    [components.generator]
    python = "cosim.robot.trajectory:Trajectory"
    parameters = { file = "path.csv", joints = ["shoulder_pan", "elbow"], start = [0.0, 0.5] }
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.source import InputFile, read_table
from ..core.component import SystemFileError

#: the derivatives are tabulated this finely (s) and interpolated linearly between: 1 ms keeps
#: the interpolation error of a cubic below qdd h^2 / 8, and every sample of a period that is
#: a multiple of it falls on the table
GRID = 1e-3


#: the column suffixes of a joint's velocity and acceleration
DERIVATIVES = (".velocity", ".acceleration")


def _columns(path: Path, columns: dict, joints: list[str]) -> dict[str, list]:
    """joint -> [positions, velocities or None, accelerations or None] of the file's columns."""
    out = {}
    for name in columns:   # a joint's own name first: a joint may be called "x.velocity"
        if name in joints:
            out[name] = [columns[name], None, None]
    for name, column in columns.items():
        if name in out:
            continue
        order = next((k for k, end in enumerate(DERIVATIVES, start=1) if name.endswith(end)), 0)
        joint = name[:-len(DERIVATIVES[order - 1])] if order else name
        if joint not in joints:
            raise SystemFileError(f"trajectory {path}: column {name!r} names no joint of the system "
                                  f"(its joints: {', '.join(joints)}; a joint's velocity and acceleration: "
                                  f"NAME{DERIVATIVES[0]}, NAME{DERIVATIVES[1]})")
        if joint not in out:
            raise SystemFileError(f"trajectory {path}: column {name!r} without the positions of {joint!r}: "
                                  "give its column too")
        out[joint][order] = column
    for joint, (_, qd, qdd) in out.items():
        if qdd is not None and qd is None:
            raise SystemFileError(f"trajectory {path}: {joint!r} has accelerations but no velocities "
                                  f"({joint}{DERIVATIVES[0]}): give both, or neither")
    return out


def read_path(path: str | Path, joints: list[str], start: list[float]):
    """(times, positions, velocities, accelerations) of the file, checked: one column per joint
    in the order of joints, each derivative None where the file does not give that joint's
    (positions: joints it leaves out stay at start)."""
    path = Path(path)
    t, columns = read_table(path)
    given = _columns(path, columns, joints)
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise SystemFileError(f"trajectory {path}: the times must increase from row to row (two rows at "
                              "least): a trajectory has one position per joint at a time")
    if t[0] < 0:
        raise SystemFileError(f"trajectory {path}: it starts at t = {t[0]!r} s, before the run (t = 0)")
    q = np.tile(np.asarray(start, dtype=float), (t.size, 1))
    qd, qdd = [None] * len(joints), [None] * len(joints)
    for name, (position, velocity, acceleration) in given.items():
        j = joints.index(name)
        q[:, j] = np.asarray(position, dtype=float)
        qd[j] = None if velocity is None else np.asarray(velocity, dtype=float)
        qdd[j] = None if acceleration is None else np.asarray(acceleration, dtype=float)
    return t, q, qd, qdd


def read(path: str | Path, joints: list[str], start: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(times, positions: one column per joint, in the order of joints) of the file, checked;
    joints it leaves out stay at start."""
    t, q, _, _ = read_path(path, joints, start)
    return t, q


def _interpolant(t, q, qd, qdd):
    """One joint's reference through its rows: clamped cubic, cubic or quintic Hermite."""
    from scipy.interpolate import BPoly, CubicSpline
    if qd is None:
        return CubicSpline(t, q, bc_type="clamped")
    given = [q, qd] if qdd is None else [q, qd, qdd]
    return BPoly.from_derivatives(t, np.column_stack(given))  # row k: the values at t[k]


def tabulate(t: np.ndarray, q: np.ndarray, qd: list | None = None, qdd: list | None = None):
    """(grid times, [q; qd; qdd] rows) of each joint's interpolant (the module's docstring)
    through the file's rows, on GRID and the file's own times; outside the file's times the
    positions held at rest."""
    n = q.shape[1]
    qd, qdd = qd or [None] * n, qdd or [None] * n
    grid = np.union1d(t, t[0] + GRID * np.arange(int(math.floor((t[-1] - t[0]) / GRID)) + 1))
    grid = grid[grid <= t[-1]]
    paths = [_interpolant(t, q[:, j], qd[j], qdd[j]) for j in range(n)]
    rows = np.column_stack([p(grid, nu) for nu in range(3) for p in paths])
    rest = [np.concatenate([q[0], np.zeros(2 * n)]), np.concatenate([q[-1], np.zeros(2 * n)])]
    grid, rows = np.append(grid, t[-1]), np.vstack([rows, rest[1]])
    if t[0] > 0:
        grid, rows = np.concatenate([[0.0, t[0]], grid]), np.vstack([rest[0], rest[0], rows])
    return grid, rows


class Trajectory(InputFile):
    """The reference of a trajectory file as a component with the Generator's `reference`."""

    path_parameters = ("file",)

    def __init__(self, name: str, file: str, joints: list[str], start: list[float] | None = None):
        if not isinstance(joints, list) or not joints or not all(isinstance(n, str) for n in joints):
            raise SystemFileError(f"{name}: joints must be the list of the system's joint names")
        start = [0.0] * len(joints) if start is None else start
        if (not isinstance(start, list) or len(start) != len(joints)
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in start)):
            raise SystemFileError(f"{name}: start must be one position per joint ({len(joints)})")
        self.joints = list(joints)
        self.file = Path(file)
        self.times, self.positions, velocities, accelerations = read_path(file, self.joints, start)
        grid, rows = tabulate(self.times, self.positions, velocities, accelerations)
        n = len(joints)
        columns = {f"reference[{k}]": rows[:, k - 1] for k in range(1, 3 * n + 1)}
        super().__init__(name, table=(grid, columns))
        self.source = self.file
