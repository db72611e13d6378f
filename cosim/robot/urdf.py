"""A robot for the Plant, RobotModel and ControllerPIDFF FMUs: the URDF's rigid bodies as
pinocchio reads them (fixed links merged into their parents), its joints' limits and
dynamics, plus the drive data of each actuated joint from a TOML file
(examples/janus/janus.motors.toml documents the keys).

What the URDF says beyond the bodies:
- `<limit lower upper>` of a revolute or prismatic joint: end stops in the Plant, a stiff
  spring-damper acting only inside the stop (`StopStiffness` = M_jj w^2, `StopDamping` =
  2 M_jj w, w = 2 pi 50 rad/s: a critically damped 50 Hz contact on the joint's own inertia M_jj
  at the neutral pose, rotor included);
- `<limit effort>`: the motor torque at the joint saturates there (`EffortLimit`);
- `<dynamics damping friction>`: the default of the drive's viscous (Fv) and Coulomb (Fc)
  friction, joint side;
- the base: the root link is fixed to the world, as pinocchio and ROS read a URDF, unless a
  `floating` or `planar` joint frees it (legged robots, humanoids, mobile bases): that is refused
  unless `fixed_base` (`--fixed-base`) welds such joints to their parents; `Robot.base` says
  what was decided;
- `<mimic joint multiplier offset>`: the joint follows its leader (q = multiplier q_leader +
  offset), is not actuated and needs no drive. Every URDF joint is a body of the FMUs' model
  (NB of them); the N actuated joints are the FMUs' joints.

Without a drive file, every joint gets a generic DC drive sized from its effort and velocity
limits (`generic_drive`, the rule is in its docstring); `cosim drives URDF -o FILE` writes that
table to edit."""
from __future__ import annotations

import contextlib
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: per-joint drive data and their defaults where a robot's file leaves one out (Fv and Fc:
#: the URDF's <dynamics damping friction>, else 0)
DRIVE_KEYS = {"R": None, "L": None, "Kt": None, "Kb": None, "Jm": 0.0, "GearRatio": 1.0,
              "Fv": 0.0, "Fc": 0.0, "V_max": 24.0, "CountsPerRev": 2000, "IndexPos": 0.0}
MAX_JOINTS = 64
MAX_DEPTH = 1000   # links from the root: pinocchio's URDF parser recurses once per link
#: the end stops' contact: a critically damped spring at this angular frequency (rad/s)
STOP_OMEGA = 2 * math.pi * 50
#: what generic_drive assumes where the URDF gives no <limit effort velocity>
DEFAULT_EFFORT = {0: 10.0, 1: 100.0}      # N.m (revolute), N (prismatic)
DEFAULT_VELOCITY = {0: 2.0, 1: 0.5}       # rad/s, m/s


class RobotError(ValueError):
    """The URDF or the drive data cannot be used."""


@dataclass
class UrdfJoint:
    """What the URDF says about one joint beyond the bodies pinocchio reads."""
    name: str
    type: str
    lower: float | None = None
    upper: float | None = None
    effort: float | None = None
    velocity: float | None = None
    damping: float = 0.0
    friction: float = 0.0
    mimic: tuple | None = None   # (leader, multiplier, offset)


