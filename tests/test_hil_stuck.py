"""The gateway's stuck-encoder check (hil/motion.py) in simulated time only: a card's encoder
stuck at several instants of Table 2, on either joint, trips within 0.1 s of the moment the
voltage sent would move the joint; a joint that is braked, switched off, in its stop, held by
friction or held against gravity at rest never trips, although its encoder does not count.

The reference is the motor equation and the robot's gravity as an independent model sees them,
derived here by hand: at rest the motor's torque is G Kt v / R (no back-EMF at qd = 0), gravity
asks g(q) (pinocchio's computeGeneralizedGravity on the URDF) and Coulomb friction holds up to
Fc (janus.motors.toml): a joint at rest breaks away once |G Kt v / R - g(q)| > Fc."""
import re
import tomllib

import numpy as np
import pytest

from cosim.core import master
from cosim.core.fmu import FMU
from cosim.files import scenario
import hil
from hil import Faults, Gateway
from test_hil import JANUS, H, hil_run, safe_frames

MOTORS = tomllib.loads((JANUS / "janus.motors.toml").read_text())
DRIVES = [MOTORS["pan"], MOTORS["tilt"]]
LATENCY = 0.1  # s of simulated time, the bound


def motor_gain(j: int) -> float:
    """N.m per V at standstill: G Kt / R."""
    d = DRIVES[j - 1]
    return d["GearRatio"] * d["Kt"] / d["R"]


def gravity(q) -> np.ndarray:
    """The torques that hold Janus still at q, from pinocchio."""
    import pinocchio as pin
    model = pin.buildModelFromUrdf(str(JANUS / "janus.urdf"))
    return np.asarray(pin.computeGeneralizedGravity(model, model.createData(), np.asarray(q, dtype=float)))


def breakaway(res, j: int, since: float) -> float | None:
    """The first sample at or after `since` whose voltage on joint j would move it from rest."""
    for k in np.flatnonzero(res.time >= since - 1e-9):
        v = max(-24.0, min(24.0, res[f"actuator.Voltage[{j}]"][k]))
        g = gravity([res["plant.q[1]"][k], res["plant.q[2]"][k]])[j - 1]
        if abs(motor_gain(j) * v - g) > DRIVES[j - 1]["Fc"]:
            return float(res.time[k])
    return None


#: (joint, the instant its encoder sticks) over Table 2: at rest before a move (3 s, 16 s, 37 s),
#: at a move's slow start (6 s), in the middle of a move (10 s), near a move's end (14 s) and in
#: the fast move 5 (48 s). The tilt's five took 0.31 to 0.61 s before the check knew gravity at
#: the pose; the pan's and the tilt's others (20, 30 and 40 s too) passed then and pass now: left
#: out, each case runs Table 2 up to its instant.
STUCK = [(1, 3.0), (1, 6.0), (1, 48.0)] + [(2, t) for t in (3.0, 6.0, 10.0, 14.0, 16.0, 37.0)]


@pytest.fixture(scope="module")
def plant_fmus(janus):
    return janus.paths[0].parent


def assert_trips_in_time(plant_fmus, joint, at, profile="aic"):
    sc = scenario.load(JANUS / "table2.toml")
    start = next((c.time for c in sc.commands if c.time > at), 60.0) if at in (3.0, 16.0, 37.0) else at
    res, gw, trace = hil_run(plant_fmus, f"stuck-{profile}-{joint}-{at}", start + 2.0, sc, Faults(stuck=(joint, at)),
                             profile=profile)
    assert isinstance(res, master.RunError), f"joint {joint}'s encoder stuck at {at} s went unnoticed"
    assert f"joint {joint}'s encoder has not counted" in str(res), str(res)
    tripped = float(re.search(r"at t = (\S+) s", str(res)).group(1))
    moving = breakaway(res.results, joint, at)
    assert moving is not None and moving <= tripped, (moving, tripped)
    assert tripped - moving <= LATENCY + 1e-9, f"tripped at {tripped} s, the joint moving from {moving} s"
    assert set(safe_frames(trace, gw.protocol, 0)) == {1, 2}


