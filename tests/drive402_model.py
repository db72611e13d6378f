"""A CiA 402 drive written from the standard's device control tables (CiA 402-2, the state
machine: states, the statusword of each, the controlword commands and transitions 0-16) and
CiA 301's NMT (PDOs only in OPERATIONAL; a boot-up message on start), on canopen's LocalNode
(an object dictionary with SDO, nothing of a drive). Independent of hil.drive402: the tests'
reference for the gateway's CiA 402 master. No plant: the position stays where it is.
"""
from __future__ import annotations

import canopen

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
    ("disable operation", "OPERATION ENABLED"): (5, "SWITCHED ON"),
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
    """One drive: the state machine on 0x6040/0x6041, TPDO1 on SYNC in OPERATIONAL only."""

    def __init__(self, network, node_id: int, eds: str, position: int = 0):
        self.node = canopen.LocalNode(node_id, eds)
        network.add_node(self.node)
        self.node.tpdo.read(from_od=True)
        self.state, self.controlword, self.position = "NOT READY TO SWITCH ON", 0, position
        self.transitions = []
        self.node.add_write_callback(self._on_write)
        network.subscribe(0x80, self._on_sync)
        self._set("SWITCH ON DISABLED", 1)  # transitions 0 and 1: self-test done
        self.node.nmt.state = "PRE-OPERATIONAL"  # the boot-up message

    def _set(self, state: str, transition) -> None:
        self.state = state
        self.transitions.append(transition)
        self.node.sdo[0x6041].raw = STATES[state][1]

    def fault(self, code: int) -> None:
        """A fault: transition 13 (FAULT REACTION ACTIVE), then 14 (FAULT), with its EMCY
        (CiA 301: the error code, the error register's generic bit) and 0x603F."""
        self._set("FAULT REACTION ACTIVE", 13)
        self.node.sdo[0x603F].raw = code
        self.node.emcy.send(code, 0x01)
        self._set("FAULT", 14)

    def _on_write(self, index, subindex, od, data):
        if index == 0x6040:
            cw = int.from_bytes(data[:2], "little")
            step = TRANSITIONS.get((command(cw, self.controlword), self.state))
            self.controlword = cw
            if step:
                self._set(step[1], step[0])

    def _on_sync(self, can_id, data, timestamp):
        if self.node.nmt.state != "OPERATIONAL":
            return  # CiA 301: no PDO before the NMT start
        tpdo = self.node.tpdo[1]
        tpdo["Statusword"].raw = self.node.sdo[0x6041].raw
        tpdo["Position actual value"].raw = self.position
        tpdo.transmit()
