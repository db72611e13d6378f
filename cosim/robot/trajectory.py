"""A reference trajectory from a file, in place of the Generator's moves: a CSV table of time
and joint positions, the header naming the time column first and then joints by their URDF
names (rad, or m for a prismatic joint):

    time,shoulder_pan,elbow
    0.0,0.0,0.5
    0.5,0.1,0.6
    ...

Joints the file leaves out stay at their start pose. The velocities and accelerations are the
derivatives of a clamped cubic spline through each joint's positions (scipy's CubicSpline:
twice continuously differentiable, at rest at the first and the last time, as the robot starts
and ends); before the first and after the last time the positions are held, at rest. The
file is checked when it is read: a header, numbers, times that increase, joints the system
has, positions within the joints' limits (HasStops, PosMin, PosMax of the Plant, checked at
load by cosim.core.joints.check_start), a start where the joints start.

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


def read(path: str | Path, joints: list[str], start: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(times, positions: one column per joint, in the order of joints) of the file, checked;
    joints it leaves out stay at start."""
    path = Path(path)
    t, columns = read_table(path)
    unknown = [n for n in columns if n not in joints]
    if unknown:
        raise SystemFileError(f"trajectory {path}: column {unknown[0]!r} names no joint of the system "
                              f"(its joints: {', '.join(joints)})")
    if t.size < 2 or np.any(np.diff(t) <= 0):
        raise SystemFileError(f"trajectory {path}: the times must increase from row to row (two rows at "
                              "least): a trajectory has one position per joint at a time")
    if t[0] < 0:
        raise SystemFileError(f"trajectory {path}: it starts at t = {t[0]!r} s, before the run (t = 0)")
    q = np.tile(np.asarray(start, dtype=float), (t.size, 1))
    for name, column in columns.items():
        q[:, joints.index(name)] = np.asarray(column, dtype=float)
    return t, q


def tabulate(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(grid times, [q; qd; qdd] rows) of the clamped cubic splines through q, on GRID and the
    file's own times; outside the file's times the positions held at rest (a time given twice
    is a step: the acceleration's at the ends)."""
    from scipy.interpolate import CubicSpline
    spline = CubicSpline(t, q, axis=0, bc_type="clamped")
    grid = np.union1d(t, t[0] + GRID * np.arange(int(math.floor((t[-1] - t[0]) / GRID)) + 1))
    grid = grid[grid <= t[-1]]
    rows = np.hstack([spline(grid), spline(grid, 1), spline(grid, 2)])
    n = q.shape[1]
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
        self.times, self.positions = read(file, self.joints, start)
        grid, rows = tabulate(self.times, self.positions)
        n = len(joints)
        columns = {f"reference[{k}]": rows[:, k - 1] for k in range(1, 3 * n + 1)}
        super().__init__(name, table=(grid, columns))
        self.source = self.file
