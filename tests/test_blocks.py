"""The controller blocks against independent implementations of the paper's equations."""
import math

import numpy as np
import pytest

from cosim.core.fmu import FMU

H = 0.01


def instance(built, block, fmi, name="x", **parameters):
    c = FMU(built.path(block, fmi)).instantiate(name, parameters)
    c.initialize(0.0, H)
    return c


def pid_reference(kp, ki, kd, lo, hi, refs, sens):
    """Eq. (6) of the paper, written out again."""
    e1 = e2 = u1 = 0.0
    out = []
    for r, s in zip(refs, sens):
        e = r - s
        u = u1 + kp * (e - e1) + ki * e + kd * (e - 2 * e1 + e2)
        u = min(max(u, lo), hi)
        out.append(u)
        e2, e1, u1 = e1, e, u
    return out


def test_pid_matches_equation_6(janus, fmi):
    rng = np.random.default_rng(6)
    kp, ki, kd = 3.7, 0.45, 12.0
    pid = instance(janus, "PID", fmi, Kp=kp, Ki=ki, Kd=kd, u_min=-2.0, u_max=1.5)
    refs, sens = rng.normal(0, 1, 400), rng.normal(0, 1, 400)
    out = []
    for k, (r, s) in enumerate(zip(refs, sens)):
        pid.set(Ref=r, Sen=s)
        out.append(pid.get("Out"))
        pid.step(k * H, H)
    expected = pid_reference(kp, ki, kd, -2.0, 1.5, refs, sens)
    assert np.max(np.abs(np.array(out) - expected)) <= 1e-12
    assert min(out) == -2.0 and max(out) == 1.5  # saturation was exercised
    pid.terminate()


def test_two_instances_are_independent(janus, fmi):
    fmu = FMU(janus.path("PID", fmi))
    a, b = fmu.instantiate("pid1", {"Kp": 2.0, "Ki": 0.1}), fmu.instantiate("pid2", {"Kp": -5.0, "Kd": 1.0})
    a.initialize(0.0, H)
    b.initialize(0.0, H)
    rng = np.random.default_rng(1)
    refs, sens = rng.normal(size=50), rng.normal(size=50)
    out_a, out_b = [], []
    for k in range(50):  # interleaved
        a.set(Ref=refs[k], Sen=sens[k])
        b.set(Ref=-refs[k], Sen=2 * sens[k])
        out_a.append(a.get("Out"))
        out_b.append(b.get("Out"))
        a.step(k * H, H)
        b.step(k * H, H)
    assert out_a == pytest.approx(pid_reference(2.0, 0.1, 0.0, -24, 24, refs, sens), abs=1e-12)
    assert out_b == pytest.approx(pid_reference(-5.0, 0.0, 1.0, -24, 24, -refs, 2 * sens), abs=1e-12)
    a.terminate()
    b.terminate()


def test_joint_signs_gear_and_initial_position(janus, fmi):
    j = instance(janus, "Joint", fmi, ActuatorSign=-1, SensorSign=-1, GearRatio=66.0,
                 CountsPerRev=2000, InitialPos=0.5, Brake=False)
    per_count = 2 * math.pi / (2000 * 66.0)
    counts = [0, 100, 250, -40]
    previous = 0
    for k, c in enumerate(counts):
        j.set(DisplacementSensor=c, Voltage=3.0, IndexSensor=(k == 2), BrakeApply=True)
        disp, pos, volt, index, brake = j.get("Displacement", "Position", "VoltageActuator",
                                              "Index", "BrakeOn")
        assert disp == pytest.approx(-(c - previous) * per_count, rel=1e-14)
        assert pos == pytest.approx(0.5 - c * per_count, rel=1e-12)
        assert volt == -3.0
        assert index == (k == 2)
        assert brake is False  # the joint has no brake
        previous = c
        j.step(k * H, H)
    # the card's 32-bit counter wraps: the displacement is still the 20 counts moved
    for k, c in enumerate([2**30, 2**31 - 10]):
        j.set(DisplacementSensor=c)
        j.step((len(counts) + k) * H, H)
    j.set(DisplacementSensor=-(2**31) + 10)
    assert j.get("Displacement") == pytest.approx(-20 * per_count, rel=1e-12)
    j.terminate()


def test_joint_brake_and_motor_switches(janus, fmi):
    j = instance(janus, "Joint", fmi, Brake=True)
    j.set(BrakeApply=True, MotorOn=False)
    assert j.get("BrakeOn", "ActuatorOn") == [True, False]
    j.terminate()


