"""Plant and RobotModel against pinocchio, scipy and physics."""
import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.integrate import solve_ivp

from cosim.core.fmu import FMU
from plant_model import FallingChain, ModelExchange, PlantODE

H = 0.01


@pytest.fixture(params=["janus", "arm7"])
def built(request):
    return request.getfixturevalue(request.param)


def test_me_accelerations_match_pinocchio_aba(built, fmi, tmp_path):
    robot = built.robot
    ref = PlantODE(robot)
    me = ModelExchange(built.path("Plant", fmi), tmp_path)
    n = robot.n
    assert me.state_names() == [f"{s}[{j}]" for s in ("q", "qd", "current") for j in range(1, n + 1)]
    rng = np.random.default_rng(3)
    for _ in range(25):
        q, qd, i = rng.uniform(-math.pi, math.pi, n), rng.uniform(-2, 2, n), rng.uniform(-1, 1, n)
        v = rng.uniform(-20, 20, n)
        for j in range(n):
            me.set(f"voltage[{j + 1}]", v[j])
        dx = me.derivatives(np.concatenate([q, qd, i]))
        expected = ref.f(np.concatenate([q, qd, i]), v)
        qdd, qdd_ref = dx[n:2 * n], expected[n:2 * n]
        assert np.linalg.norm(qdd - qdd_ref) <= 1e-9 * np.linalg.norm(qdd_ref)
        assert dx[:n] == pytest.approx(qd, rel=1e-15)
        assert np.linalg.norm(dx[2 * n:] - expected[2 * n:]) <= 1e-12 * np.linalg.norm(expected[2 * n:])
        # by hand: the rotor inertia reflected through the gear sits on the diagonal
        M = pin.crba(ref.model, ref.data, q)
        M = np.triu(M) + np.triu(M, 1).T
        b = pin.rnea(ref.model, ref.data, q, qd, np.zeros(n))
        assert np.linalg.solve(M, ref.torque(qd, i, q) - b) == pytest.approx(qdd, rel=1e-8, abs=1e-9)
    me.close()


def test_robot_model_matches_pinocchio_rnea(built, fmi):
    robot = built.robot
    model = robot.pinocchio_model()
    data = model.createData()
    n = robot.n
    rm = FMU(built.path("RobotModel", fmi)).instantiate("model")
    rm.initialize(0.0, H)
    write = rm.writer([f"In[{k}]" for k in range(1, 3 * n + 1)])
    read = rm.reader([f"Out[{k}]" for k in range(1, n + 1)])
    rng = np.random.default_rng(4)
    for _ in range(25):
        x = rng.uniform(-3, 3, 3 * n)
        write(list(x))
        tau = np.array(read())
        expected = pin.rnea(model, data, x[:n], x[n:2 * n], x[2 * n:])
        assert np.linalg.norm(tau - expected) <= 1e-9 * np.linalg.norm(expected)
    rm.terminate()


def plant(built, fmi, name="plant", **parameters):
    p = FMU(built.path("Plant", fmi)).instantiate(name, parameters)
    p.initialize(0.0, H)
    return p


def voltage_profile(t):
    return np.array([6.0 * math.sin(2 * math.pi * 0.3 * t), 4.0 * math.cos(2 * math.pi * 0.5 * t) - 1.0])


@pytest.fixture(scope="module")
def solve_ivp_positions(janus):
    """scipy's q after each of 1000 steps of 10 ms under voltage_profile, each voltage held over
    its step (DOP853, rtol 1e-10): the reference of both FMI versions, computed once."""
    ref = PlantODE(janus.robot)
    x = np.zeros(6)
    positions = []
    for k in range(1000):
        v = voltage_profile(k * H)
        sol = solve_ivp(lambda t, y: ref.f(y, v), (0, H), x, method="DOP853", rtol=1e-10, atol=1e-12)
        x = sol.y[:, -1]
        positions.append(x[:2])
    return np.array(positions)


def test_cosimulation_matches_solve_ivp(janus, fmi, solve_ivp_positions):
    """10 s under a voltage held over each 10 ms step, against scipy at rtol 1e-10."""
    p = plant(janus, fmi)
    set_v = p.writer(["voltage[1]", "voltage[2]"])
    get_q = p.reader(["q[1]", "q[2]"])
    worst = 0.0
    for k in range(1000):
        set_v(list(voltage_profile(k * H)))
        p.step(k * H, H)
        worst = max(worst, np.max(np.abs(np.array(get_q()) - solve_ivp_positions[k])))
    assert worst <= 1e-6
    assert np.max(np.abs(solve_ivp_positions[-1])) > 0.5  # it did move
    p.terminate()


