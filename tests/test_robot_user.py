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

from cosim.robot import urdf as robot
from cosim.cli import main
from cosim.core.results import Results
from test_robots import _refusal, two  # noqa: F401  (a fixture)
from test_urdf import urdf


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


def _chain(tmp_path, name="pendulum3", masses=(5.0, 5.0, 5.0)):
    """Continuous joints about x (no <limit>: no effort limit), links 0.3 m apart along y, each a
    point-like mass: at q = 0 the chain lies horizontal, gravity's worst pose."""
    body, parent = "", "world"
    for k, m in enumerate(masses, start=1):
        xyz = "0 0 0" if k == 1 else "0 0.3 0"
        body += (f'<joint name="j{k}" type="continuous"><parent link="{parent}"/><child link="l{k}"/>'
                 f'<origin xyz="{xyz}"/><axis xyz="1 0 0"/></joint>'
                 f'<link name="l{k}"><inertial><origin xyz="0 0.3 0"/><mass value="{m}"/><inertia ixx="0.001" '
                 'ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial></link>')
        parent = f"l{k}"
    return urdf(tmp_path, name, body)


def _pinocchio_gravity(path, poses):
    """|g(q)| by pinocchio.computeGeneralizedGravity of the URDF as pinocchio reads it (continuous
    joints: cos, sin), per pose: the independent reference."""
    model = pin.buildModelFromUrdf(str(path))
    data = model.createData()
    out = []
    for q in poses:
        config = np.concatenate([[math.cos(a), math.sin(a)] for a in q])
        out.append(np.abs(pin.computeGeneralizedGravity(model, data, config)))
    return np.array(out)


def test_generic_drives_hold_the_robot_against_gravity_across_its_range(tmp_path, capsys):
    """Without drive data and without effort limits (pendulum5's case), the generic drive's stall
    torque G Kt V_max / R (by hand from the drive data) exceeds the gravity torque pinocchio
    computes at the start pose and at 300 poses sampled over the joints' range; the starting
    loop then holds the robot where it starts."""
    path = _chain(tmp_path)
    r = robot.load(path)
    rng = np.random.default_rng(12345)
    poses = [np.zeros(3)] + [rng.uniform(-math.pi, math.pi, 3) for _ in range(300)]
    need = _pinocchio_gravity(path, poses).max(axis=0)
    assert need[0] == pytest.approx(5 * 9.81 * (0.3 + 0.6 + 0.9), rel=1e-9)   # by hand, at q = 0
    stall = np.array([d["GearRatio"] * d["Kt"] * d["V_max"] / d["R"] for d in r.drives])
    assert np.all(stall >= need), (stall, need)
    assert main(["build", "--robot", str(path), "--fmi", "2", "--platforms", "native",
                 "--out", str(tmp_path / "fmus")]) == 0
    assert main(["system", "--robot", str(path), "--fmus", str(tmp_path / "fmus"), "-o", str(tmp_path / "pid.toml")]) == 0
    err = capsys.readouterr().err
    assert "cannot hold the robot" not in err, err
    assert "sized from the gravity" in err and "'j1'" in err, err
    assert main(["run", str(tmp_path / "pid.toml"), "--stop-time", "2.0", "--out", str(tmp_path / "held")]) == 0
    res = Results.read_csv(tmp_path / "held" / "results.csv")
    for i in (1, 2, 3):   # horizontal at the start: the loop holds it there
        assert np.max(np.abs(res[f"plant.q[{i}]"])) < 0.05 and abs(res[f"plant.q[{i}]"][-1]) < 5e-3


def test_a_drive_that_cannot_hold_the_robot_over_its_range_is_said(tmp_path, capsys):
    """A 20 kg link whose centre of mass lies 0.2 m above its joint about x: no gravity torque
    at the start pose q = 0, but m g 0.2 sin(1.5) = 39.1 N.m (pinocchio's, at the limit) above the
    30 N.m effort limit near the ends of its [-1.5, 1.5] rad range."""
    body = ('<joint name="shoulder" type="revolute"><parent link="world"/><child link="a"/><axis xyz="1 0 0"/>'
            '<limit lower="-1.5" upper="1.5" effort="30" velocity="3"/></joint><link name="a"><inertial>'
            '<origin xyz="0 0 0.2"/><mass value="20"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" '
            'izz="0.01"/></inertial></link>')
    path = urdf(tmp_path, "upright", body)
    model = pin.buildModelFromUrdf(str(path))
    g = [abs(pin.computeGeneralizedGravity(model, model.createData(), np.array([q]))[0]) for q in (0.0, 1.5)]
    assert g[0] < 1e-12 and g[1] == pytest.approx(20 * 9.81 * 0.2 * math.sin(1.5), rel=1e-12)
    assert main(["system", "--robot", str(path), "-o", str(tmp_path / "pid.toml")]) == 0
    err = capsys.readouterr().err
    assert "joint 'shoulder': gravity over the joints' range needs up to 39.1 N.m, above its effort limit 30 N.m" in err
    assert "gravity at the start pose" not in err


