"""A CiA 402 drive written from the standards, not from hil.drive402: the tests' reference for
the gateway's CiA 402 master and for the emulated drive.

- CiA 402-2's device control: the states and the statusword of each, the command coding of the
  controlword (bits 7, 3-0) and the state transitions 0-16 (3+4: "switch on" with bit 3 set
  goes on to OPERATION ENABLED; 5, "disable operation", has the coding of "switch on").
- CiA 301's NMT: a boot-up message (0x700 + id, one byte 0x00) after power-on or a reset; PDOs
  only in OPERATIONAL; reset communication puts 0x1000-0x1FFF back to their power-on values.
- CiA 301's PDO rules as vendors' manuals state them (Bonfiglioli ACU, Pepperl+Fuchs PGV,
  Kollmorgen AKD): a valid PDO's COB-ID is not changed (abort 0x06090030); its mapping is
  written only with the PDO not valid and sub-index 0 at 0 (abort 0x08000022), and only
  objects that may be mapped, 64 bits at most (0x06040041, 0x06040042). A synchronous TPDO
  (transmission type 1-240) goes out on every n-th SYNC; one of type 254/255 does not.
- CiA 301's heartbeat: producer time 0x1017 (ms), consumer 0x1016 (node << 16 | ms); a lost
  consumer heartbeat is an EMCY 0x8130 and, as 0x6007 = 1 says, a fault.
- 0x6060 modes of operation: a supported mode is shown in 0x6061, another is refused (abort
  0x06090030).

On canopen's LocalNode (an object dictionary with SDO and nothing of a drive). Time is the
model's `clock` (the test's), looked at on each SYNC. No plant: the position stays where it is.
"""
from __future__ import annotations

import canopen
from canopen.sdo.exceptions import SdoAbortedError

GUARD = 30.0  # s: a guard against a hang, no deadline


def generous_canopen_limits(monkeypatch) -> None:
    """canopen's own time limits (an SDO's answer 0.3 s, a state 0.8 s, 0.4 s a transition)
    are deadlines on the wall clock; against drives that answer in a thread of this process,
    outside lockstep, they are no test's subject: a guard each, so that the host's load decides nothing."""
    from canopen.profiles.p402 import BaseNode402
    from canopen.sdo.client import SdoClient
    monkeypatch.setattr(SdoClient, "RESPONSE_TIMEOUT", GUARD)
    for name in ("TIMEOUT_SWITCH_STATE_FINAL", "TIMEOUT_SWITCH_STATE_SINGLE", "TIMEOUT_RESET_FAULT"):
        monkeypatch.setattr(BaseNode402, name, GUARD)


def counted_canopen_clock(monkeypatch, tick: float = 0.01) -> None:
    """canopen's state machine (canopen.profiles.p402) on a clock that moves `tick` s per
    reading: its 0.8 s and 0.4 s a transition run out after so many looks at the statusword,
    however long each took on the host."""
    from types import SimpleNamespace
    from canopen.profiles import p402
    now = [0.0]

    def monotonic():
        now[0] += tick
        return now[0]
    monkeypatch.setattr(p402, "time", SimpleNamespace(monotonic=monotonic))


#: statusword per state (CiA 402-2, table "state coding"): (mask, value)
STATES = {"NOT READY TO SWITCH ON": (0x4F, 0x00), "SWITCH ON DISABLED": (0x4F, 0x40),
          "READY TO SWITCH ON": (0x6F, 0x21), "SWITCHED ON": (0x6F, 0x23),
          "OPERATION ENABLED": (0x6F, 0x27), "QUICK STOP ACTIVE": (0x6F, 0x07),
          "FAULT REACTION ACTIVE": (0x4F, 0x0F), "FAULT": (0x4F, 0x08)}

#: (command, from state) -> (transition, to state), CiA 402-2's state transitions table
TRANSITIONS = {
    ("shutdown", "SWITCH ON DISABLED"): (2, "READY TO SWITCH ON"),
    ("switch on", "READY TO SWITCH ON"): (3, "SWITCHED ON"),
    ("enable operation", "READY TO SWITCH ON"): ("3+4", "OPERATION ENABLED"),
    ("enable operation", "SWITCHED ON"): (4, "OPERATION ENABLED"),
    ("switch on", "OPERATION ENABLED"): (5, "SWITCHED ON"),  # "disable operation"
    ("shutdown", "SWITCHED ON"): (6, "READY TO SWITCH ON"),
    ("disable voltage", "READY TO SWITCH ON"): (7, "SWITCH ON DISABLED"),
    ("quick stop", "READY TO SWITCH ON"): (7, "SWITCH ON DISABLED"),
    ("shutdown", "OPERATION ENABLED"): (8, "READY TO SWITCH ON"),
    ("disable voltage", "OPERATION ENABLED"): (9, "SWITCH ON DISABLED"),
    ("disable voltage", "SWITCHED ON"): (10, "SWITCH ON DISABLED"),
    ("quick stop", "SWITCHED ON"): (10, "SWITCH ON DISABLED"),
    ("quick stop", "OPERATION ENABLED"): (11, "QUICK STOP ACTIVE"),
    ("disable voltage", "QUICK STOP ACTIVE"): (12, "SWITCH ON DISABLED"),
    ("fault reset", "FAULT"): (15, "SWITCH ON DISABLED"),
    ("enable operation", "QUICK STOP ACTIVE"): (16, "OPERATION ENABLED"),
}