@dataclass
class Robot:
    name: str
    joint_names: list[str]
    rigid_body: dict          # _robot.toml's parameters: parent, joint_type, axis, ...
    drives: list[dict]        # DRIVE_KEYS per joint
    friction_velocity: float
    urdf: Path
    limits: dict              # the Plant's HasStops, PosMin, PosMax, Stop*, EffortLimit
    note: str | None = None   # what was assumed (generic drives), said once by the commands
    base: str = ""            # how the base was decided, said once by the commands
    welded: tuple = ()        # floating or planar joints welded to their parents (--fixed-base)

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def drive(self, key: str) -> list:
        return [d[key] for d in self.drives]

    def starts(self, block: str) -> dict:
        """Start values of block's parameters for this robot."""
        if block == "Plant":
            return {**self.rigid_body, **{k: self.drive(k) for k in DRIVE_KEYS},
                    "FrictionVelocity": self.friction_velocity, **self.limits}
        if block == "RobotModel":
            return {**self.rigid_body, "armature": [d["Jm"] * d["GearRatio"] ** 2 for d in self.drives]}
        if block in ("ControllerPIDFF", "ControllerModel"):
            return {**{k: self.drive(k) for k in ("R", "Kt", "Kb", "GearRatio", "Fv", "Fc")},
                    "FrictionVelocity": self.friction_velocity}
        return {}

    @property
    def kinds(self) -> list[int]:
        """Each actuated joint's kind: 0 revolute (or continuous), 1 prismatic."""
        return [self.rigid_body["joint_type"][b] for b in self.bodies]

    @property
    def bodies(self) -> list[int]:
        """The body (0-based) of each actuated joint: every URDF joint is a body, a mimic joint's
        follows its leader."""
        return [i for i, lead in enumerate(self.rigid_body["mimic_leader"]) if lead == 0]

    def coupling(self):
        """(T, offset): the bodies' positions q_bodies = T q + offset of the actuated joints' q
        (T is NB x N; the identity without mimic joints)."""
        import numpy as np
        leader = self.rigid_body["mimic_leader"]
        column = {b: k for k, b in enumerate(self.bodies)}
        T = np.zeros((len(leader), self.n))
        for i, lead in enumerate(leader):
            if lead == 0:
                T[i, column[i]] = 1.0
            else:
                T[i, column[lead - 1]] = self.rigid_body["mimic_multiplier"][i]
        return T, np.array(self.rigid_body["mimic_offset"], dtype=float)

    def pinocchio_model(self, with_armature: bool = True):
        """The robot as a pinocchio model of its bodies, mimic joints as joints of their own, the
        rotor inertias on the actuated joints (the FMUs' model; the tests' reference)."""
        model = _pinocchio_model(self.urdf, self.welded)
        if with_armature:
            model.armature[:] = 0.0
            for b, d in zip(self.bodies, self.drives):
                model.armature[b] = d["Jm"] * d["GearRatio"] ** 2
        return model

    def joint_inertia(self, q=None):
        """The joint-space inertia of the actuated joints (T' M T, rotors included) at the
        bodies' configuration q (default: the actuated joints at 0)."""
        import pinocchio as pin
        model = self.pinocchio_model()
        T, offset = self.coupling()
        if q is None:
            q = T @ ([0.0] * self.n) + offset
        M = pin.crba(model, model.createData(), _configuration(model, q))
        M = np.triu(M) + np.triu(M, 1).T
        return T.T @ M @ T


    def torque(self, q, qd, qdd) -> "np.ndarray":
        """The actuated joints' torques (N.m, or N) of a motion, rotors included and friction
        left out: T' rnea(T q + offset, T qd, T qdd), the mimic joints' share included (what the
        RobotModel computes); rows of q, qd, qdd give one row each."""
        import pinocchio as pin
        model = self.pinocchio_model()
        data = model.createData()
        T, offset = self.coupling()
        rows = [T.T @ pin.rnea(model, data, _configuration(model, T @ a + offset), T @ b, T @ c)
                for a, b, c in zip(*(np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd)))]
        return np.array(rows) if np.ndim(q) == 2 else rows[0]

def _axis(model, j: int, prismatic: bool) -> list[float]:
    """The joint's axis in its frame, from its motion subspace (any revolute, continuous or
    prismatic joint, aligned or not: pinocchio's unaligned joint models expose no axis)."""
    import numpy as np
    import pinocchio as pin
    joint = model.joints[j]
    data = joint.createData()
    joint.calc(data, pin.neutral(model))
    S = np.array(data.S).ravel()  # (linear; angular)
    return [float(x) for x in (S[:3] if prismatic else S[3:])]


@contextlib.contextmanager
def _stderr_captured():
    """The process's file descriptor 2 (C++ libraries write there) into a buffer; yields a
    function that returns the captured lines after the block."""
    import sys
    import tempfile
    sys.stderr.flush()
    saved = os.dup(2)
    captured = []
    with tempfile.TemporaryFile(mode="w+b") as buffer:
        os.dup2(buffer.fileno(), 2)
        try:
            yield lambda: captured
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            buffer.seek(0)
            captured.extend(buffer.read().decode(errors="replace").splitlines())


