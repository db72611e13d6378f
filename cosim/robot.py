"""A robot for the Plant, RobotModel and ControllerPIDFF FMUs: the URDF's rigid bodies as
pinocchio reads them (fixed links merged into their parents), plus the drive data of each
actuated joint from a TOML file (examples/janus/janus.motors.toml documents the keys)."""
from __future__ import annotations

import math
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


def _axis(joint) -> list[float]:
    short = joint.shortname()
    for suffix, axis in (("X", [1.0, 0.0, 0.0]), ("Y", [0.0, 1.0, 0.0]), ("Z", [0.0, 0.0, 1.0])):
        if short in (f"JointModelR{suffix}", f"JointModelP{suffix}", f"JointModelRUB{suffix}"):
            return axis
    return [float(a) for a in joint.extract().axis]


def load(urdf: str | Path, motors: str | Path | None = None) -> Robot:
    """Read a URDF and its drive data (default: <urdf stem>.motors.toml beside it)."""
    import pinocchio as pin
    urdf = Path(urdf)
    if not urdf.is_file():
        raise RobotError(f"URDF not found: {urdf}")
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except Exception as e:
        raise RobotError(f"{urdf}: pinocchio cannot read it: {e}") from None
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
        axis += _axis(joint)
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
    return Robot(model.name, names, rigid, drives, float(data.get("FrictionVelocity", 0.01)), urdf)
