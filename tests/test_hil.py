"""HIL on python-can's virtual bus: the gateway against the emulated cards equals the simulation,
every fault ends in the safe state within one period with the results and the trace kept, the
protocol round-trips at its extremes, python-can's configuration is honoured, the console
steers a running loop."""
import csv
import gc
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest

from cosim.core import master
from cosim.files import scenario, system
from cosim.core.component import Component, ConfigurationError
from cosim.core.fmu import FMU
from cosim.core.results import Results
import hil
import hil.drive402
from hil import CardEmulator, Faults, Gateway, Protocol
from hil.console import Client
from hil.gateway import plant_ports
from hil.protocol import frame_bits
from conftest import janus_files, slow_heartbeat

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"
H = 0.01


@pytest.fixture
def fmus(janus):
    return janus.paths[0].parent


def record(spec):
    return list(dict.fromkeys(spec.desired + spec.measured + spec.signals))


CIA402 = str(Path(hil.__file__).parent / "cia402.toml")
PROFILES = {"aic": {}, "cia402": {"mapping": CIA402}}


@pytest.fixture(params=list(PROFILES))
def profile(request):
    """The card profile: the AIC cards of the paper, or CiA 402 drives."""
    return request.param


def hil_run(fmus, channel, stop, sc=None, faults=None, extra=None, gateway=None, profile="aic", before=None,
            emulator_fails=False, sampled=None, spec=None, hardware=None):
    """The HIL system (pid-hil.toml, unless spec) against emulated cards, unpaced; returns
    (results or RunError, gateway, trace). extra components come after the system's, `before`
    ones before them. hardware: (the Plant's parameters, the cards' own mapping), the robot and
    cards behind the bus as they are, whatever the gateway's mapping says of them."""
    spec = spec or system.load(JANUS / "pid-hil.toml", fmus)
    # the emulator runs in lockstep with the gateway: nothing here depends on the host's load
    options = {**PROFILES[profile], **(gateway or {})}
    spec.components["plant"].parameters.update(interface="virtual", channel=channel, **options)
    comps = {**(before or {}), **system.instantiate(spec), **(extra or {})}
    gw = comps["plant"]
    trace = []
    gw.listeners.append(trace.append)
    bus = dict(interface="virtual", channel=channel)
    if hardware is None:
        emulator = gw.emulator(FMU(fmus / "Plant_fmi2.fmu").instantiate("cards"), spec.period, bus, faults=faults)
    else:
        wiring, cards = hardware
        kind = hil.drive402.Drive402Emulator if isinstance(cards, hil.drive402.Cia402Profile) else CardEmulator
        emulator = gw._attach(kind(FMU(fmus / "Plant_fmi2.fmu").instantiate("cards", wiring), cards, spec.period, bus),
                              bus)
    for c in (extra or {}).values():
        c.gateway = gw
    gc.collect()
    gc.disable()  # as hil run does: no collection in the middle of a cycle
    try:
        with emulator:
            sampler = master.Sampler(comps, spec.connections, spec.period)
            if sampled is not None:  # a console over this sampler (the Operator's)
                sampled(sampler)
            try:
                res = sampler.run(stop, record(spec) + (sampled.record if sampled else []), sc)
            except master.RunError as e:
                res = e
    finally:
        gc.enable()
    assert (emulator.error is None) != emulator_fails, emulator.error
    return res, gw, trace


@pytest.fixture(scope="module")
def table2_simulated(janus):
    """Table 2's 60 s simulated (pid.toml, no gateway): the reference of both card profiles."""
    spec = system.load(JANUS / "pid.toml", janus.paths[0].parent)
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period)
    return sampler.run(60.0, record(spec), scenario.load(JANUS / "table2.toml"))


def test_hil_against_emulated_cards_equals_the_simulation(fmus, profile, table2_simulated):
    """Table 2, 60 s. The voltage frames carry 1 mV: the trajectories differ by a fraction of an
    encoder count, so the positions the Joints measure agree to one count, 2 pi / (G CPR)."""
    sc = scenario.load(JANUS / "table2.toml")
    ref = table2_simulated
    res, gw, trace = hil_run(fmus, f"equivalence-{profile}", 60.0, sc, profile=profile)
    assert not isinstance(res, master.RunError), str(res)
    assert len(res) == len(ref) == 6001 and np.array_equal(res.time, ref.time)
    for j, gear in ((1, 66.0), (2, 111.0)):
        count = 2 * math.pi / (gear * 2000)
        assert np.max(np.abs(res[f"joint{j}.Position"] - ref[f"joint{j}.Position"])) <= 1.01 * count
        # the gateway's q is the encoder's, within half a count of the Plant's exact one
        assert np.max(np.abs(res[f"plant.q[{j}]"] - ref[f"plant.q[{j}]"])) <= 1.51 * count
        assert np.max(np.abs(res[f"actuator.Voltage[{j}]"] - ref[f"actuator.Voltage[{j}]"])) < 0.05
    assert gw.safe is True
    # per card and cycle no more frames than the paper's request, reply and voltage
    frames = {"aic": 2 * (frame_bits(1) + frame_bits(6) + frame_bits(2)),
              "cia402": frame_bits(0) + 2 * (frame_bits(6) + frame_bits(4))}  # SYNC, TPDO, RPDO
    assert np.median(gw.stats.bits) == frames[profile]


def safe_frames(trace, protocol, after):
    """For every card, the place in the trace of the first actuator-off + brake-on command at
    or after place `after` (the order of the frames, not their times: no test here depends on
    how busy the host is)."""
    first = {}
    if not hasattr(protocol, "signal"):  # CiA 402: RPDO1 with "disable voltage" and the brake bit
        for k, m in enumerate(trace):
            node = m.arbitration_id - 0x200
            cw = int.from_bytes(bytes(m.data[:2]), "little") if 1 <= node <= 127 and len(m.data) >= 2 else None
            if cw is not None and k >= after and cw & 0x0F == 0 and cw & 0x8000:
                first.setdefault(node, k)
        return first
    s = protocol.signal
    for k, m in enumerate(trace):
        node = protocol.node_of("command", m.arbitration_id)
        if node is None or k < after:
            continue
        v = protocol.codec["command"].decode(m.data)
        if not v[s["actuator_on"]] and v[s["brake_apply"]]:
            first.setdefault(node, k)
    return first


NO_REPLY = {"aic": "no sensor reply from card", "cia402": "no TPDO from drive"}


DEADLINE = {"deadline": 0.5}  # of the period: a missing reply is found within the sample


@pytest.mark.parametrize("faults, gateway, message", [
    (Faults(silent=(2, 0.5)), DEADLINE, ("{no_reply}", "2 (joint 2) within")),  # card 1 too if the host stalls
    (Faults(bus_off=0.5), DEADLINE, "{no_reply} 1 (joint 1), "),
    (Faults(corrupt=(1, 0.5)), {}, "joint 1's encoder jumped"),
    (Faults(delay=0.006, start=0.5), DEADLINE, ("replied 6.0 ms after", "past the 5 ms deadline")),
    (Faults(drop=0.02, start=0.3, seed=3), DEADLINE, "{no_reply}"),
    (Faults(stuck=(1, 0.5)), {}, "joint 1's encoder has not counted"),
], ids=["silent", "bus-off", "corrupt", "delay", "drop", "stuck"])
def test_every_fault_ends_in_the_safe_state_within_one_period(fmus, profile, faults, gateway, message):
    sc = scenario.load(JANUS / "table2.toml")
    sc.commands[0].time, sc.commands[0].duration = 0.1, 0.6  # moving fast when the fault comes
    res, gw, trace = hil_run(fmus, f"fault-{profile}-{id(faults)}", 3.0, sc, faults, gateway=gateway,
                             profile=profile)
    assert isinstance(res, master.RunError), "the fault went unnoticed"
    for part in (message if isinstance(message, tuple) else (message,)):
        assert part.format(no_reply=NO_REPLY[profile]) in str(res)
    assert "\n" not in str(res)
    samples = len(res.results)
    assert 0 < samples < 300  # what came before the fault is kept
    # the sample in which the fault was found began with its requests (a SYNC for CiA 402); the
    # safe state comes before another sample's
    requests = [k for k, m in enumerate(trace) if m.arbitration_id == 0x80] if profile == "cia402" else \
        [k for k, m in enumerate(trace) if gw.protocol.node_of("request", m.arbitration_id)][::2]
    faulty = requests[samples]
    first = safe_frames(trace, gw.protocol, faulty)
    assert set(first) == {1, 2}, "every card gets actuator off and brake on"
    assert requests[samples + 1:samples + 2] == [] or max(first.values()) < requests[samples + 1], (first, faulty)


def test_an_exception_in_any_component_ends_in_the_safe_state(fmus, profile):
    res, gw, trace = hil_run(fmus, f"exception-{profile}", 2.0, extra={"boom": Saboteur("boom", _boom, at=0.3)},
                             profile=profile)
    assert isinstance(res, master.RunError) and "RuntimeError: a component failed" in str(res)
    assert len(res.results) == 31
    assert gw.safe is True and set(safe_frames(trace, gw.protocol, 0)) == {1, 2}


def test_the_emulated_watchdog_trips_when_voltages_stop(fmus):
    """Requests without voltages: after 3 periods the card reports its watchdog and holds the
    joint (power stage off, brake on) until ClearFault."""
    protocol = Protocol(None, 2)
    with CardEmulator(FMU(fmus / "Plant_fmi2.fmu").instantiate("cards"), protocol, H,
                      dict(interface="virtual", channel="watchdog")) as emulator, \
            can.Bus(interface="virtual", channel="watchdog") as bus:
        s = protocol.signal
        replies = []
        for k in range(6):
            bus.send(can.Message(arbitration_id=protocol.frame_id("request", 1), is_extended_id=False,
                                 data=protocol.codec["request"].encode({s["sequence"]: k})))
            msg = bus.recv(timeout=30)  # the emulator's thread answers: a guard against a hang, no deadline
            replies.append(protocol.codec["reply"].decode(msg.data))
        assert [r[s["watchdog"]] for r in replies] == [0, 0, 0, 1, 1, 1]
        assert replies[-1][s["actuator_on"]] == 0 and replies[-1][s["brake_on"]] == 1
        assert emulator.cycles == 5


def reversed_mapping(tmp_path, profile, joint1):
    """The profile's mapping with [[joint]] tables: joint 1's keys as given, joint 2 node 2."""
    import shutil
    source = Path(hil.__file__).parent
    for name in ("cia402.eds", "aic.dbc"):
        shutil.copy(source / name, tmp_path / name)
    mapping = tmp_path / f"{profile}-reversed.toml"
    mapping.write_text((source / f"{profile}.toml").read_text() +
                       f"\n[[joint]]\nnode = 1\n{joint1}\n[[joint]]\nnode = 2\n")
    return str(mapping)