def read_urdf(urdf: Path) -> tuple[str, dict[str, UrdfJoint], set[str]]:
    """The root link, the joints (name -> UrdfJoint) and the links with an <inertial>."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as e:
        raise RobotError(f"{urdf}: not a readable URDF ({e})") from None
    _check_format(urdf, root)

    def number(element, key, default=None):
        text = element.get(key) if element is not None else None
        try:
            return float(text) if text is not None else default
        except ValueError:
            raise RobotError(f"{urdf}: {element.tag} {key}={text!r} is not a number") from None
    joints, children = {}, set()
    for j in root.findall("joint"):
        name = j.get("name", "")
        limit, dynamics, mimic = j.find("limit"), j.find("dynamics"), j.find("mimic")
        joints[name] = UrdfJoint(name, j.get("type", ""), number(limit, "lower"), number(limit, "upper"),
                                 number(limit, "effort"), number(limit, "velocity"),
                                 number(dynamics, "damping", 0.0), number(dynamics, "friction", 0.0),
                                 (mimic.get("joint"), number(mimic, "multiplier", 1.0), number(mimic, "offset", 0.0))
                                 if mimic is not None else None)
        child = j.find("child")
        if child is not None:
            children.add(child.get("link"))
    links = [link.get("name") for link in root.findall("link")]
    roots = [name for name in links if name not in children]
    if not links:
        raise RobotError(f"{urdf}: an empty <robot>: no links, nothing to simulate (did xacro expand the "
                         "right file?)")
    if not roots:
        raise RobotError(f"{urdf}: every link is some joint's child ({', '.join(links[:5])}): a URDF is one "
                         "tree, its root no joint's child")
    if len(roots) != 1:
        raise RobotError(f"{urdf}: {len(roots)} root links ({', '.join(roots[:5])}): a URDF is one tree")
    massive = {link.get("name") for link in root.findall("link") if link.find("inertial") is not None}
    check_physical(urdf, root, roots[0])
    return roots[0], joints, massive


def check_physical(urdf: Path, root, base: str) -> None:
    """Refuse, before pinocchio reads it, a URDF that cannot be a rigid-body tree: a chain
    deeper than MAX_DEPTH links (pinocchio's recursive parser overflows the stack near 4000), a
    mass that is not a finite number of 0 or more, an inertia that is not finite, positive
    semi-definite and within the triangle inequality of its principal moments (I1 + I2 >= I3),
    a joint axis that is no direction. (urdfdom takes a NaN mass and makes the link massless.)
    The root and the links fixed to it stand still with the world and enter no dynamics: their
    numbers must be finite, but an inertia no rigid body has is no reason to refuse the robot
    (anymal's and b1's base)."""
    depth = _depth(root, base)
    if depth > MAX_DEPTH:
        raise RobotError(f"{urdf}: the tree is {depth} links deep, more than the {MAX_DEPTH} that "
                         "cosim build takes (pinocchio's URDF parser would overflow its stack)")
    still = _still(root, base)
    for link in root.findall("link"):
        if link.find("inertial") is not None:
            _check_inertial(urdf, link, moves=link.get("name") not in still)
    for j in root.findall("joint"):
        axis = j.find("axis")
        if axis is None or j.get("type") in ("fixed", "floating"):
            continue
        try:
            xyz = [float(x) for x in axis.get("xyz", "1 0 0").split()]
        except ValueError:
            xyz = []
        if len(xyz) != 3 or not all(math.isfinite(x) for x in xyz) or not any(xyz):
            raise RobotError(f"{urdf}: joint {j.get('name')!r}: axis ({', '.join(axis.get('xyz', '').split())}) "
                             "is not a direction")


def _depth(root, base: str) -> int:
    """The links on the longest path from the base (at most one more than there are links)."""
    children: dict[str, list] = {}
    for j in root.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        if parent is not None and child is not None:
            children.setdefault(parent.get("link"), []).append(child.get("link"))
    depth, level, links = 0, [base], len(root.findall("link"))
    while level and depth <= links:
        depth += 1
        level = [c for link in level for c in children.get(link, ())]
    return depth


def _still(root, base: str) -> set[str]:
    """The base link and the links fixed to it through fixed joints only."""
    still, level = {base}, [base]
    while level:
        level = [j.find("child").get("link") for j in root.findall("joint")
                 if j.get("type") == "fixed" and j.find("parent") is not None and j.find("child") is not None
                 and j.find("parent").get("link") in level and j.find("child").get("link") not in still]
        still.update(level)
    return still


#: m2: a principal moment's bound is checked to this times the mass: the inertia of a body of
#: that mass 3 micrometres across, below any real link's; what lies within is rounding, not physics
INERTIA_NOISE = 1e-12


def _check_inertial(urdf: Path, link, moves: bool = True) -> None:
    import numpy as np
    what, inertial = f"link {link.get('name')!r}", link.find("inertial")

    def number(element, key):
        try:
            return float(element.get(key, "0")) if element is not None else 0.0
        except ValueError:
            raise RobotError(f"{urdf}: {what}: {key}={element.get(key)!r} is not a number") from None
    mass = number(inertial.find("mass"), "value")
    if not (math.isfinite(mass) and mass >= 0):  # 0: a frame (ur5's ee_link), as pinocchio takes it
        raise RobotError(f"{urdf}: {what}: mass {mass:g} kg is not a finite number of 0 or more")
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    i = {k: number(inertial.find("inertia"), k) for k in keys}
    bad = next((k for k in keys if not math.isfinite(i[k])), None)
    if bad:
        raise RobotError(f"{urdf}: {what}: inertia {bad} = {i[bad]:g} is not a finite number")
    if not moves:
        return
    moments = np.linalg.eigvalsh([[i["ixx"], i["ixy"], i["ixz"]], [i["ixy"], i["iyy"], i["iyz"]],
                                  [i["ixz"], i["iyz"], i["izz"]]])
    said = ", ".join(f"{m:.6g}" for m in moments)
    # relative to the largest moment, and at least INERTIA_NOISE times the mass: a point mass's
    # zeros with a CAD export's rounding in them (icub's legs, 1e-20 kg.m2) are no negative inertia
    tol = max(1e-9 * float(np.max(np.abs(moments))), INERTIA_NOISE * mass, 1e-300)
    if moments[0] < -tol:
        raise RobotError(f"{urdf}: {what}: its inertia is not positive semi-definite (principal "
                         f"moments {said})")
    if moments[0] + moments[1] < moments[2] - tol:
        raise RobotError(f"{urdf}: {what}: its inertia's principal moments {said} break the triangle "
                         "inequality (I1 + I2 >= I3): no rigid body has them")


XACRO = "{http://www.ros.org/wiki/xacro}"


def _check_format(urdf: Path, root) -> None:
    """Name what a file is when it is no URDF (xacro, SDF, MJCF) and what to do."""
    stem = urdf.stem.removesuffix(".urdf") + ("" if urdf.suffix == ".xacro" else ".expanded")
    expand = f"{urdf}: a xacro file, not a URDF: expand it first (xacro {urdf.name} > {stem}.urdf)"
    if urdf.suffix == ".xacro" or any(e.tag.startswith(XACRO) for e in root.iter()):
        raise RobotError(expand)
    other = {"sdf": "an SDF file", "mujoco": "a MuJoCo MJCF file"}
    if root.tag in other:
        kind = "SDF" if root.tag == "sdf" else "MJCF"
        raise RobotError(f"{urdf}: {other[root.tag]}, not a URDF: {kind} is not read; give the robot as a URDF")
    if root.tag != "robot":
        raise RobotError(f"{urdf}: its root element is <{root.tag}>, not a URDF's <robot>")


def generic_drive(kind: int, effort: float | None, velocity: float | None) -> dict:
    """A DC drive for a joint with this effort limit (N.m or N) and velocity limit (rad/s or
    m/s), by a fixed rule:
    - V_max = 48 V; GearRatio 100 (revolute), or 2 pi / 0.01 m (prismatic: a 10 mm lead screw);
    - Kt = Kb = V_max / (1.5 velocity GearRatio): the no-load speed at V_max is 1.5 times the
      velocity limit;
    - R = GearRatio Kt V_max / (3 effort): the stall torque at V_max is 3 times the effort limit
      (which then saturates it);
    - L = R x 0.5 ms (the electrical time constant); Jm = 0.01 s Kt Kb / R (a 10 ms mechanical
      time constant of the bare motor); CountsPerRev 4096.
    Without limits: DEFAULT_EFFORT and DEFAULT_VELOCITY."""
    effort = effort if effort and effort > 0 else DEFAULT_EFFORT[kind]
    velocity = velocity if velocity and velocity > 0 else DEFAULT_VELOCITY[kind]
    v_max, gear = 48.0, (100.0 if kind == 0 else 2 * math.pi / 0.01)
    kt = v_max / (1.5 * velocity * gear)
    r = gear * kt * v_max / (3 * effort)
    return {"R": r, "L": r * 5e-4, "Kt": kt, "Kb": kt, "Jm": 0.01 * kt * kt / r, "GearRatio": gear,
            "Fv": 0.0, "Fc": 0.0, "V_max": v_max, "CountsPerRev": 4096, "IndexPos": 0.0}


def toml_key(name: str) -> str:
    """A joint's name as a TOML key: bare where TOML allows it, else quoted (a bare joint_0.0
    is the table 0 inside the table joint_0)."""
    import json
    return name if re.fullmatch(r"[A-Za-z0-9_-]+", name) else json.dumps(name)


def drives_toml(robot: Robot) -> str:
    """The robot's drive table as a file to edit (`cosim drives`)."""
    lines = [f"# Drive data of {robot.name} ({robot.urdf.name}): generic DC drives sized from the URDF's",
             "# effort and velocity limits by cosim.robot.urdf.generic_drive (48 V, 1.5 x the velocity",
             "# limit at no load, 3 x the effort limit at stall); Fv and Fc from <dynamics>. Edit to",
             "# the real motors; units as in examples/janus/janus.motors.toml.", "",
             f"FrictionVelocity = {robot.friction_velocity!r}"]
    for name, d in zip(robot.joint_names, robot.drives):
        lines += ["", f"[{toml_key(name)}]"] + [f"{k} = {int(v) if k == 'CountsPerRev' else float(v)!r}" for k, v in d.items()]
    return "\n".join(lines) + "\n"


