"""The starting gains `cosim system` writes (issue 21 item 7), against python-control and
pinocchio: one joint's discrete loop (the motor behind its gear on an inertia, eq. (6)'s PID at
the sample period), the joints' loops coupled through pinocchio's joint-space inertia, and g1
with hands, whose gains designed on M_jj limit-cycled at +-10 rad/s against the voltage limit."""
import math
import tomllib
from importlib import metadata
from pathlib import Path

import control
import numpy as np
import pinocchio as pin
import pytest

from cosim.cli import main
from cosim.robot import gains, urdf as robot
from cosim.robot.analyze import JointModel

PERIOD = 0.01
#: arm7's joint 1 drive (examples/arm7/arm7.motors.toml), a heavily damped one, a prismatic one
DRIVES = [dict(R=0.6, L=2e-4, Kt=0.07, Kb=0.07, GearRatio=160.0, Fv=0.5),
          dict(R=2.0, L=1e-3, Kt=0.05, Kb=0.05, GearRatio=300.0, Fv=2.0),
          dict(R=1.5, L=5e-4, Kt=0.03, Kb=0.03, GearRatio=2 * math.pi / 0.01, Fv=20.0)]


def motor(d: dict, J: float) -> control.StateSpace:
    """The motor behind its gear on inertia J, state (q, qd, i), voltage in, (q, qd, i) out:
    L di/dt = v - R i - Kb G qd, J qdd = G Kt i - Fv qd."""
    G = d["GearRatio"]
    A = [[0, 1, 0], [0, -d["Fv"] / J, G * d["Kt"] / J], [0, -d["Kb"] * G / d["L"], -d["R"] / d["L"]]]
    return control.ss(A, [[0], [0], [1 / d["L"]]], np.eye(3), np.zeros((3, 1)))


def eq6(g: dict) -> control.TransferFunction:
    """u[k] = u[k-1] + Kp (e[k] - e[k-1]) + Ki e[k] + Kd (e[k] - 2 e[k-1] + e[k-2]) as C(z)."""
    kp, ki, kd = g["Kp"], g["Ki"], g["Kd"]
    return control.tf([kp + ki + kd, -(kp + 2 * kd), kd], [1, -1, 0], PERIOD)


def position_loop(d: dict, J: float, g: dict):
    plant = control.c2d(motor(d, J), PERIOD, "zoh")[0, 0]
    return control.series(eq6(g), plant)


#: python-control's margin() says when it falls back from its polynomial method to the
#: frequency response (its own choice of the more accurate one): the reference's note, not ours
MARGIN_NOTE = pytest.mark.filterwarnings("ignore:stability_margins. Falling back:UserWarning")


@MARGIN_NOTE
@pytest.mark.parametrize("d", DRIVES, ids=["arm7", "damped", "prismatic"])
@pytest.mark.parametrize("J", [0.02, 0.5, 8.0])
@pytest.mark.parametrize("hz", [0.7, 2.0, 5.0])
def test_a_joint_loop_against_python_control(d, J, hz):
    """The closed loop's poles and the phase margin gains.py computes, against python-control's
    on the same linearised joint, motor and discrete PID."""
    loop = JointModel.of(d, J)
    g = gains.continuous_gains(loop, 2 * math.pi * hz, PERIOD)
    L = position_loop(d, J, g)
    reference = control.poles(control.feedback(L, 1))
    ours = gains.closed_loop_poles(loop, g, PERIOD)
    assert len(ours) == len(reference)
    assert all(np.min(np.abs(reference - p)) < 1e-6 for p in ours)
    assert np.max(np.abs(reference)) == pytest.approx(np.max(np.abs(ours)), abs=1e-9)
    if np.max(np.abs(ours)) < 1:
        _, pm, _, _ = control.margin(L)
        assert gains.phase_margin(loop, g, PERIOD) == pytest.approx(pm, abs=0.1)


