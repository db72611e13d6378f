"""`hil replay TRACE SYSTEM`: the controller re-run offline against the sensor replies of a
recorded run (its .blf or .asc trace), its voltages compared with the recorded ones sample by
sample, so that a controller change can be regression-tested against a hardware log.

The gateway is swapped for a ReplayGateway: the same conversion of the cards' replies into q,
qd and the index (and the same fault checks), but cycle k's replies come from the trace, and
the voltages the controller computes are kept instead of sent. Cycle k of an AIC trace starts
at a request (or SYNC) with a new sequence number; its replies are the ones with that sequence,
its voltages the first VoltageSet per card after them (the safe state's come later). Cycle k of
a CiA 402 trace starts at a SYNC; its replies are each drive's first TPDO1 after it, its
voltages the first RPDO1's target.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from .drive402 import Cia402Profile, reading, target_mv
from .gateway import Gateway, HilFault, Reading, profile_of
from .protocol import Protocol


@dataclass
class Recording:
    replies: list = field(default_factory=list)   # per cycle: node -> Reading
    voltages: list = field(default_factory=list)  # per cycle: node -> volts, as on the wire


def read_trace(path, protocol) -> Recording:
    """The cycles of a trace, read with python-can's reader. A trace that holds the gateway's
    frames received (Rx) is read by those alone: they are its interface's echoes (udp_multicast
    hands every frame back to its sender), or every frame of another logger, and either way the
    bus's order as received. The Tx records of the frames sent are logged when their send
    returns, after what came in meanwhile, or a cycle apart from their echo."""
    import can
    frames = [msg for msg in can.LogReader(str(path)) if not msg.is_error_frame]
    if any(msg.is_rx and _sent(msg, protocol) for msg in frames):
        frames = [msg for msg in frames if msg.is_rx]
    return (_read_cia402 if isinstance(protocol, Cia402Profile) else _read_aic)(frames, protocol)


def _sent(msg, protocol) -> bool:
    """A frame the gateway sends: SYNC, requests and voltages (AIC); SYNC and RPDOs (CiA 402)."""
    fid = msg.arbitration_id
    if isinstance(protocol, Cia402Profile):
        return fid == 0x80 or 0x200 < fid < 0x280
    return (fid == protocol.frame_id("sync", 0) if "sync" in protocol.codec else False) or \
        any(protocol.node_of(r, fid) is not None for r in ("request", "voltage") if r in protocol.codec)


def _read_aic(frames, protocol) -> Recording:
    """Cycle k: a request (or SYNC) with a new sequence, the replies with it, the first
    VoltageSet per card after them."""
    p, s = protocol, protocol.signal
    rec, sequence = Recording(), None
    for msg in frames:
        fid = msg.arbitration_id
        role = next((r for r in ("sync", "request", "reply", "voltage") if r in p.codec and
                     (fid == p.frame_id("sync", 0) if r == "sync" else p.node_of(r, fid) is not None)), None)
        if role in ("sync", "request"):
            seq = p.codec[role].decode(msg.data)[s["sequence"]]
            if seq != sequence:
                sequence = seq
                rec.replies.append({})
                rec.voltages.append({})
        elif role == "reply" and rec.replies:
            r = p.codec["reply"].decode(msg.data)
            if r[s["sequence"]] == sequence:
                rec.replies[-1][p.node_of("reply", fid)] = Reading(
                    int(r[s["encoder"]]), bool(r[s["index"]]), bool(r[s["actuator_on"]]), bool(r[s["brake_on"]]),
                    bool(r.get(s["fault"])), bool(r.get(s["watchdog"])))
        elif role == "voltage" and rec.voltages:
            rec.voltages[-1].setdefault(p.node_of("voltage", fid), p.codec["voltage"].decode(msg.data)[s["voltage"]])
    return rec


def _read_cia402(frames, profile) -> Recording:
    """Cycle k: a SYNC, the first TPDO1 of each drive after it, the first RPDO1's target;
    decoded by place as the mapping's EDS maps them (canopen, on a network never connected)."""
    import canopen
    network, maps = canopen.Network(), {}
    for joint in profile.joints:
        node = canopen.RemoteNode(joint.node, str(profile.eds))
        network.add_node(node)
        node.tpdo.read(from_od=True)
        node.rpdo.read(from_od=True)
        maps[node.tpdo[1].cob_id] = ("reply", joint.node, node.tpdo[1])
        maps[node.rpdo[1].cob_id] = ("voltage", joint.node, node.rpdo[1])
    rec = Recording()
    for msg in frames:
        if msg.arbitration_id == 0x80:
            rec.replies.append({})
            rec.voltages.append({})
            continue
        role, node, pdo = maps.get(msg.arbitration_id, (None, None, None))
        if role is None or not rec.replies:
            continue
        pdo.on_message(msg.arbitration_id, bytearray(msg.data), msg.timestamp)
        if role == "reply":
            rec.replies[-1].setdefault(node, reading(int(pdo[0].raw), int(pdo[1].raw)))
        else:
            rec.voltages[-1].setdefault(node, int(pdo[1].raw) / 1000)
    return rec


