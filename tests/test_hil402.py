"""The CiA 402 master against drives written from the standards (tests/drive402_model.py), never
against the project's emulated drive: NMT boot-up and start, the PDOs, heartbeats and mode of
operation configured by SDO, the statusword compared each cycle; the emulated drive's state
machine against the model's table; a recorded boot-up of a real drive replayed on the bus."""
from pathlib import Path

import can
import canopen
import numpy as np
import pytest

import hil
import hil.drive402
from cosim.core.fmu import FMU
from hil import Gateway, Protocol

from conftest import slow_heartbeat
from drive402_model import (CONTROLWORDS, STATES, TRANSITIONS, Drive, command, counted_canopen_clock,
                            generous_canopen_limits)

ROOT = Path(__file__).resolve().parent.parent
URDF = str(ROOT / "examples" / "janus" / "janus.urdf")
CIA402 = str(Path(hil.__file__).parent / "cia402.toml")
STANDARD = str(Path(__file__).parent / "data" / "standard402.eds")
H = 0.125  # s: the period here, exact in binary so that the clock the tests drive adds up exactly


@pytest.fixture
def bench(request, monkeypatch):
    """Two drives with a vendor's default PDOs (tests/data/standard402.eds) on a virtual bus, a
    clock the test drives (the drives' and the gateway's), and a gateway to them; canopen's
    time limits are guards (the drives answer in canopen's thread, not in lockstep)."""
    generous_canopen_limits(monkeypatch)
    channel = f"std402-{request.node.name}"
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.connect()
    now = [0.0]
    options = getattr(request, "param", {})
    drives = [Drive(network, n, STANDARD, position=1000 * n, clock=lambda: now[0], **options) for n in (1, 2)]
    # no lockstep with these drives: a long deadline (10 periods), that nothing here comes near
    gw = Gateway("plant", URDF, interface="virtual", channel=channel, mapping=CIA402, deadline=10.0)
    gw.clock = lambda: now[0]
    yield gw, drives, now
    gw.safe_timeout = 0.0
    gw.terminate()
    network.disconnect()


def cycle(gw, now, enable=(True, True)):
    """One sample as the Sampler runs it: the sensors (SYNC, TPDOs), then the voltages (RPDOs)."""
    now[0] += H
    gw._stale = True
    counts = gw.reader(["encoder[1]", "encoder[2]"])()
    for j, on in enumerate(enable):
        gw.values[f"enable[{j + 1}]"], gw.values[f"brake[{j + 1}]"] = on, False
    # the drives stand still: the tilt gets what holds it against gravity (at 0 V it would fall,
    # and the stuck-encoder check would rightly say so)
    d = gw.robot.drives[1]
    gw.values["voltage[2]"] = gw.gravity([0.0, 0.0])[1] * d["R"] / (d["GearRatio"] * d["Kt"])
    gw.step(now[0] - H, H)
    return counts


def test_the_master_configures_a_standard_drive_by_sdo(bench):
    """Drives that map only the statusword, event-driven, no mode set (as vendors ship them):
    the gateway writes RPDO1 and TPDO1 as its EDS says, in CiA 301's order (not valid, mapping
    emptied, written, counted, valid), the heartbeats and mode -1, confirmed in 0x6061, before
    enabling; then the positions come on SYNC, which they could not with the drive's defaults."""
    gw, drives, now = bench
    gw.initialize(0.0, H)
    assert cycle(gw, now) == [1000, 2000]  # after the NMT start (unconfirmed in CiA 301: the SYNC follows it)
    for d in drives:
        n, raw = d.node.id, d._raw
        assert d.nmt == "OPERATIONAL" and d.state == "OPERATION ENABLED"
        assert [raw(0x1A00, k) for k in range(3)] == [2, 0x60410010, 0x60640020] and raw(0x1800, 2) == 1
        assert [raw(0x1600, k) for k in range(3)] == [2, 0x60400010, 0x20100010]
        assert raw(0x1800, 1) == 0x180 + n and raw(0x1400, 1) == 0x200 + n  # valid again
        assert raw(0x6061) == -1 and raw(0x1017) == 100 and raw(0x1016, 1) == 127 << 16 | 300
        tpdo = [w for w in d.writes if w[0] in (0x1800, 0x1A00)]
        assert tpdo[0] == (0x1800, 1, 0x80000180 + n) and tpdo[-1] == (0x1800, 1, 0x180 + n)
        steps = [tpdo.index(w) for w in ((0x1A00, 0, 0), (0x1A00, 1, 0x60410010), (0x1A00, 2, 0x60640020),
                                         (0x1A00, 0, 2))]
        assert steps == sorted(steps)
        # the mode before the enable: 0x6060 written before the first controlword
        assert [w[0] for w in d.writes].index(0x6060) < [w[0] for w in d.writes].index(0x6040)
    assert all(d.master_beats >= 1 for d in drives)  # the gateway's heartbeat, which they watch


