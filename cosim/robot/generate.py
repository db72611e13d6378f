"""`cosim system`: the paper's Fig. 18 for any robot: a system file with N Joints, the
SensorMux, the Generator, the controller (ControllerPID with N PIDs, or ControllerPIDFF with
the RobotModel as well), the ActuatorDemux and the Plant, every Joint's conversion taken from
the drive data the Plant is built with.

The PID gains are a starting point (cosim.robot.gains): designed per joint on the inertia its
loop sees at the start pose, 1/(M^-1)_jj (the other joints free; the rotor's G^2 Jm included),
checked on the discrete loop at the Sampler's period (stable, a phase margin, on that inertia and
on M_jj) and against the drive's limits (a STEP of error answered within V_max and the effort
limit); a 5 Hz loop where that passes, slower where not, and said per joint (gain_notes), as is
a mode of the joints' loops together that does not decay or is damped less than ZETA_MIN.
`cosim analyze` and `cosim tune` refine them.
"""
from __future__ import annotations

import json
import math

from . import gains
from .urdf import Robot, RobotError, start_pose, toml_key

CONTROLLERS = ("pid", "pidff", "pd-gravity", "computed-torque")
#: the controllers with the RobotModel: their FMU, and its Law (ControllerModel's)
MODEL_CONTROLLERS = {"pidff": ("ControllerPIDFF", None), "pd-gravity": ("ControllerModel", 1),
                     "computed-torque": ("ControllerModel", 2)}
TITLES = {"pid": "independent PID per joint", "pidff": "PID with feedforward compensation",
          "pd-gravity": "PD with gravity compensation", "computed-torque": "computed torque"}


def starting_gains(robot: Robot, period: float, start: list[float]) -> list[gains.Design]:
    """Every joint's starting PID gains (cosim.robot.gains.design) on the inertias it sees at
    the start pose: 1/(M^-1)_jj with the other joints free, M_jj with them held."""
    import numpy as np
    M = _inertia(robot, start)
    free = 1 / np.diag(np.linalg.inv(M))
    effort = robot.limits.get("EffortLimit", [0.0] * robot.n)
    return [gains.design(d, kind, limit, (float(a), float(b)), period)
            for d, kind, limit, a, b in zip(robot.drives, robot.kinds, effort, free, np.diag(M))]


def controller_gains(robot: Robot, controller: str, joint: int, period: float, design: gains.Design,
                     J: float) -> dict:
    """The starting gains of one joint's PID block for a controller: the PID's (pid, pidff:
    design's); a PD of the same loop (pd-gravity: the model holds gravity, no integral needed);
    for computed torque a PD on the acceleration, which the model makes a double integrator
    (Kp = WN^2, Kd = 2 ZETA WN per second), bounded by what the drive gives the joint's
    inertia J = M_jj (the effort limit, else the motor's stall torque)."""
    if controller == "pd-gravity":
        return {**design.gains, "Ki": 0.0}
    if controller != "computed-torque":
        return dict(design.gains)
    d, limit = robot.drives[joint], robot.limits.get("EffortLimit", [0.0] * robot.n)[joint]
    stall = abs(d["GearRatio"]) * d["Kt"] * d["V_max"] / d["R"]
    most = (limit if 0 < limit < stall else stall) / J
    return {"Kp": gains.WN ** 2, "Ki": 0.0, "Kd": 2 * gains.ZETA * gains.WN / period, "u_min": -most, "u_max": most}


#: --model-error's quantities: what each changes in the model, and what its @NAME may name.
#: A factor scales the plant's value (1: the plant's, 0: left out of the model); a payload is a
#: point mass (kg) the model carries at a link's origin and the plant does not.
MODEL_ERRORS = {"mass": "the bodies' masses (the centres of mass kept)",
                "inertia": "the bodies' rotational inertias about their centres of mass",
                "friction": "the viscous and Coulomb friction the controller compensates (Fv, Fc)",
                "viscous": "the viscous friction the controller compensates (Fv)",
                "coulomb": "the Coulomb friction the controller compensates (Fc)",
                "armature": "the rotor inertias on the joint axes (Jm G^2)",
                "payload": "a point mass in kg at a link's origin, carried by the model only"}
