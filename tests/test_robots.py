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

from cosim.robot import urdf as robot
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


# a joint whose limits leave 0 outside (kinova's joint 2: 0.82 to 5.46 rad), on a vertical axis,
# and one about x that gravity pulls on
START = (joint("lift", "revolute", "world", "a", axis="0 0 1").replace('lower="-1.5" upper="1.5"', 'lower="0.8" upper="5.4"')
         + link("a") + joint("elbow", "revolute", "a", "b", axis="1 0 0") + link("b"))


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    """The two-joint robot above, its FMUs (FMI 2) and its PID system with the default start."""
    tmp = tmp_path_factory.mktemp("start")
    path = urdf(tmp, "two", START)
    assert main(["build", "--robot", str(path), "--fmi", "2", "--platforms", "native", "--out", str(tmp / "fmus")]) == 0
    assert main(["system", "--robot", str(path), "--fmus", str(tmp / "fmus"), "-o", str(tmp / "pid.toml")]) == 0
    return path, tmp


def _refusal(capsys) -> str:
    """The one line a refusal ends in (after what the command noted), no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err and "internal error" not in err, err
    return err.strip().splitlines()[-1]


def _initial(system_file):
    c = tomllib.loads(system_file.read_text())["components"]
    return ([c["plant"]["parameters"][f"InitialPos[{i}]"] for i in (1, 2)],
            [c[f"joint{i}"]["parameters"]["InitialPos"] for i in (1, 2)],
            [c["generator"]["parameters"][f"InitialPos[{i}]"] for i in (1, 2)])


def test_the_start_pose_lies_inside_the_limits_and_reaches_every_block(two, capsys):
    """By default a joint starts at 0 where 0 is inside its limits, else in their middle:
    (0.8 + 5.4) / 2 = 3.1 rad; the Plant, both Joints and the Generator start there, and the
    loop holds the robot where it starts (at 0 the stop threw the joint out)."""
    path, tmp = two
    plant, joints, generator = _initial(tmp / "pid.toml")
    assert plant == joints == generator == [pytest.approx(3.1, abs=1e-15), 0.0]
    assert main(["run", str(tmp / "pid.toml"), "--stop-time", "0.5", "--out", str(tmp / "held")]) == 0
    from cosim.core.results import Results
    res = Results.read_csv(tmp / "held" / "results.csv")
    assert np.max(np.abs(res["plant.q[1]"] - 3.1)) < 1e-3 and np.max(np.abs(res["plant.q[2]"])) < 0.05


def test_a_start_pose_from_a_file_or_by_rule(two, capsys):
    path, tmp = two
    pose = tmp / "pose.toml"
    pose.write_text("elbow = 0.5\n")
    out = tmp / "posed.toml"
    assert main(["system", "--robot", str(path), "--start-pose", str(pose), "-o", str(out)]) == 0
    assert _initial(out)[0] == [pytest.approx(3.1, abs=1e-15), 0.5]
    assert main(["system", "--robot", str(path), "--start-pose", "mid", "-o", str(out)]) == 0
    assert _initial(out)[2] == [pytest.approx(3.1, abs=1e-15), 0.0]
    capsys.readouterr()
    for bad, message in (("zero", "puts joint 'lift' at 0.0, outside its limits [0.8, 5.4]"),
                         ("lift = 6.0\n", "puts joint 'lift' at 6.0, outside its limits [0.8, 5.4]"),
                         ("wrist = 1.0\n", "no actuated joint 'wrist' in two.urdf")):
        if bad != "zero":
            pose.write_text(bad)
        assert main(["system", "--robot", str(path), "--start-pose", bad if bad == "zero" else str(pose),
                     "-o", str(out)]) == 2
        assert message in _refusal(capsys)


@pytest.mark.parametrize("old, new, message", [
    ('"InitialPos[1]" = 3.1', '"InitialPos[1]" = 0.0', "plant.InitialPos[1] = 0.0 starts joint 1 outside its limits [0.8, 5.4]"),
])
def test_a_system_that_starts_in_a_stop_is_refused(two, capsys, old, new, message):
    path, tmp = two
    text = (tmp / "pid.toml").read_text()
    assert text.count(old) == 2  # the Plant's, the Generator's
    bad = tmp / "bad.toml"
    bad.write_text(text.replace(old, new).replace("InitialPos = 3.1", "InitialPos = 0.0"))
    capsys.readouterr()
    assert main(["run", str(bad), "--stop-time", "0.1", "--out", str(tmp / "bad")]) == 2
    assert message in _refusal(capsys)


def test_a_reference_that_starts_elsewhere_than_its_joint_is_refused(two, capsys):
    path, tmp = two
    text = (tmp / "pid.toml").read_text()
    generator = text.index("[components.generator]")
    bad = tmp / "gen.toml"
    bad.write_text(text[:generator] + text[generator:].replace('"InitialPos[2]" = 0.0', '"InitialPos[2]" = 0.2', 1))
    capsys.readouterr()
    assert main(["run", str(bad), "--stop-time", "0.1", "--out", str(tmp / "gen")]) == 2
    assert "generator.InitialPos[2] = 0.2 but joint2.InitialPos = 0.0" in _refusal(capsys)


def _massive_root(tmp_path, name, body, root="base"):
    path = tmp_path / f"{name}.urdf"
    path.write_text(f'<?xml version="1.0"?><robot name="{name}"><link name="{root}">{INERTIAL.format(m=4)}</link>'
                    f'{body}</robot>')
    return path


def test_a_fixed_arm_with_a_massive_root_builds_and_says_its_base_is_fixed(tmp_path, capsys):
    """panda, kinova, so100, allegro: a root link with an <inertial> and no floating joint is a
    fixed base, as pinocchio and ROS read a URDF; the decision is said in one line."""
    path = _massive_root(tmp_path, "arm", joint("shoulder", "revolute", "base", "a") + link("a"))
    assert main(["system", "--robot", str(path), "-o", str(tmp_path / "arm.toml")]) == 0
    err = capsys.readouterr().err
    assert "the root link 'base' is fixed to the world (no floating or planar joint;" in err


# like anymal's and b1's base: principal moments (1e-7, 1e-7, 3e-6), which no rigid body has (I1 + I2 < I3)
ROD = ('<inertial><mass value="2"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="3e-6"/>'
       '</inertial>')


def test_an_impossible_inertia_that_never_moves_is_no_refusal(tmp_path, capsys):
    """anymal, b1: the root link's inertia breaks the triangle inequality, but the root and the
    links fixed to it stand still with the world and enter no dynamics (pinocchio's joint-space
    inertia is the same without them): the robot builds; on a link that moves it is refused."""
    body = joint("shoulder", "revolute", "base", "a") + link("a")
    path = tmp_path / "legs.urdf"
    path.write_text(f'<?xml version="1.0"?><robot name="legs"><link name="base">{ROD}</link>'
                    '<joint name="mount" type="fixed"><parent link="base"/><child link="plate"/></joint>'
                    f'<link name="plate">{ROD}</link>{body}</robot>')
    assert main(["system", "--robot", str(path), "-o", str(tmp_path / "legs.toml")]) == 0
    plain = _massive_root(tmp_path, "plain", body)
    q = np.array([0.3])
    M = [pin.crba(m, m.createData(), q) for m in map(pin.buildModelFromUrdf, (str(path), str(plain)))]
    assert M[0] == pytest.approx(M[1], abs=1e-15)   # the base's inertia enters nothing
    moving = tmp_path / "moving.urdf"
    moving.write_text(plain.read_text().replace(link("a"), f'<link name="a">{ROD}</link>'))
    capsys.readouterr()
    assert main(["system", "--robot", str(moving), "-o", str(tmp_path / "moving.toml")]) == 2
    assert "link 'a': its inertia's principal moments" in _refusal(capsys)


@pytest.mark.parametrize("mass, ixz", [(1.33687, 2.40741e-35), (0.2675, 1.35525e-20)])
def test_a_point_mass_with_rounding_noise_in_its_inertia_builds(tmp_path, capsys, mass, ixz):
    """icub's head and ankle: a point mass (1.34 kg, 0.27 kg) at its centre of mass with ixz =
    2.4e-35 or 1.4e-20 and every other moment 0, the rounding of a CAD export (principal moments
    -ixz, 0, ixz): no refusal; the joint-space inertia is pinocchio's of the same URDF."""
    head = (f'<link name="head"><inertial><mass value="{mass}"/><origin xyz="0.0185 -0.1108 6.78454e-18"/>'
            f'<inertia ixx="0" ixy="0" ixz="{ixz}" iyy="0" iyz="0" izz="0"/></inertial></link>')
    path = urdf(tmp_path, "neck", joint("neck_pitch", "revolute", "world", "head", axis="1 0 0") + head)
    assert main(["system", "--robot", str(path), "-o", str(tmp_path / "neck.toml")]) == 0, _refusal(capsys)
    model = pin.buildModelFromUrdf(str(path))
    r = robot.load(path)
    M = pin.crba(model, model.createData(), np.array([0.4])) + r.drives[0]["Jm"] * r.drives[0]["GearRatio"] ** 2
    assert r.joint_inertia([0.4]) == pytest.approx(M, rel=1e-12)


