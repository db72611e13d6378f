"""The second card profile: CiA 402 drives, read with canopen from an EDS (hil/cia402.eds).

Gateway side: each joint's drive is a canopen BaseNode402 whose PDOs come from the EDS. Before
the first sample, per drive (what any vendor's CiA 402 drive needs, in CiA 301's order): an NMT
reset communication and the drive's boot-up message (its communication objects at their
power-on values, PRE-OPERATIONAL), its device type (profile 402) and vendor (the EDS's,
0x1018) checked, RPDO1 and TPDO1
mapped and their transmission types written by SDO (CiA 301's procedure: the PDO made not
valid, its mapping emptied, written, counted, made valid again), its heartbeat producer time
(0x1017) and its consumer time for the gateway's heartbeat (0x1016) written, the mode of
operation (0x6060) written and confirmed in 0x6061 and the target written 0; then an NMT start
of every drive (CiA 301: no PDO before, and the safe state is a PDO); then each one's CiA 402
state machine walked to OPERATION ENABLED (canopen's transitions, over SDO; a fault reset first
if it is in FAULT). Then per cycle the gateway sends its heartbeat when
due and SYNC, every drive answers with TPDO1 (statusword, position actual in encoder counts),
and after the controller the gateway sends RPDO1 (controlword, target voltage in mV): two
frames per joint and one SYNC per cycle. Every cycle the statusword is compared with what was
commanded (a drive out of OPERATION ENABLED that was told to stay there is a fault) and every
drive's heartbeat is watched (lost, a boot-up, or a state other than OPERATIONAL is a fault),
on the loop's clock: samples x period, which is the wall clock in a paced run.
Disable and brake are the controlword's: "disable voltage" (0x00) switches the power stage off,
bit 15 (manufacturer-specific) applies the holding brake, which the drive also applies whenever
it is not OPERATION ENABLED. Statusword bit 14 says the brake is on, bit 15 that the index mark
passed.

Emulator side: canopen has no drive logic (LocalNode is only an object dictionary with SDO and
PDO), so the CiA 402 state machine is written here: controlword in, statusword out, on SDO
writes and RPDOs; at each SYNC the plant advances one period (synchronous mode), TPDO1 goes
out (in OPERATIONAL) and the heartbeat when due, on the plant's clock; an NMT reset gets the
boot-up message. No RPDO for 3 SYNC periods is a fault (FAULT state, power off, brake on),
cleared, as any fault, by a fault reset; so is the gateway's heartbeat lost for the consumer
time (0x1016, EMCY 0x8130): on the plant's clock in lockstep, else on the wall clock, so that
the drives of a killed gateway (no SYNC any more) fault too.
"""
from __future__ import annotations

import logging
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from canopen.nmt import NMT_STATES
from canopen.profiles.p402 import State402

from .emulator import CardEmulator
from .gateway import Gateway, HilFault, Reading
from .protocol import Joint, ProtocolError, bitrate, frame_bits, joint_table, open_bus

BRAKE_BIT, INDEX_BIT, BRAKE_ON_BIT = 1 << 15, 1 << 15, 1 << 14
FAULT_BIT = 1 << 3  # statusword: set in FAULT REACTION ACTIVE and FAULT, whatever the other bits say
LOCKSTEP_WAIT = 60.0  # s: in lockstep only a hang ends a wait
BOOT_WAIT = 5.0       # s a drive has to send its boot-up message after a reset communication
MODE_WAIT = 0.5       # s a drive has to show the mode of operation written (canopen's own)
ENABLE_TIME = 0.5     # s of the loop's clock a drive has to reach OPERATION ENABLED when enabled
CONSUMER_FACTOR = 3   # a heartbeat is lost after this many producer times
RESET_COMMUNICATION, OPERATIONAL = 0x82, 0x05
#: CiA 301's communication error codes, which canopen only calls "Monitoring"
COMMUNICATION_ERRORS = {0x8110: "CAN overrun, frames lost", 0x8120: "CAN in error passive",
                        0x8130: "life guard or heartbeat error", 0x8140: "recovered from bus-off",
                        0x8150: "CAN-ID collision", 0x8210: "PDO not processed, length error",
                        0x8220: "PDO length exceeded"}
#: CiA 301's error register (0x1001), bit by bit
ERROR_REGISTER = ("generic", "current", "voltage", "temperature", "communication", "device profile", None,
                  "manufacturer-specific")
STATUS = {state: value for state, (mask, value) in State402.SW_MASK.items()}


