"""The second card profile: CiA 402 drives, read with canopen from an EDS (hil/cia402.eds).

Gateway side: each joint's drive is a canopen BaseNode402 whose PDOs come from the EDS. Before
the first sample the CiA 402 state machine brings every drive to OPERATION ENABLED (canopen's
transitions, over SDO) and an NMT start puts it in OPERATIONAL (CiA 301: no PDO before); then
per cycle the gateway sends SYNC, every drive answers with TPDO1
(statusword, position actual in encoder counts), and after the controller the gateway sends
RPDO1 (controlword, target voltage in mV): two frames per joint and one SYNC per cycle.
Disable and brake are the controlword's: "disable voltage" (0x00) switches the power stage off,
bit 15 (manufacturer-specific) applies the holding brake, which the drive also applies whenever
it is not OPERATION ENABLED. Statusword bit 14 says the brake is on, bit 15 that the index mark
passed.

Emulator side: canopen has no drive logic (LocalNode is only an object dictionary with SDO and
PDO), so the CiA 402 state machine is written here: controlword in, statusword out, on SDO
writes and RPDOs; at each SYNC the plant advances one period (synchronous mode) and TPDO1 goes
out. No RPDO for 3 SYNC periods is a fault (FAULT state, power off, brake on).
"""
from __future__ import annotations

import logging
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from canopen.profiles.p402 import State402

from .emulator import CardEmulator
from .gateway import Gateway, HilFault, Reading
from .protocol import Joint, ProtocolError, frame_bits, open_bus

BRAKE_BIT, INDEX_BIT, BRAKE_ON_BIT = 1 << 15, 1 << 15, 1 << 14
LOCKSTEP_WAIT = 60.0  # s: in lockstep only a hang ends a wait
STATUS = {state: value for state, (mask, value) in State402.SW_MASK.items()}


@dataclass
class Cia402Profile:
    path: Path
    eds: Path
    bitrate: float
    joints: list[Joint]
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
        table = data.get("joint", [])
        if table and len(table) != n:
            raise ProtocolError(f"{path}: {len(table)} [[joint]] tables for {n} joints")
        joints = [Joint(int(t.get("node", k + 1)), int(t.get("polarity", 1))) for k, t in enumerate(table)] \
            or [Joint(k + 1, 1) for k in range(n)]
        return cls(path, eds, float(data.get("bitrate", 1_000_000)), joints)


def _state(statusword: int) -> str:
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return "NOT READY TO SWITCH ON"


class _Network:
    """A canopen Network whose frames, sent (Tx, stamped by `clock`) and received (Rx), reach the
    trace listeners too; then `counted(msg)` (a received frame: after it was acted on)."""

    def __new__(cls, bus, listeners, clock=time.time, counted=None, channel=None):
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
                if counted is not None:
                    counted(msg)

            def stop(self):
                pass
        network = Traced(bus)
        network.listeners.append(Forward())
        network.connect()
        return network


class Cia402Gateway(Gateway):
    """Gateway with the CiA 402 profile (chosen by a mapping with profile = "cia402")."""

    DEVICE, REPLY, AFTER = "drive", "TPDO", "the SYNC"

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

    def _open(self) -> None:
        from canopen.profiles.p402 import BaseNode402
        self.bus = self._open_bus()
        self.drives = []
        self._tpdo = {}
        self._arrived = threading.Condition()
        self.network = _Network(self.bus, self.listeners, self._clock, self._count, self.bus_config.get("channel"))
        for joint in self.protocol.joints:
            node = BaseNode402(joint.node, str(self.protocol.eds))
            if self.lockstep is not None:  # canopen's own waits must not be deadlines here
                node.sdo.RESPONSE_TIMEOUT = node.TIMEOUT_SWITCH_STATE_FINAL = LOCKSTEP_WAIT
                node.TIMEOUT_SWITCH_STATE_SINGLE = node.TIMEOUT_RESET_FAULT = LOCKSTEP_WAIT
            self.network.add_node(node)
            node.tpdo.read(from_od=True)
            node.rpdo.read(from_od=True)
            node.tpdo[1].add_callback(self._on_tpdo)
            self.drives.append(node)
        quiet = logging.getLogger("canopen.profiles.p402")
        level = quiet.level
        quiet.setLevel(logging.ERROR)  # "not a configured TPDO, fallback to SDO": as meant here
        try:
            for j, node in enumerate(self.drives):  # the state machine, as canopen walks it
                try:
                    node.state = "OPERATION ENABLED"
                except Exception as e:  # canopen raises RuntimeError or its SDO errors
                    raise HilFault(f"{self.name}: drive {node.id} (joint {j + 1}) does not reach "
                                   f"OPERATION ENABLED: {e}") from None
        finally:
            quiet.setLevel(level)
        for node in self.drives:  # CiA 301: PDOs flow only in OPERATIONAL
            self._transmit(lambda node=node: setattr(node.nmt, "state", "OPERATIONAL"), f"NMT start to drive {node.id}")

    def _close(self) -> None:
        self.network.disconnect()

    def _on_tpdo(self, pdo_map) -> None:  # in canopen's notifier thread
        with self._arrived:
            self._tpdo[pdo_map.cob_id - 0x180] = (int(pdo_map["Statusword"].raw),
                                                  int(pdo_map["Position actual value"].raw), pdo_map.timestamp)

    def _read_cards(self, deadline: float) -> list[Reading]:
        want = [j.node for j in self.protocol.joints]
        with self._arrived:
            self._tpdo.clear()
        self._transmit(self.network.sync.transmit, "SYNC")
        self.requested[0] = self.stamped
        self._bits += frame_bits(0)
        got = self._wait_tpdos(want, deadline)
        late = {n: got[n][2] - self.requested[0] for n in got if got[n][2] - self.requested[0] > self.allowed}
        missing = [n for n in want if n not in got or n in late]
        if missing:
            raise HilFault(self._no_reply(missing, {n: k for k, n in enumerate(want)}, late, 0.0))
        self._bits += len(want) * frame_bits(6)
        c0 = time.perf_counter()
        readings = []
        for n in want:
            status, count, _ = got[n]
            state = _state(status)
            readings.append(Reading(count, bool(status & INDEX_BIT), state == "OPERATION ENABLED",
                                    bool(status & BRAKE_ON_BIT), state in ("FAULT", "FAULT REACTION ACTIVE")))
        self._codec += time.perf_counter() - c0
        return readings

    def _fault_detail(self, j: int) -> str:
        """The drive's last EMCY (CiA 301: error code, error register), as canopen decoded it."""
        log = self.drives[j].emcy.log
        if not log:
            return ""
        e = log[-1]
        return f": EMCY 0x{e.code:04X} ({e.get_desc() or 'manufacturer-specific'}), error register 0x{e.register:02X}"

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
        for node, joint, v, (enable, brake) in zip(self.drives, self.protocol.joints, volts, switches):
            cw = State402.CW_OPERATION_ENABLED if enable else State402.CW_DISABLE_VOLTAGE
            self._rpdo(node, cw | (BRAKE_BIT if brake else 0), joint.polarity * v)

    def _rpdo(self, node, controlword: int, volts: float) -> None:
        c0 = time.perf_counter()
        pdo = node.rpdo[1]
        pdo["Controlword"].raw = controlword
        pdo["Target voltage"].raw = max(-32768, min(32767, round(1000 * volts)))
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
        for node in self.drives:
            self._rpdo(node, State402.CW_DISABLE_VOLTAGE | BRAKE_BIT, 0.0)


