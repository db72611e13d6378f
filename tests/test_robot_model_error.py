"""`cosim system --model-error`: a RobotModel (and a controller's friction) that differs from
the plant as an engineer says it does, per quantity and per joint or link: masses, inertias,
rotor inertias, friction, a payload at a link. The reference is pinocchio's rnea on a copy of
the URDF's model changed the same way (its own Inertia sum for the payload), and the block's
feedforward law by hand."""
import math
import tomllib

import numpy as np
import pinocchio as pin
import pytest

from cosim.cli import main
from cosim.core.results import Results
from cosim.robot import generate, urdf as robot
from test_robots import _refusal
from test_urdf import joint, link, urdf

# shoulder and elbow about x (gravity pulls on both), friction on both, a tool flange fixed
# to the forearm off its joint's axis
ARM = (joint("shoulder", "revolute", "world", "upper", axis="1 0 0", extra='<dynamics damping="0.4" friction="0.3"/>')
       + link("upper", 2.0)
       + joint("elbow", "revolute", "upper", "fore", axis="1 0 0", xyz="0 0.05 0.3",
               extra='<dynamics damping="0.2" friction="0.1"/>')
       + link("fore", 1.0)
       + '<joint name="flange" type="fixed"><parent link="fore"/><child link="tool0"/>'
         '<origin xyz="0.01 0.04 0.25" rpy="0.3 0 0.2"/></joint><link name="tool0"/>')
ERROR = "mass=1.2,inertia=0.5@elbow,armature=1.5@shoulder,payload=2kg@tool0,friction=0@elbow,viscous=0.5"


def _changed(path):
    """pinocchio's model of the URDF changed as ERROR says, with the generic drives' rotors
    (their inertia Jm G^2), and the controller's friction (Fv, Fc per joint) by hand."""
    model = pin.buildModelFromUrdf(str(path))
    drives = robot.load(path).drives
    for j, d in enumerate(drives, start=1):
        model.armature[j - 1] = d["Jm"] * d["GearRatio"] ** 2 * (1.5 if j == 1 else 1.0)
        body = model.inertias[j]
        model.inertias[j] = pin.Inertia(1.2 * body.mass, body.lever, body.inertia * (0.5 if j == 2 else 1.0))
    tool = model.frames[model.getFrameId("tool0")]
    assert tool.parentJoint == 2
    model.inertias[2] = model.inertias[2] + pin.Inertia(2.0, tool.placement.translation, np.zeros((3, 3)))
    friction = {"Fv": [0.5 * 0.4, 0.0], "Fc": [0.3, 0.0]}
    return model, friction


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("model-error")
    path = urdf(tmp, "arm", ARM)
    assert main(["build", "--robot", str(path), "--fmi", "2", "--platforms", "native", "--out", str(tmp / "fmus")]) == 0
    return path, tmp


def test_the_model_parameters_are_pinocchios_changed_model(arm):
    """The RobotModel's masses, centres of mass and inertias of ERROR are those of pinocchio's
    model changed so (the payload by pinocchio's Inertia sum); the controller's friction by hand."""
    path, _ = arm
    model, friction = _changed(path)
    r = robot.load(path)
    params, controller = generate.model_parameters(r, ERROR)
    plant = {key: dict(enumerate(r.rigid_body[key], start=1)) for key in ("com", "inertia")}  # unchanged: left out
    for j in (1, 2):
        body = model.inertias[j]
        assert params[f"mass[{j}]"] == pytest.approx(body.mass, rel=1e-14)
        assert [params.get(f"com[{3 * j - 3 + k}]", plant["com"][3 * j - 3 + k]) for k in (1, 2, 3)] == pytest.approx(body.lever, abs=1e-14)
        I = body.inertia
        want = [I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]]
        assert [params.get(f"inertia[{6 * j - 6 + k}]", plant["inertia"][6 * j - 6 + k]) for k in range(1, 7)] == pytest.approx(want, abs=1e-14)
        assert params.get(f"armature[{j}]") == (model.armature[0] if j == 1 else None)
    assert controller == {"Fv[1]": friction["Fv"][0], "Fv[2]": 0.0, "Fc[2]": 0.0}


def test_the_model_torque_is_pinocchios_rnea_on_the_changed_model(arm):
    """In a PID+FF run the RobotModel's torque along the reference is pinocchio's rnea on the
    changed model, and the controller's feedforward turns it into volts with the changed
    friction: R / (G Kt) (tau + Fv qd + Fc tanh(qd / FrictionVelocity)) + Kb G qd."""
    path, tmp = arm
    out = tmp / "pidff.toml"
    assert main(["system", "--robot", str(path), "--fmus", str(tmp / "fmus"), "--controller", "pidff",
                 "--model-error", ERROR, "-o", str(out)]) == 0
    signals = [f"controller.In_model[{k}]" for k in range(1, 7)]
    signals += [f"{c}[{i}]" for c in ("model.Out", "controller.feedforward") for i in (1, 2)]
    out.write_text(out.read_text().replace("signals = [", "signals = [" + "".join(f'"{s}", ' for s in signals)))
    moves = tmp / "moves.toml"
    moves.write_text("[[command]]\ntime = 0.1\nmoveTo = { shoulder = 0.4, elbow = -0.6 }\nduration = 0.8\n")
    assert main(["run", str(out), "--scenario", str(moves), "--stop-time", "1.2", "--out", str(tmp / "run")]) == 0
    res = Results.read_csv(tmp / "run" / "results.csv")
    model, friction = _changed(path)
    data = model.createData()
    r = robot.load(path)
    moving = 0
    for k in range(0, len(res), 5):
        ref = np.array([res[f"controller.In_model[{i}]"][k] for i in range(1, 7)])
        moving += bool(np.any(ref[4:] != 0))
        tau = pin.rnea(model, data, ref[:2], ref[2:4], ref[4:])
        assert [res[f"model.Out[{i}]"][k] for i in (1, 2)] == pytest.approx(tau, abs=1e-9)
        for i, d in enumerate(r.drives):
            qd = ref[2 + i]
            G = d["GearRatio"]
            drag = friction["Fv"][i] * qd + friction["Fc"][i] * math.tanh(qd / r.friction_velocity)
            want = d["R"] / (G * d["Kt"]) * (tau[i] + drag) + d["Kb"] * G * qd
            assert res[f"controller.feedforward[{i + 1}]"][k] == pytest.approx(want, abs=1e-9)
    assert moving > 10


@pytest.mark.parametrize("error, message", [
    ("mass=1.1@wrist", "--model-error mass@wrist: no joint or link 'wrist' in arm.urdf"),
    ("friction=0@tool0", "--model-error friction@tool0: 'tool0' is no actuated joint of arm.urdf"),
    ("mass=1.1@world", "link 'world' is fixed to the base"),
    ("weight=2", "'weight=2' is not QUANTITY=VALUE[@NAME]"),
    ("payload=2kg", "'payload=2kg': payload takes a mass in kg at a link (payload=2kg@tool0)"),
    ("mass=-1", "'mass=-1': mass takes a factor of 0 or more"),
])
def test_a_model_error_that_names_nothing_is_refused(arm, capsys, error, message):
    """One sentence naming the item, exit 2: from argparse for the syntax, from the command for
    names the robot does not have."""
    path, tmp = arm
    capsys.readouterr()
    try:
        code = main(["system", "--robot", str(path), "--controller", "pidff", "--model-error", error,
                     "-o", str(tmp / "bad.toml")])
    except SystemExit as e:   # argparse's error
        code = e.code
    assert code == 2
    assert message in _refusal(capsys)