@pytest.mark.parametrize("tell", ["polarity = -1\nencoder = -1", "polarity = -1"])
def test_a_drive_reversed_in_itself_runs_as_the_simulation_once_the_mapping_says_so(fmus, profile, tmp_path,
                                                                                      table2_simulated, tell):
    """Joint 1's drive turns and counts backwards (a CiA 402 drive reversed by its own 0x607E,
    or a motor and an encoder wired the other way round): behind the bus the Plant FMU with
    EncoderPolarity[1] = MotorPolarity[1] = -1, and cards of the default mapping. The gateway's
    mapping says polarity = -1 (a positive voltage turns it backwards) and encoder = -1 (it
    counts backwards): Table 2 runs as the simulation of the robot wired straight, to one count.
    Told only the polarity (all there was), the loop feeds back positively: the gateway stops it
    (the joint runs away, faster than it can turn in a period)."""
    cards = hil.drive402.Cia402Profile.load(CIA402, 2) if profile == "cia402" else Protocol(None, 2)
    mapping = reversed_mapping(tmp_path, profile, tell)
    res, gw, trace = hil_run(fmus, f"reversed-{profile}-{len(tell)}", 10.0, scenario.load(JANUS / "table2.toml"),
                             gateway={"mapping": mapping},
                             hardware=({"EncoderPolarity[1]": -1, "MotorPolarity[1]": -1}, cards))
    if "encoder" not in tell:
        assert isinstance(res, master.RunError), "a joint fed back positively ran to the end"
        return
    assert not isinstance(res, master.RunError), str(res)
    ref = table2_simulated
    for j, gear in ((1, 66.0), (2, 111.0)):
        count = 2 * math.pi / (gear * 2000)
        assert np.max(np.abs(res[f"joint{j}.Position"] - ref[f"joint{j}.Position"][:1001])) <= 1.01 * count


def test_protocol_round_trips_at_its_extremes():
    import cantools
    p = Protocol(None, 2)
    s = p.signal
    db = cantools.database.load_file(str(Path(p.path).parent / "aic.dbc"))
    cases = {"reply": [{s["encoder"]: e, s["index"]: i, s["actuator_on"]: 1, s["brake_on"]: 0, s["fault"]: 0,
                        s["watchdog"]: i, s["sequence"]: q}
                       for e, i, q in ((2 ** 31 - 1, 1, 255), (-2 ** 31, 0, 0), (-1, 1, 7), (0, 0, 128))],
             "voltage": [{s["voltage"]: v} for v in (0.0, 24.0, -24.0, 32.767, -32.768, 0.0015, -0.0004)],
             "command": [{s["actuator_on"]: a, s["brake_apply"]: b, s["clear_fault"]: c}
                         for a in (0, 1) for b in (0, 1) for c in (0, 1)],
             "request": [{s["sequence"]: q} for q in (0, 1, 255)]}
    for role, values in cases.items():
        codec = p.codec[role]
        ref = db.get_message_by_name(codec.name)
        for v in values:
            data = codec.encode(v)
            assert data == ref.encode(v, scaling=True, strict=False), (role, v)
            back = codec.decode(data)
            assert back == pytest.approx(ref.decode(data, decode_choices=False)), (role, v)
    # saturation: a voltage beyond the signal's range is clamped, not wrapped
    assert p.codec["voltage"].decode(p.codec["voltage"].encode({s["voltage"]: 100.0}))[s["voltage"]] == pytest.approx(32.767)
    assert p.codec["voltage"].decode(p.codec["voltage"].encode({s["voltage"]: -100.0}))[s["voltage"]] == pytest.approx(-32.768)
    # the encoder's 32-bit wrap: the gateway unwraps it
    assert p.frame_id("reply", 2) == 0x182 and p.node_of("reply", 0x182) == 2 and p.node_of("request", 0x182) is None


def test_gateway_ports_equal_the_plants(janus, arm7):
    import fmpy
    for built in (janus, arm7):
        md = fmpy.read_model_description(str(built.path("Plant", 2)))
        plant = {(v.name, {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean"}[v.type], v.causality)
                 for v in md.modelVariables if v.causality in ("input", "output")}
        gw = Gateway("plant", str(built.robot.urdf))
        assert {(p.name, p.type, p.causality) for p in gw.ports.values()} == plant
        assert {(p.name, p.type, p.causality) for p in plant_ports(built.robot.n)} == plant
        assert all(not deps for deps in gw.dependencies().values())


@pytest.mark.parametrize("how", ["environment", "config file"])
def test_python_can_configuration_is_honoured(monkeypatch, tmp_path, how):
    """A gateway with no interface or channel takes python-can's own configuration."""
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.delenv("CAN_INTERFACE", raising=False)
    monkeypatch.delenv("CAN_CHANNEL", raising=False)
    monkeypatch.delenv("CAN_CONFIG", raising=False)
    channel = f"from-{how.replace(' ', '-')}"
    if how == "environment":
        monkeypatch.setenv("CAN_INTERFACE", "virtual")
        monkeypatch.setenv("CAN_CHANNEL", channel)
    else:
        (tmp_path / "can.conf").write_text(f"[default]\ninterface = virtual\nchannel = {channel}\n")
    gw = Gateway("plant", str(JANUS / "janus.urdf"))
    with can.Bus(interface="virtual", channel=channel) as listener:
        gw.initialize(0.0, H)
        try:
            msg = listener.recv(timeout=1)  # the first command frame
            assert msg is not None and gw.protocol.node_of("command", msg.arbitration_id) == 1
        finally:
            gw.safe_timeout = 0.0
            gw.terminate()


# --------------------------------------------------------------------- the command line

def hil_cli(workdir, *extra):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    return subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(workdir / "pid-hil.toml"), "--emulate",
                             "--out", str(workdir / "out"), *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True, env=env, cwd=workdir)


def hil_files(folder):
    """The HIL system file and the robot's files beside janus_files' (its fmu_dir = "fmus")."""
    import shutil
    for f in ("pid-hil.toml", "janus.urdf", "janus.motors.toml"):
        shutil.copy(JANUS / f, folder / f)
    # `--emulate` runs the cards in lockstep with the gateway: no deadline depends on the load
    text = (folder / "pid-hil.toml").read_text().replace('fmu_dir = "../../out/fmus"', 'fmu_dir = "fmus"')
    (folder / "pid-hil.toml").write_text(text)
    return folder


@pytest.fixture
def hilwork(workdir):
    return hil_files(workdir)


@pytest.fixture(scope="module")
def recorded(janus, tmp_path_factory):
    """One `hil run --emulate` of Table 2's first 2 s: (its folder, the process' exit status,
    stdout, stderr), its out/ read by the test of the run and replayed by `hil replay`'s."""
    folder = hil_files(janus_files(janus, tmp_path_factory.mktemp("recorded")))
    proc = hil_cli(folder, "--stop-time", "2", "--scenario", str(folder / "table2.toml"))
    out, err = proc.communicate(timeout=120)
    return folder, proc.returncode, out, err


def test_hil_run_emulate_equals_cosim_run(recorded, fmus):
    hilwork, code, out, err = recorded
    assert code == 0, err
    assert "request -> last reply" in out and "bus load" in out and "host CPU steal" in out
    res = Results.read_csv(hilwork / "out" / "results.csv")
    spec = system.load(JANUS / "pid.toml", fmus)
    ref = master.Sampler(system.instantiate(spec), spec.connections, spec.period).run(
        2.0, record(spec), scenario.load(JANUS / "table2.toml"))
    assert len(res) == len(ref) == 201
    assert np.max(np.abs(res["joint1.Position"] - ref["joint1.Position"])) <= 1.01 * 2 * math.pi / (66 * 2000)
    frames = list(can.BLFReader(str(hilwork / "out" / "can.blf")))
    assert len(frames) >= 201 * 6
    # python-can's reader: sent frames Tx, the cards' Rx, on one channel, in time order
    protocol = Protocol(None, 2)
    role = lambda m: next((r for r in ("request", "reply", "command", "voltage")  # noqa: E731
                           if protocol.node_of(r, m.arbitration_id)), None)
    assert {(role(m), m.is_rx) for m in frames} == {("request", False), ("command", False), ("voltage", False),
                                                     ("reply", True)}
    assert all(b.timestamp >= a.timestamp for a, b in zip(frames, frames[1:]))
    # --emulate names no channel: the trace's first, BLF channel 1 (python-can's reader says 0)
    assert {m.channel for m in frames} == {0}
    for f in ("hil_timing.csv", "positions.png", "summary.txt", "run.json"):
        assert (hilwork / "out" / f).exists(), f


def test_hil_run_sigterm_gives_the_safe_state(hilwork):
    proc = hil_cli(hilwork, "--stop-time", "30")
    csv = hilwork / "out" / "results.csv"
    end = time.monotonic() + 30
    while not (csv.exists() and csv.read_text().count("\n") > 50) and time.monotonic() < end:
        time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 143 and "terminated (SIGTERM) at t = " in err, err
    protocol = Protocol(None, 2)
    frames = list(can.BLFReader(str(hilwork / "out" / "can.blf")))
    assert set(safe_frames(frames, protocol, 0)) == {1, 2}
    assert len(Results.read_csv(csv)) > 50


def test_a_run_whose_cards_do_not_confirm_the_safe_state_is_no_success(hilwork):
    """Card 1 falls silent after the last sample (1.005 s), so the run's every sample is kept but
    its end, the safe state, is not confirmed: a fault, which never looks like success."""
    proc = hil_cli(hilwork, "--stop-time", "1", "--fault", "silent=1@1.005")
    out, err = proc.communicate(timeout=60)
    assert err.splitlines() == ["hil run: plant: the cards did not confirm the safe state within 0.2 s: check them"]
    assert proc.returncode == 1, err
    assert len(Results.read_csv(hilwork / "out" / "results.csv")) == 101


def test_a_killed_run_keeps_its_trace_but_the_last_second(hilwork):
    """SIGKILL: nothing runs after it, yet the trace holds the frames up to a second before, on
    the run's own clock: each sample's step is stamped on the monotonic clock the trace's
    writer reads (tests/pycomponents.py: Stamps), so that a run the host held up, and that
    catches up on its schedule after, is judged by when its frames went, not by the test's clock."""
    stamps = hilwork / "stamps.bin"
    np.zeros(6001).tofile(stamps)
    with open(hilwork / "pid-hil.toml", "a") as f:
        f.write(f'\n[components.stamps]\npython = "pycomponents:Stamps"\nparameters = {{ path = "{stamps}" }}\n')
    proc = hil_cli(hilwork, "--stop-time", "60")
    s = np.memmap(stamps, dtype=np.float64, mode="r")
    end = time.monotonic() + 60  # a guard against a hang, no deadline
    while not (s[0] > 0 and s.max() - s[0] >= 3.0):  # 3 s of the run's own samples
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()
        time.sleep(0.1)
    proc.kill()
    proc.communicate(timeout=30)
    s = np.fromfile(stamps)
    requests = sum(1 for m in can.BLFReader(str(hilwork / "out" / "can.blf"))
                   if Protocol(None, 2).node_of("request", m.arbitration_id) == 1)
    # sample k's frames all went before sample k + 1's step (stamp k + 1); the requests of a
    # sample j that ran (stamp j) went after stamp j - 1: if that is a second later, the trace
    # was written out with sample k's frames in it
    last = np.flatnonzero(s > 0)[-1]
    kept = np.flatnonzero((s[1:last] > 0) & (s[1:last] <= s[last - 1] - 1.0))
    assert len(kept) and requests >= kept[-1] + 1, (requests, kept[-1:], last)


def test_hil_run_fault_is_a_one_line_cause(hilwork):
    proc = hil_cli(hilwork, "--stop-time", "5", "--fault", "silent=1@0.5")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    cause, *rest = err.strip().splitlines()
    assert cause.startswith("hil run: at t = 0.5 s: plant: no sensor reply from card 1 (joint 1)")
    # a silent card cannot confirm its safe state, and the run says so
    assert rest == ["hil run: plant: the cards did not confirm the safe state within 0.2 s: check them"]
    assert len(Results.read_csv(hilwork / "out" / "results.csv")) == 50


def until(ask, line, done, guard=60.0):
    """Ask again until the answer is as wanted: the run is paced, a busy host only slows it
    (the guard is against a hang, no deadline)."""
    end = time.monotonic() + guard
    while not done(answer := ask(line)):
        assert time.monotonic() < end, answer
        time.sleep(0.05)
    return answer


def _q1(status):
    return float(status.split("joint 1: q ")[1].split()[0])


def _t(status):
    return float(status.split("t = ")[1].split()[0])


def test_console_steers_a_running_loop(hilwork):
    proc = hil_cli(hilwork, "--stop-time", "60", "--console")
    sock_path = hilwork / "out" / "console.sock"
    end = time.monotonic() + 30
    while not sock_path.exists() and time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    ask = Client(sock_path).ask
    assert "pid1.Kp" in ask("names").split()
    assert ask("set pid1.Kp 40") == "ok"
    assert ask("set pid1.Kp fast").startswith("error")
    # a fixed parameter, a joint 0, a brake where there is none: refused, and the run goes on
    assert ask("set joint1.GearRatio 10").startswith("error: joint1.GearRatio is a fixed parameter")
    assert ask("brake 0 on").startswith("error: no joint 0") and ask("brake 1 on") == "error: joint 1 has no brake"
    assert ask("moveTo 0.5 -0.3 1") == "ok"
    status = until(ask, "status", lambda text: abs(_q1(text) - 0.5) < 0.05)
    assert "card on" in status
    # braked in the middle of a move: the move stops, no voltage on the brake, no fault
    assert ask("moveTo 0 0 2") == "ok" and ask("brake 2 on") == "ok"
    braked = until(ask, "status", lambda text: "card on, brake on" in text.splitlines()[1])
    until(ask, "status", lambda text: _t(text) > _t(braked) + 0.5)
    assert ask("disable") == "ok"
    until(ask, "status", lambda text: "card off, brake off" in text.splitlines()[0]
          and "card off, brake on" in text.splitlines()[1])
    assert ask("stop").startswith("stopping")
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped from the console" in out
    frames = list(can.BLFReader(str(hilwork / "out" / "can.blf")))
    protocol = Protocol(None, 2)
    assert set(safe_frames(frames, protocol, 0)) == {1, 2}
    # from the brake on, joint 2's card got 0 V only
    brake = next(k for k, m in enumerate(frames) if protocol.node_of("command", m.arbitration_id) == 2
                 and protocol.codec["command"].decode(m.data)[protocol.signal["brake_apply"]])
    volts = [protocol.codec["voltage"].decode(m.data)[protocol.signal["voltage"]] for m in frames[brake:]
             if protocol.node_of("voltage", m.arbitration_id) == 2]
    assert volts and max(map(abs, volts)) == 0.0


def test_across_processes_on_udp_multicast_in_a_network_namespace(hilwork, fmus, profile):
    """`hil emulate` in one process, `hil run` in another, over python-can's udp_multicast on
    the loopback of a network namespace of this test's own (nothing reaches the machine's
    network). Needs root and unshare; skipped with the reason otherwise. With CiA 402 drives
    nothing is in lockstep either: the NMT reset and boot-up, the SDO configuration and the
    heartbeats go between two processes."""
    import shutil
    if os.geteuid() != 0 or not shutil.which("unshare") or not shutil.which("ip"):
        pytest.skip("needs root, unshare and ip for a network namespace")
    probe = subprocess.run(["unshare", "-n", "true"], capture_output=True)
    if probe.returncode:
        pytest.skip(f"unshare -n is refused here: {probe.stderr.decode().strip()}")
    hil = [sys.executable, "-m", "hil.cli"]
    bus = "--interface udp_multicast --channel 239.74.163.2"
    # across processes there is no lockstep: generous deadlines and heartbeats, so that the load
    # does not decide
    cia402 = slow_heartbeat(hilwork)
    mapping = f', mapping = "{cia402}"' if profile == "cia402" else ""
    edit = (hilwork / "pid-hil.toml").read_text().replace('robot = "janus.urdf" }',
                                                          f'robot = "janus.urdf", deadline = 10{mapping} }}')
    (hilwork / "pid-hil.toml").write_text(edit)
    emulate_mapping = f"--mapping {cia402}" if profile == "cia402" else ""
    script = textwrap.dedent(f"""
        ip link set lo up && ip link set lo multicast on && ip route add 239.0.0.0/8 dev lo || exit 97
        {' '.join(hil)} emulate --fmus {fmus} {bus} {emulate_mapping} --watchdog 100 > emulate.log 2>&1 &
        for k in $(seq 100); do grep -q "Ctrl-C stops" emulate.log && break; sleep 0.1; done
        {' '.join(hil)} run pid-hil.toml {bus} --stop-time 2 --scenario table2.toml --out out
        code=$?
        kill -TERM $!
        wait
        exit $code
    """)
    r = subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True, cwd=hilwork,
                       timeout=120)
    if r.returncode == 97:
        pytest.skip("no multicast route on the namespace's loopback")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "request -> last reply" in r.stdout
    assert len(Results.read_csv(hilwork / "out" / "results.csv")) == 201
    assert "terminated (SIGTERM)" in (hilwork / "emulate.log").read_text()