def load(urdf: str | Path, motors: str | Path | None = None, fixed_base: bool = False,
         generic: bool = False) -> Robot:
    """Read a URDF and its drive data (default: <urdf stem>.motors.toml beside it; without
    one, or with generic, generic drives from the URDF's limits)."""
    import pinocchio as pin
    urdf = Path(urdf)
    if not urdf.is_file():
        raise RobotError(f"URDF not found: {urdf}")
    root, urdf_joints, _ = read_urdf(urdf)
    welded, base = _base(urdf, root, urdf_joints, fixed_base)
    model = _pinocchio_model(urdf, welded)
    bodies, parent, jtype, axis, origin, mass, com, inertia = [], [], [], [], [], [], [], []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        short = joint.shortname()
        if joint.nv != 1 or not short.startswith(("JointModelR", "JointModelP")):
            raise RobotError(f"{urdf}: joint {model.names[j]!r} is a {short}: only revolute, "
                             "continuous and prismatic joints are supported")
        bodies.append(model.names[j])
        parent.append(int(model.parents[j]))  # 0 is the base, as the FMUs count
        jtype.append(1 if short.startswith("JointModelP") else 0)
        axis += _axis(model, j, jtype[-1] == 1)
        M = model.jointPlacements[j]
        origin += [float(x) for x in M.translation] + [float(x) for x in pin.rpy.matrixToRpy(M.rotation)]
        body = model.inertias[j]
        mass.append(float(body.mass))
        com += [float(x) for x in body.lever]
        I = body.inertia
        inertia += [float(I[a, b]) for a, b in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))]
    leader, multiplier, offset = _mimic(urdf, bodies, urdf_joints)
    names = [b for b, lead in zip(bodies, leader) if lead == 0]
    if not names:
        raise RobotError(f"{urdf}: no actuated joints")
    if len(names) > MAX_JOINTS:
        raise RobotError(f"{urdf}: {len(names)} actuated joints, more than the {MAX_JOINTS} the FMUs take")
    g = model.gravity.linear
    rigid = {"parent": parent, "joint_type": jtype, "axis": axis, "origin": origin, "mass": mass,
             "com": com, "inertia": inertia, "gravity": [float(x) for x in g],
             "mimic_leader": leader, "mimic_multiplier": multiplier, "mimic_offset": offset}
    joints = [urdf_joints.get(n, UrdfJoint(n, "revolute")) for n in names]
    kinds = [k for k, lead in zip(jtype, leader) if lead == 0]
    drives, friction_velocity, note = _drives(urdf, motors, names, joints, kinds, generic)
    robot = Robot(model.name, names, rigid, drives, friction_velocity, urdf, {}, note, base, welded)
    if note is not None or generic:
        robot.limits = _limits(joints, [0.0] * robot.n)  # the range, for the gravity it spans
        robot.note = _size_from_gravity(robot, joints, note)
    robot.limits = _limits(joints, _check_inertia(robot, urdf))
    return robot