class ReplayGateway(Gateway):
    """The gateway's ports and conversions, the cards played back from a trace."""

    def __init__(self, name, robot, trace=None, **options):
        super().__init__(name, robot, **options)
        if trace is None:
            raise HilFault(f"{name}: a replay needs the trace")
        self.trace = trace
        self.computed = []  # per cycle: node -> volts as they would go on the wire

    @staticmethod
    def load_protocol(mapping, n):
        """Either profile's: the trace is decoded as the mapping says."""
        return Cia402Profile.load(mapping, n) if mapping and profile_of(mapping) == "cia402" else Protocol(mapping, n)

    def _fits(self, period: float) -> None:
        pass  # no bus

    def _stuck(self, j, delta, q, load, reading) -> None:
        pass  # the recorded counts answered the recorded voltages, not the replayed ones

    def _open(self) -> None:
        self.recording = read_trace(self.trace, self.protocol)
        self.cycle = 0

    def _read_cards(self, deadline: float) -> list[Reading]:
        if self.cycle >= len(self.recording.replies):
            raise HilFault(f"{self.name}: the trace ends after {self.cycle} cycles")
        got = self.recording.replies[self.cycle]
        missing = [j.node for j in self.protocol.joints if j.node not in got]
        if missing:
            raise HilFault(f"{self.name}: the trace has no reply from card {missing[0]} in cycle {self.cycle}")
        return [got[j.node] for j in self.protocol.joints]

    def _write_cards(self, volts, switches) -> None:
        self.computed.append({j.node: self._on_wire(j.polarity * v) for j, v in zip(self.protocol.joints, volts)})
        self.cycle += 1

    def _on_wire(self, volts: float) -> float:
        """V as the voltage frame carries them (its resolution)."""
        if isinstance(self.protocol, Cia402Profile):
            return target_mv(volts) / 1000
        codec, s = self.protocol.codec["voltage"], self.protocol.signal["voltage"]
        return codec.decode(codec.encode({s: volts}))[s]

    @property
    def resolution(self) -> float:
        if isinstance(self.protocol, Cia402Profile):
            return 0.001
        return self.protocol.codec["voltage"].signals[self.protocol.signal["voltage"]].scale

    def terminate(self) -> None:
        pass  # no cards to make safe


@dataclass
class Comparison:
    samples: int
    max_difference: float    # V
    first: int | None        # the first sample whose voltages differ, if any
    resolution: float        # V: the voltage frames'

    def __str__(self) -> str:
        head = f"{self.samples} samples, max difference {self.max_difference:.4g} V"
        if self.first is None:
            return f"{head}: the voltages equal the recorded ones to the frames' resolution ({self.resolution:g} V)"
        return f"{head}: the voltages differ from the recorded ones from sample {self.first} on"


def compare(gateway: ReplayGateway) -> Comparison:
    """The computed voltages against the recorded ones, sample by sample."""
    resolution = gateway.resolution
    worst, first = 0.0, None
    for k, (mine, theirs) in enumerate(zip(gateway.computed, gateway.recording.voltages)):
        diff = max((abs(mine[n] - theirs[n]) for n in mine if n in theirs), default=0.0)
        worst = max(worst, diff)
        if first is None and diff > resolution / 2:
            first = k
    return Comparison(min(len(gateway.computed), len(gateway.recording.voltages)), worst, first, resolution)