class Saboteur(Component):
    """From t = at does something to the gateway, as a broken driver, a dead sender or any
    failing component would."""

    def __init__(self, name, act, at=0.5):
        self.name, self.ports, self.act, self.at, self.gateway = name, {}, act, at, None

    def dependencies(self):
        return {}

    def initialize(self, t, h):
        pass

    def reader(self, names):
        return lambda: []

    def writer(self, names):
        return lambda values: None

    def step(self, t, h):
        if t >= self.at - 1e-9:
            self.act(self.gateway)


def _boom(gw):
    raise RuntimeError("a component failed")


def _bus_error(gw):
    def send(msg, timeout=None):
        raise can.CanOperationError("transmit buffer full")
    gw.bus.send = send


def _nan_voltage(gw):
    gw.writer(["voltage[1]"])([math.nan])
    gw.step(0.5, H)


def _no_more_voltages(gw):
    gw.step = lambda t, h: setattr(gw, "_stale", True)  # a sender that died: requests, no voltages


@pytest.fixture
def past_the_stops(monkeypatch):
    """The scenario's limit check off: these tests command a move past the URDF's stops on
    purpose (what a faulty controller would do) to see the gateway's backstops act."""
    monkeypatch.setattr(master, "check_move", lambda *args, **kwargs: None)


@pytest.mark.parametrize("act, gateway, message", [
    (_bus_error, {}, "bus error sending"),
    (_nan_voltage, {}, "voltage[1] is nan"),
    (_no_more_voltages, {}, "{device} 1 (joint 1) reports a {watchdog}"),
    (None, {"soft_limits": True}, "past its soft limits"),
], ids=["bus-error", "nan-voltage", "watchdog", "soft-limit"])
def test_gateway_faults_end_in_the_safe_state(fmus, profile, act, gateway, message, past_the_stops):
    message = message.format(watchdog="tripped watchdog" if profile == "aic" else "fault",
                             device="card" if profile == "aic" else "drive")
    sc = scenario.load(JANUS / "table2.toml")
    sc.commands[0].time, sc.commands[0].move_to, sc.commands[0].duration = 0.1, [5.5, 5.5], 3.0  # past 5 rad
    extra = {"saboteur": Saboteur("saboteur", act)} if act else {}
    res, gw, trace = hil_run(fmus, f"sabotage-{profile}-{id(extra)}", 6.0, sc, extra=extra,
                             gateway=gateway, profile=profile)
    assert isinstance(res, master.RunError) and message in str(res), str(res)
    assert 0 < len(res.results) < 600
    if act is not _bus_error:  # a bus that cannot send cannot carry the safe state either
        assert set(safe_frames(trace, gw.protocol, 0)) == {1, 2}


def test_hil_run_emulate_with_cia402_drives(hilwork):
    """The same system file with the CiA 402 profile chosen by the mapping: nothing else."""
    edit = (hilwork / "pid-hil.toml").read_text().replace('robot = "janus.urdf" }', f'robot = "janus.urdf", mapping = "{CIA402}" }}')
    (hilwork / "pid-hil.toml").write_text(edit)
    proc = hil_cli(hilwork, "--stop-time", "1", "--scenario", str(hilwork / "table2.toml"))
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert len(Results.read_csv(hilwork / "out" / "results.csv")) == 101
    frames = list(can.BLFReader(str(hilwork / "out" / "can.blf")))
    assert sum(1 for f in frames if f.arbitration_id == 0x80) >= 101  # a SYNC per cycle
    assert set(safe_frames(frames, hil.drive402.Cia402Profile.load(CIA402, 2), 0)) == {1, 2}


def test_one_sync_broadcast_per_cycle(fmus, tmp_path):
    """`sync = true` in the mapping: one SensorSync for all cards instead of a request per card."""
    mapping = tmp_path / "aic-sync.toml"
    mapping.write_text((Path(hil.__file__).parent / "aic.toml").read_text().replace("sync = false", "sync = true")
                       .replace('dbc = "aic.dbc"', f'dbc = "{Path(hil.__file__).parent / "aic.dbc"}"'))
    sc = scenario.load(JANUS / "table2.toml")
    spec = system.load(JANUS / "pid.toml", fmus)
    ref = master.Sampler(system.instantiate(spec), spec.connections, spec.period).run(8.0, record(spec), sc)
    res, gw, trace = hil_run(fmus, "sync", 8.0, sc, gateway={"mapping": str(mapping)})
    assert not isinstance(res, master.RunError), str(res)
    assert np.max(np.abs(res["joint1.Position"] - ref["joint1.Position"])) <= 1.01 * 2 * math.pi / (66 * 2000)
    assert sum(1 for m in trace if m.arbitration_id == 0x80) >= 801
    assert not any(gw.protocol.node_of("request", m.arbitration_id) for m in trace)