def test_energy_is_conserved_without_motors_and_friction(janus, fmi):
    n = janus.robot.n
    off = {f"{k}[{j}]": 0.0 for k in ("Fv", "Fc", "Jm") for j in range(1, n + 1)}
    p = plant(janus, fmi, **off, **{"enable[1]": False, "enable[2]": False,
                                                        "InitialPos[1]": 0.3, "InitialPos[2]": 1.2})
    ref = PlantODE(janus.robot, Jm=0.0)
    read = p.reader(["q[1]", "q[2]", "qd[1]", "qd[2]"])
    energies, kinetic = [], []
    for k in range(1000):
        x = np.array(read())
        energies.append(ref.energy(x[:2], x[2:]))
        kinetic.append(pin.computeKineticEnergy(ref.model, ref.data, x[:2], x[2:]))
        p.step(k * H, H)
    energies = np.array(energies)
    assert max(kinetic) > 0.01  # it swings
    assert np.max(np.abs(energies - energies[0])) <= 1e-6 * max(kinetic)
    p.terminate()


def test_brake_holds_against_gravity(janus, fmi):
    p = plant(janus, fmi, **{"InitialPos[2]": 0.5, "brake[2]": True, "enable[2]": False})
    q0 = p.get("q[2]")
    for k in range(200):
        p.set(**{"voltage[1]": 5.0})  # the pan moves, and shakes the tilt
        p.step(k * H, H)
    assert p.get("q[2]") == q0 and p.get("qd[2]") == 0.0
    assert abs(p.get("q[1]")) > 0.1
    p.set(**{"brake[2]": False})
    for k in range(200, 300):
        p.step(k * H, H)
    assert abs(p.get("q[2]") - q0) > 0.01  # released, gravity pulls it
    p.terminate()


def test_encoder_follows_the_motor_shaft(janus, fmi):
    robot = janus.robot
    p = plant(janus, fmi, **{"EncoderPolarity[2]": -1, "InitialPos[1]": 0.2})
    read = p.reader(["q[1]", "q[2]", "encoder[1]", "encoder[2]"])
    G = np.array(robot.drive("GearRatio"))
    cpr = np.array(robot.drive("CountsPerRev"))
    sign = np.array([1, -1])
    seen = set()
    for k in range(300):
        p.set(**{"voltage[1]": 8.0 * math.sin(k * H * 3), "voltage[2]": 6.0})
        p.step(k * H, H)
        q1, q2, e1, e2 = read()
        shaft = sign * G * (np.array([q1, q2]) - np.array([0.2, 0.0])) / (2 * math.pi) * cpr
        assert np.all(np.abs(np.array([e1, e2]) - shaft) <= 1.0)
        seen.add((e1, e2))
    assert len(seen) > 100
    p.terminate()


def test_index_fires_when_the_joint_passes_it_and_only_then(janus, fmi):
    p = plant(janus, fmi, **{"IndexPos[1]": 0.15})
    read = p.reader(["q[1]", "index[1]"])
    q_prev, fired, crossings = 0.0, 0, 0
    for k in range(600):
        p.set(**{"voltage[1]": 10.0 * math.sin(2 * math.pi * 0.5 * k * H)})
        p.step(k * H, H)
        q, index = read()
        crossed = (q_prev < 0.15) != (q < 0.15)
        assert index == crossed, f"sample {k}: q {q_prev} -> {q}"
        fired += index
        crossings += crossed
        q_prev = q
    assert fired >= 4
    p.terminate()


def test_disabled_power_stage_carries_no_current(janus, fmi):
    p = plant(janus, fmi)
    p.set(**{"voltage[1]": 12.0})
    p.step(0.0, H)
    assert abs(p.get("tau_motor[1]")) > 0
    p.set(**{"enable[1]": False})
    p.step(H, H)
    assert p.get("tau_motor[1]") == 0.0
    p.terminate()


def test_plant_rejects_bad_drive_data(janus, fmi):
    from cosim.core.component import ComponentError
    p = FMU(janus.path("Plant", fmi)).instantiate("plant", {"R[2]": -1.0})
    with pytest.raises(ComponentError, match=r"R\[2\] is out of range"):
        p.initialize(0.0, H)