MODEL_ERROR_SYNTAX = ("QUANTITY=VALUE[@NAME],... with QUANTITY one of " + ", ".join(MODEL_ERRORS)
                      + " (e.g. mass=1.1,friction=0,payload=2kg@tool0), or one factor of the masses and inertias")


def parse_model_error(text: str) -> list[tuple[str, float, str | None]]:
    """--model-error's text as (quantity, value, name or None) items, in order (a later item
    applies on top of an earlier one); a bare number F is mass=F,inertia=F. ValueError names
    the item that is not of MODEL_ERROR_SYNTAX."""
    text = str(text).strip()
    try:
        factor = float(text)
    except ValueError:
        factor = None
    if factor is not None:
        text = f"mass={text},inertia={text}"
    items = []
    for item in text.split(","):
        quantity, eq, value = (x.strip() for x in item.partition("="))
        value, at, name = (x.strip() for x in value.partition("@"))
        if quantity == "payload":
            value = value.removesuffix("kg").strip()
        if not eq or quantity not in MODEL_ERRORS or (at and not name):
            raise ValueError(f"{item.strip()!r} is not {MODEL_ERROR_SYNTAX}")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not (math.isfinite(number) and number >= 0) or (quantity == "payload" and not at):
            what = "a mass in kg at a link (payload=2kg@tool0)" if quantity == "payload" else "a factor of 0 or more"
            raise ValueError(f"{item.strip()!r}: {quantity} takes {what}")
        items.append((quantity, number, name or None))
    return items


def _body_of(robot: Robot, name: str, what: str) -> int:
    """The body (0-based) of a joint's name, or of a link's: the body of the joint that moves
    it (a link fixed to another moves with that one's body)."""
    model = robot.pinocchio_model(with_armature=False)
    if name in model.names[1:]:
        return model.getJointId(name) - 1
    if not model.existFrame(name):
        raise RobotError(f"--model-error {what}@{name}: no joint or link {name!r} in {robot.urdf.name}")
    joint = model.frames[model.getFrameId(name)].parentJoint
    if joint == 0:
        raise RobotError(f"--model-error {what}@{name}: link {name!r} is fixed to the base: the model "
                         "has no body there that moves")
    return joint - 1


def _payload(rb: dict, body: int, mass: float, point) -> None:
    """Add a point mass at point (in the body's joint frame) to a body's mass, centre of mass
    and inertia about it (the parallel-axis theorem), in place."""
    import numpy as np
    m, c = rb["mass"][body], np.array(rb["com"][3 * body:3 * body + 3])
    Ixx, Ixy, Iyy, Ixz, Iyz, Izz = rb["inertia"][6 * body:6 * body + 6]
    total = m + mass
    new = (m * c + mass * np.asarray(point)) / total if total > 0 else c

    def shift(r):   # a unit mass's inertia at r about the new centre
        r = np.asarray(r) - new
        return r @ r * np.eye(3) - np.outer(r, r)
    I = np.array([[Ixx, Ixy, Ixz], [Ixy, Iyy, Iyz], [Ixz, Iyz, Izz]]) + m * shift(c) + mass * shift(point)
    rb["mass"][body], rb["com"][3 * body:3 * body + 3] = total, [float(x) for x in new]
    rb["inertia"][6 * body:6 * body + 6] = [float(I[a, b]) for a, b in ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))]


def _joint_of(robot: Robot, name: str, what: str) -> int:
    if name not in robot.joint_names:
        raise RobotError(f"--model-error {what}@{name}: {name!r} is no actuated joint of {robot.urdf.name} "
                         f"(its joints: {', '.join(robot.joint_names)})")
    return robot.joint_names.index(name)


