"""`cosim system`: the paper's Fig. 18 for any robot: a system file with N Joints, the
SensorMux, the Generator, the controller (ControllerPID with N PIDs, or ControllerPIDFF with
the RobotModel as well), the ActuatorDemux and the Plant, every Joint's conversion taken from
the drive data the Plant is built with.

The PID gains are a starting point from the motor's second-order model on the joint's inertia
at the start pose, rotor included (J qdd = (G Kt / R) v - (G^2 Kt Kb / R + Fv) qd): for a
closed-loop natural frequency WN and damping ZETA, Kp = WN^2 / b, Kd_c = max(0, 2 ZETA WN - a) / b,
Ki_c = Kp WN / 10, with b = G Kt / (R J) and a = (G^2 Kt Kb / R + Fv) / J, then per sample as
eq. (6) takes them (Ki = Ki_c T, Kd = Kd_c / T). `cosim analyze` and `cosim tune` refine them.

The gains keep a STEP (rad, or m for a prismatic joint) of position error inside the drive's
limits: eq. (6) answers a step e with (Kp + Ki + Kd) e volts in its first sample, which must not
exceed the voltage of the effort limit (EffortLimit R / (G Kt), at most V_max). Where the 5 Hz
gains would, the loop is made slower (WN lowered, down to WN_MIN) and `gain_notes` says so; a
joint that even WN_MIN cannot keep inside is said too (its gains are WN_MIN's).
"""
from __future__ import annotations

import json
import math

from .urdf import Robot, start_pose, toml_key

WN = 2 * math.pi * 5.0   # rad/s: a 5 Hz closed loop
ZETA = 0.8
CONTROLLERS = ("pid", "pidff", "pd-gravity", "computed-torque")
#: the controllers with the RobotModel: their FMU, and its Law (ControllerModel's)
MODEL_CONTROLLERS = {"pidff": ("ControllerPIDFF", None), "pd-gravity": ("ControllerModel", 1),
                     "computed-torque": ("ControllerModel", 2)}
TITLES = {"pid": "independent PID per joint", "pidff": "PID with feedforward compensation",
          "pd-gravity": "PD with gravity compensation", "computed-torque": "computed torque"}


WN_MIN = 2 * math.pi * 0.5
#: the position error step the starting gains answer inside the effort limit (rad, m)
STEP = {0: 0.02, 1: 0.002}


def _gains(d: dict, J: float, period: float, wn: float) -> dict:
    """The gains of a wn closed loop on the joint's motor model (the module's docstring)."""
    G = abs(d["GearRatio"])
    b = G * d["Kt"] / (d["R"] * J)
    a = (G ** 2 * d["Kt"] * d["Kb"] / d["R"] + d["Fv"]) / J
    kp = wn ** 2 / b
    kd = max(0.0, 2 * ZETA * wn - a) / b
    return {"Kp": kp, "Ki": kp * wn / 10 * period, "Kd": kd / period,
            "u_min": -d["V_max"], "u_max": d["V_max"]}


def effort_voltage(robot: Robot, joint: int) -> float:
    """The voltage at which the motor's torque reaches the joint's effort limit (V_max at most)."""
    d, limit = robot.drives[joint], robot.limits.get("EffortLimit", [0.0] * robot.n)[joint]
    v = limit * d["R"] / (abs(d["GearRatio"]) * d["Kt"]) if limit > 0 else math.inf
    return min(d["V_max"], v)


def pid_gains(robot: Robot, joint: int, period: float, J: float) -> tuple[dict, float]:
    """Starting PID gains (per sample) of one joint (0-based) and their closed loop's natural
    frequency: WN, or slower where WN's would answer a STEP beyond the effort limit."""
    d = robot.drives[joint]
    kind = robot.kinds[joint]
    step, most = STEP[kind], effort_voltage(robot, joint)

    def kick(wn):
        g = _gains(d, J, period, wn)
        return (g["Kp"] + g["Ki"] + g["Kd"]) * step
    wn = WN
    if kick(WN) > most:
        lo, hi = WN_MIN, WN  # kick grows with wn: bisect for the fastest loop inside the limit
        if kick(lo) > most:
            return _gains(d, J, period, lo), lo
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if kick(mid) <= most else (lo, mid)
        wn = lo
    return _gains(d, J, period, wn), wn