@pytest.mark.parametrize("kind", ["floating", "planar"])
def test_a_floating_joint_is_refused_and_the_advice_works(tmp_path, capsys, kind):
    """A floating or planar joint is refused with the advice --fixed-base; with it the joint is
    welded: the dynamics are pinocchio's of the same URDF with that joint fixed."""
    body = (joint("free", kind, "world", "base", limit=False) + link("base", 4)
            + joint("hip", "revolute", "base", "thigh", axis="0 1 0") + link("thigh"))
    path = urdf(tmp_path, "legged", body)
    out = str(tmp_path / "fmus")
    assert main(["build", "--robot", str(path), "--fmi", "2", "--out", out]) == 2
    assert f"joint 'free' is {kind}" in _refusal(capsys)
    r = robot.load(path, fixed_base=True)
    assert r.joint_names == ["hip"] and "joint 'free' (" + kind + ") welded" in r.base
    welded = tmp_path / "welded.urdf"
    welded.write_text(path.read_text().replace(f'type="{kind}"', 'type="fixed"'))
    model = pin.buildModelFromUrdf(str(welded))
    model.armature[:] = [d["Jm"] * d["GearRatio"] ** 2 for d in r.drives]
    from cosim.fmi import build
    from cosim.core.fmu import FMU
    rm = FMU(build.build([build.Request("RobotModel", 1, r.starts("RobotModel"))], tmp_path / "rm", (2,))[0]).instantiate("m")
    rm.initialize(0.0, 0.01)
    rm.set(**{"In[1]": 0.3, "In[2]": 0.7, "In[3]": -1.1})
    want = pin.rnea(model, model.createData(), np.array([0.3]), np.array([0.7]), np.array([-1.1]))
    assert rm.get("Out[1]") == pytest.approx(want[0], rel=1e-12) and abs(want[0]) > 0.1
    rm.terminate()