@pytest.mark.parametrize("joint, old, new, message", [
    ("joint1", "GearRatio = 66.0, CountsPerRev = 2000", "GearRatio = 66.0, CountsPerRev = 8000",
     "joint1.CountsPerRev = 8000 but plant's cards count joint 1 with CountsPerRev = 2000 (its robot's drive data)"),
    ("joint2", "GearRatio = 111.0", "GearRatio = 100.0",
     "joint2.GearRatio = 100.0 but plant's cards count joint 2 with GearRatio = 111.0 (its robot's drive data)"),
    ("joint1", "GearRatio = 66.0, CountsPerRev = 2000", "GearRatio = 66.0, CountsPerRev = 2000, InitialPos = 0.3",
     "joint1.InitialPos = 0.3 but plant's count 0 of joint 1 is at 0.0 rad (its initial_position)"),
])
def test_a_joint_that_converts_otherwise_than_the_cards_count_is_refused(hilwork, joint, old, new, message):
    """The Joints convert the cards' counts, which count as janus.motors.toml says (CountsPerRev
    2000, gear ratios 66 and 111) from the gateway's initial_position (0 rad): another value
    would run with every position off by the ratio or the offset (exit 0 with positions off by 4
    before). One sentence, exit 2, before any frame."""
    text = (hilwork / "pid-hil.toml").read_text()
    assert old in text
    (hilwork / "pid-hil.toml").write_text(text.replace(old, new, 1))
    proc = hil_cli(hilwork, "--stop-time", "0.1")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and len(err.splitlines()) == 1 and message in err, err
    assert not (hilwork / "out" / "results.csv").exists()


def test_a_mapping_of_a_profile_there_is_none_of_is_one_sentence(hilwork):
    """`profile = "cia401"`: it was read as the AIC cards' mapping, which said "DBC not found"."""
    (hilwork / "cia401.toml").write_text('profile = "cia401"\neds = "vendor.eds"\n')
    text = (hilwork / "pid-hil.toml").read_text().replace('robot = "janus.urdf" }', 'robot = "janus.urdf", mapping = "cia401.toml" }')
    (hilwork / "pid-hil.toml").write_text(text)
    proc = hil_cli(hilwork, "--stop-time", "0.1")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and len(err.splitlines()) == 1, err
    assert "cia401.toml: profile = 'cia401': the card profiles are 'aic' and 'cia402'" in err, err


@pytest.mark.parametrize("options, mapping, message", [
    (["--emulate", "--free-run"], CIA402, "--free-run: the emulated CiA 402 drives advance on SYNC only"),
    (["--free-run", "--interface", "virtual"], None, "--free-run runs the emulated cards on the wall clock: it needs --emulate"),
])
def test_free_running_cards_that_cannot_be_are_refused_before_the_run(hilwork, options, mapping, message):
    """Exit 1 from inside the run before (CiA 402), or ignored (no --emulate)."""
    if mapping:
        text = (hilwork / "pid-hil.toml").read_text()
        (hilwork / "pid-hil.toml").write_text(text.replace('robot = "janus.urdf" }', f'robot = "janus.urdf", mapping = "{mapping}" }}'))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    r = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(hilwork / "pid-hil.toml"), "--out", str(hilwork / "out"),
                        "--stop-time", "0.1", *options], capture_output=True, text=True, env=env, cwd=hilwork, timeout=60)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1 and message in r.stderr, r.stderr
    assert not (hilwork / "out" / "results.csv").exists()


def test_free_running_cards_and_rt_priority(hilwork):
    """Cards on the wall clock (not per request), the loop at SCHED_FIFO where permitted. Cards
    on the wall clock cannot be in lockstep: the deadline is the longest there is, and so is
    the cards' watchdog (3 periods would trip whenever a busy host holds the run up 30 ms)."""
    edit = (hilwork / "pid-hil.toml").read_text().replace('robot = "janus.urdf" }', 'robot = "janus.urdf", deadline = 10 }')
    (hilwork / "pid-hil.toml").write_text(edit)
    proc = hil_cli(hilwork, "--stop-time", "1", "--free-run", "--watchdog", "100", "--rt-priority", "10",
                   "--trace", "can.asc")
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert err == "" or "running at normal priority" in err
    res = Results.read_csv(hilwork / "out" / "results.csv")
    assert len(res) == 101 and np.all(np.isfinite(res["joint1.Position"]))
    assert sum(1 for _ in can.ASCReader(str(hilwork / "out" / "can.asc"))) >= 101 * 6


def tilt_hold(gw) -> float:
    """V: what holds Janus's tilt still against gravity at 0 rad (G Kt v / R = g)."""
    d = gw.robot.drives[1]
    return gw.gravity([0.0, 0.0])[1] * d["R"] / (d["GearRatio"] * d["Kt"])


def hand_cards(gw, lag: float, stall: float, length: int | None = None):
    """The gateway's cards played by hand on its virtual bus: each request answered at once,
    the reply stamped `lag` s after the request's own timestamp (as an interface that stamps
    frames on reception does); then the gateway sleeps `stall` s before it reads (a host stall).
    Their encoders stand still: the tilt is given the voltage that holds it against gravity (at
    0 V it would fall, and the stuck-encoder check would rightly say so)."""
    gw.values["voltage[2]"] = tilt_hold(gw)
    cards = can.Bus(interface="virtual", channel=gw.bus_config["channel"], preserve_timestamps=True)
    p, s = gw.protocol, gw.protocol.signal
    request = gw._request

    def answered():
        request()
        while (msg := cards.recv(timeout=0)) is not None:
            node = p.node_of("request", msg.arbitration_id)
            if node is None:
                continue
            seq = p.codec["request"].decode(msg.data)[s["sequence"]]
            data = p.codec["reply"].encode({s["encoder"]: 0, s["index"]: 0, s["actuator_on"]: 1, s["brake_on"]: 0,
                                            s["fault"]: 0, s["watchdog"]: 0, s["sequence"]: seq})[:length]
            cards.send(can.Message(arbitration_id=p.frame_id("reply", node), data=data, is_extended_id=False,
                                   timestamp=msg.timestamp + lag))
        time.sleep(stall)
    gw._request = answered
    return cards


@pytest.mark.parametrize("lag, stall, late", [(1e-4, 0.006, False), (0.0049, 0.0, False), (0.0051, 0.0, True)],
                         ids=["host-stall", "just-in-time", "just-late"])
def test_lateness_is_judged_by_the_frames_timestamps(lag, stall, late):
    """Safety 2: a reply is late if its receive timestamp is past the deadline after its
    request, whenever the gateway wakes. A gateway stalled 6 ms after its requests, with both
    replies on the bus 0.1 ms after them, counts a host stall and goes on."""
    channel = f"stamps-{lag}-{stall}"
    gw = Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel=channel, deadline=0.5,
                 preserve_timestamps=True)  # the requests' stamps as the gateway took them
    gw.initialize(0.0, H)
    cards = hand_cards(gw, lag, stall)
    read = gw.reader(["encoder[1]"])
    try:
        read()  # the first cycle, with the start-up grace
        gw._stale = True
        if late:
            with pytest.raises(hil.HilFault, match=r"card 1 \(joint 1\) replied 5\.1 ms after its request, "
                                                   r"past the 5 ms deadline.*raise it"):
                read()
        else:
            read()
            assert len(gw.stats.stalls) >= 1 or not stall
    finally:
        gw.safe_timeout = 0.0
        gw.terminate()
        cards.shutdown()


@pytest.mark.parametrize("node", [1, 2])
def test_a_stuck_encoder_trips_within_a_tenth_of_a_second(fmus, node):
    """Safety 1: Table 2 with a card's encoder stuck at 6 s, in the middle of the first move:
    the motor's model (the torque of the voltage against what gravity asks at the pose and the
    most friction can hold, the most inertia it can move) says the joint must have counted, and
    the gateway trips before the joint runs away, by 6.1 s of simulated time on either joint
    (tests/test_hil_stuck.py has the table of instants and joints)."""
    sc = scenario.load(JANUS / "table2.toml")
    res, gw, trace = hil_run(fmus, f"stuck-{node}", 6.5, sc, Faults(stuck=(node, 6.0)))
    assert isinstance(res, master.RunError), "the stuck encoder went unnoticed"
    assert f"joint {node}'s encoder has not counted" in str(res) and "stuck encoder or blocked joint" in str(res)
    assert len(res.results) <= 611, str(res)
    assert set(safe_frames(trace, gw.protocol, 0)) == {1, 2}


def test_no_stuck_encoder_fault_in_the_stops_or_braked(fmus, past_the_stops):
    """Safety 1, no false trips: both joints driven past their URDF stops at 5 rad (the PID
    saturated against them, no soft limits), then joint 2 braked by the operator in a move
    (the console's `brake 2 on`): the encoders rightly do not count, and no fault is raised."""
    sc = scenario.load(JANUS / "table2.toml")
    sc.commands[0].time, sc.commands[0].move_to, sc.commands[0].duration = 0.1, [5.5, 5.5], 2.0
    brake = Saboteur("brake", lambda gw: gw.override.__setitem__(("brake", 1), True), at=3.0)
    res, gw, trace = hil_run(fmus, "stops", 4.0, sc, extra={"brake": brake})
    assert not isinstance(res, master.RunError), str(res)
    assert res["plant.q[1]"][-1] > 4.95 and abs(res["actuator.Voltage[1]"][-1]) > 10  # pushing into its stop


class FailingTerminate(Saboteur):
    def terminate(self):
        raise RuntimeError("cannot close its log")


def test_the_safe_state_does_not_depend_on_other_components(fmus):
    """Safety 4: a component listed before the gateway whose terminate raises: the gateway's
    safe state still runs to confirmation, and the failure is reported after it."""
    res, gw, trace = hil_run(fmus, "terminate-fails", 0.5, before={"log": FailingTerminate("log", None)})
    assert isinstance(res, master.RunError) and len(res.results) == 51
    assert str(res) == "at the end of the run: log: terminate failed: cannot close its log"
    assert gw.safe is True and set(safe_frames(trace, gw.protocol, 0)) == {1, 2}


def fed_gateway_clock(monkeypatch, tick: float = 1e-6) -> None:
    """The gateway's clock (hil.gateway's time.perf_counter and time.sleep) fed by the test:
    a sleep moves it on by what it asked, a reading by `tick` s (so that a spin ends), and no
    wall time passes on it. The frames keep their stamps (time.time)."""
    from types import SimpleNamespace
    import hil.gateway
    now = [1000.0]

    def perf_counter():
        now[0] += tick
        return now[0]

    def sleep(seconds):
        now[0] += max(0.0, seconds)
    monkeypatch.setattr(hil.gateway, "time", SimpleNamespace(perf_counter=perf_counter, sleep=sleep, time=time.time))