#: a generic drive without an effort limit is sized for this many times the most gravity torque
#: its joint meets over the robot's range (its stall torque is 3 times that again)
GRAVITY_MARGIN = 1.5
#: the poses sampled over the joints' range for that (and the drive check)
RANGE_SAMPLES = 256


def range_poses(robot: Robot, count: int = RANGE_SAMPLES, seed: int = 0) -> np.ndarray:
    """Poses over the joints' range: the start pose's rules' poses (0 inside the limits, their
    middle), then uniform samples within each joint's limits (a revolute joint without end stops
    over one turn; a prismatic one without limits stays at 0)."""
    lo, hi, stops = (np.array(robot.limits[k], dtype=float) for k in ("PosMin", "PosMax", "HasStops"))
    stops = stops.astype(bool)
    revolute = np.array(robot.kinds) == 0
    lo = np.where(stops, lo, np.where(revolute, -math.pi, 0.0))
    hi = np.where(stops, hi, np.where(revolute, math.pi, 0.0))
    fixed = [start_pose(robot, how) for how in ("inside", "mid")]
    rng = np.random.default_rng(seed)
    return np.vstack([fixed, lo + (hi - lo) * rng.random((count, robot.n))])


def _size_from_gravity(robot: Robot, joints: list[UrdfJoint], note: str | None) -> str | None:
    """Generic drives of joints without an effort limit sized for GRAVITY_MARGIN times the most
    gravity torque over the range, where that exceeds DEFAULT_EFFORT (a 10 N.m default
    cannot hold a long arm); the note says which."""
    most = np.max(np.abs(gravity(robot, range_poses(robot))), axis=0)
    resized = []
    for j, (joint, kind) in enumerate(zip(joints, robot.kinds)):
        need = GRAVITY_MARGIN * float(most[j])
        if (joint.effort and joint.effort > 0) or need <= DEFAULT_EFFORT[kind]:
            continue
        drive = generic_drive(kind, need, joint.velocity)
        drive.update(Fv=robot.drives[j]["Fv"], Fc=robot.drives[j]["Fc"])
        robot.drives[j] = drive
        resized.append(f"{robot.joint_names[j]!r} ({need:.3g} {('N.m', 'N')[kind]})")
    if not resized:
        return note
    return (f"{note}; without an effort limit, sized from the gravity over the range "
            f"({GRAVITY_MARGIN:g} x its most): " + ", ".join(resized))


#: how `cosim system --start-pose` places the joints (or a TOML file of joint = position)
START_POSES = ("inside", "mid", "zero")


