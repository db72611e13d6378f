"""The joint cards' CAN protocol as data: a DBC file (read with cantools) and a mapping (TOML)
that says which DBC message plays which role, which signal carries which quantity, and which
card node drives which joint. The gateway and the card emulator share it.

Identifiers: DBC has no convention for per-node messages, so each message is defined once at its
base identifier and card n uses base + n (n = 1..127), as CANopen's COB-IDs do.

Codec: for little-endian (Intel) signals, which the AIC cards use, each message is encoded and
decoded with integer shifts prepared from the DBC (about 1-2 us a frame, against cantools' 10-30
us); messages with big-endian signals go through cantools itself.
"""
from __future__ import annotations

import logging
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

from cosim.core.component import SystemFileError

HERE = Path(__file__).resolve().parent
DEFAULT_MAPPING = HERE / "aic.toml"
#: the DBC message of each role and the signal of each quantity, unless the mapping says others
ROLES = {"sync": "SensorSync", "request": "SensorRequest", "reply": "SensorReply", "command": "Command",
         "voltage": "VoltageSet"}
SIGNALS = {"sequence": "Sequence", "encoder": "Encoder", "index": "Index", "actuator_on": "ActuatorOn",
           "brake_on": "BrakeOn", "fault": "Fault", "watchdog": "Watchdog", "brake_apply": "BrakeApply",
           "clear_fault": "ClearFault", "voltage": "Voltage"}


class ProtocolError(SystemFileError):
    """A DBC or mapping file that cannot describe the cards; the message says where (bad
    input, as a bad system file is)."""


class BusConfigError(ProtocolError):
    """A CAN bus that cannot be opened as configured: the sentence says what to set or install."""


#: udp_multicast's IPv4 group, for hosts without IPv6 multicast (python-can defaults to IPv6)
UDP_GROUP = "239.74.163.2"


def bus_interface(config: dict) -> str:
    """The python-can interface these keywords, else python-can's own configuration, name;
    none, or one python-can does not know, said in one sentence (BusConfigError)."""
    import can
    import can.util
    try:
        return can.util.load_config(config=dict(config)).get("interface")
    except can.CanInterfaceNotImplementedError as e:
        if "None" in str(e):
            raise BusConfigError("no CAN interface is set: give --interface (and --channel), the gateway's "
                                 "`interface` parameter, or python-can's CAN_INTERFACE or ~/can.conf") from None
        raise BusConfigError(f"{e}: python-can's interfaces are {', '.join(sorted(can.VALID_INTERFACES))}") from None


def open_bus(config: dict):
    """A python-can Bus from these keywords, else python-can's own configuration; what is
    missing (an interface, a vendor library) said in one sentence."""
    import can
    interface = bus_interface(config)
    if interface == "udp_multicast" and "channel" not in config:
        config = {**config, "channel": UDP_GROUP}
    quiet = logging.getLogger("can.pcan")
    level = quiet.level
    quiet.setLevel(logging.ERROR)  # "uptime library not available": frames stamped on another
    try:  # clock are taken at their receive time (gateway._stamp)
        return can.Bus(**config)
    except (ImportError, NameError, AttributeError, can.CanInterfaceNotImplementedError) as e:
        raise BusConfigError(f"the CAN interface {interface!r} cannot be used here ({type(e).__name__}: {e}): "
                             "install its vendor driver and library (python-can's page of the interface says which)") from None
    except (can.CanError, OSError, ValueError, TypeError) as e:
        vendor = ": install its vendor library" if "librar" in str(e).lower() else ""
        why = str(e).rstrip(".")
        raise BusConfigError(f"cannot open the CAN bus {config or '(python-can configuration)'}: {why}{vendor}") from None
    finally:
        quiet.setLevel(level)


@dataclass(frozen=True)
class Signal:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None

    def raw(self, value) -> int:
        """The raw integer of a physical value, saturated to the signal's range."""
        r = round((value - self.offset) / self.scale)
        lo, hi = (-(1 << (self.length - 1)), (1 << (self.length - 1)) - 1) if self.signed else \
            (0, (1 << self.length) - 1)
        return lo if r < lo else hi if r > hi else r


