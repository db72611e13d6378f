"""components/robot_dynamics.c (the plain-C ABA, RNEA and CRBA inside the Plant and RobotModel
FMUs) against pinocchio on random kinematic trees: branching, revolute and prismatic joints on
unaligned axes, rotated placements, armature, gravity in any direction, locked joints."""
import ctypes as C
import subprocess

import numpy as np
import pinocchio as pin
import pytest

from cosim.fmi.build import components_dir


@pytest.fixture(scope="module")
def rd(tmp_path_factory):
    so = tmp_path_factory.mktemp("rd") / "rd.so"
    subprocess.run(["cc", "-O2", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC", "-o", str(so),
                    str(components_dir() / "robot_dynamics.c"), f"-I{components_dir()}", "-lm"],
                   check=True)
    lib = C.CDLL(str(so))
    lib.rd_create.restype = C.c_void_p
    for f in ("rd_free", "rd_forward", "rd_inverse", "rd_forward_locked", "rd_forward_coupled"):
        getattr(lib, f).restype = None
    lib.rd_reduced_mass_inverse.restype = C.c_int
    lib.rd_stage_create.restype = C.c_void_p
    lib.rd_stage_factor.restype = C.c_int
    lib.rd_stage_factor.argtypes = [C.c_void_p] * 6
    lib.rd_stage_solve.restype = lib.rd_stage_free.restype = None
    lib.rd_stage_solve.argtypes = [C.c_void_p] * 4
    lib.rd_stage_factor_moving.restype = C.c_int
    lib.rd_stage_factor_moving.argtypes = [C.c_void_p] * 4 + [C.c_double] * 2 + [C.c_void_p] * 3
    lib.rd_stage_solve_mass.restype = None
    lib.rd_stage_solve_mass.argtypes = [C.c_void_p] * 6
    return lib


def _array(x, ctype=C.c_double):
    return (ctype * len(x))(*x)


def random_robot(rng, n, aligned=0.0, depth_first=False):
    """A random tree as the FMUs' parameters and the same tree as a pinocchio model; a share
    `aligned` of its joints as most URDFs have them: on a coordinate axis (either way, any
    length), placed without rotation (robot_dynamics.c turns those by plane rotations).
    depth_first: each joint hangs from the previous one or one of its ancestors (the order
    pinocchio's derivatives assume: computeRNEADerivatives is wrong on the others)."""
    parent = [int(rng.integers(-1, j)) if j else -1 for j in range(n)]
    if depth_first:
        for j in range(1, n):
            path = [j - 1]
            while path[-1] >= 0:
                path.append(parent[path[-1]])
            parent[j] = path[int(rng.integers(len(path)))]
    kind = [int(rng.random() < 0.3) for _ in range(n)]
    axis = rng.normal(size=3 * n)
    origin = rng.uniform(-1, 1, 6 * n)
    for j in np.flatnonzero(rng.random(n) < aligned) if aligned else ():
        axis[3 * j:3 * j + 3] = np.eye(3)[rng.integers(3)] * rng.choice([-2.0, -1.0, 1.0, 3.0])
        origin[6 * j + 3:6 * j + 6] = 0.0
    armature = rng.uniform(0, 0.5, n)
    gravity = rng.normal(size=3) * 5
    inertia = []
    model = pin.Model()
    for j in range(n):
        m, c = rng.uniform(0.1, 3), rng.uniform(-0.5, 0.5, 3)
        A = rng.normal(size=(3, 3))
        Ic = A @ A.T + 0.1 * np.eye(3)
        inertia += [m, *c, Ic[0, 0], Ic[0, 1], Ic[1, 1], Ic[0, 2], Ic[1, 2], Ic[2, 2]]
        ax = axis[3 * j:3 * j + 3] / np.linalg.norm(axis[3 * j:3 * j + 3])
        o = origin[6 * j:6 * j + 6]
        placement = pin.SE3(pin.rpy.rpyToMatrix(o[3], o[4], o[5]), o[:3])
        joint = pin.JointModelPrismaticUnaligned(ax) if kind[j] else pin.JointModelRevoluteUnaligned(ax)
        jid = model.addJoint(parent[j] + 1, joint, placement, f"j{j}")
        model.appendBodyToJoint(jid, pin.Inertia(m, c, Ic), pin.SE3.Identity())
    model.armature[:] = armature
    model.gravity.linear = gravity
    params = (parent, kind, axis, origin, inertia, armature, gravity)
    return model, params