@pytest.mark.parametrize("joint, at", STUCK, ids=[f"joint{j}-{t:g}s" for j, t in STUCK])
def test_a_stuck_encoder_trips_within_a_tenth_of_a_second_of_a_moving_command(plant_fmus, joint, at):
    assert_trips_in_time(plant_fmus, joint, at)


@pytest.mark.parametrize("joint, at", [(1, 6.0), (2, 3.0), (2, 6.0), (2, 16.0)],
                         ids=["joint1-6s", "joint2-3s", "joint2-6s", "joint2-16s"])
def test_a_stuck_encoder_of_a_cia402_drive_trips_as_fast(plant_fmus, joint, at):
    """The same check on the CiA 402 profile (the drive's position counts through its TPDO)."""
    assert_trips_in_time(plant_fmus, joint, at, profile="cia402")


# ---------------------------------------------------------------- no trip where the joint rightly does not turn

def drive(plant_fmus, name, seconds, inputs, faults=None, gateway=None):
    """The gateway against the emulated cards, its inputs given per sample by inputs(t, gw) ->
    {port: value}; returns the gateway after `seconds` of simulated time (a HilFault raises)."""
    gw = Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel=name, **(gateway or {}))
    emulator = gw.emulator(FMU(plant_fmus / "Plant_fmi2.fmu").instantiate("cards"), H,
                           dict(interface="virtual", channel=name), faults=faults)
    ports = ["voltage[1]", "voltage[2]", "enable[1]", "enable[2]", "brake[1]", "brake[2]"]
    read, write = gw.reader(["encoder[1]", "encoder[2]", "q[1]", "q[2]"]), gw.writer(ports)
    hold = gravity([0.0, 0.0])[1] / motor_gain(2)  # the tilt held against gravity unless inputs say
    with emulator:
        gw.initialize(0.0, H)
        try:
            for k in range(round(seconds / H)):
                t = k * H
                read()
                given = {"enable[1]": True, "enable[2]": True, "brake[1]": False, "brake[2]": False,
                         "voltage[1]": 0.0, "voltage[2]": hold, **inputs(t, gw)}
                write([given[p] for p in ports])
                gw.step(t, H)
        finally:
            gw.terminate()
    return gw


def _held_by_friction(j):
    """A steady voltage whose torque is 0.8 Fc beyond what gravity asks at the start pose."""
    def inputs(t, gw):
        g = gravity([0.0, 0.0])[j - 1]
        return {f"voltage[{j}]": (g + 0.8 * DRIVES[j - 1]["Fc"]) / motor_gain(j)}
    return inputs


def _gravity_compensated(heavier):
    """The tilt held at rest by the voltage gravity asks of a robot `heavier` times the URDF's
    (a PID's integral holding a robot whose masses the URDF has wrong)."""
    return lambda t, gw: {"voltage[2]": heavier * gravity([0.0, 0.0])[1] / motor_gain(2)}


NO_TRIP = {
    "pan-held-by-friction": _held_by_friction(1),
    "tilt-held-by-friction": _held_by_friction(2),
    "tilt-gravity-compensated": _gravity_compensated(1.0),
    "tilt-gravity-compensated-robot-8pc-heavier": _gravity_compensated(1.08),
    "tilt-gravity-compensated-robot-8pc-lighter": _gravity_compensated(0.92),
    "tilt-braked-at-12V": lambda t, gw: {"voltage[2]": 12.0, "brake[2]": True},
    "both-switched-off-at-12V": lambda t, gw: {"voltage[1]": 12.0, "voltage[2]": -12.0,
                                               "enable[1]": False, "enable[2]": False},
    "tilt-braked-by-the-operator": lambda t, gw: (gw.override.__setitem__(("brake", 1), True),
                                                  {"voltage[2]": -12.0})[1],
}