class Drive402Emulator(CardEmulator):
    """Emulated CiA 402 drives, one canopen LocalNode per joint, on one bus."""

    def __init__(self, plant, profile: Cia402Profile, period: float, bus_config=None, faults=None,
                 start_time: float = 0.0, watchdog: int = 3):
        super().__init__(plant, profile, period, bus_config, faults=faults, start_time=start_time,
                         watchdog=watchdog)
        for card in self.cards.values():
            card.enable, card.brake, card.state = False, True, "SWITCH ON DISABLED"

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
            node.add_write_callback(lambda index, subindex, od, data, card=card: self._on_write(card, index, data))
            self.nodes[node_id] = node
            self._publish(card)
        self.network.subscribe(0x80, self._on_sync)
        return self

    def stop(self) -> None:
        self.network.disconnect()
        self.bus.shutdown()
        self.plant.terminate()

    def _counted(self, msg) -> None:
        if msg.is_rx:
            self._done()
        else:
            self.sent += 1

    def _on_write(self, card, index, data):  # an SDO download (the state machine before the run)
        if index == 0x6040:
            self._guarded(self._controlword, card, int.from_bytes(data[:2], "little"))

    def _on_rpdo(self, card, pdo_map):
        if not card.watchdog:
            self._guarded(self._rpdo, card, pdo_map)

    def _rpdo(self, card, pdo_map):
        self._controlword(card, int(pdo_map["Controlword"].raw))
        card.voltage = self.protocol.joints[card.joint].polarity * pdo_map["Target voltage"].raw / 1000.0
        card.since_voltage = 0

    def _guarded(self, act, *args):
        """In canopen's notifier thread: a failure is the emulator's, reported as such; a drive
        off the bus hears nothing."""
        if self._off_bus():
            return
        try:
            act(*args)
        except Exception as e:
            self._fail(e)

    def _controlword(self, card, cw: int) -> None:
        """The CiA 402 transitions (the drive's side of canopen's State402 table)."""
        s = card.state
        if s == "FAULT":
            if cw & 0x80:
                s = "SWITCH ON DISABLED"
        elif cw & 0x82 == 0x00:
            s = "SWITCH ON DISABLED"
        elif cw & 0x86 == 0x02:
            s = "QUICK STOP ACTIVE" if s == "OPERATION ENABLED" else "SWITCH ON DISABLED"
        elif cw & 0x87 == 0x06:
            s = "READY TO SWITCH ON"
        elif cw & 0x8F == 0x07 and s in ("READY TO SWITCH ON", "OPERATION ENABLED"):
            s = "SWITCHED ON"
        elif cw & 0x8F == 0x0F and s in ("SWITCHED ON", "OPERATION ENABLED"):
            s = "OPERATION ENABLED"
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
        try:
            if self._sequence is not None:  # the first SYNC finds the plant where it starts
                self._advance()  # counts the periods without RPDO: the watchdog
            self._sequence = 0
            for card in sorted(self.cards.values(), key=lambda c: c.joint):
                if card.watchdog:
                    card.enable, card.brake, card.state = False, True, "FAULT"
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


__all__ = ["Cia402Gateway", "Cia402Profile", "Drive402Emulator"]