def created(rd, rng, aligned=0.0, depth_first=False):
    """A random tree of 1 to 7 joints, in pinocchio and in robot_dynamics.c: (n, pinocchio's
    model and data, rd's handle)."""
    n = int(rng.integers(1, 8))
    model, (parent, kind, axis, origin, inertia, armature, gravity) = random_robot(rng, n, aligned, depth_first)
    error = C.create_string_buffer(256)
    handle = C.c_void_p(rd.rd_create(n, _array(parent, C.c_int), _array(kind, C.c_int),
                                     _array(axis), _array(origin), _array(inertia),
                                     _array(armature), _array(gravity), error, 256))
    assert handle.value, error.value
    return n, model, model.createData(), handle


def test_matches_pinocchio_on_random_trees(rd):
    assert_matches_pinocchio(rd, np.random.default_rng(1), 60)


def test_matches_pinocchio_on_aligned_joints(rd):
    """Joints on coordinate axes placed without rotation, mixed with unaligned ones: the
    plane rotations of ABA's and CRBA's inertias and of the transforms."""
    assert_matches_pinocchio(rd, np.random.default_rng(2), 60, aligned=0.7)


def assert_matches_pinocchio(rd, rng, trees, aligned=0.0):
    """rd_inverse, rd_forward and rd_forward_locked against pinocchio's rnea, aba and a solve
    by its mass matrix, on random trees."""
    for _ in range(trees):
        n, model, data, handle = created(rd, rng, aligned)
        out = (C.c_double * n)()
        for _ in range(4):
            q, qd, qdd, tau = (rng.uniform(-2, 2, n) for _ in range(4))
            rd.rd_inverse(handle, _array(q), _array(qd), _array(qdd), out)
            expected = pin.rnea(model, data, q, qd, qdd)
            assert np.linalg.norm(np.array(out) - expected) <= 1e-12 * np.linalg.norm(expected)
            rd.rd_forward(handle, _array(q), _array(qd), _array(tau), out)
            expected = pin.aba(model, data, q, qd, tau)
            assert np.linalg.norm(np.array(out) - expected) <= 1e-12 * np.linalg.norm(expected)
            # locked joints: the free joints' reduced mass matrix, M by columns of RNEA
            # (pinocchio's crba assumes depth-first joint order, which random trees lack)
            locked = (rng.random(n) < 0.4).astype(int)
            v = qd * (1 - locked)
            rd.rd_forward_locked(handle, _array(q), _array(v), _array(tau), _array(list(locked), C.c_int), out)
            bias = pin.rnea(model, data, q, v, np.zeros(n))
            M = np.column_stack([pin.rnea(model, data, q, np.zeros(n), e) - pin.rnea(model, data, q, np.zeros(n), np.zeros(n))
                                 for e in np.eye(n)])
            free = np.flatnonzero(locked == 0)
            expected = np.zeros(n)
            expected[free] = np.linalg.solve(M[np.ix_(free, free)], (tau - bias)[free])
            assert np.linalg.norm(np.array(out) - expected) <= 1e-11 * max(1.0, np.linalg.norm(expected))
        rd.rd_free(handle)