@pytest.mark.parametrize("bench, message", [
    ({"modes": (10,)}, r"drive 1 \(joint 1\) refuses mode of operation -1 \(0x6060\): SDO abort 0x06090030"),
    ({"confirms_mode": False}, r"drive 1 \(joint 1\) does not confirm mode of operation -1: its modes of "
                               r"operation display \(0x6061\) says 0"),
], indirect=["bench"], ids=["refused", "not-confirmed"])
def test_a_mode_of_operation_not_confirmed_stops_before_any_enable(bench, message):
    gw, drives, now = bench
    with pytest.raises(hil.HilFault, match=message):
        gw.initialize(0.0, H)
    assert [d.state for d in drives] == ["SWITCH ON DISABLED"] * 2 and 3 not in drives[0].transitions


def test_a_drive_that_cannot_switch_on_leaves_no_drive_enabled(bench, monkeypatch):
    """Drive 2 has no high voltage: it stays READY TO SWITCH ON, and the start-up fails in one
    sentence that says where it stays and how long canopen waited. Drive 1, enabled before it, is made safe by the safe state the master's clean-up
    asks for, which is a PDO: CiA 301 lets only OPERATIONAL drives take PDOs, so the drives are
    started (NMT) before any is enabled. canopen's limits (the subject) count its looks at the
    statusword, not the host's time."""
    import time
    from canopen.profiles.p402 import BaseNode402
    for name, limit in (("TIMEOUT_SWITCH_STATE_FINAL", 0.8), ("TIMEOUT_SWITCH_STATE_SINGLE", 0.4)):
        monkeypatch.setattr(BaseNode402, name, limit)  # canopen's own, which the message names
    counted_canopen_clock(monkeypatch)
    gw, drives, now = bench
    drives[1].powered = False
    with pytest.raises(hil.HilFault, match=r"drive 2 \(joint 2\) does not reach OPERATION ENABLED within "
                                           r"canopen's 0.8 s \(0.4 s a transition\): it stays in READY TO "
                                           r"SWITCH ON"):
        gw.initialize(0.0, H)
    gw.terminate()
    end = time.monotonic() + 30  # the drives take the RPDOs in the bus's thread: a guard, no deadline
    while not all(d.state == "SWITCH ON DISABLED" for d in drives) and time.monotonic() < end:
        time.sleep(0.01)
    assert [(d.nmt, d.state) for d in drives] == [("OPERATIONAL", "SWITCH ON DISABLED")] * 2
    assert drives[0].enabled_with == [0]


def test_the_target_is_zeroed_before_the_power_stage_is_enabled(bench):
    """The target (0x2010, mV, the RPDO's second object) is the manufacturer's: a reset
    communication leaves it as an earlier session left it (CiA 301 resets 0x1000-0x1FFF alone).
    The power stage is enabled with a target of 0, not 3 V held until the first cycle's RPDO."""
    gw, drives, now = bench
    for d in drives:
        d._store(0x2010, 0, 3000)
    gw.initialize(0.0, H)
    assert [d.enabled_with for d in drives] == [[0], [0]]