def model_parameters(robot: Robot, error) -> tuple[dict, dict]:
    """(the RobotModel's parameters, the controller's) of a model that differs from the plant
    as --model-error says (parse_model_error's text or items; a number scales masses and
    inertias): only the values that differ from the plant's."""
    import copy
    items = parse_model_error(error) if isinstance(error, (str, int, float)) else error
    rb = copy.deepcopy(robot.rigid_body)
    armature = [d["Jm"] * d["GearRatio"] ** 2 for d in robot.drives]
    friction = {"Fv": robot.drive("Fv"), "Fc": robot.drive("Fc")}
    keys = {"friction": ("Fv", "Fc"), "viscous": ("Fv",), "coulomb": ("Fc",)}
    for quantity, value, name in items:
        if quantity == "payload":
            model = robot.pinocchio_model(with_armature=False)
            body = _body_of(robot, name, quantity)
            point = model.frames[model.getFrameId(name)].placement.translation if name not in model.names else [0, 0, 0]
            _payload(rb, body, value, point)
        elif quantity in ("mass", "inertia"):
            for b in ([_body_of(robot, name, quantity)] if name else range(len(rb["mass"]))):
                if quantity == "mass":
                    rb["mass"][b] *= value
                else:
                    rb["inertia"][6 * b:6 * b + 6] = [x * value for x in rb["inertia"][6 * b:6 * b + 6]]
        else:
            for j in ([_joint_of(robot, name, quantity)] if name else range(robot.n)):
                if quantity == "armature":
                    armature[j] *= value
                for key in keys.get(quantity, ()):
                    friction[key][j] *= value
    model = {f"{key}[{i}]": x for key in ("mass", "com", "inertia")
             for i, (x, was) in enumerate(zip(rb[key], robot.rigid_body[key]), start=1) if x != was}
    model.update({f"armature[{i}]": a for i, (a, d) in enumerate(zip(armature, robot.drives), start=1)
                  if a != d["Jm"] * d["GearRatio"] ** 2})
    controller = {f"{key}[{i}]": x for key in ("Fv", "Fc")
                  for i, (x, was) in enumerate(zip(friction[key], robot.drive(key)), start=1) if x != was}
    return model, controller


def gain_notes(robot: Robot, period: float, start: list[float]) -> list[str]:
    """Per joint whose starting gains are not WN's: what they are, and why; and the joints'
    loops together at the start pose (gains.coupled_poles), where a mode does not decay or is
    damped less than ZETA_MIN: its pole, and the joints that move most in it."""
    import numpy as np
    designs = starting_gains(robot, period, start)
    notes = [f"joint {name!r}: {d.note}" for name, d in zip(robot.joint_names, designs) if d.note]
    poles, share = gains.coupled_poles(robot.drives, _inertia(robot, start), [d.gains for d in designs], period)
    zeta = gains.damping(poles, period)
    worst = int(np.argmin(np.where(np.abs(poles) >= 1, -1.0, zeta)))
    if abs(poles[worst]) >= 1 or zeta[worst] < gains.ZETA_MIN:
        joints = [robot.joint_names[j] for j in np.argsort(-share[:, worst])[:3] if share[j, worst] > 0.1]
        how = "does not decay" if abs(poles[worst]) >= 1 else f"is damped {zeta[worst]:.3g} (under {gains.ZETA_MIN:g})"
        hz = abs(np.angle(poles[worst])) / (2 * math.pi * period)
        notes.append(f"joint{'s' * (len(joints) > 1)} {', '.join(map(repr, joints))}: the coupled loops have a mode at {hz:.2g} Hz "
                     f"(z = {poles[worst]:.4g}) that {how} at the start pose: lower their gains (cosim tune)")
    return notes


def _inertia(robot: Robot, start: list[float]):
    """The joint-space inertia at the start pose (rotors included)."""
    import numpy as np
    T, offset = robot.coupling()
    return robot.joint_inertia(T @ np.asarray(start) + offset)