class Codec:
    """One DBC message: encode(dict) -> bytes, decode(bytes) -> dict."""

    def __init__(self, message):
        self.message = message
        self.name = message.name
        self.base = message.frame_id
        self.length = message.length
        self.fast = all(s.byte_order == "little_endian" for s in message.signals)
        self.signals = {s.name: Signal(s.name, s.start, s.length, s.is_signed, float(s.scale),
                                       float(s.offset), s.minimum, s.maximum)
                        for s in message.signals}

    def encode(self, values: dict) -> bytes:
        if not self.fast:
            return self.message.encode(values, scaling=True, strict=False)
        raw = 0
        for name, v in values.items():
            s = self.signals[name]
            raw |= (s.raw(v) & ((1 << s.length) - 1)) << s.start
        return raw.to_bytes(self.length, "little")

    def decode(self, data: bytes) -> dict:
        if len(data) < self.length:
            raise ProtocolError(f"{self.name}: {len(data)} bytes, the DBC says {self.length}")
        if not self.fast:
            return self.message.decode(data, decode_choices=False, scaling=True)
        raw = int.from_bytes(data[:self.length], "little")
        out = {}
        for name, s in self.signals.items():
            v = (raw >> s.start) & ((1 << s.length) - 1)
            if s.signed and v >> (s.length - 1):
                v -= 1 << s.length
            out[name] = v * s.scale + s.offset if (s.scale != 1.0 or s.offset) else v
        return out


@dataclass
class Joint:
    node: int
    polarity: int     # -1: a positive voltage turns the joint backwards (its motor's leads swapped)
    encoder: int = 1  # -1: the card counts the joint's turn backwards (a drive reversed in itself: both)


class Protocol:
    """A mapping file and its DBC."""

    def __init__(self, mapping: str | Path | None = None, joints: int | None = None):
        import cantools
        path = Path(mapping) if mapping else DEFAULT_MAPPING
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ProtocolError(f"card mapping not found: {path}") from None
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ProtocolError(f"{path}: {e}") from None
        self.path = path
        dbc = self.dbc = path.parent / data.get("dbc", "aic.dbc")
        try:
            db = cantools.database.load_file(str(dbc))
        except FileNotFoundError:
            raise ProtocolError(f"{path}: DBC file not found: {dbc}") from None
        except Exception as e:  # cantools raises its own parse errors
            raise ProtocolError(f"{dbc}: not a DBC file cantools reads ({e})") from None
        self.bitrate = bitrate(path, data)
        self.sync = bool(data.get("sync", False))
        roles = {**ROLES, **data.get("roles", {})}
        self.signal = {**SIGNALS, **data.get("signals", {})}
        self.codec = {}
        for role, name in roles.items():
            try:
                self.codec[role] = Codec(db.get_message_by_name(name))
            except KeyError:
                if role == "sync" and not self.sync:
                    continue
                raise ProtocolError(f"{path}: role {role}: {dbc.name} has no message {name!r}") from None
        for role, keys in (("reply", ("encoder", "index", "sequence", "actuator_on", "brake_on")),
                           ("request", ("sequence",)), ("command", ("actuator_on", "brake_apply")),
                           ("voltage", ("voltage",))):
            missing = [self.signal[k] for k in keys if self.signal[k] not in self.codec[role].signals]
            if missing:
                raise ProtocolError(f"{path}: {self.codec[role].name} has no signal {missing[0]!r}")
        self.joints = joint_table(path, data, joints)
        v = self.codec["voltage"].signals[self.signal["voltage"]]
        self.voltage_limit = min(abs(v.minimum or math.inf), abs(v.maximum or math.inf))

    def frame_id(self, role: str, node: int) -> int:
        return self.codec[role].base + (0 if role == "sync" else node)

    def node_of(self, role: str, frame_id: int) -> int | None:
        """The node a frame of this role comes from, or None if it is not one."""
        n = frame_id - self.codec[role].base
        return n if 1 <= n <= 127 else None