def test_sensor_mux_is_equation_4(janus, fmi):
    m = instance(janus, "SensorMux", fmi, SamplePeriod=0.01)
    m.set(**{"Position[1]": 0.3, "Position[2]": -1.2, "Displacement[1]": 0.001, "Displacement[2]": -0.002})
    assert m.get("sensor[1]", "sensor[2]", "sensor[3]", "sensor[4]") == pytest.approx([0.3, -1.2, 0.1, -0.2])
    m.terminate()


def test_controller_routes_and_demux(janus, fmi):
    c = instance(janus, "ControllerPID", fmi)
    c.set(**{f"reference[{k}]": 10.0 + k for k in range(1, 7)},
          **{f"sensor[{k}]": 20.0 + k for k in range(1, 5)}, **{"Out[1]": 1.5, "Out[2]": -2.5})
    assert c.get("Ref[1]", "Ref[2]", "Sen[1]", "Sen[2]", "act[1]", "act[2]") == [11, 12, 21, 22, 1.5, -2.5]
    d = instance(janus, "ActuatorDemux", fmi)
    d.set(**{"act[1]": 4.0, "act[2]": -1.0})
    assert d.get("Voltage[1]", "Voltage[2]") == [4.0, -1.0]
    c.terminate()
    d.terminate()


def run_generator(gen, commands, stop):
    """commands: {time: (targets, duration)}; returns times and the reference rows."""
    rows, times, counter = [], [], 0
    names = [f"reference[{k}]" for k in range(1, 7)]
    read = gen.reader(names)
    for k in range(int(round(stop / H)) + 1):
        t = k * H
        for tc, (target, duration) in commands.items():
            if abs(t - tc) < H / 2:
                counter += 1
                gen.set(**{"target[1]": target[0], "target[2]": target[1]}, duration=duration,
                        command=counter)
        rows.append(read())
        times.append(t)
        gen.step(t, H)
    return np.array(times), np.array(rows)


def test_generator_reaches_targets_at_the_commanded_time(janus, fmi):
    gen = instance(janus, "Generator", fmi)
    t, ref = run_generator(gen, {0.5: ((1.0, -2.0), 2.0)}, 4.0)
    at_end = np.argmin(np.abs(t - 2.5))
    assert ref[at_end, :2] == pytest.approx([1.0, -2.0], abs=1e-12)
    assert ref[at_end, 2:4] == pytest.approx([0, 0], abs=1e-12)
    before = np.argmin(np.abs(t - 2.49))
    assert abs(ref[before, 0] - 1.0) > 1e-9  # not there early
    assert np.all(ref[t <= 0.5, :2] == 0)
    # the velocity is the derivative of the position (quintic peak 1.875 d / T)
    assert np.max(ref[:, 2]) == pytest.approx(1.875 * 1.0 / 2.0, rel=1e-3)
    gen.terminate()


def test_generator_replans_mid_motion_without_jumps(janus, fmi):
    gen = instance(janus, "Generator", fmi)
    t, ref = run_generator(gen, {0.0: ((2.0, 2.0), 2.0), 1.0: ((-1.0, 0.5), 1.5)}, 3.0)
    q, qd, qdd = ref[:, 0], ref[:, 2], ref[:, 4]
    # continuous position, velocity and acceleration: no sample-to-sample jump beyond what the
    # next derivative allows over one sample
    assert np.max(np.abs(np.diff(q))) <= np.max(np.abs(qd)) * H * 1.01
    assert np.max(np.abs(np.diff(qd))) <= np.max(np.abs(qdd)) * H * 1.01
    jerk_bound = np.max(np.abs(np.diff(qdd))) / H
    assert jerk_bound < 200
    k = np.argmin(np.abs(t - 1.0))
    assert qd[k] > 0.5  # it was moving when the new command came
    end = np.argmin(np.abs(t - 2.5))
    assert ref[end, :2] == pytest.approx([-1.0, 0.5], abs=1e-12)
    assert ref[end, 2:] == pytest.approx([0, 0, 0, 0], abs=1e-12)
    gen.terminate()


def test_generator_refuses_a_zero_duration(janus, fmi):
    from cosim.core.component import ComponentError
    gen = instance(janus, "Generator", fmi)
    gen.set(duration=0.0, command=1)
    with pytest.raises(ComponentError, match="duration must be positive"):
        gen.step(0.0, H)