def controller_gains(robot: Robot, controller: str, joint: int, period: float, J: float) -> dict:
    """The starting gains of one joint's PID block for a controller: the PID's (pid, pidff);
    a PD of the same loop (pd-gravity: the model holds gravity, no integral needed); for
    computed torque a PD on the acceleration, which the model makes a double integrator
    (Kp = WN^2, Kd = 2 ZETA WN per second), bounded by what the drive gives the joint's
    inertia (the effort limit, else the motor's stall torque)."""
    gains, wn = pid_gains(robot, joint, period, J)
    if controller == "pd-gravity":
        return {**gains, "Ki": 0.0}
    if controller != "computed-torque":
        return gains
    d, limit = robot.drives[joint], robot.limits.get("EffortLimit", [0.0] * robot.n)[joint]
    stall = abs(d["GearRatio"]) * d["Kt"] * d["V_max"] / d["R"]
    most = (limit if 0 < limit < stall else stall) / J
    return {"Kp": WN ** 2, "Ki": 0.0, "Kd": 2 * ZETA * WN / period, "u_min": -most, "u_max": most}


def model_parameters(robot: Robot, error: float) -> dict:
    """The RobotModel's masses and inertias scaled by error (1: the plant's): a model that
    differs from the plant, as a real one does (the centres of mass are kept)."""
    rb = robot.rigid_body
    out = {f"mass[{i}]": m * error for i, m in enumerate(rb["mass"], start=1)}
    out.update({f"inertia[{i}]": x * error for i, x in enumerate(rb["inertia"], start=1)})
    return out


def gain_notes(robot: Robot, period: float, start: list[float]) -> list[str]:
    """Per joint whose starting gains are not WN's: what they are, and why."""
    notes = []
    for j, J in enumerate(_inertia(robot, start)):
        gains, wn = pid_gains(robot, j, period, J)
        kind = robot.kinds[j]
        step, unit = STEP[kind], ("rad", "m")[kind]
        name = robot.joint_names[j]
        if wn == WN_MIN and (gains["Kp"] + gains["Ki"] + gains["Kd"]) * step > effort_voltage(robot, j):
            notes.append(f"joint {name!r}: no starting gains keep a {step} {unit} step inside its effort limit "
                         f"(even a {WN_MIN / 2 / math.pi:.2g} Hz loop needs more); tune them (cosim tune)")
        elif wn < WN:
            notes.append(f"joint {name!r}: a {wn / 2 / math.pi:.2g} Hz loop (not {WN / 2 / math.pi:.2g} Hz) keeps a "
                         f"{step} {unit} step inside its effort limit")
    return notes


def _inertia(robot: Robot, start: list[float]) -> list[float]:
    """The diagonal of the joint-space inertia at the start pose."""
    import numpy as np
    T, offset = robot.coupling()
    return [float(x) for x in np.diag(robot.joint_inertia(T @ np.asarray(start) + offset))]


def _fmt(x) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, int):
        return str(x)
    return repr(float(x))  # the shortest text that reads back as the same number


def _table(values: dict) -> str:
    return "{ " + ", ".join(f"{toml_key(k)} = {_fmt(v)}" for k, v in values.items()) + " }"