def test_a_lost_heartbeat_or_a_reset_drive_is_a_fault(bench):
    """CiA 301: a drive's heartbeat (0x1017 = 100 ms) missing for 3 producer times is a fault,
    judged on the loop's clock; a boot-up message in the run says the drive was reset."""
    gw, drives, now = bench
    gw.initialize(0.0, H)
    for _ in range(4):
        cycle(gw, now)
    drives[1].beating = False
    last = drives[1].last_beat
    with pytest.raises(hil.HilFault, match=r"no heartbeat from drive 2 \(joint 2\) for 375 ms \(its producer "
                                           r"time 100 ms, lost after 300 ms\)"):
        for _ in range(4):
            cycle(gw, now)
    assert now[0] - last == 3 * H  # the first sample past 300 ms
    drives[1].beating = True
    gw._nmt[2] = (5, now[0])
    drives[0]._boot()  # a drive reset under the run: it says so with its boot-up message,
    drives[0].network.send_message(0x701, [0x7F])  # and its heartbeat may follow before the next cycle
    with pytest.raises(hil.HilFault, match=r"drive 1 \(joint 1\) was reset \(a boot-up message\)"):
        cycle(gw, now)


def test_a_clean_end_leaves_the_drives_safe_and_not_watching_for_the_gateway(bench):
    """The safe state confirmed, the gateway's heartbeat ends with the run: the drives no longer
    watch for it (0x1016:01 consumer time 0, CiA 301's "not used"), or every clean end would be a
    heartbeat fault (EMCY 0x8130) that the next run finds and resets."""
    gw, drives, now = bench
    for d in drives:
        d.brake = True  # so that the safe state is confirmed: power stage off, brake on
    gw.initialize(0.0, H)
    for _ in range(3):
        cycle(gw, now)
    gw.terminate()
    assert gw.safe is True
    for d in drives:
        d._consume(now[0] + 10.0)  # ten seconds later, as the drive's own timer would look
        assert d.state == "SWITCH ON DISABLED" and d.consumer is None, (d.state, d.consumer)


def test_the_statusword_is_compared_with_the_command_every_cycle(bench):
    """Disabled and enabled again by the system, a drive walks 9, then 2 and 3+4 back to
    OPERATION ENABLED; leaving it by itself (a safe torque off at its terminals: disable
    voltage, transition 9) is a fault at the next sample, and the safe state follows."""
    gw, drives, now = bench
    gw.initialize(0.0, H)
    cycle(gw, now)
    cycle(gw, now, enable=(False, True))
    for _ in range(3):  # shutdown, enable operation, and a SYNC after it (the drive acts on RPDOs as they come)
        cycle(gw, now)
    assert drives[0].transitions[-3:] == [9, 2, "3+4"] and drives[0].state == "OPERATION ENABLED"
    drives[1].apply("disable voltage")
    with pytest.raises(hil.HilFault, match=r"^plant: drive 2 \(joint 2\) left OPERATION ENABLED unbidden: it "
                                           r"reports SWITCH ON DISABLED$"):
        cycle(gw, now)
    gw.safe_timeout = 0.0
    gw.terminate()
    assert drives[0].state == "SWITCH ON DISABLED" and drives[0].transitions[-1] == 9


def test_a_fault_says_its_emcy_in_one_sentence(bench):
    gw, drives, now = bench
    gw.initialize(0.0, H)
    cycle(gw, now)
    drives[1].fault(0x8611)  # "following error" in CiA 402's error codes
    with pytest.raises(hil.HilFault, match=r"^plant: drive 2 \(joint 2\) reports a fault: EMCY 0x8611 \(.+\), "
                                           r"error register 0x01 \(generic\)$"):
        cycle(gw, now)


def test_error_frames_on_the_cia402_path_are_decoded_and_reach_hil_timing(bench, tmp_path):
    """SocketCAN's error frames reach the CiA 402 gateway too (canopen drops them): a warning
    with its counters is counted and lands in hil_timing.csv per sample; bus-off stops the loop."""
    from hil.cli import _write_timing
    gw, drives, now = bench
    gw.initialize(0.0, H)
    with can.Bus(interface="virtual", channel=gw.bus_config["channel"]) as other:
        cycle(gw, now)
        other.send(can.Message(is_error_frame=True, arbitration_id=0x004 | 0x200,
                               data=[0, 0x08, 0, 0, 0, 0, 97, 3], is_extended_id=False))
        cycle(gw, now)
        cycle(gw, now)
        assert (gw.stats.error_frames, gw.stats.bus_state, gw.stats.counters) == (1, 1, (97, 3))
        _write_timing(tmp_path / "hil_timing.csv", [gw], H)
        table = np.genfromtxt(tmp_path / "hil_timing.csv", delimiter=",", names=True)
        assert list(table["plantbus_state"][-2:]) == [1, 1] and table["planttx_errors"][-1] == 97
        assert table["plantrx_errors"][-1] == 3 and np.isnan(table["planttx_errors"][0])
        other.send(can.Message(is_error_frame=True, arbitration_id=0x040, data=[0] * 8, is_extended_id=False))
        with pytest.raises(hil.HilFault, match=r"^plant: the CAN controller is bus-off \(bus off\)$"):
            for _ in range(3):  # the frame may come in during the sample after it was sent
                cycle(gw, now)