@pytest.mark.parametrize("d", DRIVES[:2], ids=["arm7", "damped"])
def test_a_steps_voltage_and_torque_against_python_control(d):
    """The largest voltage and motor torque G Kt (v - Kb G qd) / R of the loop's answer to a
    0.02 rad step of error, against python-control's response of the closed loop."""
    J, step = 0.3, 0.02
    loop = JointModel.of(d, J)
    g = gains.continuous_gains(loop, 2 * math.pi * 5, PERIOD)
    plant = control.c2d(motor(d, J), PERIOD, "zoh")
    C = eq6(g)
    # u = C (r - q): the voltage and the plant's states from the reference r
    volts = control.feedback(C, plant[0, 0])
    t = np.arange(0, 1.0, PERIOD)
    _, u = control.forced_response(volts, t, np.full_like(t, step))
    _, x = control.forced_response(plant, t, u)
    torque = d["GearRatio"] * d["Kt"] * (u - d["Kb"] * d["GearRatio"] * x[1]) / d["R"]
    ours = gains.step_peaks(loop, g, PERIOD, step)
    assert ours[0] == pytest.approx(np.max(np.abs(u)), rel=1e-9)
    assert ours[1] == pytest.approx(np.max(np.abs(torque)), rel=1e-9)
    assert ours[0] == pytest.approx((g["Kp"] + g["Ki"] + g["Kd"]) * step, rel=1e-12)  # its first sample


def _g1() -> Path:
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed (pip install 'robocosim[robots]')")
    return next(Path(dist.locate_file(f)) for f in dist.files if str(f).endswith("g1_29dof_with_hand_rev_1_0.urdf"))


@pytest.fixture(scope="module")
def g1(tmp_path_factory):
    """g1 with hands (43 joints, generic drives) and the PID system `cosim system` writes."""
    tmp = tmp_path_factory.mktemp("g1")
    path = _g1()
    out = tmp / "pid.toml"
    assert main(["system", "--robot", str(path), "--fmus", str(tmp / "fmus"), "-o", str(out)]) == 0
    return robot.load(path), tomllib.loads(out.read_text()), tmp


def _pinocchio_inertia(r: robot.Robot, q) -> np.ndarray:
    """M(q) of the URDF by pinocchio's crba, every rotor's G^2 Jm on its joint (no mimic joints)."""
    model = pin.buildModelFromUrdf(str(r.urdf))
    assert model.nv == r.n
    for j, d in enumerate(r.drives):
        model.armature[j] = d["Jm"] * d["GearRatio"] ** 2
    M = pin.crba(model, model.createData(), np.asarray(q, dtype=float))
    return np.triu(M) + np.triu(M, 1).T, model


def _pid_gains(system: dict, n: int) -> list[dict]:
    return [system["components"][f"pid{i}"]["parameters"] for i in range(1, n + 1)]


@MARGIN_NOTE
def test_g1_gains_are_designed_on_the_inverse_inertia_and_each_loop_holds(g1):
    """A joint with the other joints free sees 1/(M^-1)_jj (pinocchio's computeMinverse): the
    5 Hz joints' Kp is wn^2 max(1, a / (2 zeta wn)) / b on it (by hand), and every joint's loop,
    on that inertia and on M_jj, is stable with 30 degrees of phase margin (python-control)."""
    r, system, _ = g1
    q = [system["components"]["plant"]["parameters"][f"InitialPos[{i}]"] for i in range(1, r.n + 1)]
    M, model = _pinocchio_inertia(r, q)
    Minv = pin.computeMinverse(model, model.createData(), np.asarray(q, dtype=float))
    free = 1 / np.diag(np.triu(Minv) + np.triu(Minv, 1).T)
    assert np.min(np.diag(M) / free) == pytest.approx(1.0, abs=0.02) and np.max(np.diag(M) / free) > 2.5
    wn, fast = 2 * math.pi * 5, 0
    for j, (g, d) in enumerate(zip(_pid_gains(system, r.n), r.drives)):
        b = d["GearRatio"] * d["Kt"] / (d["R"] * free[j])
        a = (d["GearRatio"] ** 2 * d["Kt"] * d["Kb"] / d["R"] + d["Fv"]) / free[j]
        if g["Kp"] == pytest.approx(wn ** 2 * max(1, a / (2 * 0.8 * wn)) / b, rel=1e-9):
            fast += 1
        for J in (free[j], M[j, j]):
            L = position_loop({**d, "GearRatio": abs(d["GearRatio"])}, J, g)
            assert np.max(np.abs(control.poles(control.feedback(L, 1)))) < 1
            assert control.margin(L)[1] >= 30 - 0.1, r.joint_names[j]
    assert fast == r.n - 2   # the waist's roll and pitch are slower: their effort limit