def test_a_reply_of_the_wrong_length_does_not_stop_the_safe_state(monkeypatch):
    """Safety 4: a card that sends 4 bytes where the DBC says 6 is a card fault (one sentence),
    and the safe state goes on repeating every period until its timeout rather than giving up
    after a round: 100 rounds in its 1 s, on a clock the test feeds (however long a round takes
    on the host)."""
    fed_gateway_clock(monkeypatch)
    gw = Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel="short-reply",
                 preserve_timestamps=True, safe_timeout=1.0)
    gw.initialize(0.0, H)
    cards = hand_cards(gw, 1e-4, 0.0, length=4)
    trace = []
    gw.listeners.append(trace.append)
    try:
        with pytest.raises(hil.HilFault, match=r"card 1 \(joint 1\) sent a malformed reply: SensorReply: 4 bytes, "
                                               r"the DBC says 6"):
            gw.reader(["encoder[1]"])()
    finally:
        gw.terminate()
        cards.shutdown()
    assert gw.safe is False  # the cards never said they were safe
    rounds = [k for k, m in enumerate(trace) if gw.protocol.node_of("command", m.arbitration_id) == 1]
    assert abs(len(rounds) - gw.safe_timeout / H) <= 1, len(rounds)  # a round a period, from the first


def test_an_emulator_failure_is_reported_as_such(fmus, tmp_path):
    """Safety 5: a mapping whose watchdog signal the DBC does not have kills the emulator's
    thread; the run says the emulator failed and why, not that a card is silent."""
    mapping = tmp_path / "aic-wd.toml"
    here = Path(hil.__file__).parent
    mapping.write_text((here / "aic.toml").read_text().replace('dbc = "aic.dbc"', f'dbc = "{here / "aic.dbc"}"')
                       .replace('watchdog = "Watchdog"', 'watchdog = "WD"'))
    res, gw, trace = hil_run(fmus, "emulator-fails", 1.0, gateway={"mapping": str(mapping)}, emulator_fails=True)
    assert isinstance(res, master.RunError)
    assert "plant: the card emulator failed: KeyError: 'WD'" in str(res), str(res)


def test_the_emulated_watchdog_counts_the_wall_clock_and_bus_off_hears_nothing(fmus):
    """Safety 5: outside lockstep the cards' watchdog trips on time when no voltage comes (a
    gateway killed: no request either), on a clock the test drives and stamps its frames on; a
    card off the bus acts on no command."""
    protocol, now = Protocol(None, 2), [0.0]
    trips = []
    emulator = CardEmulator(FMU(fmus / "Plant_fmi2.fmu").instantiate("cards"), protocol, H,
                            dict(interface="virtual", channel="wall-watchdog"), clock=lambda: now[0])
    emulator.on_trip = trips.append
    s = protocol.signal
    offset = time.time() - time.perf_counter()  # the frames' stamps are time.time()'s
    with emulator, can.Bus(interface="virtual", channel="wall-watchdog", preserve_timestamps=True) as bus:
        for node in (1, 2):
            bus.send(can.Message(arbitration_id=protocol.frame_id("voltage", node), is_extended_id=False,
                                 timestamp=offset + now[0], data=protocol.codec["voltage"].encode({s["voltage"]: 1.0})))
        _settled(emulator, 2)
        now[0] = 0.029  # 2.9 periods: not yet
        _settled(emulator, 2, extra_loop=True)
        assert not any(c.watchdog for c in emulator.cards.values())
        now[0] = 0.031
        end = time.monotonic() + 30  # a guard against a hang, no deadline
        while not all(c.watchdog for c in emulator.cards.values()):
            assert time.monotonic() < end
            time.sleep(0.01)
        assert trips[0].startswith("card 1 (joint 1): watchdog tripped")
        emulator.faults.bus_off = 0.0
        bus.send(can.Message(arbitration_id=protocol.frame_id("command", 1), is_extended_id=False,
                             timestamp=offset + now[0], data=protocol.codec["command"].encode({s["actuator_on"]: 0, s["brake_apply"]: 1,
                                                                    s["clear_fault"]: 1})))
        _settled(emulator, 3)
        assert emulator.cards[1].watchdog and emulator.cards[1].enable  # the command went unheard


class HeldUpBus:
    """The cards' bus, on the test's clock `now`: the first `on_time` frames come at 0, then the
    cards' thread is held up (by the host, or by the gateway's thread holding the GIL) until
    `late`, and the other frames wait for it, each stamped when it came."""

    def __init__(self, frames, on_time, now, late):
        self.frames, self.sent, self.now = list(frames), [], now
        self._late = (on_time, late)
        self.waiting = threading.Event()  # every frame handed out, and no period of the cards due
        self._down = threading.Event()

    def recv(self, timeout=None):
        on_time, late = self._late
        if on_time == 0:
            self.now[0] = late
        self._late = (on_time - 1, late)
        if self.frames:
            return self.frames.pop(0)
        if timeout:
            self.waiting.set()
        self._down.wait(timeout)
        return None

    def send(self, msg):
        self.sent.append(msg)

    def shutdown(self):
        self._down.set()


@pytest.mark.parametrize("free_run", [True, False], ids=["free-running", "synchronous"])
@pytest.mark.parametrize("periods_with_voltages, trips", [(8, False), (4, True)])
def test_cards_held_up_take_each_frame_at_the_time_it_came(fmus, monkeypatch, free_run, periods_with_voltages,
                                                           trips):
    """Cards outside lockstep whose thread is held up from the first period's end to 8.5 periods,
    with 7 periods of frames waiting. A frame is judged at its stamp, as on cards with a CPU of
    their own: the gateway's voltages sent on time trip no watchdog, and a gateway that stopped
    sending them still trips it. Free-running cards catch up on 8 periods, synchronous ones
    advance per request."""
    protocol, s = Protocol(None, 2), Protocol(None, 2).signal
    offset = time.time() - time.perf_counter()  # the frames' stamps are time.time()'s
    frames = []
    for k in range(8):
        stamp = offset + k * H + 0.002
        roles = ("request", "voltage") if k < periods_with_voltages else ("request",)
        for role in roles:
            values = {s["sequence"]: k} if role == "request" else {s["voltage"]: 0.5}
            frames += [can.Message(arbitration_id=protocol.frame_id(role, node), is_extended_id=False,
                                   timestamp=stamp, data=protocol.codec[role].encode(values)) for node in (1, 2)]
    now = [0.0]
    bus = HeldUpBus(frames, 4, now, 8.5 * H)
    monkeypatch.setattr(hil.emulator, "open_bus", lambda options: bus)
    emulator = CardEmulator(FMU(fmus / "Plant_fmi2.fmu").instantiate("cards"), protocol, H, free_run=free_run,
                            clock=lambda: now[0])
    tripped = []
    emulator.on_trip = tripped.append
    with emulator:
        assert bus.waiting.wait(30)  # a guard against a hang, no deadline
    assert emulator.error is None and emulator.cycles == (8 if free_run else 7)
    assert bool(tripped) is trips, tripped
    assert [protocol.codec["reply"].decode(m.data)[s["watchdog"]] for m in bus.sent[-2:]] == [int(trips)] * 2


def _settled(emulator, frames, extra_loop=False):
    """Until the emulator has handled `frames` frames (and, with extra_loop, gone round its
    loop once more); a guard against a hang, no deadline."""
    assert emulator.settle(frames)[0] is None
    if extra_loop:
        time.sleep(3 * H)  # its loop wakes every period to look at the watchdog


def test_a_trace_decodes_with_the_per_node_dbc_in_cantools(fmus, tmp_path):
    """`hil dbc --nodes 1..2`: the DBC with SensorReply_1, SensorReply_2, ... at base + node;
    cantools (not our codec) decodes every frame of a run's trace with it, and the encoder
    counts it reads are the gateway's."""
    import cantools
    from hil.cli import main
    out = tmp_path / "aic-nodes.dbc"
    assert main(["dbc", "--nodes", "1..2", "-o", str(out)]) == 0
    db = cantools.database.load_file(str(out))
    assert db.get_message_by_name("SensorReply_2").frame_id == 0x182
    res, gw, trace = hil_run(fmus, "per-node-dbc", 0.2)
    decoded = [(db.get_message_by_frame_id(m.arbitration_id).name, db.decode_message(m.arbitration_id, m.data))
               for m in trace]
    replies = [v["Encoder"] for name, v in decoded if name == "SensorReply_2"]
    count = 2 * math.pi / (111 * 2000)
    assert len(replies) == 22  # 21 samples, and the safe state's
    assert replies[20] == round(res["plant.q[2]"][-1] / count) and replies[20] != 0
    assert main(["dbc", "--nodes", "1..x", "-o", str(out)]) == 2


@pytest.mark.parametrize("argv, message", [
    (["dbc", "--nodes", "1,1", "-o", "{tmp}/x.dbc"], "--nodes '1,1': each node once"),
    (["dbc", "--nodes", "2..1", "-o", "{tmp}/x.dbc"], "--nodes '2..1': no nodes"),
    (["dbc", "--nodes", "1..2", "-o", "{tmp}/missing/x.dbc"], "-o {tmp}/missing/x.dbc: No such file or directory"),
    (["dbc", "--nodes", "1..2", "--mapping", "{cia402}", "-o", "{tmp}/x.dbc"],
     "{cia402} is a CiA 402 mapping: hil dbc writes the AIC cards' DBC"),
    (["emulate", "--robot", "{urdf}", "--period", "-1"], "argument --period: must be a positive number of seconds"),
    (["emulate", "--robot", "{urdf}", "--period", "0"], "argument --period: must be a positive number of seconds"),
    (["emulate", "--robot", "{urdf}", "--watchdog", "0"], "argument --watchdog: must be a positive whole number of periods"),
    (["run", "{janus}/pid-hil.toml", "--emulate", "--watchdog", "2.5"],
     "argument --watchdog: must be a positive whole number of periods"),
    (["emulate", "--robot", "{urdf}", "--mapping", "{cia402}", "--free-run"],
     "--free-run: the emulated CiA 402 drives advance on SYNC only"),
    (["emulate", "--robot", "{urdf}", "--mapping", "{cia401}"],
     "{cia401}: profile = 'cia401': the card profiles are 'aic' and 'cia402'"),
    (["dbc", "--nodes", "1..2", "--mapping", "{cia401}", "-o", "{tmp}/x.dbc"],
     "{cia401}: profile = 'cia401': the card profiles are 'aic' and 'cia402'"),
])
def test_hils_other_commands_refuse_bad_input_in_one_sentence(tmp_path, capsys, argv, message):
    from hil.cli import main
    where = {"tmp": tmp_path, "cia402": Path(hil.__file__).parent / "cia402.toml", "urdf": JANUS / "janus.urdf",
             "janus": JANUS, "cia401": tmp_path / "cia401.toml"}
    (tmp_path / "cia401.toml").write_text('profile = "cia401"\neds = "vendor.eds"\n')  # a profile there is none of
    argv = [a.format(**where) for a in argv]
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message.format(**where) in err, err
    assert not (tmp_path / "x.dbc").exists()