def test_reduced_mass_inverse_matches_pinocchio(rd):
    """(T' M T)^-1, the accelerations' derivative by the torques that the Plant's Newton
    matrix takes, against the inverse of pinocchio's mass matrix (M by columns of RNEA), for
    the identity, the free joints' columns (locked joints) and a mimic-like coupling."""
    rng = np.random.default_rng(11)
    for _ in range(30):
        n, model, data, handle = created(rd, rng)
        q = rng.uniform(-2, 2, n)
        M = np.column_stack([pin.rnea(model, data, q, np.zeros(n), e) - pin.rnea(model, data, q, np.zeros(n), np.zeros(n))
                             for e in np.eye(n)])
        free = np.flatnonzero(rng.random(n) < 0.7)
        follow = np.eye(n)  # a coupling with a nonunit multiplier
        if n > 1:
            follow[:, 1] *= -0.5  # body 1 at half speed, the other way
        for T in (np.eye(n), np.eye(n)[:, free], follow):
            m = T.shape[1]
            if m == 0:
                continue
            out = (C.c_double * (m * m))()
            assert rd.rd_reduced_mass_inverse(handle, _array(q), _array(list(T.ravel())), m, out) == 1
            expected = np.linalg.inv(T.T @ M @ T)
            assert np.linalg.norm(np.array(out).reshape(m, m) - expected) <= 1e-11 * np.linalg.norm(expected)
        rd.rd_free(handle)


def mimic_coupling(rng, parent, stray=False):
    """T (n x m) of a gripper's kind: a random body's children (some of them) and all below them
    follow one coordinate at random multipliers (some 0: welded to the group), the other joints
    one each (some locked: welded). stray: the last joint, if it hangs elsewhere, follows the
    group too (not a group the articulated recursion takes). The group's joints."""
    n = len(parent)
    children = lambda i: [j for j in range(n) if parent[j] == i]  # noqa: E731
    attach = int(rng.integers(-1, n))
    roots = [j for j in children(attach) if rng.random() < 0.7] or children(attach)[:1]
    group, todo = set(), list(roots)
    while todo:
        j = todo.pop()
        group.add(j)
        todo += children(j)
    stray = stray and bool(group) and n - 1 not in group and parent[n - 1] not in group
    columns, follow = [], np.zeros(n)
    for j in range(n):
        if j in group or (stray and j == n - 1):
            follow[j] = rng.choice([0.0, -1.0, 1.0, rng.uniform(-2, 2)], p=[0.15, 0.25, 0.2, 0.4])
        elif rng.random() < 0.8:
            columns.append(np.eye(n)[:, j])
    if group:
        follow[min(group)] = follow[min(group)] or 1.0  # a coordinate's own joint moves
        follow[n - 1] = follow[n - 1] or (0.5 if stray else 0.0)
        columns.append(follow)
    return np.column_stack(columns) if columns else np.zeros((n, 0)), sorted(group), stray


def test_coupled_groups_match_pinocchio(rd):
    """rd_forward_coupled by the articulated-body recursion with a group of mimic-coupled bodies
    as one joint (and welded ones), against (T' M T)^-1 T' (tau - b) from pinocchio's rnea; a
    coupling that is not of groups (a body that follows the group hangs elsewhere) by the
    reduced mass."""
    rng = np.random.default_rng(23)
    strays = 0
    for trial in range(80):
        n = int(rng.integers(2, 13))
        model, (parent, *_rest) = random_robot(rng, n, aligned=0.5)
        args = [_array(parent, C.c_int)] + [_array(a, C.c_int if k == 0 else C.c_double) for k, a in enumerate(_rest)]
        error = C.create_string_buffer(256)
        handle = C.c_void_p(rd.rd_create(n, *args, error, 256))
        assert handle.value, error.value
        data = model.createData()
        T, group, stray = mimic_coupling(rng, parent, stray=trial % 2 == 1)
        strays += stray
        m = T.shape[1]
        if m == 0:
            rd.rd_free(handle)
            continue
        q, qd, tau = rng.uniform(-2, 2, n), T @ rng.uniform(-2, 2, m), rng.uniform(-2, 2, n)
        zero = np.zeros(n)
        M = np.column_stack([pin.rnea(model, data, q, zero, e) - pin.rnea(model, data, q, zero, zero) for e in np.eye(n)])
        expected = np.linalg.solve(T.T @ M @ T, T.T @ (tau - pin.rnea(model, data, q, qd, zero)))
        out = (C.c_double * m)()
        rd.rd_forward_coupled(handle, _array(q), _array(qd), _array(tau), _array(list(T.ravel())), m, out)
        assert np.linalg.norm(np.array(out) - expected) <= 1e-10 * max(1.0, np.linalg.norm(expected)), trial
        # another coupling in between (the locked joints'): what is kept of the groups follows T
        inverse, locked = (C.c_double * (n * n))(), np.ones(n, dtype=int)
        rd.rd_reduced_mass_inverse(handle, _array(q), _array(list(np.eye(n).ravel())), n, inverse)
        rd.rd_forward_locked(handle, _array(q), _array(zero), _array(tau), _array(list(locked), C.c_int), (C.c_double * n)())
        again = (C.c_double * m)()
        rd.rd_forward_coupled(handle, _array(q), _array(qd), _array(tau), _array(list(T.ravel())), m, again)
        assert list(again) == list(out)
        rd.rd_free(handle)
    assert strays >= 5