#: a controlword for each command (CiA 402-2's command coding)
CONTROLWORDS = {"shutdown": 0x06, "switch on": 0x07, "enable operation": 0x0F,
                "disable voltage": 0x00, "quick stop": 0x02, "fault reset": 0x80}

NMT_CODES = {"INITIALISING": 0x00, "STOPPED": 0x04, "OPERATIONAL": 0x05, "PRE-OPERATIONAL": 0x7F}
PDO_NOT_VALID = 1 << 31


def command(cw: int, previous: int) -> str | None:
    """The device control command of a controlword (CiA 402-2, table "command coding": bits
    7, 3, 2, 1, 0); a fault reset is bit 7's rising edge."""
    if cw & 0x80 and not previous & 0x80:
        return "fault reset"
    if cw & 0x80:
        return None
    if not cw & 0x02:
        return "disable voltage"
    if not cw & 0x04:
        return "quick stop"
    if cw & 0x07 == 0x06:
        return "shutdown"
    if cw & 0x0F == 0x07:
        return "switch on"
    if cw & 0x0F == 0x0F:
        return "enable operation"
    return None


class Drive:
    """One drive: NMT, PDOs as configured by SDO, the state machine on 0x6040 (SDO or RPDO),
    the heartbeat on the model's clock."""

    def __init__(self, network, node_id: int, eds: str, position: int = 0, clock=lambda: 0.0,
                 modes=(-1,), confirms_mode: bool = True, powered: bool = True, brake: bool = False):
        self.node = canopen.LocalNode(node_id, eds)
        network.add_node(self.node)
        self.network, self.clock, self.modes, self.confirms_mode = network, clock, set(modes), confirms_mode
        self.powered = powered  # False: no DC link voltage, so "switch on" is not taken (transition 3)
        # a holding brake on the manufacturer's bits hil/cia402.eds documents: applied by
        # controlword bit 15, shown in statusword bit 14
        self.brake = brake
        self.enabled_with = []  # the target (its RPDO1's second object) at each OPERATION ENABLED
        # the heartbeat is the model's, on its clock: not LocalNode's wall-clock timer
        self.node._write_callbacks.remove(self.node.nmt.on_write)
        self.state, self.controlword, self.position = "NOT READY TO SWITCH ON", 0, position
        self.transitions, self.writes, self.master_beats = [], [], 0
        self.beating = True  # a test silences the drive's heartbeat with False
        self.node.add_write_callback(self._on_write)
        self.node.rpdo.read(from_od=True)
        self.node.rpdo[1].add_callback(self._on_rpdo)
        network.subscribe(0x80, self._on_sync)
        network.subscribe(0x000, self._on_nmt)
        self._set("SWITCH ON DISABLED", 1)  # transitions 0 and 1: self-test done
        self._boot()

    # -- NMT (CiA 301)
    def _boot(self) -> None:
        """Power-on or reset: the communication objects back to their power-on values, the
        boot-up message, PRE-OPERATIONAL."""
        for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
            del self.node.data_store[index]
        self.nmt, self.last_beat, self.master_seen, self.consumer = "PRE-OPERATIONAL", None, None, None
        self.network.send_message(0x700 + self.node.id, [0x00])

    def _on_nmt(self, can_id, data, timestamp) -> None:
        cmd, target = data[0], data[1]
        if target not in (0, self.node.id):
            return
        if cmd == 0x01:  # start: the PDOs as configured now
            self.nmt = "OPERATIONAL"
            self.node.tpdo.read(from_od=False)
            self.node.rpdo.read(from_od=False)
        elif cmd == 0x02:
            self.nmt = "STOPPED"
        elif cmd == 0x80:
            self.nmt = "PRE-OPERATIONAL"
        elif cmd in (0x81, 0x82):  # reset node, reset communication
            self._boot()

    # -- the object dictionary's rules
    def _raw(self, index: int, subindex: int = 0) -> int:
        od = self.node.object_dictionary.get_variable(index, subindex)
        return od.decode_raw(self.node.get_data(index, subindex))

    def _store(self, index: int, subindex: int, value: int) -> None:
        """The drive's own update of an object (no SDO rules)."""
        od = self.node.object_dictionary.get_variable(index, subindex)
        self.node.data_store.setdefault(index, {})[subindex] = od.encode_raw(value)

    def _on_write(self, index, subindex, od, data):
        value = od.decode_raw(data)
        self.writes.append((index, subindex, value))
        if 0x1400 <= index <= 0x15FF or 0x1800 <= index <= 0x19FF:
            self._communication(index, subindex, value)
        elif 0x1600 <= index <= 0x17FF or 0x1A00 <= index <= 0x1BFF:
            self._mapping(index, subindex, value)
        elif index == 0x1016 and not value & 0xFFFF:  # CiA 301: a consumer time of 0 is not used
            self.consumer = None
        elif index == 0x1016:
            self.consumer = (value >> 16 & 0x7F, (value & 0xFFFF) / 1000.0)
            self.network.subscribe(0x700 + self.consumer[0], self._on_master_beat)
        elif index == 0x6060:
            if value not in self.modes:
                raise SdoAbortedError(0x06090030)
            if self.confirms_mode:
                self._store(0x6061, 0, value)
        elif index == 0x6040:
            self._command(value)

    def _communication(self, index, subindex, value) -> None:
        if subindex == 1:
            now = self._raw(index, 1)
            if not now & PDO_NOT_VALID and (now ^ value) & 0x1FFFFFFF:
                raise SdoAbortedError(0x06090030)  # a valid PDO's COB-ID is not changed

    def _mapping(self, index, subindex, value) -> None:
        valid = not self._raw(index - 0x200, 1) & PDO_NOT_VALID
        if self.nmt == "OPERATIONAL" or valid or (subindex != 0 and self._raw(index, 0) != 0):
            raise SdoAbortedError(0x08000022)
        if subindex == 0 and value:
            bits = 0
            for k in range(1, value + 1):
                entry = self._raw(index, k)
                mapped = entry >> 16, entry >> 8 & 0xFF
                try:
                    target = self.node.object_dictionary.get_variable(*mapped)
                except KeyError:
                    target = None
                if target is None or not target.pdo_mappable:
                    raise SdoAbortedError(0x06040041)
                bits += entry & 0xFF
            if bits > 64:
                raise SdoAbortedError(0x06040042)

    # -- the state machine (CiA 402-2)
    def _status(self) -> None:
        braked = self.brake and self.controlword & 0x8000
        self._store(0x6041, 0, STATES[self.state][1] | (0x4000 if braked else 0))

    def _set(self, state: str, transition) -> None:
        if state == "OPERATION ENABLED":  # what the power stage applies from now on
            entry = self._raw(0x1600, 2)
            self.enabled_with.append(self._raw(entry >> 16, entry >> 8 & 0xFF))
        self.state = state
        self.transitions.append(transition)
        self._status()

    def _command(self, cw: int) -> None:
        step = TRANSITIONS.get((command(cw, self.controlword), self.state))
        self.controlword = cw
        if step and not self.powered and step[1] in ("SWITCHED ON", "OPERATION ENABLED"):
            step = None  # CiA 402-2, transition 3: switch on needs the high voltage
        if step:
            self._set(step[1], step[0])
        self._status()

    def apply(self, name: str) -> None:
        """A command from the drive's own side (its terminals, a safe torque off)."""
        self._command(CONTROLWORDS[name])

    def fault(self, code: int) -> None:
        """A fault: transition 13 (FAULT REACTION ACTIVE), then 14 (FAULT), with its EMCY
        (CiA 301: the error code, the error register's generic bit, and its communication bit
        for a communication error, 0x81xx) and 0x603F."""
        self._set("FAULT REACTION ACTIVE", 13)
        self._store(0x603F, 0, code)
        self.node.emcy.send(code, 0x01 | (0x10 if code & 0xFF00 == 0x8100 else 0))
        self._set("FAULT", 14)

    def _on_rpdo(self, pdo_map) -> None:
        if self.nmt != "OPERATIONAL":
            return
        for var in pdo_map:
            if var.index == 0x6040:
                self._command(int(var.raw))

    # -- SYNC and heartbeat
    def _on_master_beat(self, can_id, data, timestamp) -> None:
        now = self.clock()
        self._consume(now)  # the consumer's timer ran out before this beat, if it came late
        self.master_beats += 1
        self.master_seen = now

    def _consume(self, now: float) -> None:
        if self.consumer and self.master_seen is not None and now - self.master_seen > self.consumer[1] \
                and self.state != "FAULT":
            self.fault(0x8130)  # CiA 301: heartbeat error; 0x6007 = 1: a fault

    def _on_sync(self, can_id, data, timestamp) -> None:
        now = self.clock()
        producer = self._raw(0x1017) / 1000.0
        if producer and self.beating and (self.last_beat is None or now - self.last_beat >= producer):
            self.last_beat = now
            self.network.send_message(0x700 + self.node.id, [NMT_CODES[self.nmt]])
        self._consume(now)
        if self.nmt != "OPERATIONAL":
            return  # CiA 301: no PDO before the NMT start
        self._store(0x6064, 0, self.position)
        tpdo = self.node.tpdo[1]
        if not tpdo.enabled or not 1 <= (tpdo.trans_type or 0) <= 240:
            return  # not valid, or not synchronous: nothing on SYNC
        for var in tpdo:
            var.set_data(self.node.get_data(var.index, var.subindex))
        tpdo.transmit()
