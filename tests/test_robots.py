"""Any robot a user brings (issue 21): the files `cosim drives` and `cosim system` write read
back exactly, the start pose lies inside the limits and reaches every block, the base is
decided from the joints, files that are no URDF are named, the drives are checked against the
robot's gravity at the start pose, the starting gains against the effort limit, and moves
outside the limits are refused. Small URDFs written for the test (tests/test_urdf.py's)."""
import math
import tomllib

import numpy as np
import pinocchio as pin
import pytest

from cosim import robot
from cosim.cli import main
from test_urdf import INERTIAL, joint, link, urdf


def test_system_numbers_read_back_exactly(tmp_path):
    """A prismatic joint's generic gear is 2 pi / 0.01 m (a 10 mm lead): the Joint's GearRatio
    in the system file is that number, not six digits of it."""
    path = urdf(tmp_path, "slide", joint("slide", "prismatic", "world", "a", axis="1 0 0") + link("a"))
    out = tmp_path / "slide.toml"
    assert main(["system", "--robot", str(path), "-o", str(out)]) == 0
    data = tomllib.loads(out.read_text())
    assert data["components"]["joint1"]["parameters"]["GearRatio"] == 2 * math.pi / 0.01


def test_drive_tables_of_any_joint_name_read_back(tmp_path):
    """The allegro hand's joints are named joint_0.0 ...: a bare [joint_0.0] is a sub-table."""
    path = urdf(tmp_path, "hand", joint("joint_0.0", "revolute", "world", "a") + link("a")
                + joint("joint &quot;1&quot;", "revolute", "a", "b") + link("b"))
    generic = robot.load(path)
    assert main(["drives", str(path), "-o", str(path.with_suffix(".motors.toml"))]) == 0
    again = robot.load(path)
    assert again.note is None and again.drives == generic.drives