def _controller(robot: Robot, controller: str, fmi: int, model_error: float) -> list[str]:
    """The controller's table, and the RobotModel's where it has one."""
    block, law = MODEL_CONTROLLERS.get(controller, ("ControllerPID", None))
    out = ["[components.controller]", f'fmu = "{block}_fmi{fmi}.fmu"']
    if law is not None:
        out.append("parameters = " + _table({"Law": law}))
    if controller in MODEL_CONTROLLERS:
        out += ["", "[components.model]", f'fmu = "RobotModel_fmi{fmi}.fmu"']
        if model_error != 1.0:
            out += [f"# the plant's masses and inertias x {_fmt(model_error)} (cosim system --model-error)",
                    "parameters = " + _table(model_parameters(robot, model_error))]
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
                trajectory: str | None = None, model_error: float = 1.0) -> str:
    """The system file's text; start: the start pose (default: robot.start_pose's), given to
    the Plant, every Joint and the Generator alike; trajectory: a CSV file (relative to the
    system file) whose reference takes the Generator's place (cosim.robot.trajectory); model_error:
    the RobotModel's masses and inertias over the plant's (model_parameters)."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller is one of {', '.join(CONTROLLERS)}, not {controller!r}")
    n = robot.n
    start = start_pose(robot) if start is None else start
    inertia = _inertia(robot, start)
    ff = controller in MODEL_CONTROLLERS
    if model_error != 1.0 and not ff:
        raise ValueError(f"a model error needs a controller with a model ({', '.join(MODEL_CONTROLLERS)}), "
                         f"not {controller!r}")
    title = f"{robot.name}, {TITLES[controller]}"
    out = [f"# The paper's Fig. 18 for the {n} joints of {robot.urdf.name}, generated by",
           f"#   {command or 'cosim system'}",
           "# The Joints' conversions are the Plant's drive data (a Joint that disagrees with the",
           "# Plant is refused at load); the PID gains are a starting point (cosim/generate.py), to",
           "# refine with `cosim analyze` or `cosim tune`.",
           f"name = {json.dumps(title)}",
           f"period = {_fmt(period)}",
           f"stop_time = {_fmt(stop_time)}",
           f'fmu_dir = "{fmu_dir}"',
           "# the URDF's names of the Generator's targets (moveTo = { name = target } in a scenario)",
           "joints = [" + ", ".join(json.dumps(name) for name in robot.joint_names) + "]",
           "", "connections = [", "    # the cards (here the plant) to the joints"]
    out += [f'    "plant.encoder[{i}] -> joint{i}.DisplacementSensor", "plant.index[{i}] -> joint{i}.IndexSensor",'
            for i in range(1, n + 1)]
    out.append("    # the joints to the sensor, eq. (4)")
    out += [f'    "joint{i}.Position -> sensor.Position[{i}]", "joint{i}.Displacement -> sensor.Displacement[{i}]",'
            for i in range(1, n + 1)]
    out += ["    # the controller and its PIDs (paper, Fig. 13)",
            '    "sensor.sensor -> controller.sensor",', '    "generator.reference -> controller.reference",']
    if ff:
        out += ['    "controller.In_model -> model.In",', '    "model.Out -> controller.Out_model",']
    out += [f'    "controller.Ref[{i}] -> pid{i}.Ref", "controller.Sen[{i}] -> pid{i}.Sen", "pid{i}.Out -> controller.Out[{i}]",'
            for i in range(1, n + 1)]
    out += ["    # the actuator, eq. (5), back to the joints and the cards", '    "controller.act -> actuator.act",']
    out += [f'    "actuator.Voltage[{i}] -> joint{i}.Voltage", "joint{i}.VoltageActuator -> plant.voltage[{i}]",'
            for i in range(1, n + 1)]
    out += [f'    "joint{i}.ActuatorOn -> plant.enable[{i}]", "joint{i}.BrakeOn -> plant.brake[{i}]",'
            for i in range(1, n + 1)]
    initial = {f"InitialPos[{i}]": q for i, q in enumerate(start, start=1)}
    out += ["]", "", "[components.plant]", f'fmu = "Plant_fmi{fmi}.fmu"', "parameters = " + _table(initial)]
    for i, (name, d) in enumerate(zip(robot.joint_names, robot.drives), start=1):
        out += ["", f"[components.joint{i}]           # {name}", f'fmu = "Joint_fmi{fmi}.fmu"',
                "parameters = " + _table({"GearRatio": d["GearRatio"], "CountsPerRev": d["CountsPerRev"],
                                          "InitialPos": start[i - 1], "Brake": False})]
    out += ["", "[components.sensor]", f'fmu = "SensorMux_fmi{fmi}.fmu"',
            "parameters = " + _table({"SamplePeriod": period}),
            "", *_generator(robot, fmi, initial, start, trajectory),
            "", *_controller(robot, controller, fmi, model_error)]
    for i in range(1, n + 1):
        out += ["", f"[components.pid{i}]", f'fmu = "PID_fmi{fmi}.fmu"',
                "parameters = " + _table(controller_gains(robot, controller, i - 1, period, inertia[i - 1]))]
    out += ["", "[components.actuator]", f'fmu = "ActuatorDemux_fmi{fmi}.fmu"', "", "[record]",
            "desired = [" + ", ".join(f'"generator.reference[{i}]"' for i in range(1, n + 1)) + "]",
            "measured = [" + ", ".join(f'"joint{i}.Position"' for i in range(1, n + 1)) + "]",
            "# the drives per joint (cosim plot RUN draws them)",
            "signals = [" + ", ".join(f'"plant.{s}[{i}]"' for s in ("q", "tau_motor", "current", "voltage")
                                      for i in range(1, n + 1)) + "]"]
    return "\n".join(out) + "\n"