# ------------------------------------------------------------------ the emulated drive

@pytest.fixture
def plant(janus):
    return FMU(janus.paths[0].parent / "Plant_fmi2.fmu").instantiate("drives")


CONTROLLED = [s for s in STATES if s not in ("NOT READY TO SWITCH ON", "FAULT REACTION ACTIVE")]


def test_every_transition_of_the_emulated_drive_is_the_standards(plant):
    """Every command in every state the controlword can reach, through SDO as a master sends it,
    read back as canopen's BaseNode402 decodes the statusword: the emulated drive goes where
    the model's table (CiA 402-2) says, and stays where the table has no transition."""
    from canopen.profiles.p402 import BaseNode402
    profile = hil.drive402.Cia402Profile.load(CIA402, 2)
    emulator = hil.drive402.Drive402Emulator(plant, profile, H, dict(interface="virtual", channel="transitions"))
    network = canopen.Network(can.Bus(interface="virtual", channel="transitions"))
    network.connect()
    master = BaseNode402(1, str(profile.eds))
    network.add_node(master)
    wrong = []
    with emulator:
        card = emulator.cards[1]
        for state in CONTROLLED:
            for name, cw in CONTROLWORDS.items():
                card.state, card.watchdog, card.controlword = state, state == "FAULT", 0
                master.sdo[0x6040].raw = cw
                got = master.state  # canopen reads the statusword by SDO and decodes it
                expected = TRANSITIONS.get((command(cw, 0), state), (None, state))[1]
                if got != expected:
                    wrong.append((state, name, got, expected))
    network.disconnect()
    assert wrong == []


def test_a_fault_reset_clears_the_emulated_watchdog_fault(plant, tmp_path, monkeypatch):
    """Safety 5 and the issue: a drive whose watchdog tripped (no RPDO for 3 SYNCs) is
    recovered by the next run's fault reset, not only by restarting the emulator."""
    generous_canopen_limits(monkeypatch)
    mapping = slow_heartbeat(tmp_path)
    profile = hil.drive402.Cia402Profile.load(mapping, 2)
    emulator = hil.drive402.Drive402Emulator(plant, profile, H, dict(interface="virtual", channel="wd-reset"))
    with emulator:
        first = Gateway("plant", URDF, interface="virtual", channel="wd-reset", mapping=mapping, deadline=10.0)
        first.initialize(0.0, H)
        read = first.reader(["encoder[1]"])
        with pytest.raises(hil.HilFault, match="reports a fault"):
            for _ in range(6):  # SYNCs without RPDOs
                first._stale = True
                read()
        first.safe_timeout = 0.0
        first.terminate()
        assert all(c.watchdog for c in emulator.cards.values())
        second = Gateway("plant", URDF, interface="virtual", channel="wd-reset", mapping=mapping, deadline=10.0)
        second.initialize(0.0, H)
        try:
            assert all(c.state == "OPERATION ENABLED" and not c.watchdog for c in emulator.cards.values())
        finally:
            second.safe_timeout = 0.0
            second.terminate()