@dataclass
class Cia402Profile:
    path: Path
    eds: Path
    bitrate: float
    joints: list[Joint]
    mode: int = -1            # 0x6060: the vendor's voltage mode (the EDS's 0x2010 target)
    heartbeat: int = 100      # ms: the drives' and the gateway's heartbeat producer time
    master: int = 127         # the gateway's node id in its heartbeat (0x700 + master)
    voltage_limit: float = 32.767  # INTEGER16 in mV

    @classmethod
    def load(cls, mapping, n: int) -> "Cia402Profile":
        path = Path(mapping)
        try:
            data = tomllib.loads(path.read_text())
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ProtocolError(f"{path}: {e}") from None
        eds = path.parent / data.get("eds", "cia402.eds")
        if not eds.is_file():
            raise ProtocolError(f"{path}: EDS file not found: {eds}")
        joints = joint_table(path, data, n)
        mode, heartbeat, master = data.get("mode", -1), data.get("heartbeat", 100), data.get("master", 127)
        if mode != -1:  # a torque target (10, cyclic synchronous torque) needs the motor's rated torque
            raise ProtocolError(f"{path}: mode = {mode!r}: only -1, the drive's voltage mode (its target "
                                "voltage in mV, 0x2010 in the EDS), is supported")
        if not isinstance(heartbeat, int) or not 1 <= heartbeat <= 65535 // CONSUMER_FACTOR:
            raise ProtocolError(f"{path}: heartbeat = {heartbeat!r}: a producer time in ms, 1 to "
                                f"{65535 // CONSUMER_FACTOR}")
        if not isinstance(master, int) or not 1 <= master <= 127 or master in {j.node for j in joints}:
            raise ProtocolError(f"{path}: master = {master!r}: the gateway's node id, 1 to 127 and no drive's")
        _check_pdos(path, eds)
        return cls(path, eds, bitrate(path, data), joints, mode, heartbeat, master)


def _check_pdos(path: Path, eds: Path) -> None:
    """The PDOs the gateway writes to the drives are the EDS's; it reads and writes them by
    place: TPDO1 statusword, position actual (and what else it maps); RPDO1 controlword, the
    target."""
    import canopen
    try:
        od = canopen.import_od(str(eds))
        mapped = {index: [od[index][k].default >> 16 for k in range(1, od[index][0].default + 1)]
                  for index in (0x1600, 0x1A00)}
    except Exception as e:  # canopen's parser raises what it meets
        raise ProtocolError(f"{path}: {eds} does not read as an EDS with RPDO1 and TPDO1: {e}") from None
    # RPDO1 exactly two: the gateway fills those each cycle, a third object would go out as 0
    if mapped[0x1A00][:2] != [0x6041, 0x6064] or len(mapped[0x1600]) != 2 or mapped[0x1600][0] != 0x6040:
        raise ProtocolError(f"{path}: {eds.name} maps TPDO1 to {[hex(i) for i in mapped[0x1A00]]} and RPDO1 to "
                            f"{[hex(i) for i in mapped[0x1600]]}: the gateway needs TPDO1 = statusword (0x6041), "
                            "position actual (0x6064) and RPDO1 = controlword (0x6040), the target, nothing else")


def reading(status: int, count: int) -> Reading:
    """A drive's TPDO1 (statusword, position actual) as the gateway reads it."""
    return Reading(count, bool(status & INDEX_BIT), _state(status) == "OPERATION ENABLED",
                   bool(status & BRAKE_ON_BIT), bool(status & FAULT_BIT))


def target_mv(volts: float) -> int:
    """RPDO1's target: mV in an INTEGER16."""
    return max(-32768, min(32767, round(1000 * volts)))


def _consumer(raw: int) -> tuple[int, int] | None:
    """0x1016:1: (the node watched, ms), or None: 0 ms is "not used" (CiA 301)."""
    return (raw >> 16 & 0x7F, raw & 0xFFFF) if raw & 0xFFFF else None


def _state(statusword: int) -> str:
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return "NOT READY TO SWITCH ON"


class _Network:
    """A canopen Network whose frames, sent (Tx, stamped by `clock`) and received (Rx), reach the
    trace listeners too; then `counted(msg)` (a received frame: after it was acted on)."""

    def __new__(cls, bus, listeners, clock=time.time, counted=None, channel=None, errors=None):
        import can
        import canopen

        class Traced(canopen.Network):
            def send_message(self, can_id, data, remote=False):
                msg = can.Message(arbitration_id=can_id, data=bytes(data), is_extended_id=can_id > 0x7FF,
                                  is_remote_frame=remote, timestamp=clock(), is_rx=False, channel=channel)
                with self.send_lock:
                    bus.send(msg)
                self.check()
                for listener in listeners:
                    listener(msg)
                if counted is not None:
                    counted(msg)

        class Forward(can.Listener):  # to the trace, but a Notifier's stop must not close it
            def on_message_received(self, msg):
                for listener in listeners:
                    listener(msg)
                if msg.is_error_frame and errors is not None:  # canopen ignores them
                    errors(msg)
                if counted is not None:
                    counted(msg)

            def stop(self):
                pass
        network = Traced(bus)
        network.listeners.append(Forward())
        network.connect()
        return network