@pytest.mark.parametrize("real", [False, True])
def test_stage_systems_match_pinocchio(rd, real):
    """The Plant's Newton stage system P = M + diag(a) solved by the articulated recursion over
    the free joints (locked joints welded), against numpy's solve with M from pinocchio's rnea,
    complex a and x (and real ones)."""
    rng = np.random.default_rng(5 + real)
    for _ in range(40):
        n, model, data, handle = created(rd, rng)
        q, zero = rng.uniform(-2, 2, n), np.zeros(n)
        M = np.column_stack([pin.rnea(model, data, q, zero, e) - pin.rnea(model, data, q, zero, zero) for e in np.eye(n)])
        a = rng.uniform(0, 1, n) + (0 if real else 1j * rng.uniform(-1, 1, n))
        x = rng.normal(size=n) + (0 if real else 1j * rng.normal(size=n))
        locked = (rng.random(n) < 0.3).astype(int)
        free = np.flatnonzero(locked == 0)
        stage = C.c_void_p(rd.rd_stage_create(n))
        assert rd.rd_stage_factor(handle, stage, _array(q), _array(np.real(a)), None if real else _array(np.imag(a)),
                                  _array(list(locked), C.c_int)) == 1
        xr, xi = _array(np.real(x)), _array(np.imag(x))
        rd.rd_stage_solve(handle, stage, xr, None if real else xi)
        expected = np.zeros(n, dtype=complex)
        expected[free] = np.linalg.solve((M + np.diag(a))[np.ix_(free, free)], x[free])
        got = np.array(xr) + (0 if real else 1j * np.array(xi))
        assert np.linalg.norm(got - expected) <= 1e-11 * np.linalg.norm(expected)
        rd.rd_stage_free(stage)
        rd.rd_free(handle)


def _moving_stage_solve(rd, handle, n, q, qd, sigma, a, locked, x, r):
    """x := P^-1 (x + M r) by rd_stage_factor_moving and rd_stage_solve_mass; real if sigma,
    a, x and r are."""
    real = not any(np.iscomplexobj(z) for z in (sigma, a, x, r))
    stage = C.c_void_p(rd.rd_stage_create(n))
    try:
        assert rd.rd_stage_factor_moving(handle, stage, _array(q), _array(qd), float(np.real(sigma)),
                                         float(np.imag(sigma)), _array(np.real(a)),
                                         None if real else _array(np.imag(a)), _array(list(locked), C.c_int)) == 1
        xr, xi = _array(np.real(x)), _array(np.imag(x))
        rd.rd_stage_solve_mass(handle, stage, xr, None if real else xi, _array(np.real(r)),
                               None if real else _array(np.imag(r)))
        return np.array(xr) + (0 if real else 1j * np.array(xi))
    finally:
        rd.rd_stage_free(stage)