def _wave(t, A=0.2, T=2.0):
    """elbow's path by hand: A (1 - cos w t), at rest at 0 and T, and its two derivatives."""
    w = 2 * math.pi / T
    return A * (1 - np.cos(w * t)), A * w * np.sin(w * t), A * w * w * np.cos(w * t)


def test_a_reference_trajectory_from_a_csv_file(two, capsys):
    """A CSV of time and elbow's positions (every 20 ms): the reference is the file's positions,
    its velocities and accelerations the derivatives of the path (by hand), lift (left out)
    stays at its start; PID+FF (whose feedforward takes them) follows it closely; bad files
    are refused in one sentence, exit 2."""
    path, tmp = two
    lift, elbow = _names(path)
    t = np.arange(0.0, 2.0 + 1e-9, 0.02)
    csv = tmp / "wave.csv"
    csv.write_text(f"time,{elbow}\n" + "".join(f"{float(a)!r},{float(q)!r}\n" for a, q in zip(t, _wave(t)[0])))
    out = tmp / "wave.toml"
    assert main(["system", "--robot", str(path), "--fmus", str(tmp / "fmus"), "--trajectory", str(csv),
                 "--controller", "pidff", "-o", str(out)]) == 0
    out.write_text(out.read_text().replace("signals = [", 'signals = ["generator.reference[4]", "generator.reference[6]", '))
    assert main(["run", str(out), "--stop-time", "2.5", "--out", str(tmp / "wave")]) == 0
    res = Results.read_csv(tmp / "wave" / "results.csv")
    time = res.time
    inside = time < 2.0 - 1e-9   # at 2.0 s and after: held at rest
    q, qd, qdd = _wave(time[inside])
    assert np.max(np.abs(res["generator.reference[2]"][inside] - q)) < 1e-5
    assert np.max(np.abs(res["generator.reference[1]"] - 3.1)) < 1e-12
    assert np.max(np.abs(res["generator.reference[4]"][inside] - qd)) < 2e-3     # of 0.63 rad/s
    assert np.max(np.abs(res["generator.reference[6]"][inside] - qdd)) < 0.05    # of 2.0 rad/s2
    assert res["generator.reference[2]"][-1] == pytest.approx(0.0, abs=1e-12)
    assert np.max(np.abs(res["plant.q[2]"][inside] - q)) < 2e-3   # the feedforward takes qd, qdd
    capsys.readouterr()
    for text, message in ((f"time,{elbow}\n0.0,0.0\n0.5,0.1\n0.5,0.2\n", "the times must increase"),
                          ("time,wrist\n0.0,0.0\n0.5,0.1\n", "column 'wrist' names no joint of the system"),
                          (f"time,{elbow}\n0.0,0.0\n0.5,2.0\n",
                           f"joint {elbow!r} at 2.0 at t = 0.5 s is outside its limits [-1.5, 1.5]"),
                          (f"time,{lift}\n0.0,3.1\n0.5,6.0\n",
                           f"joint {lift!r} at 6.0 at t = 0.5 s is outside its limits [0.8, 5.4]"),
                          (f"time,{elbow}\n0.0,0.0\n0.5,abc\n", "not a CSV table of signals")):
        bad = tmp / "bad.csv"
        bad.write_text(text)
        assert main(["system", "--robot", str(path), "--trajectory", str(bad), "-o", str(tmp / "bad.toml")]) == 2
        assert message in _refusal(capsys)
    # a file changed after the system was written: refused at load, before the run
    csv.write_text(f"time,{elbow}\n0.0,0.0\n0.5,1.6\n")
    assert main(["run", str(out), "--stop-time", "0.5", "--out", str(tmp / "changed")]) == 2
    assert f"joint {elbow!r} at 1.6 at t = 0.5 s is outside its limits [-1.5, 1.5]" in _refusal(capsys)
    csv.write_text(f"time,{elbow}\n0.0,0.3\n0.5,0.4\n")
    assert main(["run", str(out), "--stop-time", "0.5", "--out", str(tmp / "elsewhere")]) == 2
    assert f"joint {elbow!r} starts at 0.3, but joint2.InitialPos = 0.0" in _refusal(capsys)