class Cia402Gateway(Gateway, profile="cia402"):
    """Gateway with the CiA 402 profile (chosen by a mapping with profile = "cia402")."""

    DEVICE, REPLY, AFTER = "drive", "TPDO", "the SYNC"
    clock = None  # the loop's clock, if a test drives it (else samples x period, see _now)

    @staticmethod
    def load_protocol(mapping, n):
        return Cia402Profile.load(mapping, n)

    def emulator(self, plant, period: float, bus_config: dict, free_run: bool = False, **options):
        if free_run:
            raise HilFault(f"{self.name}: the emulated CiA 402 drives run on SYNC only")
        return self._attach(Drive402Emulator(plant, self.protocol, period, bus_config, **options), bus_config)

    def cycle_bits(self) -> float:
        """One SYNC, a TPDO1 (6 bytes) and an RPDO1 (4 bytes) per drive."""
        return frame_bits(0) + self.n * (frame_bits(6) + frame_bits(4))

    def _now(self) -> float:
        """The loop's clock, on which heartbeats are judged: the sample's time (in a paced run
        the wall clock's; in lockstep the emulated drives' own), or the test's."""
        return self.clock() if self.clock is not None else self.time

    def _clock(self) -> float:
        self.stamped = time.time()  # the last frame sent: the SYNC's, read after it went
        return self.stamped

    def _count(self, msg) -> None:  # in the caller's or canopen's notifier thread
        with self._arrived:
            if msg.is_rx:
                self.frames_received += 1
            else:
                self.frames_sent += 1
            self._arrived.notify_all()

    def _wait(self, seconds: float) -> float:
        return LOCKSTEP_WAIT if self.lockstep is not None else seconds

    def _open(self) -> None:
        from canopen.profiles.p402 import BaseNode402
        p = self.protocol
        consumer = CONSUMER_FACTOR * p.heartbeat / 1000
        if consumer <= 2 * self.period:  # the gateway beats once per period at most
            raise HilFault(f"{self.name}: heartbeat = {p.heartbeat} ms in {p.path} is too short for the "
                           f"{self.period * 1e3:g} ms period: {CONSUMER_FACTOR} of them must exceed two periods")
        self.bus = self._open_bus()
        self.drives, self._tpdo, self._nmt, self._booted, self._reset = [], {}, {}, {}, set()
        self._arrived = threading.Condition()
        self._pending, self._safing, self._beaten = None, False, None
        self.network = _Network(self.bus, self.listeners, self._clock, self._count, self.bus_config.get("channel"),
                                self._on_error_frame)
        for joint in p.joints:
            node = BaseNode402(joint.node, str(p.eds))
            if self.lockstep is not None:  # canopen's own waits must not be deadlines here
                node.sdo.RESPONSE_TIMEOUT = node.TIMEOUT_SWITCH_STATE_FINAL = LOCKSTEP_WAIT
                node.TIMEOUT_SWITCH_STATE_SINGLE = node.TIMEOUT_RESET_FAULT = LOCKSTEP_WAIT
            self.network.add_node(node)
            node.tpdo.read(from_od=True)  # what the EDS says the PDOs are: written to the drive below
            node.rpdo.read(from_od=True)
            node.tpdo[1].add_callback(self._on_tpdo)
            node.nmt.add_heartbeat_callback(lambda state, node=node.id: self._on_heartbeat(node, state))
            self._booted[node.id] = threading.Event()
            self.drives.append(node)
        self._cob = {node.tpdo[1].cob_id: node.id for node in self.drives}
        self._reported = ["OPERATION ENABLED"] * self.n  # as the walk below leaves them
        self._held, self._commanded, self._asked = [False] * self.n, [False] * self.n, [None] * self.n
        for j, node in enumerate(self.drives):
            self._boot(node, j)
            self._configure(node, j)
        # started before any is enabled: CiA 301 lets only OPERATIONAL drives take PDOs, and the
        # safe state after a failed enable below is a PDO
        for node in self.drives:
            self._transmit(lambda node=node: setattr(node.nmt, "state", "OPERATIONAL"), f"NMT start to drive {node.id}")
            self._nmt[node.id] = (OPERATIONAL, self._now())
        for j, node in enumerate(self.drives):
            self._enable(node, j)

    def _drive(self, j: int) -> str:
        return f"{self.name}: drive {self.drives[j].id} (joint {j + 1})"

    def _sdo(self, act, j: int, what: str):
        """An SDO exchange with drive j; a refusal or silence in one sentence."""
        import canopen
        try:
            return act()
        except canopen.SdoAbortedError as e:
            raise HilFault(f"{self._drive(j)} refuses {what}: SDO abort 0x{e.code:08X} "
                           f"({e.CODES.get(e.code, 'no text')}){self._said(j)}") from None
        except canopen.SdoCommunicationError as e:
            raise HilFault(f"{self._drive(j)} does not answer {what}: {e}{self._said(j)}") from None

    def _boot(self, node, j: int) -> None:
        """CiA 301: NMT reset communication, then the drive's boot-up message; a CiA 402 device
        of the EDS's vendor (CiA 302's check of 0x1000 and 0x1018: a manufacturer-specific mode
        and object, -1 and 0x2010, mean what the EDS says only on its vendor's drives)."""
        self._booted[node.id].clear()
        self._transmit(lambda: node.nmt.send_command(RESET_COMMUNICATION), f"NMT reset to drive {node.id}")
        if not self._booted[node.id].wait(self._wait(BOOT_WAIT)):
            raise HilFault(f"{self._drive(j)} sent no boot-up message within {BOOT_WAIT:g} s of an NMT reset "
                           "communication: is it powered, on this bus, with this node id and bitrate?")
        device = self._sdo(lambda: node.sdo[0x1000].raw, j, "a read of its device type (0x1000)")
        if device & 0xFFFF != 402:
            raise HilFault(f"{self._drive(j)} is no CiA 402 drive: its device type (0x1000) is 0x{device:08X}, "
                           f"profile {device & 0xFFFF}{self._said(j)}")
        vendor = self._sdo(lambda: node.sdo[0x1018][1].raw, j, "a read of its vendor ID (0x1018:01)")
        expected = node.object_dictionary.device_information.vendor_number or 0
        if vendor != expected:
            raise HilFault(f"{self._drive(j)} is vendor 0x{vendor:08X}'s, not the drive {self.protocol.eds.name} "
                           f"describes (vendor 0x{expected:08X}): give the mapping this drive's EDS"
                           f"{self._said(j)}")

    def _configure(self, node, j: int) -> None:
        """In PRE-OPERATIONAL: the PDOs of the EDS (canopen's save is CiA 301's procedure), the
        heartbeats, the mode of operation (confirmed) and a target of 0, which the enable applies."""
        p = self.protocol
        self._sdo(node.rpdo[1].save, j, "RPDO1's configuration (0x1400, 0x1600)")
        self._sdo(node.tpdo[1].save, j, "TPDO1's configuration (0x1800, 0x1A00)")
        self._sdo(lambda: setattr(node.sdo[0x1017], "raw", p.heartbeat), j, "its heartbeat producer time (0x1017)")
        self._sdo(lambda: setattr(node.sdo[0x1016][1], "raw", p.master << 16 | CONSUMER_FACTOR * p.heartbeat), j,
                  "a heartbeat consumer time (0x1016)")
        self._sdo(lambda: setattr(node.sdo[0x6060], "raw", p.mode), j, f"mode of operation {p.mode} (0x6060)")
        mapped = node.rpdo[1][1]  # the target: the manufacturer's object, which a reset leaves as it was
        target = node.sdo[mapped.index][mapped.subindex] if mapped.subindex else node.sdo[mapped.index]
        self._sdo(lambda: setattr(target, "raw", 0), j, f"a target of 0 (0x{mapped.index:04X})")
        end = time.monotonic() + self._wait(MODE_WAIT)
        while (shown := self._sdo(lambda: node.sdo[0x6061].raw, j, "a read of 0x6061")) != p.mode:
            if time.monotonic() > end:
                raise HilFault(f"{self._drive(j)} does not confirm mode of operation {p.mode}: its modes of "
                               f"operation display (0x6061) says {shown}")

    def _enable(self, node, j: int) -> None:
        quiet = logging.getLogger("canopen.profiles.p402")
        level = quiet.level
        quiet.setLevel(logging.ERROR)  # "not a configured TPDO, fallback to SDO": as meant here
        try:  # the state machine, as canopen walks it
            node.state = "OPERATION ENABLED"
        except RuntimeError:  # canopen's time limits ran out
            raise HilFault(f"{self._drive(j)} does not reach OPERATION ENABLED within canopen's "
                           f"{node.TIMEOUT_SWITCH_STATE_FINAL:g} s ({node.TIMEOUT_SWITCH_STATE_SINGLE:g} s a "
                           f"transition): it stays in {self._state_now(node)}{self._said(j)}") from None
        except Exception as e:  # its SDO errors
            raise HilFault(f"{self._drive(j)} does not reach OPERATION ENABLED: {e}{self._said(j)}") from None
        finally:
            quiet.setLevel(level)

    @staticmethod
    def _state_now(node) -> str:
        try:
            return node.state  # its statusword, read by SDO
        except Exception as e:  # no answer either
            return f"a state it does not say ({e})"

    def _close(self) -> None:
        import can
        import canopen
        if self.safe:  # made safe: the drives stop watching for the heartbeat that ends now (CiA
            for node in self.drives:  # 301: consumer time 0, not used), or a clean end faults them
                try:
                    node.sdo[0x1016][1].raw = 0
                except (canopen.SdoError, can.CanError):
                    pass  # that drive's consumer faults it instead, which is safe too
        self.network.disconnect()

    def _on_tpdo(self, pdo_map) -> None:  # in canopen's notifier thread
        with self._arrived:  # by place, as the EDS maps them: statusword, position actual
            self._tpdo[self._cob[pdo_map.cob_id]] = (int(pdo_map[0].raw), int(pdo_map[1].raw), pdo_map.timestamp)

    def _on_heartbeat(self, node: int, state: int) -> None:  # in canopen's notifier thread
        if state == 0 and self._nmt.get(node, (None,))[0] is not None:  # started, then reset: kept,
            self._reset.add(node)  # since its next heartbeat (PRE-OPERATIONAL) would hide why
        self._nmt[node] = (state, self._now())
        if state == 0:
            self._booted[node].set()

    def _on_error_frame(self, msg) -> None:  # in canopen's notifier thread: raised in the loop
        e = self._count_error(msg)
        if e.state == 3 and self._pending is None:
            self._pending = f"{self.name}: the CAN controller is bus-off ({e.what})"

    def _beat(self) -> None:
        """The gateway's own heartbeat (the drives consume it, 0x1016), when due."""
        now = self._now()
        if self._beaten is None or now - self._beaten >= self.protocol.heartbeat / 1000:
            self._beaten = now
            self._transmit(lambda: self.network.send_message(0x700 + self.protocol.master, [OPERATIONAL]),
                           "the heartbeat")
            self._bits += frame_bits(1)

    def _read_cards(self, deadline: float) -> list[Reading]:
        want = [j.node for j in self.protocol.joints]
        with self._arrived:
            self._tpdo.clear()
        if not self._safing:
            self._beat()
        self._transmit(self.network.sync.transmit, "SYNC")
        self.requested[0] = self.stamped
        self._bits += frame_bits(0)
        got = self._wait_tpdos(want, deadline)
        if not self._safing:
            self._watch(lost=False)
        late = {n: got[n][2] - self.requested[0] for n in got if got[n][2] - self.requested[0] > self.allowed}
        missing = [n for n in want if n not in got or n in late]
        if missing:
            raise HilFault(self._no_reply(missing, {n: k for k, n in enumerate(want)}, late, 0.0))
        if not self._safing:
            self._watch(lost=True)
        self._bits += len(want) * frame_bits(6)
        c0 = time.perf_counter()
        readings = []
        for j, n in enumerate(want):
            status, count, _ = got[n]
            self._reported[j] = _state(status)
            readings.append(reading(status, count))
        self._codec += time.perf_counter() - c0
        if not self._safing:
            for j, r in enumerate(readings):
                if not r.fault:  # a fault says its EMCY in _sense
                    self._compare(j, self._reported[j])
        return readings

    def _watch(self, lost: bool) -> None:
        """What every drive's heartbeat says: a bus-off first; a boot-up (it was reset) or a
        state other than OPERATIONAL; with `lost`, none for CONSUMER_FACTOR producer times."""
        if self._pending:
            raise HilFault(self._pending)
        hb, now = self.protocol.heartbeat, self._now()
        for j, node in enumerate(self.drives):
            state, seen = self._nmt[node.id]
            if state == 0 or node.id in self._reset:
                raise HilFault(f"{self._drive(j)} was reset (a boot-up message): it is in PRE-OPERATIONAL "
                               "with its power-on configuration")
            if state != OPERATIONAL:
                raise HilFault(f"{self._drive(j)} left OPERATIONAL: its heartbeat says "
                               f"{NMT_STATES.get(state, hex(state))}")
            if lost and now - seen > CONSUMER_FACTOR * hb / 1000:
                raise HilFault(f"{self.name}: no heartbeat from drive {node.id} (joint {j + 1}) for "
                               f"{(now - seen) * 1e3:.0f} ms (its producer time {hb} ms, lost after "
                               f"{CONSUMER_FACTOR * hb} ms): the drive or its link is gone")

    def _compare(self, j: int, state: str) -> None:
        """The drive's state against the one commanded: out of OPERATION ENABLED while told to
        stay, or not there ENABLE_TIME after the enable, is a fault."""
        if self._held[j] and state != "OPERATION ENABLED":
            raise HilFault(f"{self._drive(j)} left OPERATION ENABLED unbidden: it reports {state}"
                           f"{self._said(j)}")
        asked = self._asked[j]
        late = asked is not None and self._now() - asked > ENABLE_TIME
        if self._commanded[j] and state != "OPERATION ENABLED" and late:
            raise HilFault(f"{self._drive(j)} does not reach OPERATION ENABLED within {ENABLE_TIME:g} s of "
                           f"its enable: it reports {state}{self._said(j)}")

    def _emcy(self, j: int) -> str | None:
        """The drive's last EMCY (CiA 301: error code, error register), as canopen decoded it."""
        log = self.drives[j].emcy.log
        if not log:
            return None
        e = log[-1]
        bits = [word for bit, word in enumerate(ERROR_REGISTER) if e.register >> bit & 1 and word]
        what = COMMUNICATION_ERRORS.get(e.code) or e.get_desc() or "manufacturer-specific"
        return f"0x{e.code:04X} ({what}), error register 0x{e.register:02X}" + \
            (f" ({', '.join(bits)})" if bits else "")

    def _fault_detail(self, j: int) -> str:
        emcy = self._emcy(j)
        return f": EMCY {emcy}" if emcy else ""

    def _said(self, j: int) -> str:
        """A refusal's end: what the drive said last in an EMCY, if it did."""
        emcy = self._emcy(j)
        return f"; its last EMCY: {emcy}" if emcy else ""

    def _wait_tpdos(self, want, deadline: float) -> dict:
        """The TPDOs of this SYNC: until the deadline on the host's clock, or in lockstep until
        the emulator has answered and every frame it sent has been received."""
        if self.lockstep is not None:
            answered = self._settle()
            with self._arrived:
                self._arrived.wait_for(lambda: self.frames_received >= answered, LOCKSTEP_WAIT)
                return dict(self._tpdo)
        with self._arrived:
            self._arrived.wait_for(lambda: all(n in self._tpdo for n in want),
                                   max(0.0, deadline - time.perf_counter()))
            return dict(self._tpdo)

    def _write_cards(self, volts, switches) -> None:
        self._safing = False
        for j, (node, joint, v, (enable, brake)) in enumerate(zip(self.drives, self.protocol.joints, volts, switches)):
            state = self._reported[j]
            if enable and state != "OPERATION ENABLED" and self._asked[j] is None:
                self._asked[j] = self._now()  # from when it has ENABLE_TIME to get there
            elif state == "OPERATION ENABLED" or not enable:
                self._asked[j] = None
            self._commanded[j] = enable
            if not enable:
                cw = State402.CW_DISABLE_VOLTAGE
            elif state == "SWITCH ON DISABLED":
                cw = State402.CW_SHUTDOWN  # transition 2; then 3+4 with "enable operation"
            else:
                cw = State402.CW_OPERATION_ENABLED  # 3+4, 4, 16, or staying
            self._held[j] = enable and state == "OPERATION ENABLED"
            self._rpdo(node, cw | (BRAKE_BIT if brake else 0), joint.polarity * v)

    def _rpdo(self, node, controlword: int, volts: float) -> None:
        c0 = time.perf_counter()
        pdo = node.rpdo[1]
        pdo[0].raw = controlword  # by place, as the EDS maps them: controlword, target
        pdo[1].raw = target_mv(volts)
        self._codec += time.perf_counter() - c0
        self._transmit(pdo.transmit, f"RPDO1 to drive {node.id}")
        self._bits += frame_bits(4)

    def _transmit(self, send, what: str) -> None:
        import can
        try:
            send()
        except can.CanError as e:
            raise HilFault(f"{self.name}: bus error sending {what}: {e}") from None

    def _safe_round(self) -> None:
        self._safing = True  # nothing but the drives' state counts now
        self._held = [False] * self.n
        for node in self.drives:
            self._rpdo(node, State402.CW_DISABLE_VOLTAGE | BRAKE_BIT, 0.0)