def start_pose(robot: Robot, how: str | Path = "inside") -> list[float]:
    """The actuated joints' positions at t = 0: `zero`; `mid`, the middle of each joint's
    limits (0 without limits); `inside` (the default), 0 where that lies inside the limits, else
    the middle; or a TOML file of joint name = position (joints it leaves out: `inside`).
    A position outside a joint's limits is refused: the joint would start inside its end stop."""
    lo, hi, stops = robot.limits["PosMin"], robot.limits["PosMax"], robot.limits["HasStops"]
    mid = [(a + b) / 2 if s else 0.0 for a, b, s in zip(lo, hi, stops)]
    inside = [0.0 if not s or a < 0.0 < b else c for a, b, s, c in zip(lo, hi, stops, mid)]
    if how in START_POSES:
        pose = {"inside": inside, "mid": mid, "zero": [0.0] * robot.n}[how]
    else:
        pose = _pose_file(robot, Path(how), inside)
    for name, q, a, b, s in zip(robot.joint_names, pose, lo, hi, stops):
        if s and not a <= q <= b:
            raise RobotError(f"the start pose puts joint {name!r} at {q!r}, outside its limits [{a!r}, {b!r}] "
                             "(inside its end stop): --start-pose mid or inside starts it within them")
    return pose


def gravity(robot: Robot, pose) -> "np.ndarray":
    """The torque (N.m, or N) each actuated joint needs to hold the robot still at pose
    against gravity: T' g(T pose + offset), mimic joints' share included; poses as rows give
    one row each."""
    import pinocchio as pin
    model = robot.pinocchio_model(with_armature=False)
    data = model.createData()
    T, offset = robot.coupling()
    poses = np.asarray(pose, dtype=float)
    rows = [T.T @ pin.computeGeneralizedGravity(model, data, _configuration(model, T @ q + offset))
            for q in np.atleast_2d(poses)]
    return np.array(rows) if poses.ndim == 2 else rows[0]


#: a drive whose no-load speed takes longer than this to reach (s) has a placeholder velocity
REACH_TIME = 1.0


def drive_fit(robot: Robot, pose) -> list[str]:
    """What a drive cannot do at the start pose, one sentence per joint: hold the robot against
    gravity within its effort limit (or, without one, the motor's stall torque G Kt V_max / R),
    there or at the poses sampled over the joints' range (range_poses);
    move faster than a tenth of its no-load speed V_max / (Kb G) against its friction; reach
    that no-load speed at that torque on the joint's inertia within
    REACH_TIME (a velocity limit of 10000 rad/s is a placeholder, and the motor made from it
    has a torque constant of 1e-5 N.m/A)."""
    unit = {0: ("N.m", "rad/s", "kg.m2"), 1: ("N", "m/s", "kg")}
    T, offset = robot.coupling()
    inertia = np.diag(robot.joint_inertia(T @ np.asarray(pose, dtype=float) + offset))
    far = dict(zip(robot.joint_names, np.max(np.abs(gravity(robot, range_poses(robot))), axis=0)))
    out = []
    for name, g, d, limit, kind, J in zip(robot.joint_names, gravity(robot, pose), robot.drives,
                                          robot.limits["EffortLimit"], robot.kinds, inertia):
        stall = abs(d["GearRatio"]) * d["Kt"] * d["V_max"] / d["R"]
        most, what = (limit, "its effort limit") if 0 < limit < stall else (stall, "the motor's stall torque")
        force, speed, mass = unit[kind]
        if abs(g) > most:
            out.append(f"joint {name!r}: gravity at the start pose needs {abs(g):.3g} {force}, above "
                       f"{what} {most:.3g} {force}: it cannot hold the robot")
        elif far[name] > most:
            out.append(f"joint {name!r}: gravity over the joints' range needs up to {far[name]:.3g} {force}, above "
                       f"{what} {most:.3g} {force}: it cannot hold the robot everywhere it may go")
        no_load = d["V_max"] / (d["Kb"] * abs(d["GearRatio"]))
        top = (most - abs(g) - d["Fc"]) / d["Fv"] if d["Fv"] > 0 else math.inf
        if abs(g) <= most and top < 0.1 * no_load:
            pull = f"its friction (Fv = {d['Fv']:.3g}, Fc = {d['Fc']:.3g})" + (
                f" and gravity at the start pose ({abs(g):.3g} {force}) leave" if abs(g) > 1e-6 * most else " leaves")
            out.append(f"joint {name!r}: {pull} it at most {max(top, 0.0):.3g} {speed} at {what} {most:.3g} {force}, "
                       f"under a tenth of its drive's no-load speed {no_load:.3g} {speed}: are the URDF's "
                       "<dynamics> placeholders, or is the drive too weak?")
        if J * no_load / most > REACH_TIME:
            out.append(f"joint {name!r}: its drive's no-load speed {no_load:.3g} {speed} takes "
                       f"{J * no_load / most:.3g} s to reach at {most:.3g} {force} on its {J:.3g} {mass}: "
                       "is the URDF's velocity limit a placeholder? (give the drive data: cosim drives)")
    return out