@pytest.mark.parametrize("real", [False, True])
def test_moving_stage_systems_match_pinocchio(rd, real):
    """The stage system with the velocity slope, P = M + dID/dqd / sigma + diag(a) (the
    Newton matrix sigma M + dID/dqd - D over sigma), solved for P x = b + M r by the
    articulated recursion, against numpy's solve with M from pinocchio's rnea and dID/dqd from
    its computeRNEADerivatives, locked joints held (qd = 0) and left out. The recursion puts
    the body's velocity change for its acceleration change over sigma, so its error is second
    order in |v| / |sigma|: at most 4 (|v| / |sigma|)^2 relative (|v| the sum of |qd|), a
    quarter of it at twice sigma, a twentieth of the first-order error of leaving it out; at
    qd = 0 it is exact."""
    rng = np.random.default_rng(21 + real)
    first, second = [], []  # the errors without the slope and with it, each tree
    for _ in range(40):
        n, model, data, handle = created(rd, rng, depth_first=True)
        q, zero = rng.uniform(-2, 2, n), np.zeros(n)
        locked = (rng.random(n) < 0.3).astype(int)
        locked[rng.integers(n)] = 0  # one free joint at least
        free = np.flatnonzero(locked == 0)
        qd = rng.uniform(-2, 2, n) * (1 - locked)
        M = np.column_stack([pin.rnea(model, data, q, zero, e) - pin.rnea(model, data, q, zero, zero) for e in np.eye(n)])
        pin.computeRNEADerivatives(model, data, q, qd, zero)
        slope = data.dtau_dv.copy()
        a = rng.uniform(0, 1, n) + (0 if real else 1j * rng.uniform(-1, 1, n))
        x, r = (rng.normal(size=n) + (0 if real else 1j * rng.normal(size=n)) for _ in range(2))
        r[locked == 1] = 0  # M r over the free joints: the locked ones' r is left out
        speed = 1.0 + np.abs(qd).sum()
        sigma = 50 * speed * (1.0 if real else np.exp(1j * rng.uniform(-1.2, 1.2)))
        errors = []
        for s, v in ((sigma, qd), (2 * sigma, qd), (sigma, zero)):
            P = M + slope * (v.any() / s) + np.diag(a)
            expected = np.zeros(n, dtype=complex)
            expected[free] = np.linalg.solve(P[np.ix_(free, free)], (x + M @ r)[free])
            got = _moving_stage_solve(rd, handle, n, q, v, s, a, locked, x, r)
            errors.append(np.linalg.norm(got - expected) / np.linalg.norm(expected))
        rest = np.zeros(n, dtype=complex)  # the slope left out: first order
        P = M + slope / sigma + np.diag(a)
        rest[free] = np.linalg.solve(P[np.ix_(free, free)], (x + M @ r)[free])
        at_rest = _moving_stage_solve(rd, handle, n, q, zero, sigma, a, locked, x, r)
        first_order = np.linalg.norm(at_rest - rest) / np.linalg.norm(rest)
        assert errors[0] <= 4 * (speed / abs(sigma)) ** 2
        assert errors[1] <= 0.3 * errors[0] + 1e-13
        assert errors[2] <= 1e-11
        second.append(errors[0])
        first.append(first_order)
        rd.rd_free(handle)
    assert sum(second) <= 0.05 * sum(first)


@pytest.mark.parametrize("change, message", [
    (lambda p: p[0].__setitem__(1, 1), b"parent"),
    (lambda p: p[1].__setitem__(0, 7), b"joint type"),
    (lambda p: p[2].__setitem__(slice(0, 3), [0, 0, 0]), b"axis"),
    (lambda p: p[4].__setitem__(0, -1.0), b"negative mass"),
])
def test_refuses_invalid_descriptions(rd, change, message):
    _, params = random_robot(np.random.default_rng(5), 2)
    params = [list(p) for p in params]
    change(params)
    parent, kind, axis, origin, inertia, armature, gravity = params
    error = C.create_string_buffer(256)
    assert not rd.rd_create(2, _array(parent, C.c_int), _array(kind, C.c_int), _array(axis),
                            _array(origin), _array(inertia), _array(armature), _array(gravity), error, 256)
    assert message in error.value