@pytest.mark.parametrize("name, text, message", [
    ("arm.urdf.xacro", '<robot name="arm" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:property name="l" '
     'value="0.1"/><link name="base"/></robot>', "a xacro file, not a URDF: expand it first (xacro arm.urdf.xacro > arm.urdf)"),
    ("arm.urdf", '<robot name="arm" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:macro name="m"/>'
     '<link name="base"/></robot>', "a xacro file, not a URDF: expand it first (xacro arm.urdf > arm.expanded.urdf)"),
    ("arm.sdf", '<sdf version="1.7"><model name="arm"><link name="base"/></model></sdf>',
     "an SDF file, not a URDF: SDF is not read; give the robot as a URDF"),
    ("arm.xml", '<mujoco model="arm"><worldbody><body name="base"/></worldbody></mujoco>',
     "a MuJoCo MJCF file, not a URDF: MJCF is not read; give the robot as a URDF"),
    ("arm.urdf", '<model><link name="base"/></model>', "its root element is <model>, not a URDF's <robot>"),
    # example-robot-data's ur3.urdf: a xacro run that left nothing but a comment
    ("ur3.urdf", '<robot xmlns:xacro="http://wiki.ros.org/xacro"><!-- Author --></robot>',
     "an empty <robot>: no links, nothing to simulate"),
    ("loop.urdf", '<robot name="loop"><link name="a"/><link name="b"/><joint name="ab" type="fixed"><parent link="a"/>'
     '<child link="b"/></joint><joint name="ba" type="fixed"><parent link="b"/><child link="a"/></joint></robot>',
     "every link is some joint's child (a, b): a URDF is one tree, its root no joint's child"),
])
def test_a_file_that_is_no_urdf_is_named(tmp_path, capsys, name, text, message):
    path = tmp_path / name
    path.write_text(f'<?xml version="1.0"?>{text}')
    assert main(["build", "--robot", str(path), "--out", str(tmp_path / "out")]) == 2
    assert message in _refusal(capsys)