class Drive402Emulator(CardEmulator):
    """Emulated CiA 402 drives, one canopen LocalNode per joint, on one bus."""

    def __init__(self, plant, profile: Cia402Profile, period: float, bus_config=None, faults=None,
                 start_time: float = 0.0, watchdog: int = 3, clock=time.perf_counter):
        super().__init__(plant, profile, period, bus_config, faults=faults, start_time=start_time,
                         watchdog=watchdog, clock=clock)
        for card in self.cards.values():
            card.enable, card.brake, card.state = False, True, "SWITCH ON DISABLED"
            card.controlword, card.beaten, card.master_seen, card.consumer = 0, None, None, None
        self._lock = threading.Lock()  # canopen's notifier thread and the consumer's watch
        self._consumed = set()  # the heartbeat COB-IDs listened to
        self._watch = None

    def start(self) -> "Drive402Emulator":
        import canopen
        self.plant.initialize(self.t, self.period)
        self.bus = open_bus(self.bus_options())
        self.network = _Network(self.bus, [], lambda: self._stamp_now() + (self._latency() if self.lockstep else 0.0),
                                self._counted, self.bus_config.get("channel"))
        self.nodes = {}
        for node_id, card in self.cards.items():
            node = canopen.LocalNode(node_id, str(self.protocol.eds))
            self.network.add_node(node)
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            node.rpdo[1].add_callback(lambda m, card=card: self._on_rpdo(card, m))
            # the heartbeat goes out on the plant's clock at SYNC, not on LocalNode's wall-clock timer
            node._write_callbacks.remove(node.nmt.on_write)
            node.add_write_callback(lambda index, subindex, od, data, card=card: self._on_write(card, index, od, data))
            self.nodes[node_id] = node
            card.consumer = _consumer(node.sdo[0x1016][1].raw)  # the EDS's, until the gateway writes it
            self._publish(card)
        self.network.subscribe(0x80, self._on_sync)
        self.network.subscribe(0x000, self._on_nmt)
        if not self.lockstep:  # a gateway killed sends nothing: the consumer needs a clock of its own
            self._watch = threading.Thread(target=self._watch_heartbeats, name="drive-consumer", daemon=True)
            self._watch.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._watch is not None:
            self._watch.join(timeout=5)
        self.network.disconnect()
        self.bus.shutdown()
        self.plant.terminate()

    def _counted(self, msg) -> None:
        if msg.is_rx:
            self._done()
        else:
            self.sent += 1

    def _on_nmt(self, can_id, data, timestamp):
        """CiA 301: a reset (node or communication) puts 0x1000-0x1FFF back to the EDS's values
        and sends the boot-up message; then PRE-OPERATIONAL."""
        if data[0] not in (0x81, 0x82):
            return
        for node in self.nodes.values():
            if data[1] in (0, node.id):
                for index in [i for i in node.data_store if 0x1000 <= i <= 0x1FFF]:
                    del node.data_store[index]
                self.cards[node.id].beaten = self.cards[node.id].master_seen = None
                self.cards[node.id].consumer = _consumer(node.sdo[0x1016][1].raw)  # the EDS's again
                node.nmt.send_command(0x82)  # the boot-up message
                node.nmt.send_command(0x80)

    def _on_write(self, card, index, od, data):  # an SDO download (before the run)
        if index == 0x1016:
            card.consumer = _consumer(od.decode_raw(data))  # before canopen stores it
            cob = 0x700 + card.consumer[0] if card.consumer else None
            if cob is not None and cob not in self._consumed:
                self._consumed.add(cob)
                self.network.subscribe(cob, self._on_master_beat)
        elif index == 0x6040:
            self._guarded(self._controlword, card, int.from_bytes(data[:2], "little"))
        elif index == 0x6060:  # the only mode: the voltage one (-1)
            import canopen
            if od.decode_raw(data) != -1:
                raise canopen.SdoAbortedError(0x06090030)
            self.nodes[card.node].data_store.setdefault(0x6061, {})[0] = bytes(data)

    def _on_rpdo(self, card, pdo_map):
        self._guarded(self._rpdo, card, pdo_map)

    def _rpdo(self, card, pdo_map):
        self._controlword(card, int(pdo_map["Controlword"].raw))
        if not card.watchdog:
            card.voltage = self.protocol.joints[card.joint].polarity * pdo_map["Target voltage"].raw / 1000.0
            card.since_voltage = 0

    def _guarded(self, act, *args):
        """In canopen's notifier thread: a failure is the emulator's, reported as such; a drive
        off the bus hears nothing."""
        if self._off_bus():
            return
        try:
            with self._lock:
                act(*args)
        except Exception as e:
            self._fail(e)

    # -- CiA 301's heartbeat consumer: the plant's clock in lockstep, else the wall clock
    def _on_master_beat(self, can_id, data, timestamp):  # in canopen's notifier thread
        self._guarded(self._master_beat, can_id - 0x700, timestamp)

    def _master_beat(self, master: int, timestamp: float) -> None:
        now = self.t if self.lockstep else self._arrival(timestamp)
        self._consume(now)  # the consumer's time ran out before this beat, if it came late
        for card in self.cards.values():
            if (card.consumer or (None,))[0] == master:
                card.master_seen = now

    def _watch_heartbeats(self) -> None:
        while not self._stop.wait(self.period):
            self._guarded(self._consume, self.clock())

    def _consume(self, now: float) -> None:
        """Monitored from the first beat on (CiA 301); a beat lost is a fault (0x6007 = 1)."""
        for card in sorted(self.cards.values(), key=lambda c: c.joint):
            consumer = card.consumer
            if consumer and card.master_seen is not None and now - card.master_seen > consumer[1] / 1000:
                card.master_seen, card.watchdog = None, True
                card.enable, card.brake, card.state = False, True, "FAULT"
                self._publish(card)
                self.nodes[card.node].emcy.send(0x8130, 0x11)  # heartbeat error: generic, communication
                if self.on_trip is not None:
                    self.on_trip(f"drive {card.node} (joint {card.joint + 1}): no heartbeat from node {consumer[0]} "
                                 f"for {consumer[1]} ms (its consumer time): FAULT (EMCY 0x8130), power stage off, "
                                 "brake on")

    def _controlword(self, card, cw: int) -> None:
        """The CiA 402 transitions, by command coding (bits 7, 3-0) and state."""
        s, reset = card.state, cw & 0x80 and not card.controlword & 0x80  # fault reset: bit 7's edge
        card.controlword = cw
        if s == "FAULT":
            if reset:  # 15: any fault, the watchdog's too (its cause, no RPDO, is gone when one comes)
                s, card.watchdog, card.since_voltage, card.last_voltage = "SWITCH ON DISABLED", False, 0, None
        elif cw & 0x80:
            pass
        elif not cw & 0x02:  # disable voltage: 7, 9, 10, 12
            s = "SWITCH ON DISABLED"
        elif not cw & 0x04:  # quick stop: 11; 7, 10
            s = {"OPERATION ENABLED": "QUICK STOP ACTIVE", "READY TO SWITCH ON": "SWITCH ON DISABLED",
                 "SWITCHED ON": "SWITCH ON DISABLED"}.get(s, s)
        elif cw & 0x07 == 0x06:  # shutdown: 2, 6, 8
            s = "READY TO SWITCH ON" if s in ("SWITCH ON DISABLED", "SWITCHED ON", "OPERATION ENABLED") else s
        elif cw & 0x0F == 0x07:  # switch on: 3; disable operation: 5
            s = "SWITCHED ON" if s in ("READY TO SWITCH ON", "OPERATION ENABLED") else s
        elif cw & 0x0F == 0x0F:  # enable operation: 3+4, 4, 16
            s = "OPERATION ENABLED" if s in ("READY TO SWITCH ON", "SWITCHED ON", "QUICK STOP ACTIVE") else s
        card.state = s
        card.enable = s == "OPERATION ENABLED"
        card.brake = bool(cw & BRAKE_BIT) or not card.enable
        self._publish(card)

    def _publish(self, card, count=None, index=False):
        node = self.nodes[card.node]
        status = STATUS["FAULT" if card.watchdog else card.state]
        status |= BRAKE_ON_BIT if card.brake or card.watchdog else 0
        status |= INDEX_BIT if index else 0
        node.sdo[0x6041].raw = status
        if count is not None:
            node.sdo[0x6064].raw = count
        return status

    def _on_sync(self, can_id, data, timestamp):  # in canopen's notifier thread
        self._stamp = timestamp
        with self._lock:
            self._sync()

    def _sync(self):
        try:
            if self._sequence is not None:  # the first SYNC finds the plant where it starts
                self._advance()  # counts the periods without RPDO: the watchdog
            self._sequence = 0
            if self.lockstep:
                self._consume(self.t)
            for card in sorted(self.cards.values(), key=lambda c: c.joint):
                if card.watchdog:
                    card.enable, card.brake, card.state = False, True, "FAULT"
                self._heartbeat(card)
                if self.nodes[card.node].nmt.state != "OPERATIONAL":
                    continue  # CiA 301: no PDO before the NMT start
                reading = self._reading(card)
                if reading is None:
                    continue
                count, index = reading
                tpdo = self.nodes[card.node].tpdo[1]
                tpdo["Statusword"].raw = self._publish(card, count, index)
                tpdo["Position actual value"].raw = count
                tpdo.transmit()
        except Exception as e:  # the gateway or the test hears of it; the drives just stop
            self._fail(e)

    def _heartbeat(self, card) -> None:
        """The producer heartbeat (0x1017, ms) when due on the plant's clock."""
        node = self.nodes[card.node]
        producer = node.sdo[0x1017].raw / 1000
        if producer and (card.beaten is None or self.t - card.beaten >= producer - 1e-9) and not self._off_bus():
            card.beaten = self.t
            self.network.send_message(0x700 + card.node, [0x05 if node.nmt.state == "OPERATIONAL" else 0x7F])


__all__ = ["Cia402Gateway", "Cia402Profile", "Drive402Emulator", "reading", "target_mv"]