def joint_table(path: Path, data: dict, n: int | None) -> list[Joint]:
    """A mapping's [[joint]] tables, one per joint in the Plant's order (without them joint i is
    node i, polarity and encoder +1), checked alike for every profile: only those keys, whole
    numbers, the nodes distinct and 1 to 127, a polarity and an encoder +1 or -1."""
    table = data.get("joint", [])
    if not isinstance(table, list) or not all(isinstance(t, dict) for t in table):
        raise ProtocolError(f"{path}: joint must be [[joint]] tables")
    if n is not None and table and len(table) != n:
        raise ProtocolError(f"{path}: {len(table)} [[joint]] tables for {n} joints")
    for k, t in enumerate(table):
        unknown = sorted(set(t) - {"node", "polarity", "encoder"})
        if unknown:  # a key misspelt would be a joint wired as it is not
            raise ProtocolError(f"{path}: [[joint]] {k + 1}: unknown key {unknown[0]!r} (node, polarity, encoder)")

    def whole(k: int, t: dict, key: str, default: int) -> int:
        value = t.get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ProtocolError(f"{path}: [[joint]] {k + 1}: {key} = {value!r} is not a whole number")
        return value
    joints = [Joint(whole(k, t, "node", k + 1), whole(k, t, "polarity", 1), whole(k, t, "encoder", 1))
              for k, t in enumerate(table)] or [Joint(k + 1, 1) for k in range(n or 0)]
    nodes = [j.node for j in joints]
    if len(set(nodes)) != len(nodes) or not all(1 <= node <= 127 for node in nodes):
        raise ProtocolError(f"{path}: [[joint]] nodes {nodes} must be distinct, 1 to 127")
    if not all(j.polarity in (1, -1) and j.encoder in (1, -1) for j in joints):
        raise ProtocolError(f"{path}: a polarity or an encoder must be +1 or -1")
    return joints


def bitrate(path: Path, data: dict) -> float:
    """A mapping's bitrate (1 Mbit/s unless it says), a positive number."""
    value = data.get("bitrate", 1_000_000)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < math.inf:
        raise ProtocolError(f"{path}: bitrate = {value!r}: bits per second, a positive number")
    return float(value)


def frame_bits(dlc: int) -> float:
    """Bits on the wire of a standard data frame with dlc bytes: 47 + 8 dlc (interframe
    space included), plus the worst-case stuff bits, (34 + 8 dlc - 1) / 4."""
    return 47 + 8 * dlc + (34 + 8 * dlc - 1) // 4


def per_node_dbc(protocol: Protocol, nodes) -> str:
    """The protocol's DBC with every per-node message expanded for these nodes (Name_n at base
    + n; the SYNC broadcast stays as it is), for tools that know no base + node convention:
    `cantools decode`, a bus analyser."""
    import copy

    import cantools
    db = cantools.database.load_file(str(protocol.dbc))
    sync = protocol.codec["sync"].name if "sync" in protocol.codec else ROLES["sync"]
    messages = []
    for m in db.messages:
        if m.name == sync:
            messages.append(m)
            continue
        for n in nodes:
            if not 1 <= n <= 127:
                raise ProtocolError(f"node {n}: the nodes are 1 to 127")
            c = copy.deepcopy(m)
            c.frame_id, c.name = m.frame_id + n, f"{m.name}_{n}"
            messages.append(c)
    return cantools.database.Database(messages, db.nodes, db.buses, version=db.version).as_dbc_string()


#: SocketCAN's error frame (linux/can/error.h): the class bits of the identifier, and data[1]'s
#: controller status bits
ERR_TX_TIMEOUT, ERR_CRTL, ERR_PROT, ERR_ACK, ERR_BUSOFF, ERR_BUSERROR, ERR_CNT = \
    0x001, 0x004, 0x008, 0x020, 0x040, 0x080, 0x200
CTRL_WARNING, CTRL_PASSIVE = 0x04 | 0x08, 0x10 | 0x20
BUS_STATES = ("active", "warning", "passive", "bus-off")


@dataclass
class ErrorFrame:
    state: int                 # index in BUS_STATES: what the frame says of the controller
    what: str                  # its classes, in words
    counters: tuple | None     # (transmit, receive) error counters, if it carries them


def decode_error(msg) -> ErrorFrame:
    """A SocketCAN error frame: bus-off, error passive, warning or just an error on the bus."""
    cls, data = msg.arbitration_id, bytes(msg.data) + bytes(8)
    words = [w for bit, w in ((ERR_TX_TIMEOUT, "transmit timeout"), (ERR_PROT, "protocol violation"),
                              (ERR_ACK, "no acknowledge"), (ERR_BUSERROR, "bus error"), (ERR_BUSOFF, "bus off"))
             if cls & bit]
    state = 0
    if cls & ERR_CRTL:
        if data[1] & CTRL_PASSIVE:
            state, words = 2, words + ["error passive"]
        elif data[1] & CTRL_WARNING:
            state, words = 1, words + ["error warning"]
    if cls & ERR_BUSOFF:
        state = 3
    counters = (data[6], data[7]) if cls & ERR_CNT else None
    return ErrorFrame(state, ", ".join(words) or f"error class 0x{cls:03x}", counters)