def test_a_bus_that_cannot_open_says_what_to_set_or_install(monkeypatch, tmp_path):
    """No interface anywhere, an interface whose vendor library is missing: one sentence each
    (python-can's own errors are a NameError and 'Unknown interface type "None"')."""
    from hil.protocol import BusConfigError, open_bus
    monkeypatch.setenv("HOME", str(tmp_path))
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(BusConfigError, match="no CAN interface is set: give --interface"):
        open_bus({})
    try:
        open_bus({"interface": "kvaser", "channel": 0}).shutdown()
        pytest.skip("Kvaser's library is installed here")
    except BusConfigError as e:
        assert "'kvaser' cannot be used here" in str(e) and "install its vendor driver" in str(e)
    from hil.cli import main
    assert main(["emulate", "--fmus", str(tmp_path)]) == 2  # no Plant FMU there: refused, no traceback


def test_a_bus_that_cannot_open_is_refused_before_the_run(hilwork):
    """PCAN without its vendor library (none here): one sentence that says what to install, exit
    2, before the run. It was exit 1 from inside the run, with the real-time summary of 0
    samples, and python-can's own line about a missing `uptime` module before it."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    r = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(hilwork / "pid-hil.toml"), "--interface", "pcan",
                        "--stop-time", "0.1", "--out", str(hilwork / "out")], capture_output=True, text=True, env=env,
                       cwd=hilwork, timeout=60)
    if r.returncode == 0:
        pytest.skip("PCAN-Basic is installed here")
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "cannot open the CAN bus" in r.stderr and "found: install its vendor library" in r.stderr, r.stderr
    assert r.stdout == "" and not (hilwork / "out" / "results.csv").exists()


def test_the_mappings_bitrate_reaches_the_bus(monkeypatch):
    """The gateway opens can.Bus with the mapping's bitrate (PCAN and Kvaser default to 500
    kbit/s), unless it is given."""
    opened = []
    real = can.Bus
    monkeypatch.setattr(can, "Bus", lambda **kw: opened.append(kw) or real(**kw))
    for given, expected in (({}, 1_000_000), ({"bitrate": 250_000}, 250_000)):
        gw = Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel=f"bitrate-{expected}", **given)
        gw.initialize(0.0, H)
        gw.safe_timeout = 0.0
        gw.terminate()
        assert opened[-1]["bitrate"] == expected


@pytest.mark.parametrize("cards, period, fits", [(7, 0.001, False), (7, 0.01, True), (2, 0.001, True)])
def test_frames_that_do_not_fit_the_period_are_refused_before_the_run(cards, period, fits):
    """7 AIC cards at 1 ms need 7 x (request + reply + voltage) = 1785 bits, 178 % of 1 Mbit/s
    (frame_bits: 47 + 8 dlc bits and the worst-case stuff bits): refused before any frame."""
    urdf = ROOT / "examples" / ("arm7/arm7.urdf" if cards == 7 else "janus/janus.urdf")
    gw = Gateway("plant", str(urdf), interface="virtual", channel=f"fit-{cards}-{period}")
    assert gw.cycle_bits() == cards * (frame_bits(1) + frame_bits(6) + frame_bits(2))
    if fits:
        gw.initialize(0.0, period)
        gw.safe_timeout = 0.0
        gw.terminate()
    else:
        with pytest.raises(hil.HilFault, match=r"7 cards need 1785 us of the bus per cycle at 1 Mbit/s, 178 % of "
                                               r"the 1 ms period"):
            gw.initialize(0.0, period)
        assert gw.bus is None


def test_error_frames_are_decoded_and_only_bus_off_stops_the_loop():
    """SocketCAN's error frames (linux/can/error.h: CAN_ERR_CRTL 0x004 with data[1]
    CAN_ERR_CRTL_TX_WARNING 0x08, CAN_ERR_CNT 0x200 with the counters in data[6..7];
    CAN_ERR_BUSOFF 0x040): a warning is counted with the counters and the loop goes on, bus-off
    stops it in one sentence."""
    gw = Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel="error-frames",
                 preserve_timestamps=True)
    gw.initialize(0.0, H)
    cards = hand_cards(gw, 1e-4, 0.0)
    read = gw.reader(["encoder[1]"])
    try:
        read()
        cards.send(can.Message(is_error_frame=True, arbitration_id=0x004 | 0x200,
                               data=[0, 0x08, 0, 0, 0, 0, 97, 3], is_extended_id=False))
        gw._stale = True
        read()
        assert (gw.stats.error_frames, gw.stats.bus_state, gw.stats.counters) == (1, 1, (97, 3))
        cards.send(can.Message(is_error_frame=True, arbitration_id=0x040, data=[0] * 8, is_extended_id=False))
        gw._stale = True
        with pytest.raises(hil.HilFault, match=r"^plant: the CAN controller is bus-off \(bus off\)$"):
            read()
    finally:
        gw.safe_timeout = 0.0
        gw.terminate()
        cards.shutdown()


def test_hil_replay_reproduces_a_recorded_runs_voltages(recorded, tmp_path):
    """`hil replay`: the controller re-run against the sensor replies of a `hil run --emulate`
    trace (read with python-can's reader) gives the recorded voltages to the frames' 1 mV; a
    changed controller is found, with the first sample that differs."""
    hilwork, code, out, err = recorded
    assert code == 0, err
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))

    def replay(*extra):
        return subprocess.run([sys.executable, "-m", "hil.cli", "replay", str(hilwork / "out" / "can.blf"),
                               str(hilwork / "pid-hil.toml"), "--scenario", str(hilwork / "table2.toml"),
                               "--stop-time", "2", *extra], capture_output=True, text=True, env=env, cwd=hilwork)
    same = replay("--out", str(tmp_path / "replay"))
    assert same.returncode == 0, same.stderr
    # 201 samples, the last without a step: 200 voltage sets
    assert "hil replay: 200 samples, max difference 0 V: the voltages equal the recorded ones" in same.stdout
    changed = replay("--out", str(tmp_path / "replay-kp"), "--start-values", "pid2.Kp=80")
    assert changed.returncode == 1, changed.stderr
    assert "the voltages differ from the recorded ones from sample" in changed.stdout


def echoed(frames, sent_late=False):
    """The frames as a gateway on udp_multicast logs them: python-can's interface hands every
    frame sent back to its sender (IP multicast loopback), received in the bus's order and
    logged as Rx when the gateway next reads the bus: the echoes of a cycle's voltages just
    before the next cycle's first reply, after that cycle's requests went out. sent_late:
    canopen logs a frame it sent after the send returns, so the receiving thread may log the
    echo and the answers first (a SYNC's Tx after its TPDOs, as in a trace of two processes)."""
    out, echoes, held = [], [], []
    for k, msg in enumerate(frames):
        if msg.is_rx:
            out += echoes + [msg]  # the echoes came in before this answer
            echoes = []
            continue
        echoes.append(can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, data=msg.data,
                                  is_extended_id=msg.is_extended_id, is_rx=True, channel=msg.channel))
        if not sent_late:
            out.append(msg)
            continue
        if held and frames[k - 1].is_rx:  # the answers logged meanwhile: now the sends held back
            out += held
            held = []
        held.append(msg)
    return out + echoes + held


def write_blf(path, frames):
    with can.BLFWriter(str(path)) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    return path


@pytest.mark.parametrize("logged", ["echoed", "all-rx"])
def test_hil_replay_of_a_trace_with_the_interfaces_echoes_or_without_directions(recorded, tmp_path, logged):
    """A trace recorded over udp_multicast holds the gateway's own frames twice, Tx and (a
    cycle late) Rx: the voltages were read one cycle off, a regression that was none. A trace of
    another logger marks every frame Rx: then every frame is the bus's."""
    hilwork, code, out, err = recorded
    assert code == 0, err
    frames = list(can.BLFReader(str(hilwork / "out" / "can.blf")))
    if logged == "echoed":
        frames = echoed(frames)
    else:
        for msg in frames:
            msg.is_rx = True
    trace = write_blf(tmp_path / "bus.blf", frames)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    r = subprocess.run([sys.executable, "-m", "hil.cli", "replay", str(trace), str(hilwork / "pid-hil.toml"),
                        "--scenario", str(hilwork / "table2.toml"), "--stop-time", "2", "--out", str(tmp_path / "r")],
                       capture_output=True, text=True, env=env, cwd=hilwork)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "hil replay: 200 samples, max difference 0 V: the voltages equal the recorded ones" in r.stdout


def test_hil_replay_of_cia402_drives_reproduces_the_recorded_voltages(hilwork, tmp_path):
    """A CiA 402 run's trace (SYNC, each drive's TPDO1 and RPDO1, decoded by place with canopen
    from the mapping's EDS): the controller re-run against its TPDOs gives the RPDOs' targets to
    the mV, and a changed controller is found. Before, the frames were decoded as the AIC
    cards' (a ProtocolError, exit 1)."""
    folder = hilwork
    text = (folder / "pid-hil.toml").read_text()
    (folder / "pid-hil.toml").write_text(text.replace('robot = "janus.urdf" }', f'robot = "janus.urdf", mapping = "{CIA402}" }}'))
    proc = hil_cli(folder, "--stop-time", "2", "--scenario", str(folder / "table2.toml"))
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))

    def replay(trace, *extra):
        return subprocess.run([sys.executable, "-m", "hil.cli", "replay", str(trace),
                               str(folder / "pid-hil.toml"), "--scenario", str(folder / "table2.toml"),
                               "--stop-time", "2", *extra], capture_output=True, text=True, env=env, cwd=folder)
    echoes = write_blf(tmp_path / "echoed.blf", echoed(list(can.BLFReader(str(folder / "out" / "can.blf"))),
                                                       sent_late=True))
    for trace in (folder / "out" / "can.blf", echoes):  # as recorded, and as on udp_multicast
        same = replay(trace, "--out", str(tmp_path / "replay"))
        assert same.returncode == 0, same.stdout + same.stderr
        assert "hil replay: 200 samples, max difference 0 V: the voltages equal the recorded ones" in same.stdout
    changed = replay(folder / "out" / "can.blf", "--out", str(tmp_path / "replay-kp"), "--start-values", "pid2.Kp=80")
    assert changed.returncode == 1, changed.stderr
    assert "the voltages differ from the recorded ones from sample" in changed.stdout


def test_the_cia402_master_starts_a_standard_drive_by_nmt(monkeypatch):
    """Against drives written from CiA 402's state table and CiA 301's NMT (tests/drive402_model.py,
    not the emulator): the gateway walks each to OPERATION ENABLED and starts it by NMT, for
    PDOs flow only in OPERATIONAL; then a SYNC gets every drive's TPDO."""
    import canopen
    from drive402_model import Drive, generous_canopen_limits
    generous_canopen_limits(monkeypatch)  # the drives answer in canopen's thread, not in lockstep
    profile = hil.drive402.Cia402Profile.load(CIA402, 2)
    network = canopen.Network(can.Bus(interface="virtual", channel="cia402-model"))
    network.connect()
    drives = [Drive(network, n, str(profile.eds), position=1000 * n) for n in (1, 2)]
    gw = Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel="cia402-model",
                 mapping=CIA402, deadline=10.0)  # no lockstep with these drives: a long deadline
    try:
        gw.initialize(0.0, 0.1)
        assert [d.state for d in drives] == ["OPERATION ENABLED"] * 2
        read = gw.reader(["encoder[1]", "encoder[2]"])
        assert read() == [1000, 2000]
        # a fault at drive 2: the message says its EMCY code, as CiA 301 sends it
        drives[1].fault(0x8611)  # "following error" in CiA 402's error codes
        gw._stale = True
        with pytest.raises(hil.HilFault, match=r"drive 2 \(joint 2\) reports a fault: EMCY 0x8611 .*error register 0x01"):
            read()
    finally:
        gw.safe_timeout = 0.0
        gw.terminate()
        network.disconnect()


