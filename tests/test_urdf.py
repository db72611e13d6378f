"""From any URDF to a running loop: small URDFs written for the test, one per joint kind and
edge (each builds, or is refused in one line), their dynamics against pinocchio, the URDF's
limits and dynamics in co-simulation, generic drives, `cosim system` and the 7-joint arm's
closed loops."""
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from cosim.fmi import build
from cosim.core import master
from cosim.robot import urdf as robot
from cosim.files import system
from cosim.cli import main
from cosim.core.fmu import FMU
from plant_model import ModelExchange, PlantODE, configuration

ROOT = Path(__file__).resolve().parent.parent
INERTIAL = '<inertial><origin xyz="0.02 0.01 0.05"/><mass value="{m}"/><inertia ixx="0.004" ixy="0.0002" ' \
           'ixz="0" iyy="0.005" iyz="0.0001" izz="0.003"/></inertial>'


def urdf(tmp_path, name, body, root="world"):
    """A URDF with these joints and links under a massless root."""
    path = tmp_path / f"{name}.urdf"
    path.write_text(f'<?xml version="1.0"?><robot name="{name}"><link name="{root}"/>{body}</robot>')
    return path


def link(name, m=1.0):
    return f'<link name="{name}">{INERTIAL.format(m=m) if m else ""}</link>'


def joint(name, kind, parent, child, axis="0 0 1", xyz="0 0 0.1", rpy="0 0 0", limit=True, extra=""):
    lim = '<limit lower="-1.5" upper="1.5" effort="20" velocity="3"/>' if limit else ""
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>{lim}{extra}</joint>')


FIXTURES = {
    # every kind of actuated joint, on unaligned and scaled axes
    "prismatic": joint("slide", "prismatic", "world", "a", axis="1 1 0") + link("a")
                 + joint("turn", "revolute", "a", "b", axis="0 1 0") + link("b"),
    "continuous-unaligned": joint("wheel", "continuous", "world", "a", axis="0 -1 0", limit=False) + link("a")
                            + joint("tilt", "continuous", "a", "b", axis="0.3 0.4 0.5", limit=False) + link("b"),
    "revolute-scaled-axis": joint("j1", "revolute", "world", "a", axis="0 0 2") + link("a")
                            + joint("j2", "revolute", "a", "b", axis="3 0 0", rpy="0.3 0.2 0.1") + link("b"),
    # fixed joints merged into their parents, and a branching tree
    "fixed-chain": joint("j1", "revolute", "world", "a") + link("a") + joint("f1", "fixed", "a", "bracket")
                   + link("bracket", 0.5) + joint("f2", "fixed", "bracket", "plate") + link("plate", 0.2)
                   + joint("j2", "revolute", "plate", "b", axis="1 0 0") + link("b"),
    "branching": joint("trunk", "revolute", "world", "t") + link("t")
                 + joint("left", "revolute", "t", "l", axis="1 0 0", xyz="0 0.1 0.1") + link("l")
                 + joint("right", "revolute", "t", "r", axis="1 0 0", xyz="0 -0.1 0.1") + link("r")
                 + joint("left2", "prismatic", "l", "l2", axis="0 0 1") + link("l2"),
    # links without <inertial> inside the chain, carried by a massive tip
    "no-inertial": joint("j1", "revolute", "world", "a") + link("a", 0) + joint("j2", "revolute", "a", "b", axis="0 1 0")
                   + link("b"),
    # a gripper: the right finger follows the left one (q_right = -q_left + 0.01)
    "mimic": joint("wrist", "revolute", "world", "a") + link("a")
             + joint("left", "prismatic", "a", "l", axis="0 1 0", xyz="0 0.05 0.1") + link("l", 0.2)
             + joint("right", "prismatic", "a", "r", axis="0 1 0", xyz="0 -0.05 0.1",
                     extra='<mimic joint="left" multiplier="-1" offset="0.01"/>') + link("r", 0.3),
}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Each fixture's Plant and RobotModel (FMI 2), with generic drives."""
    out = {}
    for name, body in FIXTURES.items():
        tmp = tmp_path_factory.mktemp(name)
        r = robot.load(urdf(tmp, name, body))
        paths = build.build([build.Request(b, r.n, r.starts(b)) for b in ("Plant", "RobotModel")], tmp, (2,))
        out[name] = (r, {p.stem.split("_")[0]: p for p in paths}, tmp)
    return out