def _arm(tmp_path, mass, effort, velocity=3):
    """One link of `mass` kg whose centre of mass lies 0.2 m out along y of a joint about x:
    gravity (9.81 m/s2 along -z) pulls on it with mass 9.81 0.2 N.m at q = 0."""
    limit = f'<limit lower="-1.5" upper="1.5" effort="{effort}" velocity="{velocity}"/>' if effort else ""
    kind = "revolute" if effort else "continuous"
    body = (f'<joint name="shoulder" type="{kind}"><parent link="world"/><child link="a"/><axis xyz="1 0 0"/>{limit}'
            f'</joint><link name="a"><inertial><origin xyz="0 0.2 0"/><mass value="{mass}"/><inertia ixx="0.01" '
            'ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>')
    return urdf(tmp_path, f"arm{mass}-{effort}-{velocity}", body)


@pytest.mark.parametrize("mass, effort, message", [
    (20.0, 30, "gravity at the start pose needs 39.2 N.m, above its effort limit 30 N.m"),
    (20.0, 50, None),
    # no effort limit: the generic drive is sized from the gravity over the range (it was 10 N.m,
    # a 30 N.m stall torque; tests/test_robot_user.py checks the sizing against pinocchio)
    (20.0, None, None),
])
def test_drives_are_checked_against_gravity_at_the_start_pose(tmp_path, capsys, mass, effort, message):
    path = _arm(tmp_path, mass, effort)
    assert robot.gravity(robot.load(path), [0.0])[0] == pytest.approx(mass * 9.81 * 0.2, rel=1e-12)
    assert main(["system", "--robot", str(path), "-o", str(tmp_path / "arm.toml")]) == 0
    err = capsys.readouterr().err
    assert (message in err) if message else "cannot hold" not in err, err
    if message:
        assert "joint 'shoulder'" in err and "cannot hold the robot" in err