#: faults of each class of CiA 301's emergency error codes (its table 21; CiA 402 refines them):
#: current, voltage, temperature, device hardware, device software (data storage), additional
#: modules (an incremental sensor), monitoring (heartbeat, following error), manufacturer's
FAULTS = {"over-current": 0x2310, "DC link over-voltage": 0x3210, "drive temperature": 0x4310,
          "hardware": 0x5000, "data storage": 0x5530, "incremental sensor": 0x7305,
          "heartbeat": 0x8130, "following error": 0x8611, "manufacturer's": 0xFF00}


@pytest.mark.parametrize("code", FAULTS.values(), ids=FAULTS.keys())
def test_the_cia402_master_recovers_a_drive_in_fault_by_fault_reset(code, monkeypatch):
    """A drive found in FAULT (CiA 402 transitions 13, 14), whatever the fault, is brought back
    by a fault reset (transition 15, bit 7's rising edge) and then 2, 3, 4 to OPERATION ENABLED."""
    import canopen
    from drive402_model import Drive, generous_canopen_limits
    generous_canopen_limits(monkeypatch)  # the drives answer in canopen's thread, not in lockstep
    profile = hil.drive402.Cia402Profile.load(CIA402, 2)
    network = canopen.Network(can.Bus(interface="virtual", channel=f"cia402-fault-{code:04x}"))
    network.connect()
    drives = [Drive(network, n, str(profile.eds)) for n in (1, 2)]
    drives[code % 2].fault(code)
    gw = Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel=f"cia402-fault-{code:04x}",
                 mapping=CIA402, deadline=10.0)
    try:
        gw.initialize(0.0, 0.1)
        walked = drives[code % 2].transitions
        assert all(d.state == "OPERATION ENABLED" for d in drives) and 15 in walked
        assert walked[walked.index(15):] in ([15, 2, 3, 4], [15, 2, "3+4"]), walked
    finally:
        gw.safe_timeout = 0.0
        gw.terminate()
        network.disconnect()


def test_hil_timing_is_written_from_per_cycle_series_that_stay_on_disk(tmp_path, monkeypatch):
    """hil_timing.csv of 10,001 cycles, the Series spooling every 512 values and the file
    written 1000 rows at a time: each cell is the value given for its cycle (by hand: the k-th
    reply took k us, ...), a last cycle without compute time leaves that cell empty (NaN), and
    no Series ever held more than a block in memory."""
    from types import SimpleNamespace

    from cosim.core.measures import Series
    from hil.cli import _write_timing
    from hil.gateway import CycleStats
    monkeypatch.setattr(Series, "BLOCK", 512)
    n, period = 10_001, 0.01
    st = CycleStats()
    most = 0
    for k in range(n):
        st.reply.append(k * 1e-6)
        st.codec.append(2 * k * 1e-6)
        st.bits.append(100 + k % 7)
        st.bus_now.append(k % 4)
        st.tx_errors.append(k % 256)
        st.rx_errors.append(math.nan)  # no error frame carried the counters
        if k < n - 1:
            st.compute.append(3 * k * 1e-6)
        most = max(most, *(len(s.pending) for s in (st.reply, st.codec, st.bits, st.compute)))
    assert most < 512
    gw = SimpleNamespace(name="plant", stats=st, protocol=SimpleNamespace(bitrate=1e6))
    _write_timing(tmp_path / "t.csv", [gw], period, block=1000)
    with open(tmp_path / "t.csv") as f:
        table = list(csv.reader(f))
    assert table[0] == ["time", "plant.reply_us", "plant.compute_us", "plant.codec_us", "plant.bus_load_pct",
                        "plant.bus_state", "plant.tx_errors", "plant.rx_errors"]
    data = np.array(table[1:], dtype=float)
    k = np.arange(n)
    assert len(data) == n and np.allclose(data[:, 0], k * period, rtol=1e-6)
    assert np.allclose(data[:, 1], k, rtol=1e-6) and np.allclose(data[:, 3], 2 * k, rtol=1e-6)
    assert np.allclose(data[:-1, 2], 3 * k[:-1], rtol=1e-6) and np.isnan(data[-1, 2])
    assert np.allclose(data[:, 4], (100 + k % 7) / (1e6 * period) * 100, rtol=1e-6)
    assert np.array_equal(data[:, 5], k % 4) and np.array_equal(data[:, 6], k % 256)
    assert np.isnan(data[:, 7]).all()


def test_a_move_beyond_the_robots_limits_is_refused_with_the_cards_as_with_the_plant(fmus):
    """The gateway stands where the Plant FMU was: a moveTo outside the URDF's limits (pinocchio
    reads them) is refused before the run, naming the joint, as `cosim run` refuses it (it
    once drove pan into its stop at 24 V and exited 0)."""
    import pinocchio as pin
    from cosim.core.joints import check_move
    model = pin.buildModelFromUrdf(str(JANUS / "janus.urdf"))
    upper = float(model.upperPositionLimit[0])
    spec = system.load(JANUS / "pid-hil.toml", fmus)
    comps = system.instantiate(spec)
    try:
        check_move(comps, spec.connections, [0.9 * upper, 0.0])  # inside: no complaint
        with pytest.raises(ConfigurationError, match=rf"outside its limits \[{-upper!r}, {upper!r}\]"):
            check_move(comps, spec.connections, [upper + 4.0, 0.0])
    finally:
        for c in comps.values():
            c.terminate()


# --------------------------------------------------------------------- the console's commands, in simulated time

class Operator(Saboteur):
    """A console over the run's Sampler, whose lines are typed at given simulated times: each is
    submitted and carried out at the end of that sample (as the Sampler would at the start of
    the next), its answer kept. Nothing here depends on the wall clock."""

    record = [("pid1", "Out"), ("pid2", "Out")]

    def __init__(self, lines: dict[float, str]):
        super().__init__("operator", None)
        self.lines, self.answers, self.console = dict(lines), {}, None

    def __call__(self, sampler):
        from hil.console import Console
        self.console = Console(sampler, "generator", ["pan", "tilt"])

    def step(self, t, h):
        for at, line in self.lines.items():
            if abs(t - at) < h / 2:
                self.console.submit(line, lambda text, at=at: self.answers.__setitem__(at, text))
                while not self.console.inbox.empty():
                    self.console.inbox.get_nowait()()


def _rows(res, start, end):
    return (res.time > start + 0.015) & (res.time <= end)


def test_a_braked_or_disabled_joints_controller_is_reset_and_sends_nothing(fmus, profile):
    """Console 1: `brake 2 on` in a move, then `disable`: while a joint is held its PID's
    output is 0 V, in the results as at the card (the eq. (6) PID clamped to [0, 0] stores
    u[k-1] = 0: nothing winds up), and `status` says the voltage sent; `brake 2 off` and
    `enable` give the joints back, their PIDs starting from 0 V where the joints are."""
    sc = scenario.load(JANUS / "table2.toml")
    sc.commands[0].time, sc.commands[0].move_to, sc.commands[0].duration = 0.1, [1.0, 1.0], 3.0
    op = Operator({1.0: "brake 2 on", 2.0: "set pid2.u_max 10", 4.0: "status", 4.5: "brake 2 off", 5.0: "disable", 6.0: "status",
                   6.5: "enable", 7.0: "moveTo 0.5 0.5 1"})
    res, gw, trace = hil_run(fmus, f"console-held-{profile}", 9.0, sc, extra={"operator": op}, sampled=op,
                             profile=profile)
    assert not isinstance(res, master.RunError), str(res)
    assert all(op.answers[t] == "ok" for t in (1.0, 4.5, 5.0, 6.5, 7.0)), op.answers
    assert op.answers[2.0].startswith("error: pid2.u_max is held at 0 while its joint is braked")
    braked, disabled = _rows(res, 1.0, 4.5), _rows(res, 5.0, 6.5)
    assert np.all(res["pid2.Out"][braked] == 0.0) and np.all(res["actuator.Voltage[2]"][braked] == 0.0)
    assert np.all(res["pid1.Out"][disabled] == 0.0) and np.all(res["pid2.Out"][disabled] == 0.0)
    assert np.any(res["pid1.Out"][braked] != 0.0)  # joint 1 went on being controlled
    # the voltage sent, on the card's line of `status`
    assert "joint 2: q" in op.answers[4.0] and "sent +0.000 V" in op.answers[4.0].splitlines()[1]
    assert all("sent +0.000 V" in line for line in op.answers[6.0].splitlines()[:2])
    # given back: the move after `enable` is made, the tilt's brake released by `enable`
    assert gw.override == {} and not gw.status[1].brake_on and gw.status[1].actuator_on
    assert abs(res["plant.q[1]"][-1] - 0.5) < 0.02 and abs(res["plant.q[2]"][-1] - 0.5) < 0.02


def pidff_hil(fmus):
    """pidff.toml with its plant swapped for the gateway, as pid-hil.toml swaps pid.toml's."""
    spec = system.load(JANUS / "pidff.toml", fmus)
    spec.components["plant"] = system.load(JANUS / "pid-hil.toml", fmus).components["plant"]
    return spec


def sent_volts(trace, protocol, node: int) -> list[float]:
    """The voltages the trace's voltage frames carried to card `node`, in order (the card's sign)."""
    s = protocol.signal
    return [protocol.codec["voltage"].decode(m.data)[s["voltage"]] for m in trace
            if not m.is_rx and protocol.node_of("voltage", m.arbitration_id) == node]


def test_a_held_joint_of_pid_ff_gets_0_V_in_total_and_the_results_say_so(fmus):
    """Console 1b, PID plus feedforward: `brake 2 on` in a move, then `disable`: the held joints'
    cards get 0 V in total (the feedforward of gravity included), and the results show what was
    sent: the controller's act (actuator.Voltage) is 0 while held, from the second sample after
    the command (the one before, the held reference comes to rest: its feedforward changes)."""
    sc = scenario.load(JANUS / "table2.toml")
    sc.commands[0].time, sc.commands[0].move_to, sc.commands[0].duration = 0.1, [1.0, 1.0], 3.0
    op = Operator({1.0: "brake 2 on", 2.0: "brake 2 off", 3.5: "disable", 4.5: "enable"})
    res, gw, trace = hil_run(fmus, "pidff-held", 6.0, sc, extra={"operator": op}, sampled=op, spec=pidff_hil(fmus))
    assert not isinstance(res, master.RunError), str(res)
    braked, disabled = _rows(res, 1.0, 2.0), _rows(res, 3.5, 4.5)
    # what the card got: the voltage frames of the trace, one per sample after the first
    volts2 = np.array(sent_volts(trace, gw.protocol, 2))
    assert len(volts2) == len(res) and np.all(volts2[braked] == 0.0)
    assert np.all(np.array(sent_volts(trace, gw.protocol, 1))[disabled] == 0.0) and np.all(volts2[disabled] == 0.0)
    # and the results say so
    still = _rows(res, 1.01, 2.0) | _rows(res, 3.51, 4.5)
    assert np.all(res["actuator.Voltage[2]"][still] == 0.0)
    assert np.all(res["actuator.Voltage[1]"][_rows(res, 3.51, 4.5)] == 0.0)
    assert np.any(res["actuator.Voltage[1]"][braked] != 0.0)  # joint 1 went on being controlled