@pytest.mark.parametrize("case", list(NO_TRIP))
def test_no_stuck_encoder_fault_where_the_joint_rightly_does_not_turn(plant_fmus, case):
    """Both encoders stuck from the start, 3 s: the check never trips, whatever the Plant's
    regularised friction lets the emulated joint creep."""
    gw = drive(plant_fmus, f"no-trip-{case}", 3.0, NO_TRIP[case], Faults(stuck=(1, 0.0)))
    gw2 = drive(plant_fmus, f"no-trip2-{case}", 3.0, NO_TRIP[case], Faults(stuck=(2, 0.0)))
    assert gw.safe and gw2.safe


def test_the_no_trip_harness_trips_above_the_hold(plant_fmus):
    """The harness's counterpart: the tilt's encoder stuck and a voltage 0.15 N.m beyond what
    gravity and friction hold at rest trips within 0.1 s."""
    g, fc = gravity([0.0, 0.0])[1], DRIVES[1]["Fc"]
    seen = []

    def inputs(t, gw):
        seen.append(t)
        return {"voltage[2]": (g + fc + 0.15) / motor_gain(2)}
    with pytest.raises(hil.HilFault, match="joint 2's encoder has not counted"):
        drive(plant_fmus, "harness-trips", 1.0, inputs, Faults(stuck=(2, 0.0)))
    assert seen[-1] <= LATENCY


def test_no_stuck_encoder_fault_pushing_into_a_stop(plant_fmus):
    """The tilt pushed into its URDF stop (at 5 rad) at 6 V, its encoder counting: once there
    it does not count, and the check knows the stop."""
    def inputs(t, gw):
        return {"voltage[2]": 6.0, "voltage[1]": -6.0}
    gw = drive(plant_fmus, "into-the-stop", 6.0, inputs)
    assert gw.values["q[2]"] > 4.98 and gw.values["q[1]"] < -4.98 and gw.safe


def test_no_stuck_encoder_fault_in_table_2_with_pid_and_feedforward(plant_fmus):
    """The whole of Table 2 with PID + feedforward (the tilt held against gravity at rest by the
    model's feedforward between the moves, 0-5 s, 15-17 s, ...) through the gateway: no trip."""
    from test_hil import pidff_hil
    sc = scenario.load(JANUS / "table2.toml")
    res, gw, trace = hil_run(plant_fmus, "pidff-table2", 60.0, sc, spec=pidff_hil(plant_fmus))
    assert not isinstance(res, master.RunError), str(res)
    assert len(res) == 6001 and gw.safe is True


def _pan_at(fc_times):
    """A steady voltage on the pan (no gravity about its vertical axis) of fc_times its Fc."""
    return lambda t, gw: {"voltage[1]": fc_times * DRIVES[0]["Fc"] / motor_gain(1)}


def test_the_friction_margin_is_the_trade_between_stiction_and_latency(plant_fmus):
    """A joint whose static friction is 1.5 times the catalogue's Fc holds at 1.4 Fc: the default
    margin (1.1) takes that for a stuck encoder; `friction_margin = 1.6` does not, and still
    trips once the voltage beats 1.6 Fc."""
    with pytest.raises(hil.HilFault, match="joint 1's encoder has not counted"):
        drive(plant_fmus, "stiction-default", 1.0, _pan_at(1.4), Faults(stuck=(1, 0.0)))
    gw = drive(plant_fmus, "stiction-wide", 1.0, _pan_at(1.4), Faults(stuck=(1, 0.0)), {"friction_margin": 1.6})
    assert gw.safe
    with pytest.raises(hil.HilFault, match="joint 1's encoder has not counted"):
        drive(plant_fmus, "stiction-wide-trips", 1.0, _pan_at(1.8), Faults(stuck=(1, 0.0)), {"friction_margin": 1.6})


@pytest.mark.parametrize("margins, message", [({"friction_margin": 0.5}, "friction_margin is a number of at least 1, not 0.5"),
                                              ({"gravity_margin": "x"}, "gravity_margin is a number of at least 0, not 'x'")])
def test_a_margin_out_of_range_is_one_sentence(margins, message):
    from cosim.core.component import ComponentError
    with pytest.raises(ComponentError, match=f"^plant: {message}$"):
        Gateway("plant", str(JANUS / "janus.urdf"), **margins)
