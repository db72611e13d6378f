"""A robot for the Plant, RobotModel and ControllerPIDFF FMUs: the URDF's rigid bodies as
pinocchio reads them (fixed links merged into their parents), plus the drive data of each
actuated joint from a TOML file (examples/janus/janus.motors.toml documents the keys)."""
from __future__ import annotations

import contextlib
import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

#: per-joint drive data and their defaults where a robot's file leaves one out
DRIVE_KEYS = {"R": None, "L": None, "Kt": None, "Kb": None, "Jm": 0.0, "GearRatio": 1.0,
              "Fv": 0.0, "Fc": 0.0, "V_max": 24.0, "CountsPerRev": 2000, "IndexPos": 0.0}


class RobotError(ValueError):
    """The URDF or the drive data cannot be used."""


@dataclass
class Robot:
    name: str
    joint_names: list[str]
    rigid_body: dict          # _robot.toml's parameters: parent, joint_type, axis, ...
    drives: list[dict]        # DRIVE_KEYS per joint
    friction_velocity: float
    urdf: Path

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def drive(self, key: str) -> list:
        return [d[key] for d in self.drives]

    def starts(self, block: str) -> dict:
        """Start values of block's parameters for this robot."""
        if block == "Plant":
            return {**self.rigid_body, **{k: self.drive(k) for k in DRIVE_KEYS},
                    "FrictionVelocity": self.friction_velocity}
        if block == "RobotModel":
            return {**self.rigid_body, "armature": [d["Jm"] * d["GearRatio"] ** 2 for d in self.drives]}
        if block == "ControllerPIDFF":
            return {**{k: self.drive(k) for k in ("R", "Kt", "Kb", "GearRatio", "Fv", "Fc")},
                    "FrictionVelocity": self.friction_velocity}
        return {}

    def pinocchio_model(self, with_armature: bool = True):
        """The robot as a pinocchio model, as the FMUs build it (the tests' reference)."""
        import pinocchio as pin
        model = pin.buildModelFromUrdf(str(self.urdf))
        if with_armature:
            model.armature[:] = [d["Jm"] * d["GearRatio"] ** 2 for d in self.drives]
        return model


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


def load(urdf: str | Path, motors: str | Path | None = None) -> Robot:
    """Read a URDF and its drive data (default: <urdf stem>.motors.toml beside it)."""
    import pinocchio as pin
    urdf = Path(urdf)
    if not urdf.is_file():
        raise RobotError(f"URDF not found: {urdf}")
    with _stderr_captured() as said:  # urdfdom prints its complaints on stderr itself
        try:
            model = pin.buildModelFromUrdf(str(urdf))
            error = None
        except Exception as e:
            error = e
    if error is not None:
        detail = " ".join(line.strip() for line in said() if line.strip())
        raise RobotError(f"{urdf}: pinocchio cannot read it: {error}" + (f" ({detail})" if detail else "")) from None
    names, parent, jtype, axis, origin, mass, com, inertia = [], [], [], [], [], [], [], []
    for j in range(1, model.njoints):
        joint = model.joints[j]
        short = joint.shortname()
        if joint.nv != 1 or not short.startswith(("JointModelR", "JointModelP")):
            raise RobotError(f"{urdf}: joint {model.names[j]!r} is a {short}: only revolute, "
                             "continuous and prismatic joints are supported")
        names.append(model.names[j])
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
    if not names:
        raise RobotError(f"{urdf}: no actuated joints")
    g = model.gravity.linear
    rigid = {"parent": parent, "joint_type": jtype, "axis": axis, "origin": origin, "mass": mass,
             "com": com, "inertia": inertia, "gravity": [float(x) for x in g]}
    motors = Path(motors) if motors else urdf.with_suffix(".motors.toml")
    if not motors.is_file():
        raise RobotError(f"drive data not found: {motors} (give --motors FILE)")
    try:
        data = tomllib.loads(motors.read_text())
    except tomllib.TOMLDecodeError as e:
        raise RobotError(f"{motors}: {e}") from None
    drives = []
    for name in names:
        table = data.get(name)
        if not isinstance(table, dict):
            raise RobotError(f"{motors}: no table [{name}] for the URDF's joint {name!r}")
        unknown = set(table) - set(DRIVE_KEYS)
        if unknown:
            raise RobotError(f"{motors}: [{name}] has unknown keys {sorted(unknown)}")
        drive = {}
        for key, default in DRIVE_KEYS.items():
            value = table.get(key, default)
            if value is None:
                raise RobotError(f"{motors}: [{name}] needs {key}")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise RobotError(f"{motors}: [{name}] {key} = {value!r} is not a number")
            drive[key] = int(value) if key == "CountsPerRev" else float(value)
        drives.append(drive)
    extra = [k for k, v in data.items() if not isinstance(v, dict) and k != "FrictionVelocity"]
    if extra:
        raise RobotError(f"{motors}: unknown keys {extra}")
    _check_inertia(model, names, [d["Jm"] * d["GearRatio"] ** 2 for d in drives], urdf)
    return Robot(model.name, names, rigid, drives, float(data.get("FrictionVelocity", 0.01)), urdf)


def _check_inertia(model, names, armature, urdf) -> None:
    """Refuse a robot whose joint-space inertia is singular (a joint that moves nothing with
    mass and has no rotor behind it): its accelerations would be infinite. Checked at the
    neutral configuration and at a few others, since a singularity may depend on the pose."""
    import numpy as np
    import pinocchio as pin
    model = model.copy()
    model.armature[:] = armature
    data = model.createData()
    configurations = [pin.neutral(model)]
    if model.nq == model.nv:  # plain angles and lengths: a few poses besides
        rng = np.random.default_rng(0)
        configurations += [rng.uniform(-np.pi, np.pi, model.nq) for _ in range(3)]
    for q in configurations:
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        scale = max(1e-300, float(np.max(np.abs(np.diag(M)))))
        if np.linalg.eigvalsh(M).min() > 1e-12 * scale:
            continue
        weak = [names[j] for j in range(model.nv) if M[j, j] <= 1e-12 * scale] or names
        raise RobotError(f"{urdf}: the joint-space inertia is singular at {', '.join(weak)}: nothing "
                         "with mass or inertia moves with the joint and no rotor is behind it; give its "
                         "link an <inertial> or its drive a rotor inertia Jm")