def coupled(drives: list[dict], M: np.ndarray, pids: list[dict]) -> np.ndarray:
    """The closed-loop poles of every joint's loop together, coupled through M (python-control:
    the sampled MIMO motor model closed with the diagonal of eq. (6)'s PIDs)."""
    n = len(drives)
    G, Kt, Kb, R, L, Fv = (np.array([abs(d[k]) for d in drives]) for k in ("GearRatio", "Kt", "Kb", "R", "L", "Fv"))
    Mi = np.linalg.inv(M)
    Z, I = np.zeros((n, n)), np.eye(n)
    A = np.block([[Z, I, Z], [Z, -Mi @ np.diag(Fv), Mi @ np.diag(G * Kt)], [Z, -np.diag(Kb * G / L), -np.diag(R / L)]])
    plant = control.c2d(control.ss(A, np.vstack([Z, Z, np.diag(1 / L)]), np.hstack([I, Z, Z]), Z), PERIOD, "zoh")
    pids = control.append(*[control.ss(eq6(g)) for g in pids])
    return control.poles(control.feedback(control.series(pids, plant), np.eye(n)))


def test_g1_coupled_loops_are_stable_with_margin(g1):
    """All 43 loops together at the start pose, through pinocchio's M: every pole inside the
    unit circle, none damped less than 0.1 (the old gains, designed on M_jj, had a pole at
    |z| = 1.04: the limit cycle)."""
    r, system, _ = g1
    q = [system["components"]["plant"]["parameters"][f"InitialPos[{i}]"] for i in range(1, r.n + 1)]
    M, _ = _pinocchio_inertia(r, q)
    poles = coupled(r.drives, M, _pid_gains(system, r.n))
    assert np.max(np.abs(poles)) < 0.99
    z = poles[np.abs(poles) > 1e-9].astype(complex)
    s = np.log(z) / PERIOD
    assert np.min(-s.real / np.abs(s)) > 0.1


def test_g1_with_hands_settles_after_a_move(g1, capsys):
    """The co-simulation: every joint moves a tenth of its range (at most 0.2 rad) in 1 s, then
    rests 1.5 s; in the last 0.5 s no joint moves faster than 0.05 rad/s (the old gains: a
    +-10 rad/s limit cycle from the end of the move) and every joint is within 0.01 rad."""
    from cosim.core import master
    from cosim.files import scenario, system as systemfile
    from cosim.fmi import build
    r, text, tmp = g1
    build.build([build.Request(b, r.n) for b in build.CONTROL_BLOCKS]
                + [build.Request(b, r.n, r.starts(b)) for b in build.ROBOT_BLOCKS], tmp / "fmus", (2,))
    start = [text["components"]["plant"]["parameters"][f"InitialPos[{i}]"] for i in range(1, r.n + 1)]
    lo, hi = np.array(r.limits["PosMin"]), np.array(r.limits["PosMax"])
    target = list(np.minimum(np.array(start) + np.minimum(0.1 * (hi - lo), 0.2), hi))
    spec = systemfile.load(tmp / "pid.toml")
    components = systemfile.instantiate(spec)
    sampler = master.Sampler(components, spec.connections, spec.period)
    moves = scenario.Scenario(None, 2.6, "generator", [scenario.Command(0.1, target, duration=1.0)])
    signals = [("plant", f"{s}[{i}]") for s in ("q", "qd") for i in range(1, r.n + 1)]
    try:
        res = sampler.run(2.6, signals, moves)
    finally:
        for c in components.values():
            c.terminate()
    tail = res.time > 2.1
    qd = np.column_stack([res[f"plant.qd[{i}]"] for i in range(1, r.n + 1)])[tail]
    q = np.column_stack([res[f"plant.q[{i}]"] for i in range(1, r.n + 1)])[tail]
    assert np.max(np.abs(qd)) < 0.05, r.joint_names[int(np.argmax(np.max(np.abs(qd), axis=0)))]
    assert np.max(np.abs(q - target)) < 0.01