def _fmt(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    return repr(float(x))  # the shortest text that reads back as the same number


def _table(values: dict) -> str:
    return "{ " + ", ".join(f"{toml_key(k)} = {_fmt(v)}" for k, v in values.items()) + " }"


def _controller(robot: Robot, controller: str, fmi: int, model_error) -> list[str]:
    """The controller's table, and the RobotModel's where it has one; a model error's values
    (model_parameters) in their parameters, said in a comment."""
    block, law = MODEL_CONTROLLERS.get(controller, ("ControllerPID", None))
    model, friction = model_parameters(robot, model_error) if model_error else ({}, {})
    said = f"# a model that differs from the plant: --model-error {model_error}"
    out = ["[components.controller]", f'fmu = "{block}_fmi{fmi}.fmu"']
    if friction:
        out.append(said)
    if law is not None or friction:
        out.append("parameters = " + _table({**({"Law": law} if law is not None else {}), **friction}))
    if controller in MODEL_CONTROLLERS:
        out += ["", "[components.model]", f'fmu = "RobotModel_fmi{fmi}.fmu"']
        if model:
            out += [said, "parameters = " + _table(model)]
    return out


def _generator(robot: Robot, fmi: int, initial: dict, start: list[float], trajectory: str | None) -> list[str]:
    """The Generator's table: the moveTo FMU, or a trajectory file's reference in its place."""
    if trajectory is None:
        return ["[components.generator]", f'fmu = "Generator_fmi{fmi}.fmu"', "parameters = " + _table(initial)]
    names = "[" + ", ".join(json.dumps(n) for n in robot.joint_names) + "]"
    return ["[components.generator]           # the reference from a file, not moveTo commands",
            'python = "cosim.robot.trajectory:Trajectory"',
            f"parameters = {{ file = {json.dumps(trajectory)}, joints = {names}, "
            f"start = [{', '.join(_fmt(q) for q in start)}] }}"]


def system_toml(robot: Robot, controller: str, period: float = 0.01, fmu_dir: str = "fmus",
                fmi: int = 2, stop_time: float = 20.0, command: str = "", start: list[float] | None = None,
                trajectory: str | None = None, model_error: str | float = "") -> str:
    """The system file's text; start: the start pose (default: robot.start_pose's), given to
    the Plant, every Joint and the Generator alike; trajectory: a CSV file (relative to the
    system file) whose reference takes the Generator's place (cosim.robot.trajectory); model_error:
    how the RobotModel and the controller's friction differ from the plant (--model-error's
    text, model_parameters; a number scales the masses and inertias; "" or 1: not at all)."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller is one of {', '.join(CONTROLLERS)}, not {controller!r}")
    model_error = "" if model_error in ("", None, 1, 1.0) else str(model_error)
    if model_error and controller not in MODEL_CONTROLLERS:
        raise ValueError(f"a model error needs a controller with a model ({', '.join(MODEL_CONTROLLERS)}), "
                         f"not {controller!r}")
    start = start_pose(robot) if start is None else start
    out = _header(robot, controller, period, fmu_dir, stop_time, command)
    out += _connections(robot.n, controller in MODEL_CONTROLLERS)
    out += _blocks(robot, controller, period, fmi, start, trajectory, model_error)
    out += _record(robot.n)
    return "\n".join(out) + "\n"


def _header(robot: Robot, controller: str, period: float, fmu_dir: str, stop_time: float, command: str) -> list[str]:
    """The comment on where the file comes from, and the system's settings."""
    title = f"{robot.name}, {TITLES[controller]}"
    return [f"# The paper's Fig. 18 for the {robot.n} joints of {robot.urdf.name}, generated by",
            f"#   {command or 'cosim system'}",
            "# The Joints' conversions are the Plant's drive data (a Joint that disagrees with the",
            "# Plant is refused at load); the PID gains are a starting point (cosim/generate.py), to",
            "# refine with `cosim analyze` or `cosim tune`.",
            f"name = {json.dumps(title)}",
            f"period = {_fmt(period)}",
            f"stop_time = {_fmt(stop_time)}",
            f'fmu_dir = "{fmu_dir}"',
            "# the URDF's names of the Generator's targets (moveTo = { name = target } in a scenario)",
            "joints = [" + ", ".join(json.dumps(name) for name in robot.joint_names) + "]"]


def _connections(n: int, ff: bool) -> list[str]:
    """The connections of Fig. 18 for n joints (the RobotModel's with ff)."""
    joints = range(1, n + 1)
    out = ["", "connections = [", "    # the cards (here the plant) to the joints"]
    out += [f'    "plant.encoder[{i}] -> joint{i}.DisplacementSensor", "plant.index[{i}] -> joint{i}.IndexSensor",'
            for i in joints]
    out.append("    # the joints to the sensor, eq. (4)")
    out += [f'    "joint{i}.Position -> sensor.Position[{i}]", "joint{i}.Displacement -> sensor.Displacement[{i}]",'
            for i in joints]
    out += ["    # the controller and its PIDs (paper, Fig. 13)",
            '    "sensor.sensor -> controller.sensor",', '    "generator.reference -> controller.reference",']
    if ff:
        out += ['    "controller.In_model -> model.In",', '    "model.Out -> controller.Out_model",']
    out += [f'    "controller.Ref[{i}] -> pid{i}.Ref", "controller.Sen[{i}] -> pid{i}.Sen", "pid{i}.Out -> controller.Out[{i}]",'
            for i in joints]
    out += ["    # the actuator, eq. (5), back to the joints and the cards", '    "controller.act -> actuator.act",']
    out += [f'    "actuator.Voltage[{i}] -> joint{i}.Voltage", "joint{i}.VoltageActuator -> plant.voltage[{i}]",'
            for i in joints]
    out += [f'    "joint{i}.ActuatorOn -> plant.enable[{i}]", "joint{i}.BrakeOn -> plant.brake[{i}]",'
            for i in joints]
    return out + ["]"]


def _blocks(robot: Robot, controller: str, period: float, fmi: int, start: list[float],
            trajectory: str | None, model_error: str) -> list[str]:
    """The components' tables: the Plant, the Joints, the sensor, the Generator, the
    controller (and model), the PIDs, the actuator."""
    inertia = [float(x) for x in _inertia(robot, start).diagonal()]
    designs = starting_gains(robot, period, start)
    initial = {f"InitialPos[{i}]": q for i, q in enumerate(start, start=1)}
    out = ["", "[components.plant]", f'fmu = "Plant_fmi{fmi}.fmu"', "parameters = " + _table(initial)]
    for i, (name, d) in enumerate(zip(robot.joint_names, robot.drives), start=1):
        out += ["", f"[components.joint{i}]           # {name}", f'fmu = "Joint_fmi{fmi}.fmu"',
                "parameters = " + _table({"GearRatio": d["GearRatio"], "CountsPerRev": d["CountsPerRev"],
                                          "InitialPos": start[i - 1], "Brake": False})]
    out += ["", "[components.sensor]", f'fmu = "SensorMux_fmi{fmi}.fmu"',
            "parameters = " + _table({"SamplePeriod": period}),
            "", *_generator(robot, fmi, initial, start, trajectory),
            "", *_controller(robot, controller, fmi, model_error)]
    for i in range(1, robot.n + 1):
        out += ["", f"[components.pid{i}]", f'fmu = "PID_fmi{fmi}.fmu"',
                "parameters = " + _table(controller_gains(robot, controller, i - 1, period, designs[i - 1], inertia[i - 1]))]
    return out + ["", "[components.actuator]", f'fmu = "ActuatorDemux_fmi{fmi}.fmu"']


def _record(n: int) -> list[str]:
    """What a run records: the reference, the positions and the drives per joint."""
    return ["", "[record]",
            "desired = [" + ", ".join(f'"generator.reference[{i}]"' for i in range(1, n + 1)) + "]",
            "measured = [" + ", ".join(f'"joint{i}.Position"' for i in range(1, n + 1)) + "]",
            "# the drives per joint (cosim plot RUN draws them)",
            "signals = [" + ", ".join(f'"plant.{s}[{i}]"' for s in ("q", "tau_motor", "current", "voltage")
                                      for i in range(1, n + 1)) + "]"]