def test_the_emulated_drives_fault_when_their_gateways_heartbeat_stops(plant, monkeypatch):
    """CiA 301's heartbeat consumer (0x1016: node << 16 | ms) on the emulated drives, outside
    lockstep (`hil emulate` beside a gateway killed with SIGKILL: no SYNC, no RPDO, no beat
    any more): monitored from the first beat on, and `consumer time` after the last one a drive
    faults (EMCY 0x8130, CiA 301's heartbeat error; FAULT, power stage off, brake on). A
    consumer time of 0 is "not used". The drives' clock is the test's; beats are stamped on it."""
    import threading
    import time
    from canopen.profiles.p402 import BaseNode402
    generous_canopen_limits(monkeypatch)  # the masters' SDO here: not the subject
    profile = hil.drive402.Cia402Profile.load(CIA402, 2)
    now, trips = [0.0], []
    emulator = hil.drive402.Drive402Emulator(plant, profile, H, dict(interface="virtual", channel="consumer"),
                                             clock=lambda: now[0])
    emulator.on_trip = trips.append
    network = canopen.Network(can.Bus(interface="virtual", channel="consumer"))
    network.connect()
    masters = [BaseNode402(n, str(profile.eds)) for n in (1, 2)]
    for m in masters:
        network.add_node(m)
    emcy = threading.Event()
    network.subscribe(0x81, lambda can_id, data, stamp: emcy.set())
    offset = time.time() - time.perf_counter()  # the frames' stamps are time.time()'s
    with emulator, can.Bus(interface="virtual", channel="consumer", preserve_timestamps=True) as beats:
        masters[0].sdo[0x1016][1].raw = 127 << 16 | 300
        masters[1].sdo[0x1016][1].raw = 0
        for cw in (0x06, 0x07, 0x0F):  # shutdown, switch on, enable operation
            masters[0].sdo[0x6040].raw = cw
        assert masters[0].state == "OPERATION ENABLED"
        now[0] = 5.0
        time.sleep(3 * H)  # the drives look every period: before a first beat nothing is monitored
        assert masters[0].state == "OPERATION ENABLED" and not trips
        beats.send(can.Message(arbitration_id=0x77F, data=[0x05], is_extended_id=False, timestamp=offset + now[0]))
        now[0] = 5.29
        time.sleep(3 * H)
        assert masters[0].state == "OPERATION ENABLED" and not trips
        now[0] = 5.31
        assert emcy.wait(30)  # a guard against a hang, no deadline
        assert masters[0].state == "FAULT" and masters[0].sdo[0x6041].raw & 1 << 14  # brake on
        assert masters[1].state != "FAULT"
        assert masters[0].emcy.log[-1].code == 0x8130 and masters[0].emcy.log[-1].register == 0x11
        assert trips == ["drive 1 (joint 1): no heartbeat from node 127 for 300 ms (its consumer time): "
                         "FAULT (EMCY 0x8130), power stage off, brake on"]
    network.disconnect()


# ------------------------------------------------------------------ a real drive, replayed

class Replay:
    """The drive's side of a recorded exchange (tests/data/akd_bootup.txt) on a python-can
    virtual bus: every master frame must come as recorded, then the drive's frames that follow
    go out; the first that differs stops the replay and is kept."""

    def __init__(self, path: Path, channel: str):
        import threading
        self.steps = []
        for line in path.read_text().splitlines():
            if line.strip() and not line.startswith("#"):
                who, cob, *data = line.split()
                self.steps.append((who, int(cob, 16), bytes(int(b, 16) for b in data)))
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.played, self.differs = 0, None
        self.thread = threading.Thread(target=self._play, daemon=True)
        self.thread.start()

    def _play(self):
        for who, cob, data in self.steps:
            if who == "drive":
                self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
            else:
                msg = self.bus.recv(timeout=30)  # a guard against a hang, no deadline
                if msg is None or (msg.arbitration_id, bytes(msg.data)) != (cob, data):
                    self.differs = (hex(cob), data.hex(" "), msg)
                    return
            self.played += 1

    def close(self):
        self.thread.join(timeout=30)
        self.bus.shutdown()