@pytest.mark.parametrize("name", list(FIXTURES))
def test_each_joint_kind_against_pinocchio(built, name):
    r, paths, tmp = built[name]
    ref = PlantODE(r)
    me = ModelExchange(paths["Plant"], tmp / "me")
    n = r.n
    rng = np.random.default_rng(len(name))
    for _ in range(10):
        q, qd, i = rng.uniform(-1.4, 1.4, n), rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)
        dx = me.derivatives(np.concatenate([q, qd, i]))
        expected = ref.f(np.concatenate([q, qd, i]), np.zeros(n))
        assert np.linalg.norm(dx[n:2 * n] - expected[n:2 * n]) <= 1e-9 * max(1.0, np.linalg.norm(expected[n:2 * n]))
    model = FMU(paths["RobotModel"]).instantiate("m")
    model.initialize(0.0, 0.01)
    pm = pin.buildModelFromUrdf(str(r.urdf), mimic=True)  # pinocchio's own mimic joints
    pm.armature[:] = [d["Jm"] * d["GearRatio"] ** 2 for d in r.drives]
    data = pm.createData()
    for _ in range(5):
        x = rng.uniform(-1, 1, 3 * n)
        model.set(**{f"In[{k + 1}]": float(v) for k, v in enumerate(x)})
        got = np.array(model.get(*[f"Out[{k + 1}]" for k in range(n)]))
        want = pin.rnea(pm, data, configuration(pm, x[:n]), x[n:2 * n], x[2 * n:])
        assert np.linalg.norm(got - want) <= 1e-9 * max(1.0, np.linalg.norm(want))
    model.terminate()


def test_a_mimic_joint_follows_its_leader(built):
    """The gripper's right finger is no joint of the FMUs (two actuated joints, two drives);
    the Plant's accelerations and the RobotModel's torques are pinocchio's own with its mimic
    joints (buildModelFromUrdf(mimic=True): CRBA and RNEA)."""
    r, paths, tmp = built["mimic"]
    assert r.joint_names == ["wrist", "left"] and len(r.drives) == 2
    model = pin.buildModelFromUrdf(str(r.urdf), mimic=True)
    assert [model.joints[j].shortname() for j in range(1, model.njoints)][-1] == "JointModelMimic"
    model.armature[:] = [d["Jm"] * d["GearRatio"] ** 2 for d in r.drives]
    data = model.createData()
    me = ModelExchange(paths["Plant"], tmp / "mimic-me")
    rm = FMU(paths["RobotModel"]).instantiate("m")
    rm.initialize(0.0, 0.01)
    ref = PlantODE(r)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q, qd, i = rng.uniform(-0.5, 0.5, 2), rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)
        tau = ref.torque(qd, i, q)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        want = np.linalg.solve(M, tau - pin.rnea(model, data, q, qd, np.zeros(2)))
        got = me.derivatives(np.concatenate([q, qd, i]))[2:4]
        assert np.linalg.norm(got - want) <= 1e-9 * np.linalg.norm(want)
        qdd = rng.uniform(-1, 1, 2)
        rm.set(**{f"In[{k + 1}]": float(v) for k, v in enumerate(np.concatenate([q, qd, qdd]))})
        assert np.allclose(rm.get("Out[1]", "Out[2]"), pin.rnea(model, data, q, qd, qdd), rtol=0, atol=1e-12)
    rm.terminate()


