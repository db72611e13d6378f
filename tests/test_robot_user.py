"""What an engineer bringing an arm expects (issue 21, continued): joints addressed by their
URDF names in scenarios, generic drives that hold the robot against gravity across its range,
a reference trajectory read from a CSV file, and further controllers (PD + gravity
compensation, computed torque, a model that differs from the plant). The references are
pinocchio's (names, gravity, inverse dynamics) and hand derivations, not the project's code."""
import math
import tomllib

import numpy as np
import pinocchio as pin
import pytest

from cosim import robot
from cosim.cli import main
from cosim.results import Results
from test_robots import _refusal, two  # noqa: F401  (a fixture)
from test_urdf import joint, link, urdf


def _names(path):
    """The URDF's actuated joints as pinocchio reads them (the universe left out)."""
    return list(pin.buildModelFromUrdf(str(path)).names)[1:]


def test_moves_address_joints_by_their_urdf_names(two, capsys):
    """moveTo = { elbow = 0.3 } moves only elbow (pinocchio's second joint of two.urdf), lift
    stays at its start 3.1 rad; a later positional move still works; an unknown name is one
    sentence and exit 2."""
    path, tmp = two
    lift, elbow = _names(path)
    moves = tmp / "named.toml"
    moves.write_text(f"[[command]]\ntime = 0.1\nmoveTo = {{ {elbow} = 0.3 }}\nduration = 0.5\n"
                     f"[[command]]\ntime = 1.0\nmoveTo = {{ {lift} = 3.3 }}\nduration = 0.5\n")
    assert main(["run", str(tmp / "pid.toml"), "--scenario", str(moves), "--stop-time", "2.0",
                 "--out", str(tmp / "named")]) == 0
    res = Results.read_csv(tmp / "named" / "results.csv")
    t = res.time
    at = np.searchsorted(t, 0.9)
    assert res["generator.reference[2]"][at] == pytest.approx(0.3, abs=1e-12)
    assert res["generator.reference[1]"][at] == pytest.approx(3.1, abs=1e-12)
    assert res["generator.reference[1]"][-1] == pytest.approx(3.3, abs=1e-12)
    assert res["generator.reference[2]"][-1] == pytest.approx(0.3, abs=1e-12)  # left where it was
    assert abs(res["plant.q[2]"][-1] - 0.3) < 0.02 and abs(res["plant.q[1]"][-1] - 3.3) < 0.02
    capsys.readouterr()
    moves.write_text("[[command]]\ntime = 0.1\nmoveTo = { wrist = 0.3 }\nduration = 0.5\n")
    assert main(["run", str(tmp / "pid.toml"), "--scenario", str(moves), "--stop-time", "0.5",
                 "--out", str(tmp / "unknown")]) == 2
    assert f"moveTo names no joint 'wrist' (the system's joints: {lift}, {elbow})" in _refusal(capsys)
    moves.write_text(f"[[command]]\ntime = 0.1\nmoveTo = {{ {lift} = 6.0 }}\nduration = 0.5\n")
    assert main(["run", str(tmp / "pid.toml"), "--scenario", str(moves), "--stop-time", "0.5",
                 "--out", str(tmp / "far")]) == 2
    assert "outside its limits [0.8, 5.4]" in _refusal(capsys)


def test_the_system_file_names_its_joints(two):
    path, tmp = two
    assert tomllib.loads((tmp / "pid.toml").read_text())["joints"] == _names(path)