def test_a_recorded_boot_up_of_a_real_drive(tmp_path, monkeypatch):
    """A Kollmorgen AKD's start-up as its manuals document it, replayed frame by frame: the
    gateway resets its communication, waits for its boot-up message, decodes its EMCY, reads
    its device type (402: accepted) and vendor ID, and refuses it in one sentence, since the
    mapping's EDS describes another vendor's drive: on the AKD, mode -1 is "analog current"
    (its manual's 0x6060), not the EDS's voltage mode. The frames it sent are the recorded ones."""
    generous_canopen_limits(monkeypatch)  # the replay answers in a thread of its own
    replay = Replay(Path(__file__).parent / "data" / "akd_bootup.txt", "akd-replay")
    gw = Gateway("plant", URDF, interface="virtual", channel="akd-replay", mapping=CIA402, deadline=10.0)
    try:
        with pytest.raises(hil.HilFault, match=r"^plant: drive 1 \(joint 1\) is vendor 0x0000006A's, not the drive "
                                               r"cia402.eds describes \(vendor 0x00000000\): give the mapping this "
                                               r"drive's EDS; its last EMCY: 0x4310 \(.+\), error register 0x08 "
                                               r"\(temperature\)$"):
            gw.initialize(0.0, H)
    finally:
        gw.safe_timeout = 0.0
        gw.terminate()
        replay.close()
    assert replay.differs is None and replay.played == len(replay.steps)


@pytest.mark.parametrize("line, message", [
    ("mode = 10", "mode = 10: only -1, the drive's voltage mode"),
    ("heartbeat = 0", "heartbeat = 0: a producer time in ms, 1 to 21845"),
    ("master = 1", "master = 1: the gateway's node id, 1 to 127 and no drive's"),
    ('eds = "standard402.eds"', "standard402.eds maps TPDO1 to ['0x6041'] and RPDO1 to ['0x6040']: the gateway needs"),
])
def test_a_cia402_mapping_is_refused_in_one_sentence(tmp_path, line, message):
    import shutil
    shutil.copy(STANDARD, tmp_path / "standard402.eds")
    shutil.copy(Path(CIA402).parent / "cia402.eds", tmp_path / "cia402.eds")
    key = line.split(" =")[0]
    text = "".join(f"{line}\n" if x.startswith(f"{key} ") else x + "\n" for x in Path(CIA402).read_text().splitlines())
    (tmp_path / "m.toml").write_text(text)
    with pytest.raises(hil.protocol.ProtocolError) as e:
        hil.drive402.Cia402Profile.load(tmp_path / "m.toml", 2)
    assert message in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("profile", ["cia402", "aic"])