def test_two_fingers_on_one_slide_by_hand(tmp_path):
    """Two fingers on a horizontal slide, the second mirroring the first: the motor accelerates
    both masses and its rotor, qdd = G Kt i / (m_left + m_right + Jm G^2); in co-simulation the
    pair moves as one finger of both masses."""
    body = (joint("left", "prismatic", "world", "l", axis="0 1 0") + link("l", 0.2)
            + joint("right", "prismatic", "world", "r", axis="0 1 0", extra='<mimic joint="left" multiplier="-1"/>')
            + link("r", 0.3))
    r = robot.load(urdf(tmp_path, "slide", body))
    plant = build.build([build.Request("Plant", 1, r.starts("Plant"))], tmp_path / "mimic", (2,))[0]
    me = ModelExchange(plant, tmp_path / "me")
    d = r.drives[0]
    qdd = me.derivatives(np.array([0.01, 0.0, 0.5]))[1]
    assert qdd == pytest.approx(d["GearRatio"] * d["Kt"] * 0.5 / (0.2 + 0.3 + d["Jm"] * d["GearRatio"] ** 2), rel=1e-12)
    # in co-simulation: the same run as one finger carrying both masses (the same drive)
    lumped = urdf(tmp_path, "lumped", joint("left", "prismatic", "world", "l", axis="0 1 0") + link("l", 0.5))
    one = build.build([build.Request("Plant", 1, robot.load(lumped).starts("Plant"))], tmp_path / "lumped", (2,))[0]
    runs = []
    for path in (plant, one):
        comp = FMU(path).instantiate("plant", {"voltage[1]": 6.0, "HasStops[1]": False})
        runs.append(master.Sampler({"plant": comp}, [], 0.01).run(0.5, [("plant", "q[1]")])["plant.q[1]"])
    assert abs(runs[0][-1]) > 0.05 and np.max(np.abs(runs[0] - runs[1])) <= 1e-9