def chain_urdf(path, n):
    """A planar chain of n links 0.1 m apart, each joint inside stops at +-1.5 rad, every link
    with an offset centre of mass and products of inertia."""
    inertial = ('<inertial><origin xyz="0.05 0.01 0.005"/><mass value="1"/><inertia ixx="0.004" ixy="0.0002" '
                'ixz="0" iyy="0.005" iyz="0.0001" izz="0.003"/></inertial>')
    links = "".join(f'<link name="l{k}">{inertial}</link>' for k in range(n))
    joints = "".join(f'<joint name="j{k}" type="revolute"><parent link="{"world" if k == 0 else f"l{k - 1}"}"/>'
                     f'<child link="l{k}"/><origin xyz="{0.1 if k else 0} 0 0"/><axis xyz="0 1 0"/>'
                     '<limit lower="-1.5" upper="1.5" effort="20" velocity="3"/></joint>' for k in range(n))
    path.write_text(f'<?xml version="1.0"?><robot name="chain{n}"><link name="world"/>{links}{joints}</robot>')
    return path


@pytest.fixture(scope="module")
def chain12(tmp_path_factory):
    from cosim.fmi import build
    from cosim.robot import urdf as robot
    tmp = tmp_path_factory.mktemp("chain12")
    r = robot.load(chain_urdf(tmp / "chain12.urdf", 12), generic=True)
    return r, build.build([build.Request("Plant", r.n, r.starts("Plant"))], tmp, (2,))[0]


def falling(chain, seconds, stiffer=1.0):
    """The chain falling from horizontal with its power stages off: the Plant's q after each
    step, and the reference's (every stop contact located as an event); stiffer scales the
    stops' springs and dampers in both."""
    r, path = chain
    n = r.n
    lim = r.limits
    stops = {f"Stop{k}[{j}]": stiffer * lim[f"Stop{k}"][j - 1] for k in ("Stiffness", "Damping") for j in range(1, n + 1)}
    p = FMU(path).instantiate("chain", {**{f"enable[{j}]": False for j in range(1, n + 1)},
                                        **(stops if stiffer != 1.0 else {})})
    p.initialize(0.0, H)
    get = p.reader([f"q[{j}]" for j in range(1, n + 1)])
    got = []
    for k in range(round(seconds / H)):
        p.step(k * H, H)
        got.append(get())
    p.terminate()
    times = np.arange(1, round(seconds / H) + 1) * H
    reference = FallingChain(PlantODE(r))
    reference.k, reference.c = stiffer * reference.k, stiffer * reference.c
    want, events = reference.solve(np.zeros(n), times)
    return np.array(got), want, events


def test_a_falling_chain_runs_through_its_stops(chain12):
    """A diverged Newton iteration (a NaN in the stage values) counted as converged once: the
    12-link chain stopped at its first contact (0.88 s) with q[1] NaN. Every iterate is now
    checked, NaN included, and the substep halved where Newton diverges."""
    got, want, events = falling(chain12, 1.5)
    assert events >= 5  # it fell into its stops
    assert np.all(np.isfinite(got))
    assert np.max(np.abs(got - want)) <= 5e-3


def test_the_solver_s_work_grows_linearly_with_the_joints(chain12):
    """The work of the Radau IIA steps, counted (not timed): the linear systems of a Newton
    iteration are of the state's size at most (Hairer's transformation of the 3 stages into a
    real and a complex system: no 9N x 9N LU), a Jacobian costs fewer than the 3N + 1
    forward-dynamics evaluations of finite differences over the whole state, and the
    factorizations are kept across steps while Newton converges. Without its stops (whose
    entries, located as events, take substeps of their own lengths)."""
    r, path = chain12
    n = r.n
    p = FMU(path).instantiate("work", {**{f"enable[{j}]": False for j in range(1, n + 1)},
                                       **{f"HasStops[{j}]": False for j in range(1, n + 1)}})
    p.initialize(0.0, H)
    steps = 150
    for k in range(steps):
        p.step(k * H, H)
    acc, jac, lu, size, its = p.get("solver_accelerations", "solver_jacobians", "solver_factorizations",
                                    "solver_newton_size", "solver_iterations")
    p.terminate()
    assert size <= 3 * n
    assert jac >= 1 and (acc - 3 * its - steps) / jac <= 2 * n + 1
    assert lu <= 2 * (jac + steps)  # not one per substep: 2 substeps per step


def swinging(chain, steps, *counters):
    """The chain's Plant without its stops swinging under sine voltages for steps steps of H:
    the counters' values at the end."""
    r, path = chain
    n = r.n
    p = FMU(path).instantiate("swinging", {f"HasStops[{j}]": False for j in range(1, n + 1)})
    p.initialize(0.0, H)
    for k in range(steps):
        p.set(**{f"voltage[{j}]": 5.0 * math.sin(math.pi * k * H + j) for j in range(1, n + 1)})
        p.step(k * H, H)
    values = p.get(*counters)
    p.terminate()
    return values