@pytest.mark.parametrize("tables, message", [
    ("[[joint]]\nnode = 200\n[[joint]]\nnode = 2\n", "nodes [200, 2] must be distinct, 1 to 127"),
    ("[[joint]]\nnode = 1\n[[joint]]\nnode = 1\n", "nodes [1, 1] must be distinct, 1 to 127"),
    ("[[joint]]\npolarity = 2\n[[joint]]\npolarity = 0\n", "a polarity or an encoder must be +1 or -1"),
    ("[[joint]]\nencoder = 0\n[[joint]]\nnode = 2\n", "a polarity or an encoder must be +1 or -1"),
    ("[[joint]]\npolarty = -1\n[[joint]]\nnode = 2\n", "[[joint]] 1: unknown key 'polarty' (node, polarity, encoder)"),
    ('[[joint]]\nnode = "one"\n[[joint]]\nnode = 2\n', "[[joint]] 1: node = 'one' is not a whole number"),
    ("[[joint]]\nnode = 1.5\n[[joint]]\nnode = 2\n", "[[joint]] 1: node = 1.5 is not a whole number"),
    ('bitrate = "fast"\n', "bitrate = 'fast': bits per second, a positive number"),
])
def test_a_mappings_joints_and_bitrate_are_checked_alike_in_either_profile(tmp_path, profile, tables, message):
    """cia402.toml says its [[joint]] tables are aic.toml's: the same checks, one sentence each
    (a node above 127 ran, two drives on one node failed inside canopen, a string node was an
    internal error)."""
    import shutil
    source = Path(hil.__file__).parent
    for name in ("cia402.eds", "aic.dbc"):
        shutil.copy(source / name, tmp_path / name)
    base = "\n".join(x for x in (source / f"{profile}.toml").read_text().splitlines()
                     if not (tables.startswith("bitrate") and x.startswith("bitrate")))
    (tmp_path / "m.toml").write_text(f"{tables}{base}\n" if tables.startswith("bitrate") else f"{base}\n{tables}")
    load = hil.drive402.Cia402Profile.load if profile == "cia402" else Protocol
    with pytest.raises(hil.protocol.ProtocolError) as e:
        load(tmp_path / "m.toml", 2)
    assert message in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_an_rpdo1_with_more_than_the_controlword_and_the_target_is_refused(tmp_path):
    """RPDO1 as many vendors ship it, with modes of operation (0x6060) third: the gateway fills
    the controlword and the target each cycle, so the third object would go out as 0 and undo
    the mode written by SDO. Refused in one sentence, before any drive is touched."""
    source = (Path(hil.__file__).parent / "cia402.eds").read_text()
    three = source.replace("[1600]\nParameterName=RPDO1 mapping parameter\nObjectType=0x9\nSubNumber=3",
                           "[1600]\nParameterName=RPDO1 mapping parameter\nObjectType=0x9\nSubNumber=4")
    three = three.replace("[1600sub0]\nParameterName=Number of mapped objects\nObjectType=0x7\nDataType=0x0005\n"
                          "AccessType=rw\nDefaultValue=2", "[1600sub0]\nParameterName=Number of mapped objects\n"
                          "ObjectType=0x7\nDataType=0x0005\nAccessType=rw\nDefaultValue=3")
    three = three.replace("[1600sub2]", "[1600sub3]\nParameterName=Modes of operation\nObjectType=0x7\n"
                          "DataType=0x0007\nAccessType=rw\nDefaultValue=0x60600008\nPDOMapping=0\n\n[1600sub2]")
    assert three.count("DefaultValue=0x60600008") == 1
    (tmp_path / "cia402.eds").write_text(three)
    (tmp_path / "m.toml").write_text(Path(CIA402).read_text())
    with pytest.raises(hil.protocol.ProtocolError) as e:
        hil.drive402.Cia402Profile.load(tmp_path / "m.toml", 2)
    assert "RPDO1 to ['0x6040', '0x2010', '0x6060']" in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_the_models_table_agrees_with_canopens():
    """The reference itself, against a second reading of CiA 402: every commanded transition in
    canopen's State402.TRANSITIONTABLE (the automatic ones, 0, 1 and 14, aside) is the model's."""
    from canopen.profiles.p402 import State402
    automatic = {("START", "NOT READY TO SWITCH ON"), ("NOT READY TO SWITCH ON", "SWITCH ON DISABLED"),
                 ("FAULT REACTION ACTIVE", "FAULT")}
    checked = 0
    for (start, end), cw in State402.TRANSITIONTABLE.items():
        if (start, end) in automatic:
            continue
        assert TRANSITIONS[(command(cw, 0), start)][1] == end, (start, end, hex(cw))
        checked += 1
    assert checked == 13


def test_a_drive_that_does_not_boot_is_named(monkeypatch):
    """No boot-up message after the NMT reset (nothing on the bus): one sentence, what to check."""
    monkeypatch.setattr(hil.drive402, "BOOT_WAIT", 0.2)
    gw = Gateway("plant", URDF, interface="virtual", channel="no-drive", mapping=CIA402, deadline=10.0)
    try:
        with pytest.raises(hil.HilFault, match=r"^plant: drive 1 \(joint 1\) sent no boot-up message within 0.2 s "
                                               r"of an NMT reset communication: is it powered, on this bus, with "
                                               r"this node id and bitrate\?$"):
            gw.initialize(0.0, H)
    finally:
        gw.safe_timeout = 0.0
        gw.terminate()


def test_a_stalled_gateway_is_caught_by_the_drives_heartbeat_consumer(bench):
    """0x1016 is what protects the robot from its master: the gateway stalled for 0.5 s (no
    heartbeat of its own past the drives' 300 ms), the drives fault (EMCY 0x8130, CiA 301's
    heartbeat error), and the gateway's next sample says so."""
    gw, drives, now = bench
    gw.initialize(0.0, H)
    cycle(gw, now)
    now[0] += 0.5  # the host stall
    with pytest.raises(hil.HilFault, match=r"drive 1 \(joint 1\) reports a fault: EMCY 0x8130 \(life guard or "
                                           r"heartbeat error\), error register 0x11 \(generic, communication\)$"):
        cycle(gw, now)
    assert all(d.state == "FAULT" for d in drives)