def test_enable_releases_the_brakes_disable_applied_but_not_the_operators(fmus, profile):
    """Console 2: `disable` brakes the tilt (it has a brake), `enable` releases it; a brake
    the operator applied with `brake 2 on` before stays on through disable and enable."""
    op = Operator({0.5: "disable", 1.0: "enable", 1.5: "brake 2 on", 2.0: "disable", 2.5: "enable"})
    seen = {}
    spy = Saboteur("spy", lambda gw: seen.__setitem__(round(gw.time, 2), gw._switches()), at=0.0)
    res, gw, trace = hil_run(fmus, f"console-enable-{profile}", 3.0, extra={"operator": op, "spy": spy},
                             sampled=op, profile=profile)
    assert not isinstance(res, master.RunError), str(res)
    assert seen[0.8] == [(False, False), (False, True)]   # disabled: the tilt braked
    assert seen[1.3] == [(True, False), (True, False)]    # enabled: the brake disable applied released
    assert seen[2.3] == [(False, False), (False, True)]
    assert seen[2.8] == [(True, False), (True, True)]     # the operator's brake stays on
    assert gw.status[1].brake_on and gw.status[1].actuator_on


# --------------------------------------------------------------------- what the command line says

def test_the_help_of_fault_names_every_fault(capsys):
    from hil import cli
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for key in Faults.__dataclass_fields__:
        assert f"{key}=" in text, key
    assert "start=T" in text


@pytest.mark.parametrize("mapping, device", [(None, "cards"), (CIA402, "drives")])
def test_an_unconfirmed_safe_state_names_the_devices_of_the_profile(mapping, device):
    from hil.cli import unconfirmed
    gw = Gateway("plant", str(JANUS / "janus.urdf"), mapping=mapping)
    gw.safe = False
    assert unconfirmed(gw) == f"plant: the {device} did not confirm the safe state within 0.2 s: check them"
    gw.safe = True
    assert unconfirmed(gw) is None


@pytest.mark.parametrize("suffix", ["blf", "asc"])
@pytest.mark.parametrize("channel, number", [("can3", 3), (0, 0)])
def test_the_trace_round_trips_on_the_channel_the_user_named(tmp_path, channel, number, suffix):
    """python-can's BLF and ASC number channels from 1 and their readers from 0: can3 is 3;
    --emulate's trace (channel 0) is on the first, never on a number taken from an emulated
    bus's name. Directions, error frames and timestamps that never go backwards (a reply its
    card stamped before the gateway's last frame) come back through python-can's readers."""
    from hil.cli import Trace
    path = tmp_path / f"can.{suffix}"
    trace = Trace(path, channel)
    sent = [can.Message(arbitration_id=0x101, data=b"\x01", timestamp=1.0, channel="robocosim-emulated-4711",
                        is_rx=False),
            can.Message(arbitration_id=0x181, data=b"\x02", timestamp=0.9, channel=channel, is_rx=True),
            can.Message(arbitration_id=0x040, data=bytes(8), timestamp=1.5, channel=channel, is_rx=True,
                        is_error_frame=True)]
    for m in sent:
        trace(m)
    trace.stop()
    reader = can.BLFReader if suffix == "blf" else can.ASCReader
    back = list(reader(str(path)))
    assert [m.channel for m in back] == [number] * 3
    assert [(m.is_rx, m.is_error_frame) for m in back] == [(False, False), (True, False), (True, True)][:len(back)]
    assert [m.timestamp - back[0].timestamp for m in back] == pytest.approx([0.0, 0.0, 0.5], abs=1e-6)


def test_no_can_interface_is_one_sentence_and_exit_2(hilwork, tmp_path):
    """Without --emulate, an interface, or python-can's configuration: refused before the run."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env.update(HOME=str(tmp_path), PYTHONPATH=str(Path(__file__).parent))
    r = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(hilwork / "pid-hil.toml"), "--out",
                        str(hilwork / "out"), "--stop-time", "1"], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=120)
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "no CAN interface is set" in r.stderr, r.stderr


# --------------------------------------------------------------------- `hil console` when its run ends

@pytest.fixture
def served(tmp_path):
    """A console over no gateway (a stand-in Sampler) on a socket, and `hil console` attached to
    it in a process of its own, its stdin a pipe: (the console, the process)."""
    from types import SimpleNamespace
    from hil.console import Console
    console = Console(SimpleNamespace(components={}, connections=[], period=H))
    sock = tmp_path / "console.sock"
    console.serve_socket(sock)

    def answer(run):  # the Sampler's part: carry out what is queued
        while not console.inbox.empty():
            console.inbox.get_nowait()()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "console", str(sock)], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    proc.stdin.write("help\n")  # answered at once, so that the client is surely connected
    proc.stdin.flush()
    assert "moveTo" in proc.stdout.readline()
    yield console, proc, answer
    if proc.poll() is None:
        proc.kill()
    proc.communicate()
    console.close()


def test_status_before_the_first_sample_says_so_and_the_run_goes_on():
    """Before the gateway's first reading (a console on a run still starting its drives, which
    can take seconds) `status` has no position to show: it says so instead of failing the run."""
    from types import SimpleNamespace
    from hil.console import Console
    gw = Gateway("plant", str(JANUS / "janus.urdf"))
    console, said = Console(SimpleNamespace(components={"plant": gw}, connections=[], period=H)), []
    console.submit("status", said.append)
    while not console.inbox.empty():
        console.inbox.get_nowait()()
    assert said == ["plant joint 1: q not read yet, voltage sent +0.000 V, no reply yet\n"
                    "plant joint 2: q not read yet, voltage sent +0.000 V, no reply yet\nt = 0 s"]


def test_hil_console_says_that_its_run_ended_and_exits_0(served):
    console, proc, answer = served
    console.close("stopped from the console at t = 3.2 s (exit status 0)")
    # stdin stays open until the client has exited: communicate() closes it at once, and an end
    # of input that reaches the prompt first is a user's ^D (exit 0 without a word), a race
    proc.wait(timeout=60)
    out, err = proc.communicate()
    assert proc.returncode == 0, (out, err)
    last = out.strip().splitlines()[-1]
    assert last == f"hil console: the run at {console._server[1]} ended: stopped from the console at t = 3.2 s " \
                   "(exit status 0)", out
    assert err == ""


def test_a_command_after_the_end_is_one_sentence_and_exit_2(served):
    """The run went without a word (killed): the next command finds it gone."""
    console, proc, answer = served
    console.close(None)
    out, err = proc.communicate("status\n", timeout=60)
    assert proc.returncode == 2, (out, err)
    assert len(err.strip().splitlines()) == 1 and "has ended" in err and "'status' was not carried out" in err


def test_a_client_whose_run_has_gone_leaves_nothing_to_say_at_exit(tmp_path):
    """A command sent to a run that has gone: RunEnded, and nothing more. The line that could
    not be sent stayed in the socket file's buffer, which Python 3.13 (and -X dev before it)
    tried to send again at exit: "Exception ignored ... BrokenPipeError" after the one
    sentence of `hil console` (test_a_command_after_the_end_is_one_sentence_and_exit_2 on 3.13)."""
    script = textwrap.dedent(f"""
        import socket, threading
        from hil.console import Client, RunEnded
        server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        server.bind({str(tmp_path / "c.sock")!r})
        server.listen(1)
        def gone():  # the run: accepts, then ends without a word
            conn, _ = server.accept()
            conn.close()
        threading.Thread(target=gone).start()
        client = Client({str(tmp_path / "c.sock")!r})
        for _ in range(3):  # the first write may still reach the socket's buffer
            try:
                client.ask("status")
            except RunEnded:
                pass
        server.close()
        print("ended")
    """)
    r = subprocess.run([sys.executable, "-X", "dev", "-c", script], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout == "ended\n" and r.stderr == "", r.stderr


def test_a_console_move_between_two_scenario_moves_loses_neither(janus):
    """The scenario moves to 0.2 rad at 0.5 s and to 0.8 rad at 2 s; the console's moveTo to
    0.5 rad comes at 1 s (Python loop, so that it lands at that sample). Each move is a new
    command number (the Generator starts a move when the number changes): the console's must
    not take the number the scenario's next move will write, or that move is lost."""
    from cosim.files.scenario import Command, Scenario
    from hil.console import Console
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=False)
    console, said = Console(sampler), []
    moves = Scenario(None, None, "generator", [Command(0.5, move_to=[0.2, 0.2], duration=0.5),
                                               Command(2.0, move_to=[0.8, 0.8], duration=0.5)])

    class AtSecond:  # the inbox as the loop sees it: the console's line arrives at sample 100
        def __init__(self):
            self.looked = 0

        def empty(self):
            self.looked += 1
            return self.looked <= 100 or console.inbox.empty()

        def get_nowait(self):
            return console.inbox.get_nowait()
    console.submit("moveTo 0.5 0.5 0.5", said.append)
    res = sampler.run(3.0, [("generator", "reference[1]")], moves, inbox=AtSecond())
    ref = res["generator.reference[1]"]
    assert said == ["ok"]
    assert ref[100] == pytest.approx(0.2) and ref[200] == pytest.approx(0.5) and ref[300] == pytest.approx(0.8)


def test_a_console_hold_between_two_scenario_moves_loses_neither(fmus):
    """`disable` and `brake N on` stop the move in progress where the joints are (a hold: a
    move of its own, with a new command number). Between the scenario's move to 0.5 rad at
    0.1 s and its move to 1 rad at 2 s, the hold must not take the number that second move
    writes (the Generator starts a move when the number changes), or the robot stays put."""
    sc = scenario.Scenario(None, None, "generator", [scenario.Command(0.1, move_to=[0.5, 0.5], duration=0.5),
                                                     scenario.Command(2.0, move_to=[1.0, 1.0], duration=0.5)])
    op = Operator({1.0: "disable", 1.5: "enable"})
    res, _, _ = hil_run(fmus, "hold", 3.0, sc, extra={"operator": op}, sampled=op)
    assert not hasattr(res, "exit_status"), str(res)
    assert set(op.answers.values()) == {"ok"}, op.answers
    ref = res["generator.reference[1]"]
    assert ref[150] == pytest.approx(0.5, abs=0.05) and ref[150] == ref[199]  # held where the joint was
    assert ref[290] == pytest.approx(1.0)