def test_a_jacobian_gone_stale_is_renewed(chain12):
    """A Jacobian kept across steps drifts from the dynamics as the robot moves (its gravity and
    Coriolis slopes go with the pose): the 12-link chain swinging under sine voltages took 4.2
    Newton iterations a substep on one Jacobian for 3 s (2-3 on a fresh one), talos_full_v2
    under its PIDs 6 to 8. The Jacobian is now renewed once the iterations beyond its first
    substep's count have cost about a Jacobian (2N + 1 forward-dynamics calls): counted here,
    not timed, at most 3.3 a substep, with a few Jacobians (not one a substep)."""
    steps = 300
    its, jac = swinging(chain12, steps, "solver_iterations", "solver_jacobians")
    assert its / (2 * steps) <= 3.3  # 2 substeps a step
    assert 2 <= jac <= steps / 3


def test_a_stop_contact_is_located_within_the_substep(chain12):
    """The stops' damper switches on where a joint enters its stop: integrated across on fixed
    substeps the error jumped from 1e-10 to 1e-3 rad at the first contact. Each entry is now
    an event of the integrator, located within the substep: the chain stays within 1e-6 rad of
    a reference that locates every contact exactly, through its first contacts."""
    got, want, events = falling(chain12, 1.0)
    assert events >= 4
    assert np.max(np.abs(got - want)) <= 1e-6


def test_a_stop_whose_damper_outruns_newton_is_entered(chain12):
    """A 48-link chain's Plant stopped at 4.19 s ("the solver did not converge") where its
    joint 2 entered a stop at 3 rad/s: the stop's damper, sized on the whole chain's inertia
    M_jj, acts on the joint's effective inertia 1 / (M^-1)_jj, 1100 times smaller there, a rate
    of 1e6 /s. A substep across the entry switches that damper on within it, where the
    Jacobian (at its start) knows nothing of it: Newton diverged at every substep length down
    to max_substep / 1024. The same rate here (stops 100 times stiffer: 1.3e6 /s at the first
    contact). Each substep now keeps the stops' branches of its start, a stop's entry found on
    the smooth path beyond and located as the event it is; the chain is followed through
    its entry, the damper's clamp, its exit and re-entry."""
    got, want, events = falling(chain12, 0.52, stiffer=100.0)
    assert events >= 4
    assert np.max(np.abs(got - want)) <= 1e-6


@pytest.fixture(scope="module")
def chain32(tmp_path_factory):
    from cosim.fmi import build
    from cosim.robot import urdf as robot
    tmp = tmp_path_factory.mktemp("chain32")
    r = robot.load(chain_urdf(tmp / "chain32.urdf", 32), generic=True)
    return r, build.build([build.Request("Plant", r.n, r.starts("Plant"))], tmp, (2,))[0]


def test_a_long_chain_is_solved_by_its_tree(chain32):
    """From 24 joints the stage systems of Newton are solved by the articulated-body recursion
    (O(N) a solve, where dense LU of the full Jacobian was O(N^2) a solve and O(N^3) a factor),
    their Jacobian the torques' slopes through the mass matrix, the gravity's and Coriolis'
    left to the iteration: the same collocation solution, so the 32-link chain falling into
    its stops stays within 1e-6 rad of the reference that locates every contact, and Newton
    takes about as many iterations as before (3 a substep)."""
    got, want, events = falling(chain32, 1.2)
    assert events >= 1
    assert np.max(np.abs(got - want)) <= 1e-6, (np.max(np.abs(got - want)), events)


def test_newton_converges_in_the_rms_of_its_change_as_radau5(chain32):
    """Newton's convergence test measures the change of the 3 x 3N stage values by its RMS,
    scaled per component as radau5's (Hairer & Wanner, Solving ODEs II, IV.8: ||.|| =
    sqrt(sum (dZ_i / sc_i)^2 / n)), not by its largest component: the max of 3 x 3N changes
    grows with N (on the 64-link chain a few joints at the tip set it, 8 times the 8-link
    chain's), so a long chain took a third iteration a substep that did not move its result
    beyond the tolerance. Counted here, not timed: the 32-link chain swinging under sine
    voltages takes 2.5 iterations a substep (2.8 with the largest)."""
    steps = 200
    its = swinging(chain32, steps, "solver_iterations")
    assert its / (2 * steps) <= 2.6, its / (2 * steps)  # 2 substeps a step