def test_axes_of_every_joint_kind_from_the_urdf(tmp_path):
    """A continuous joint on an unaligned axis (a wheel's 0 -1 0) crashed the build once;
    the axis now comes from the joint's motion subspace, for every kind."""
    from cosim.robot import urdf as robot
    joints = [("continuous", "0 -1 0", [0.0, -1.0, 0.0]), ("revolute", "0 0 2", [0.0, 0.0, 1.0]),
              ("prismatic", "1 1 0", [2 ** -0.5, 2 ** -0.5, 0.0]), ("continuous", "0 0 1", [0.0, 0.0, 1.0])]
    links = "".join(f'<link name="l{k}"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" '
                    f'iyy="0.01" iyz="0" izz="0.01"/></inertial></link>' for k in range(len(joints)))
    chain = "".join(f'<joint name="j{k}" type="{kind}"><parent link="{"base" if k == 0 else f"l{k - 1}"}"/>'
                    f'<child link="l{k}"/><origin xyz="0 0 0.1"/><axis xyz="{axis}"/>'
                    f'<limit lower="-1" upper="1" effort="5" velocity="5"/></joint>'
                    for k, (kind, axis, _) in enumerate(joints))
    urdf = tmp_path / "kinds.urdf"
    urdf.write_text(f'<?xml version="1.0"?><robot name="kinds"><link name="base"/>{links}{chain}</robot>')
    (tmp_path / "kinds.motors.toml").write_text("".join(f"[j{k}]\nR = 1.0\nL = 1e-3\nKt = 0.05\nKb = 0.05\n"
                                                        for k in range(len(joints))))
    r = robot.load(urdf)
    assert r.rigid_body["joint_type"] == [0, 0, 1, 0]
    assert np.allclose(r.rigid_body["axis"], np.concatenate([a for _, _, a in joints]))


def test_a_singular_inertia_is_refused_at_build(tmp_path):
    from cosim.robot import urdf as robot
    urdf = tmp_path / "massless.urdf"
    urdf.write_text('<?xml version="1.0"?><robot name="m"><link name="base"/>'
                    '<joint name="a" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>'
                    '<limit lower="-1" upper="1" effort="5" velocity="5"/></joint><link name="l1"/>'
                    '<joint name="b" type="revolute"><parent link="l1"/><child link="l2"/><axis xyz="0 0 1"/>'
                    '<origin xyz="0.3 0 0"/><limit lower="-1" upper="1" effort="5" velocity="5"/></joint>'
                    '<link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" '
                    'iyz="0" izz="0.01"/></inertial></link></robot>')
    drives = "[a]\nR = 1.0\nL = 1e-3\nKt = 0.05\nKb = 0.05\nJm = {jm}\n[b]\nR = 1.0\nL = 1e-3\nKt = 0.05\nKb = 0.05\nJm = {jm}\n"
    (tmp_path / "massless.motors.toml").write_text(drives.format(jm=0.0))
    # joint a carries link l2 at 0.3 m: not singular; a massless tip would be
    r = robot.load(urdf)
    assert r.n == 2
    urdf.write_text(urdf.read_text().replace('<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" '
                                             'iyy="0.01" iyz="0" izz="0.01"/></inertial>', ""))
    with pytest.raises(robot.RobotError, match="singular at a, b: nothing with mass"):
        robot.load(urdf)
    (tmp_path / "massless.motors.toml").write_text(drives.format(jm=1e-6))
    assert robot.load(urdf).n == 2  # rotors behind both joints: regular