def _pose_file(robot: Robot, path: Path, default: list[float]) -> list[float]:
    """A start pose from a TOML file of joint name = position (rad or m)."""
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise RobotError(f"start pose {path}: cannot read it ({e.strerror or e}); "
                         f"--start-pose is {', '.join(START_POSES)} or a TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise RobotError(f"start pose {path}: {e}") from None
    unknown = sorted(set(data) - set(robot.joint_names))
    if unknown:
        raise RobotError(f"start pose {path}: no actuated joint {unknown[0]!r} in {robot.urdf.name}")
    pose = list(default)
    for name, q in data.items():
        if isinstance(q, bool) or not isinstance(q, (int, float)) or not math.isfinite(q):
            raise RobotError(f"start pose {path}: {toml_key(name)} = {q!r} is not a number")
        pose[robot.joint_names.index(name)] = float(q)
    return pose


def _base(urdf: Path, root: str, urdf_joints: dict, fixed_base: bool) -> tuple[tuple, str]:
    """(the joints to weld, the decision in one sentence). A URDF's root is fixed to the world
    (as pinocchio and ROS read it) unless a floating or planar joint frees it; such joints are
    refused, or welded to their parents with fixed_base. Whether the root has an <inertial>
    says nothing: fixed arms have massive roots, floating robots massless ones."""
    free = tuple(j.name for j in urdf_joints.values() if j.type in ("floating", "planar"))
    if free and not fixed_base:
        raise RobotError(f"{urdf}: joint {free[0]!r} is {urdf_joints[free[0]].type}: a floating base (a legged "
                         "robot's, a humanoid's) is not supported; if the robot stands fixed, --fixed-base "
                         "welds it to its parent")
    fixed = "the root link is the world" if root == "world" else f"the root link {root!r} is fixed to the world"
    if free:
        kinds = ", ".join(f"joint {n!r} ({urdf_joints[n].type})" for n in free)
        return free, f"{kinds} welded to its parent (--fixed-base): {fixed}"
    return (), f"{fixed} (no floating or planar joint; a legged robot or humanoid hangs welded at its root)"


def _pinocchio_model(urdf: Path, welded: tuple = ()):
    """pinocchio's model of the URDF's bodies, the welded joints fixed; urdfdom's complaints
    (it prints them itself) in the one-line refusal."""
    import pinocchio as pin
    with _stderr_captured() as said:  # urdfdom prints its complaints on stderr itself
        try:
            model = pin.buildModelFromXML(_welded_text(urdf, welded)) if welded else pin.buildModelFromUrdf(str(urdf))
            error = None
        except Exception as e:
            error = e
    if error is not None:
        detail = " ".join(line.strip() for line in said() if line.strip())
        raise RobotError(f"{urdf}: pinocchio cannot read it: {error}" + (f" ({detail})" if detail else "")) from None
    return model


def _welded_text(urdf: Path, welded: tuple) -> str:
    import xml.etree.ElementTree as ET
    tree = ET.parse(urdf)
    for j in tree.getroot().findall("joint"):
        if j.get("name") in welded:
            j.set("type", "fixed")
    return ET.tostring(tree.getroot(), encoding="unicode")


def _mimic(urdf: Path, bodies: list[str], urdf_joints: dict) -> tuple[list, list, list]:
    """Per body: the 1-based body its joint follows (0: actuated), the multiplier, the offset."""
    leader, multiplier, offset = [], [], []
    for name in bodies:
        j = urdf_joints.get(name)
        if j is None or j.mimic is None:
            leader.append(0), multiplier.append(1.0), offset.append(0.0)
            continue
        lead, mult, off = j.mimic
        if lead not in bodies:
            raise RobotError(f"{urdf}: joint {name!r} mimics {lead!r}, which is no actuated joint")
        if urdf_joints[lead].mimic is not None:
            raise RobotError(f"{urdf}: joint {name!r} mimics {lead!r}, itself a mimic joint: "
                             "follow the joint that leads them both")
        leader.append(bodies.index(lead) + 1), multiplier.append(float(mult)), offset.append(float(off))
    return leader, multiplier, offset


def _drives(urdf: Path, motors, names, joints, jtype, generic: bool):
    """The drive data: the file's, else generic ones; (drives, FrictionVelocity, note)."""
    given = motors is not None
    motors = Path(motors) if motors else urdf.with_suffix(".motors.toml")
    if generic or not motors.is_file():
        if given and not generic:
            raise RobotError(f"drive data not found: {motors}")
        drives = [generic_drive(k, j.effort, j.velocity) for k, j in zip(jtype, joints)]
        for d, j in zip(drives, joints):
            d.update(Fv=j.damping, Fc=j.friction)
        note = (f"no drive data ({motors.name}): generic DC drives sized from the URDF's effort and "
                f"velocity limits; `cosim drives {urdf} -o {motors.name}` writes them to edit")
        return drives, 0.01, note
    try:
        data = tomllib.loads(motors.read_text())
    except tomllib.TOMLDecodeError as e:
        raise RobotError(f"{motors}: {e}") from None
    except RecursionError:
        raise RobotError(f"{motors}: malformed TOML: nested too deeply") from None
    drives = []
    for name, joint in zip(names, joints):
        table = data.get(name)
        if not isinstance(table, dict):
            raise RobotError(f"{motors}: no table [{name}] for the URDF's joint {name!r}")
        unknown = set(table) - set(DRIVE_KEYS)
        if unknown:
            raise RobotError(f"{motors}: [{name}] has unknown keys {sorted(unknown)}")
        drive = {}
        defaults = {**DRIVE_KEYS, "Fv": joint.damping, "Fc": joint.friction}
        for key, default in defaults.items():
            value = table.get(key, default)
            if value is None:
                raise RobotError(f"{motors}: [{name}] needs {key}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise RobotError(f"{motors}: [{name}] {key} = {value!r} is not a number")
            drive[key] = int(value) if key == "CountsPerRev" else float(value)
        _check_drive(motors, name, drive)
        drives.append(drive)
    extra = [k for k, v in data.items() if not isinstance(v, dict) and k != "FrictionVelocity"]
    if extra:
        raise RobotError(f"{motors}: unknown keys {extra}")
    return drives, float(data.get("FrictionVelocity", 0.01)), None


#: drive data that no motor has: these must be positive, those not negative
POSITIVE_DRIVE_KEYS = ("R", "L", "Kt", "Kb", "GearRatio", "V_max", "CountsPerRev")
NON_NEGATIVE_DRIVE_KEYS = ("Jm", "Fv", "Fc")


def _check_drive(motors: Path, name: str, drive: dict) -> None:
    for key in POSITIVE_DRIVE_KEYS:
        if not drive[key] > 0:
            raise RobotError(f"{motors}: [{name}] {key} = {drive[key]:g} must be positive")
    for key in NON_NEGATIVE_DRIVE_KEYS:
        if drive[key] < 0:
            raise RobotError(f"{motors}: [{name}] {key} = {drive[key]:g} must not be negative")


def _limits(joints: list[UrdfJoint], diagonal: list[float]) -> dict:
    """The Plant's end stops and effort limits from the URDF (see the module's docstring)."""
    stops = [j.type in ("revolute", "prismatic") and j.lower is not None and j.upper is not None
             and j.lower < j.upper for j in joints]
    return {"HasStops": stops,
            "PosMin": [j.lower if s else 0.0 for j, s in zip(joints, stops)],
            "PosMax": [j.upper if s else 0.0 for j, s in zip(joints, stops)],
            "StopStiffness": [m * STOP_OMEGA ** 2 for m in diagonal],
            "StopDamping": [2 * m * STOP_OMEGA for m in diagonal],
            "EffortLimit": [j.effort if j.effort and j.effort > 0 else 0.0 for j in joints]}


def _configuration(model, q):
    """pinocchio's configuration of one value per joint (a continuous joint's: cos, sin)."""
    import numpy as np
    out = []
    for j, value in zip(range(1, model.njoints), q):
        out += [math.cos(value), math.sin(value)] if model.joints[j].nq == 2 else [value]
    return np.array(out)


def _check_inertia(robot: Robot, urdf) -> list[float]:
    """Refuse a robot whose joint-space inertia is singular (a joint that moves nothing with
    mass and has no rotor behind it): its accelerations would be infinite. Checked at the
    neutral configuration and at a few others, since a singularity may depend on the pose.
    Returns the diagonal at the neutral configuration."""
    import numpy as np
    T, offset = robot.coupling()
    configurations = [np.zeros(robot.n)]
    rng = np.random.default_rng(0)
    configurations += [rng.uniform(-np.pi, np.pi, robot.n) for _ in range(3)]
    diagonal = None
    for q in configurations:
        M = robot.joint_inertia(T @ q + offset)
        if diagonal is None:
            diagonal = [float(x) for x in np.diag(M)]
        scale = max(1e-300, float(np.max(np.abs(np.diag(M)))))
        if np.linalg.eigvalsh(M).min() > 1e-12 * scale:
            continue
        weak = [robot.joint_names[j] for j in range(robot.n) if M[j, j] <= 1e-12 * scale] or robot.joint_names
        raise RobotError(f"{urdf}: the joint-space inertia is singular at {', '.join(weak)}: nothing "
                         "with mass or inertia moves with the joint and no rotor is behind it; give its "
                         "link an <inertial> or its drive a rotor inertia Jm")
    return diagonal