@pytest.mark.parametrize("body, motors, message", [
    (joint("j", "revolute", "world", "a") + link("a") + joint("m", "revolute", "a", "b", extra='<mimic joint="j"/>')
     + link("b") + joint("mm", "revolute", "b", "c", extra='<mimic joint="m"/>') + link("c"),
     None, "joint 'mm' mimics 'm', itself a mimic joint"),
    (joint("free", "floating", "world", "a", limit=False) + link("a"),
     None, "joint 'free' is floating: a floating base (a legged robot's, a humanoid's) is not supported"),
    # a massless link with no rotor behind it (generic drives have one: that builds)
    (joint("j", "revolute", "world", "a") + link("a", 0), "[j]\nR = 1.0\nL = 1e-3\nKt = 0.05\nKb = 0.05\n",
     "the joint-space inertia is singular at j"),
])
def test_what_cannot_build_is_refused_in_one_line(tmp_path, capsys, body, motors, message):
    path = urdf(tmp_path, "bad", body)
    if motors:
        path.with_suffix(".motors.toml").write_text(motors)
    assert main(["build", "--robot", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and err.count("\n") == 0, err


def test_generic_drives_follow_the_sizing_rule_and_round_trip(tmp_path, capsys):
    path = urdf(tmp_path, "two", FIXTURES["prismatic"])
    r = robot.load(path)
    assert r.note and "cosim drives" in r.note
    slide, turn = r.drives
    # by hand: 48 V, no-load speed 1.5 x 3 rad/s (or m/s), stall torque 3 x 20 N.m (or N)
    assert turn["GearRatio"] == 100 and turn["Kt"] == pytest.approx(48 / (1.5 * 3 * 100))
    assert 100 * turn["Kt"] * 48 / turn["R"] == pytest.approx(3 * 20)
    assert slide["GearRatio"] == pytest.approx(2 * np.pi / 0.01)
    assert 48 / (slide["Kb"] * slide["GearRatio"]) == pytest.approx(1.5 * 3)
    assert main(["drives", str(path), "-o", str(tmp_path / "two.motors.toml")]) == 0
    again = robot.load(path)  # now read from the file it wrote
    assert again.note is None and again.drives == r.drives


def test_urdf_limits_and_dynamics_act_in_cosimulation(tmp_path):
    """A finger on a 0.04 m slide, pushed by a constant voltage: the end stop holds it at 0.04 m
    (spring depth = force / StopStiffness), where without stops it travelled 0.69 m; the motor
    torque saturates at the effort limit; <dynamics> gives the friction."""
    body = (joint("finger", "prismatic", "world", "f", axis="1 0 0",
                  extra='<dynamics damping="2.0" friction="0.5"/>').replace('lower="-1.5" upper="1.5" effort="20"',
                                                                            'lower="0" upper="0.04" effort="20"')
            + link("f", 0.1))
    path = urdf(tmp_path, "finger", body)
    r = robot.load(path)
    assert r.drives[0]["Fv"] == 2.0 and r.drives[0]["Fc"] == 0.5
    assert r.limits["HasStops"] == [True] and r.limits["PosMax"] == [0.04] and r.limits["EffortLimit"] == [20.0]
    plant = build.build([build.Request("Plant", 1, r.starts("Plant"))], tmp_path, (2,))[0]
    comp = FMU(plant).instantiate("plant", {"voltage[1]": 48.0})
    res = master.Sampler({"plant": comp}, [], 0.01).run(2.0, [("plant", "q[1]"), ("plant", "tau_motor[1]")])
    q, tau = res["plant.q[1]"], res["plant.tau_motor[1]"]
    assert np.max(tau) == pytest.approx(20.0)       # saturated at the effort limit
    depth = (20.0 - 0.5) / r.limits["StopStiffness"][0]  # at rest in the stop: motor - Coulomb = spring
    assert q[-1] == pytest.approx(0.04 + depth, rel=1e-3) and np.max(q) < 0.04 + 5 * depth
    free = FMU(plant).instantiate("free", {"voltage[1]": 48.0, "HasStops[1]": False})
    q_free = master.Sampler({"plant": free}, [], 0.01).run(2.0, [("plant", "q[1]")])["plant.q[1]"]
    assert q_free[-1] > 1.0  # what the URDF's limit prevents


def test_a_joint_that_disagrees_with_the_plant_is_refused(arm7, tmp_path, capsys):
    text = (ROOT / "examples" / "arm7" / "pid.toml").read_text().replace(
        'fmu_dir = "../../out/arm7"', f'fmu_dir = "{arm7.paths[0].parent}"')
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("parameters = { GearRatio = 160.0, CountsPerRev = 4096, InitialPos = 0.0, Brake = false }",
                                "parameters = { Brake = false }", 1))
    assert main(["run", str(bad), "--stop-time", "0.1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "joint1.GearRatio = 1.0 but plant.GearRatio[1] = 160.0" in err


def test_the_arm7_systems_are_what_cosim_system_writes(arm7, tmp_path):
    from cosim.robot import generate
    for controller in ("pid", "pidff"):
        committed = (ROOT / "examples" / "arm7" / f"{controller}.toml").read_text().splitlines()
        command = committed[1].strip("# ").strip()
        fresh = generate.system_toml(robot.load(ROOT / "examples" / "arm7" / "arm7.urdf"), controller,
                                     fmu_dir="../../out/arm7", command=command).splitlines()
        assert fresh == committed


def test_arm7_tracks_its_moves_and_feedforward_does_better(arm7, tmp_path, capsys):
    from cosim.core.results import Results, tracking
    rms = {}
    for controller in ("pid", "pidff"):
        spec = system.load(ROOT / "examples" / "arm7" / f"{controller}.toml", fmu_dir=arm7.paths[0].parent)
        assert main(["run", str(ROOT / "examples" / "arm7" / f"{controller}.toml"), "--fmus", str(arm7.paths[0].parent),
                     "--scenario", str(ROOT / "examples" / "arm7" / "moves.toml"),
                     "--out", str(tmp_path / controller)]) == 0
        res = Results.read_csv(tmp_path / controller / "results.csv")
        rms[controller] = np.array([s["rms"] for s in tracking(
            res, [f"{c}.{p}" for c, p in spec.desired], [f"{c}.{p}" for c, p in spec.measured])])
    capsys.readouterr()
    assert np.all(rms["pid"] < 0.05)                    # rad, the starting gains
    assert np.all(rms["pidff"] < 1e-3)
    assert np.all(rms["pidff"] < rms["pid"] / 10)      # the model's feedforward