def _controlled(two, controller, extra=(), name=None):
    """two.urdf's system with this controller, recording what the controller and the model
    exchange; run through a move of both joints (by name)."""
    path, tmp = two
    name = name or controller
    out = tmp / f"{name}.toml"
    assert main(["system", "--robot", str(path), "--fmus", str(tmp / "fmus"), "--controller", controller,
                 *extra, "-o", str(out)]) == 0
    signals = [f"sensor.sensor[{k}]" for k in range(1, 5)] + [f"controller.act[{i}]" for i in (1, 2)]
    signals += [f"generator.reference[{k}]" for k in range(3, 7)] + [f"pid{i}.Out" for i in (1, 2)]
    if controller != "pid":
        signals += [f"controller.In_model[{k}]" for k in range(1, 7)]
        signals += [f"{c}[{i}]" for c in ("model.Out", "controller.feedforward") for i in (1, 2)]
    out.write_text(out.read_text().replace("signals = [", "signals = [" + "".join(f'"{s}", ' for s in signals)))
    lift, elbow = _names(path)
    moves = tmp / "both.toml"
    moves.write_text(f"[[command]]\ntime = 0.2\nmoveTo = {{ {lift} = 3.5, {elbow} = 0.5 }}\nduration = 1.0\n")
    assert main(["run", str(out), "--scenario", str(moves), "--stop-time", "2.0", "--out", str(tmp / name)]) == 0
    return Results.read_csv(tmp / name / "results.csv")


def _reference_model(path, mass_factor=1.0):
    """pinocchio's model of the URDF with the rotors' inertia of the generic drives, the bodies'
    masses and inertias scaled by mass_factor."""
    model = pin.buildModelFromUrdf(str(path))
    for j, d in enumerate(robot.load(path).drives, start=1):
        model.armature[j - 1] = d["Jm"] * d["GearRatio"] ** 2
        body = model.inertias[j]
        model.inertias[j] = pin.Inertia(body.mass * mass_factor, body.lever, body.inertia * mass_factor)
    return model


def _volts(path, tau, qd):
    """The voltage that makes each generic drive deliver tau at speed qd (by hand: v = R i +
    Kb G qd, G Kt i = tau; no friction in two.urdf)."""
    d = robot.load(path).drives
    return np.array([dj["R"] * t / (dj["GearRatio"] * dj["Kt"]) + dj["Kb"] * dj["GearRatio"] * v
                     for dj, t, v in zip(d, tau, qd)])


def test_pd_with_gravity_compensation(two):
    """The model is asked for the torque at rest at the measured q: pinocchio's gravity
    torque, which the controller adds to the PDs (no integral) as volts at stall."""
    path, tmp = two
    res = _controlled(two, "pd-gravity")
    model = _reference_model(path)
    data = model.createData()
    system = tomllib.loads((tmp / "pd-gravity.toml").read_text())["components"]
    assert system["controller"]["parameters"]["Law"] == 1 and system["pid2"]["parameters"]["Ki"] == 0.0
    for k in range(0, len(res), 20):
        q = np.array([res[f"sensor.sensor[{i}]"][k] for i in (1, 2)])
        assert [res[f"controller.In_model[{i}]"][k] for i in range(1, 7)] == [q[0], q[1], 0, 0, 0, 0]
        g = pin.computeGeneralizedGravity(model, data, q)
        assert [res[f"model.Out[{i}]"][k] for i in (1, 2)] == pytest.approx(g, abs=1e-9)
        ff = _volts(path, g, [0.0, 0.0])
        assert [res[f"controller.feedforward[{i}]"][k] for i in (1, 2)] == pytest.approx(ff, abs=1e-9)
        assert [res[f"controller.act[{i}]"][k] for i in (1, 2)] == pytest.approx(
            ff + [res[f"pid{i}.Out"][k] for i in (1, 2)], abs=1e-9)
    assert abs(res["plant.q[1]"][-1] - 3.5) < 0.01 and abs(res["plant.q[2]"][-1] - 0.5) < 0.01


def test_computed_torque(two):
    """The model is asked for the torque along the measured motion with the reference's
    acceleration plus the PDs' correction: pinocchio's rnea(q, qd, qdd_d + u), turned into the
    voltage at the measured speed; it tracks better than the independent PIDs."""
    path, tmp = two
    res = _controlled(two, "computed-torque")
    model = _reference_model(path)
    data = model.createData()
    for k in range(0, len(res), 20):
        q, qd = (np.array([res[f"sensor.sensor[{i}]"][k] for i in idx]) for idx in ((1, 2), (3, 4)))
        qdd = np.array([res[f"generator.reference[{i + 4}]"][k] + res[f"pid{i}.Out"][k] for i in (1, 2)])
        assert [res[f"controller.In_model[{i}]"][k] for i in range(1, 7)] == pytest.approx(
            np.concatenate([q, qd, qdd]), abs=1e-12)
        tau = pin.rnea(model, data, q, qd, qdd)
        assert [res[f"model.Out[{i}]"][k] for i in (1, 2)] == pytest.approx(tau, abs=1e-9)
        assert [res[f"controller.act[{i}]"][k] for i in (1, 2)] == pytest.approx(_volts(path, tau, qd), abs=1e-9)
    pid = _controlled(two, "pid", name="plain")
    for i in (1, 2):
        ct = np.sqrt(np.mean((res[f"generator.reference[{i}]"] - res[f"joint{i}.Position"]) ** 2))
        plain = np.sqrt(np.mean((pid[f"generator.reference[{i}]"] - pid[f"joint{i}.Position"]) ** 2))
        assert ct < plain / 5, (i, ct, plain)