@pytest.mark.parametrize("mass, effort, message", [
    (2.0, 15, None),   # light: the 5 Hz gains answer a 0.02 rad step inside the limit
    (20.0, 15, ("a 1.8 Hz loop, not 5 Hz: at 5 Hz a 0.02 rad step of error asks 96 V, above V_max 48 V and "
                "90 N.m, above its effort limit 15 N.m")),
    (200.0, 15, "no starting gains pass: even a 0.5 Hz loop's fail (a 0.02 rad step of error asks 67.3 V, "
                "above V_max 48 V and 63.1 N.m, above its effort limit 15 N.m)"),
])
def test_starting_gains_keep_a_step_inside_the_effort_limit(tmp_path, capsys, mass, effort, message):
    """Eq. (6) answers a step e of the error with (Kp + Ki + Kd) e volts in its first sample, at
    rest: G Kt v / R of motor torque (by hand from the drive data), which the slowed loop's gains
    bring to the effort limit exactly; no sample of the loop's answer asks more (python-control's
    response, tests/test_gains.py)."""
    import control
    from test_gains import PERIOD, eq6, motor
    path = _arm(tmp_path, mass, effort)
    out = tmp_path / "arm.toml"
    assert main(["system", "--robot", str(path), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    gains = tomllib.loads(out.read_text())["components"]["pid1"]["parameters"]
    d = robot.load(path).drives[0]
    kick = (gains["Kp"] + gains["Ki"] + gains["Kd"]) * 0.02 * d["GearRatio"] * d["Kt"] / d["R"]
    J = robot.load(path).joint_inertia([0.0])[0, 0]
    plant = control.c2d(motor(d, J), PERIOD, "zoh")
    t = np.arange(0, 3.0, PERIOD)
    _, u = control.forced_response(control.feedback(eq6(gains), plant[0, 0]), t, np.full_like(t, 0.02))
    _, x = control.forced_response(plant, t, u)
    torque = np.max(np.abs(d["GearRatio"] * d["Kt"] * (u - d["Kb"] * d["GearRatio"] * x[1]) / d["R"]))
    if message is None:
        assert kick <= effort and torque <= effort and "step of error" not in err, err
    else:
        assert f"joint 'shoulder': {message}" in err, err
        if "no starting gains" not in message:
            assert kick == pytest.approx(effort, rel=1e-6) and torque <= effort * (1 + 1e-6)
        else:
            assert torque > effort


def test_a_move_outside_the_limits_is_refused_at_load_and_at_the_console(two, capsys):
    """lift's limits are [0.8, 5.4] rad (the URDF's): moveTo 6.0 is refused before the run
    starts, and typed at the console, naming the joint and its limits."""
    path, tmp = two
    moves = tmp / "far.toml"
    moves.write_text("[[command]]\ntime = 0.1\nmoveTo = [6.0, 0.0]\nduration = 1.0\n")
    assert main(["run", str(tmp / "pid.toml"), "--scenario", str(moves), "--stop-time", "0.5",
                 "--out", str(tmp / "far")]) == 2
    assert "target 1 = 6.0 moves joint1 (plant joint 1) outside its limits [0.8, 5.4]" in _refusal(capsys)
    moves.write_text("[[command]]\ntime = 0.1\nmoveTo = [5.4, -1.5]\nduration = 1.0\n")  # on the limits
    assert main(["run", str(tmp / "pid.toml"), "--scenario", str(moves), "--stop-time", "0.2",
                 "--out", str(tmp / "near")]) == 0
    from cosim.core import master
    from cosim.files import system
    from hil.console import Console
    spec = system.load(tmp / "pid.toml")
    components = system.instantiate(spec)
    try:
        console = Console(master.Sampler(components, spec.connections, spec.period))
        replies = []
        console.submit("moveTo 3.0 1.6 1.0", replies.append)
        console.submit("moveTo 3.0 1.4 1.0", replies.append)
        assert replies == ["error: moveTo: target 2 = 1.6 moves joint2 (plant joint 2) outside its limits [-1.5, 1.5]"]
        assert console.inbox.qsize() == 1
    finally:
        for c in components.values():
            c.terminate()


def test_a_placeholder_velocity_limit_is_said(tmp_path, capsys):
    """velocity="10000": the generic drive's no-load speed is 15000 rad/s; at its 50 N.m on the
    arm's 0.81 kg.m2 (20 kg at 0.2 m, 0.01 of its own, the rotor's by hand) it takes minutes."""
    path = _arm(tmp_path, 20.0, 50, velocity=10000)
    r = robot.load(path)
    d = r.drives[0]
    J = 0.01 + 20.0 * 0.2 ** 2 + d["Jm"] * d["GearRatio"] ** 2
    assert main(["system", "--robot", str(path), "-o", str(tmp_path / "arm.toml")]) == 0
    err = capsys.readouterr().err
    assert (f"joint 'shoulder': its drive's no-load speed 1.5e+04 rad/s takes {J * 15000 / 50:.3g} s to reach "
            "at 50 N.m") in err, err
    assert main(["system", "--robot", str(_arm(tmp_path, 20.0, 50)), "-o", str(tmp_path / "arm.toml")]) == 0
    assert "no-load speed" not in capsys.readouterr().err


def test_friction_that_leaves_a_joint_no_speed_is_said(tmp_path, capsys):
    """The allegro hand's <dynamics damping="10" friction="12"/> on a 15 N.m joint: at the effort
    limit the joint turns at most (15 - 12) / 10 = 0.3 rad/s (no gravity about a vertical axis)."""
    body = joint("finger", "revolute", "world", "a", extra='<dynamics damping="10" friction="12"/>').replace(
        'effort="20"', 'effort="15"') + link("a")
    path = urdf(tmp_path, "finger", body)
    assert main(["system", "--robot", str(path), "-o", str(tmp_path / "finger.toml")]) == 0
    err = capsys.readouterr().err
    assert "joint 'finger': its friction (Fv = 10, Fc = 12) leaves it at most 0.3 rad/s at its effort limit 15 N.m" in err
