"""A trajectory file's velocity and acceleration columns (NAME.velocity, NAME.acceleration) are
read and used: the reference between the rows is the Hermite interpolant through what the file
gives, checked against hand derivations (a minimum-jerk quintic, a cubic path); a derivative
without what it derives and a reference that swings out of the limits between the rows are
refused in one sentence, exit 2."""
import numpy as np
import pytest

from cosim.cli import main
from cosim.robot import trajectory
from test_robots import START, _refusal
from test_urdf import urdf

JOINTS = ["lift", "elbow"]
START_POSE = [3.1, 0.0]


def _write(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(repr(float(x)) for x in r) + "\n" for r in rows))
    return path


def _reference(path):
    """(times, [q; qd; qdd] rows) the Trajectory component gives (its table)."""
    t, q, qd, qdd = trajectory.read_path(path, JOINTS, START_POSE)
    return trajectory.tabulate(t, q, qd, qdd)


def test_positions_velocities_and_accelerations_give_the_quintic(tmp_path):
    """Two rows at rest 0.5 rad apart, 1 s apart, with their velocities and accelerations: the
    quintic through them is the minimum-jerk move A (10 s^3 - 15 s^4 + 6 s^5), by hand."""
    csv = _write(tmp_path / "quintic.csv", ["time", "elbow", "elbow.velocity", "elbow.acceleration"],
                 [[0.2, 0.0, 0.0, 0.0], [1.2, 0.5, 0.0, 0.0]])
    grid, rows = _reference(csv)
    inside = (grid >= 0.2) & (grid <= 1.2)
    s, A = grid[inside] - 0.2, 0.5
    assert np.max(np.abs(rows[inside, 1] - A * (10 * s**3 - 15 * s**4 + 6 * s**5))) < 1e-12
    assert np.max(np.abs(rows[inside, 3] - A * (30 * s**2 - 60 * s**3 + 30 * s**4))) < 1e-12
    assert np.max(np.abs(rows[inside, 5] - A * (60 * s - 180 * s**2 + 120 * s**3))) < 1e-11
    assert np.all(rows[:, 0] == 3.1) and np.all(rows[:, 2] == 0) and np.all(rows[:, 4] == 0)  # lift at rest


def test_velocities_are_used_between_the_rows(tmp_path):
    """A cubic path q = 0.1 + 0.3 t - 0.2 t^2 + 0.05 t^3 sampled every 0.5 s with its velocity:
    the reference is that cubic and its derivatives (the cubic Hermite reproduces a cubic); the
    positions alone give a clamped spline, at rest at t = 0 where the path moves at 0.3 rad/s."""
    t = np.arange(0.0, 2.0 + 1e-9, 0.5)
    q, qd = 0.1 + 0.3 * t - 0.2 * t**2 + 0.05 * t**3, 0.3 - 0.4 * t + 0.15 * t**2
    grid, rows = _reference(_write(tmp_path / "cubic.csv", ["time", "elbow", "elbow.velocity"], zip(t, q, qd)))
    grid, rows = grid[:-1], rows[:-1]   # the last row: held at rest after the file's end
    assert np.max(np.abs(rows[:, 1] - (0.1 + 0.3 * grid - 0.2 * grid**2 + 0.05 * grid**3))) < 1e-12
    assert np.max(np.abs(rows[:, 3] - (0.3 - 0.4 * grid + 0.15 * grid**2))) < 1e-12
    assert np.max(np.abs(rows[:, 5] - (-0.4 + 0.3 * grid))) < 1e-11
    _, spline = _reference(_write(tmp_path / "positions.csv", ["time", "elbow"], zip(t, q)))
    assert spline[0, 3] == 0.0 and rows[0, 3] == pytest.approx(0.3, abs=1e-12)


@pytest.mark.parametrize("header, rows, message", [
    (["time", "elbow", "elbow.acceleration"], [[0, 0, 0], [1, 0.2, 0]],
     "'elbow' has accelerations but no velocities (elbow.velocity): give both, or neither"),
    (["time", "elbow.velocity"], [[0, 0], [1, 0.2]], "column 'elbow.velocity' without the positions of 'elbow'"),
    (["time", "wrist.velocity"], [[0, 0], [1, 0.2]], "column 'wrist.velocity' names no joint of the system"),
    # degrees per second where rad/s belong: the cubic swings out of elbow's [-1.5, 1.5] between rows
    (["time", "elbow", "elbow.velocity"], [[0, 0, 0], [1, 1.0, 57.3], [2, 1.4, 0]],
     "the reference between the file's rows leaves the limits"),
])
def test_a_file_whose_derivatives_do_not_fit_is_refused(tmp_path, capsys, header, rows, message):
    path = urdf(tmp_path, "two", START)
    csv = _write(tmp_path / "bad.csv", header, rows)
    assert main(["system", "--robot", str(path), "--trajectory", str(csv), "--controller", "pidff",
                 "-o", str(tmp_path / "bad.toml")]) == 2
    assert message in _refusal(capsys)


def test_a_file_with_velocities_writes_a_system(tmp_path, capsys):
    path = urdf(tmp_path, "two", START)
    t = np.linspace(0.0, 1.0, 5)
    csv = _write(tmp_path / "ok.csv", ["time", "elbow", "elbow.velocity"], zip(t, 0.1 * t**2, 0.2 * t))
    assert main(["system", "--robot", str(path), "--trajectory", str(csv), "-o", str(tmp_path / "ok.toml")]) == 0