def test_a_model_that_differs_from_the_plant(two, capsys):
    """--model-error 1.5: the RobotModel's masses and inertias are 1.5 times pinocchio's, its
    torque pinocchio's rnea on such a model (the rotors' inertia is the drives', unscaled). A
    model error without a model is refused."""
    path, tmp = two
    res = _controlled(two, "pidff", ("--model-error", "1.5"), name="heavier")
    params = tomllib.loads((tmp / "heavier.toml").read_text())["components"]["model"]["parameters"]
    model = pin.buildModelFromUrdf(str(path))
    assert [params[f"mass[{j}]"] for j in (1, 2)] == [1.5 * model.inertias[j].mass for j in (1, 2)]
    heavy = _reference_model(path, 1.5)
    data = heavy.createData()
    for k in range(0, len(res), 20):
        ref = np.array([res[f"controller.In_model[{i}]"][k] for i in range(1, 7)])
        tau = pin.rnea(heavy, data, ref[:2], ref[2:4], ref[4:])
        assert [res[f"model.Out[{i}]"][k] for i in (1, 2)] == pytest.approx(tau, abs=1e-9)
    capsys.readouterr()
    assert main(["system", "--robot", str(path), "--model-error", "1.5", "-o", str(tmp / "x.toml")]) == 2
    assert "--model-error needs a controller with a model" in _refusal(capsys)


def test_the_drives_are_plotted_per_joint_by_name(two, capsys):
    """cosim system records each drive's torque, current and voltage; the torque is G Kt i (by
    hand, inside the effort limit) and `cosim plot` draws them, one row per joint by name."""
    path, tmp = two
    out = tmp / "drives.toml"
    assert main(["system", "--robot", str(path), "--fmus", str(tmp / "fmus"), "-o", str(out)]) == 0
    lift, elbow = _names(path)
    moves = tmp / "drive-moves.toml"
    moves.write_text(f"[[command]]\ntime = 0.1\nmoveTo = {{ {elbow} = 0.5 }}\nduration = 0.5\n")
    assert main(["run", str(out), "--scenario", str(moves), "--stop-time", "1.0", "--out", str(tmp / "drives")]) == 0
    res = Results.read_csv(tmp / "drives" / "results.csv")
    d = robot.load(path).drives[1]
    assert np.max(np.abs(res["plant.current[2]"])) > 0.01
    assert res["plant.tau_motor[2]"] == pytest.approx(d["GearRatio"] * d["Kt"] * res["plant.current[2]"], rel=1e-9,
                                                     abs=1e-12)
    assert np.max(np.abs(res["plant.voltage[2]"])) > 0.1
    capsys.readouterr()
    assert main(["plot", str(tmp / "drives")]) == 0
    assert f"torque, current and voltage of {lift}, {elbow}" in capsys.readouterr().out
    assert (tmp / "drives" / "drives.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["plot", str(tmp)]) == 2


def test_the_console_moves_joints_by_name(two):
    """At the console, moveTo elbow=0.5 1.0 leaves lift at its target (its start, 3.1 rad);
    an unknown name and a target outside the limits are refused."""
    path, tmp = two
    lift, elbow = _names(path)
    from cosim.core import master
    from cosim.files import system
    from hil.console import Console
    spec = system.load(tmp / "pid.toml")
    components = system.instantiate(spec)
    try:
        sampler = master.Sampler(components, spec.connections, spec.period)
        console = Console(sampler, joints=spec.joints)
        replies = []
        console.submit(f"moveTo {elbow}=0.5 1.0", replies.append)
        console.submit("moveTo wrist=0.5 1.0", replies.append)
        console.submit(f"moveTo {elbow}=1.6 1.0", replies.append)
        assert replies == [f"error: moveTo names no joint 'wrist' (the system's joints: {lift}, {elbow})",
                           f"error: moveTo: target 2 = 1.6 moves joint2 (plant joint 2) outside its limits [-1.5, 1.5]"]
        assert console.inbox.qsize() == 1
        for c in components.values():
            c.initialize(0.0, spec.period)
        console.inbox.get()()
        targets = components["generator"].reader(["target[1]", "target[2]", "duration"])()
        assert list(targets) == [pytest.approx(3.1, abs=1e-15), 0.5, 1.0]
    finally:
        for c in components.values():
            c.terminate()
