"""The CAN gateway: a component with exactly the Plant FMU's ports that talks to the joint
cards instead of integrating a model, so that a system switches to hardware by changing its
`plant` entry (examples/janus/pid-hil.toml against pid.toml).

Per sample, when the master first reads its outputs, it asks every card for its sensors (one
request per card, as in the paper, or one SyncSensor broadcast) and waits for one reply per
card until a deadline (a fraction of the period); in its step, after the controller has run, it
sends the voltages, clamped to each motor's maximum, and a command frame to every card whose
enable or brake changed. q and qd are what the encoders say (the card has no other sensor);
tau_motor is estimated from the voltage and the measured speed with the steady-state motor
model, G Kt (v - Kb G qd) / R.

Any fault -- a reply missing past the deadline, a bus error, a card reporting a fault or a
tripped watchdog, a non-finite voltage, an encoder jump no joint can make in one period, an
encoder that does not count where the motor's model says the joint must have turned
(hil/motion.py), a joint past its soft limit -- raises HilFault. Whatever ends a run (a fault, an exception in any
component, Ctrl-C, SIGTERM, the end) ends in `terminate`, which puts every card in the safe
state at once: power stage off and brake on, repeated until the cards' status confirms it or
`safe_timeout` passes.

The bus is a python-can Bus: `interface`, `channel` and any other keyword of can.Bus from the
parameters, else python-can's own configuration (CAN_INTERFACE / CAN_CHANNEL, ~/.canrc,
~/can.conf), so every interface python-can supports works.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

from cosim.core.component import Component, ComponentError, Port
from cosim.core.measures import Series

from .motion import Gravity, StuckEncoder, bounds
from .protocol import BusConfigError, Protocol, ProtocolError, decode_error, frame_bits, open_bus


def profile_of(mapping) -> str:
    """A mapping's card profile: "aic" (the default) or one registered in Gateway.profiles."""
    import tomllib
    try:
        profile = tomllib.loads(open(mapping).read()).get("profile", "aic")
    except (OSError, tomllib.TOMLDecodeError):
        return "aic"  # Protocol says what is wrong with it
    known = ["aic", *Gateway.profiles]
    if profile not in known:
        raise ProtocolError(f"{mapping}: profile = {profile!r}: the card profiles are "
                            f"{', '.join(map(repr, known[:-1]))} and {known[-1]!r}")
    return profile


#: s the cards have to answer the first request of a run
STARTUP_GRACE = 1.0
#: rad from an end stop within which a joint pushed towards it may rightly not turn
STOP_MARGIN = 0.02


def _margins(name, friction, gravity) -> dict:
    """The stuck-encoder check's margins given as parameters (hil/motion.py: the most friction,
    static included, in catalogue Fc, at least 1; gravity's fraction off the URDF's, at least 0)."""
    out = {}
    for key, value, least in (("friction_margin", friction, 1.0), ("gravity_margin", gravity, 0.0)):
        if value is None:
            continue
        try:
            out[key] = float(value)
        except (TypeError, ValueError):
            out[key] = math.nan
        if not out[key] >= least:
            raise ComponentError(f"{name}: {key} is a number of at least {least:g}, not {value!r}")
    return out


class HilFault(ComponentError):
    """A fault on the bus or at a card: the robot goes to the safe state."""


def _stamp(msg) -> float:
    """A received frame's timestamp on the host's clock: the interface's, unless its clock is
    not the host's (then now)."""
    now = time.time()
    return msg.timestamp if abs(msg.timestamp - now) < 3600 else now


def plant_ports(n: int) -> list[Port]:
    """The Plant FMU's inputs and outputs for n joints, from its declaration."""
    from cosim.fmus import codegen
    block = codegen.load("Plant", n)
    return [Port(v.name, v.type, v.causality, v.unit, v.start, v.description)
            for v in block.variables if v.causality in ("input", "output")]


@dataclass
class Reading:
    """What one card says in a cycle, whatever its protocol."""
    count: int
    index: bool
    actuator_on: bool
    brake_on: bool
    fault: bool = False
    watchdog: bool = False


def _seconds():
    return Series(1.0, 100_000.0, scale=1e6)  # percentiles in us, to 1 us


@dataclass
class CycleStats:
    """Per sample: seconds from the first request to the last reply, from the last reply to the
    voltages going out (the controller's computation and the master's exchange), the gateway's
    own encode/decode time, and the bits on the wire. Each a Series: on disk as the run goes
    (a run of hours at 1 kHz holds no history), percentiles in memory."""
    reply: Series = field(default_factory=_seconds)
    compute: Series = field(default_factory=_seconds)
    codec: Series = field(default_factory=_seconds)
    bits: Series = field(default_factory=lambda: Series(1.0, 1e6))
    stale: int = 0
    stalls: Series = field(default_factory=_seconds)  # s past the deadline, with the replies on time
    error_frames: int = 0
    bus_state: int = 0           # the worst seen, an index in protocol.BUS_STATES
    counters: tuple | None = None  # the last (transmit, receive) error counters an error frame gave
    state: int = 0               # the state the last error frame gave
    # per sample: the bus state the last error frame gave, its transmit and receive error counters (or nan)
    bus_now: Series = field(default_factory=lambda: Series(1.0, 8.0))
    tx_errors: Series = field(default_factory=lambda: Series(1.0, 512.0))
    rx_errors: Series = field(default_factory=lambda: Series(1.0, 512.0))


class Gateway(Component):
    DEVICE, REPLY, AFTER = "card", "sensor reply", "its request"  # the words of a late reply
    #: parameters that are files, resolved relative to the system file
    path_parameters = ("robot", "motors", "mapping")

    #: the card profiles other than the AIC cards': a mapping's `profile` -> its Gateway subclass,
    #: each registered by its class statement (`class X(Gateway, profile="cia402")`, hil/drive402.py,
    #: which the package imports), so that this module knows none of them (no import circle)
    profiles: dict[str, type] = {}

    def __init_subclass__(cls, profile: str | None = None, **kwargs):
        super().__init_subclass__(**kwargs)
        if profile:
            Gateway.profiles[profile] = cls

    def __new__(cls, name, robot, motors=None, mapping=None, **options):
        """The card profile is the mapping's: `profile = "cia402"` gives CiA 402 drives."""
        if cls is Gateway and mapping:
            cls = Gateway.profiles.get(profile_of(mapping), cls)
        return super().__new__(cls)

    def __init__(self, name, robot, motors=None, mapping=None, interface=None, channel=None,
                 deadline=0.5, soft_limits=False, safe_timeout=0.2, initial_position=None,
                 fixed_base=False, friction_margin=None, gravity_margin=None, **bus_options):
        from cosim.robot import urdf as robots
        self.name = name
        self.robot = robots.load(robot, motors, fixed_base)
        n = self.n = self.robot.n
        self.protocol = self.load_protocol(mapping, n)
        self.ports = {p.name: p for p in plant_ports(n)}
        self.values = {p.name: p.start for p in self.ports.values()}
        self.bus_config = {k: v for k, v in dict(interface=interface, channel=channel, **bus_options).items()
                           if v is not None}
        self.bus_config.setdefault("bitrate", int(self.protocol.bitrate))  # the mapping's, unless given
        if not 0 < float(deadline) <= 10:  # beyond 1 only for unpaced runs (tests on a busy machine)
            raise ComponentError(f"{name}: deadline is a fraction of the period, in (0, 10], not {deadline!r}")
        self.deadline_fraction = float(deadline)
        self.safe_timeout = float(safe_timeout)
        d = self.robot.drives
        self.v_max = [min(x["V_max"], self.protocol.voltage_limit) for x in d]
        self.rad_per_count = [2 * math.pi / (x["GearRatio"] * x["CountsPerRev"]) for x in d]
        # the fastest a joint can turn: its motor's no-load speed at full voltage, twice over
        self.max_speed = [2 * x["V_max"] / (x["Kb"] * abs(x["GearRatio"])) for x in d]
        self.motion = [StuckEncoder(b) for b in bounds(self.robot, **_margins(name, friction_margin, gravity_margin))]
        self.gravity = Gravity(self.robot)
        lim = self.robot.limits  # the end stops, where a joint rightly does not turn
        self.stops = [(lo, hi) if stops else (-math.inf, math.inf)
                      for stops, lo, hi in zip(lim["HasStops"], lim["PosMin"], lim["PosMax"])]
        self.limits = self.stops if soft_limits else None  # the URDF's <limit lower upper>
        self.initial = [float(x) for x in (initial_position or [0.0] * n)]  # where count 0 is
        if len(self.initial) != n:
            raise ComponentError(f"{name}: initial_position needs {n} values")
        self.bus = None
        self.listeners = []      # python-can Listeners that get every frame (the CAN trace)
        self.stats = CycleStats()
        self.override = {}       # console: ("enable" | "brake", joint) -> bool
        self.on_sample = []      # console: called at the start of every sample, before the controllers
        self.safe = None         # after terminate: whether the cards confirmed the safe state
        self.status: list[Reading | None] = [None] * n
        self.volts = [0.0] * n   # V: what went to each card in the last step (0 where held)
        self.time = 0.0          # the time of the sample the cards' voltages are for
        self.lockstep = None     # an emulator in this process that the gateway waits for
        self.emulated = None     # the emulator in this process, if any (its failures are reported)

    @staticmethod
    def load_protocol(mapping, n):
        return Protocol(mapping, n)

    def emulator(self, plant, period: float, bus_config: dict, **options):
        """Emulated cards of this gateway's profile on bus_config, running the Plant FMU."""
        from .emulator import CardEmulator
        return self._attach(CardEmulator(plant, self.protocol, period, bus_config, **options), bus_config)

    def _attach(self, emulator, bus_config: dict):
        """The emulator in this process: synchronous on this gateway's virtual bus, it runs in
        lockstep with the gateway (hil/emulator.py)."""
        self.emulated = emulator
        same = {k: self.bus_config.get(k) for k in ("interface", "channel")} == \
            {k: bus_config.get(k) for k in ("interface", "channel")}
        if same and bus_config.get("interface") == "virtual" and not emulator.free_run:
            emulator.lockstep, self.lockstep = True, emulator
            self.bus_config["preserve_timestamps"] = True  # the requests keep the stamps recorded
        return emulator

    # -- the component interface
    def dependencies(self):
        return {p: () for p in self.outputs()}  # the card's sensors: no feedthrough

    def initialize(self, start_time: float, step: float) -> None:
        self.period = step
        self.deadline = self.deadline_fraction * step
        self.allowed = self.deadline  # s a reply may take in this cycle (more for the first)
        self.counts = [None] * self.n  # the last count, and the count unwrapped since 0
        self.unwrapped = [0] * self.n
        self.last_reply = None
        self._stale = True
        self._bits = 0
        self._codec = 0.0
        self.frames_sent = self.frames_received = 0
        self.requested = {}  # node (0: a broadcast) -> timestamp of the last request
        self._fits(step)
        self._open()

    def cycle_bits(self) -> float:
        """Bits on the wire per cycle: the requests (or one SYNC), a reply and a voltage per card."""
        c = self.protocol.codec
        request = frame_bits(c["sync"].length) if self.protocol.sync else self.n * frame_bits(c["request"].length)
        return request + self.n * (frame_bits(c["reply"].length) + frame_bits(c["voltage"].length))

    def _fits(self, period: float) -> None:
        """Refused before the run: a cycle's frames that do not fit the period at the bitrate
        (a virtual bus would carry them anyway)."""
        wire = self.cycle_bits() / self.protocol.bitrate
        if wire > period:
            raise HilFault(f"{self.name}: {self.n} cards need {wire * 1e6:.0f} us of the bus per cycle at "
                           f"{self.protocol.bitrate / 1e6:g} Mbit/s, {100 * wire / period:.0f} % of the "
                           f"{period * 1e3:g} ms period: a longer period, a higher bitrate"
                           f"{' or sync = true in the mapping' if not self.protocol.sync else ''}")

    def reader(self, names):
        for n in names:
            self.port(n)
        values = self.values

        def read():
            if self._stale:
                self._sense()
                self._stale = False
            return [values[n] for n in names]
        return read

    def writer(self, names):
        for n in names:
            if self.port(n).causality != "input":
                raise ComponentError(f"{self.name}: {n!r} is an output, not an input")
        values = self.values

        def write(vals):
            for n, v in zip(names, vals):
                values[n] = v
        return write

    def step(self, t: float, h: float) -> None:
        start = time.perf_counter()
        if self.last_reply is not None:
            self.stats.compute.append(start - self.last_reply)
        volts = []
        for j in range(self.n):
            v = self.values[f"voltage[{j + 1}]"]
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise HilFault(f"{self.name}: voltage[{j + 1}] is {v!r} at t = {t:g} s")
            volts.append(max(-self.v_max[j], min(self.v_max[j], v)))
        switches = self._switches()
        # a joint switched off or braked gets no voltage: a brake is never driven against
        volts = [v if enable and not brake else 0.0 for v, (enable, brake) in zip(volts, switches)]
        self._write_cards(volts, switches)
        self.volts = volts
        self.time = t + h
        self.stats.codec.append(self._codec)
        self.stats.bits.append(self._bits)
        tx, rx = self.stats.counters or (math.nan, math.nan)
        self.stats.bus_now.append(self.stats.state)
        self.stats.tx_errors.append(tx)
        self.stats.rx_errors.append(rx)
        self._codec, self._bits = 0.0, 0
        self._stale = True

    def counted_with(self, parameter: str, m: int) -> tuple[object, str] | None:
        """What the cards count joint m (1-based) with, for the Joint that converts it
        (system.check_conversions): (the value, those words for a message); None if they do not say."""
        d = self.robot.drives[m - 1]
        if parameter in ("GearRatio", "CountsPerRev"):
            return d[parameter], f"{self.name}'s cards count joint {m} with {parameter} = {d[parameter]!r} " \
                                 "(its robot's drive data)"
        if parameter == "InitialPos":
            return self.initial[m - 1], f"{self.name}'s count 0 of joint {m} is at {self.initial[m - 1]!r} rad " \
                                        "(its initial_position)"
        return None

    def joint_limits(self, m: int) -> tuple[float, float] | None:
        """(lower, upper) of joint m (1-based), the URDF's end stops as the Plant has them;
        None for a joint without (what moveTo targets are checked against)."""
        lo, hi = self.stops[m - 1]
        return None if math.isinf(lo) and math.isinf(hi) else (lo, hi)

    def terminate(self) -> None:
        if self.bus is None:
            return
        try:
            self.safe = self.safe_state()
        finally:
            self._close()
            self.bus = None

    def _switches(self) -> list[tuple[bool, bool]]:
        """(enable, brake) per joint: the inputs, unless the console overrides them."""
        return [(bool(self.override.get(("enable", j), self.values[f"enable[{j + 1}]"])),
                 bool(self.override.get(("brake", j), self.values[f"brake[{j + 1}]"]))) for j in range(self.n)]

    # -- the card profile: the AIC cards (hil/aic.dbc); drive402.py is the CiA 402 one
    def _open(self) -> None:
        self.bus = self._open_bus()
        self.sequence = 0
        self.sent = [None] * self.n  # (enable, brake) last commanded per card
        self._commands(self._switches(), clear=True)

    def _close(self) -> None:
        self.bus.shutdown()

    def _open_bus(self):
        try:
            return open_bus(self.bus_config)
        except BusConfigError as e:
            raise HilFault(f"{self.name}: {e}") from None


    def _read_cards(self, deadline: float) -> list[Reading]:
        self._request()
        s = self.protocol.signal
        replies = self._collect(deadline)
        return [Reading(int(r[s["encoder"]]), bool(r[s["index"]]), bool(r[s["actuator_on"]]),
                        bool(r[s["brake_on"]]), bool(r.get(s["fault"])), bool(r.get(s["watchdog"])))
                for r in (replies[j] for j in range(self.n))]

    def _write_cards(self, volts, switches) -> None:
        p = self.protocol
        self._commands(switches)
        for joint, v in zip(p.joints, volts):
            self._send("voltage", joint.node, {p.signal["voltage"]: joint.polarity * v})

    def _safe_round(self) -> None:
        p = self.protocol
        for joint in p.joints:
            self._send("command", joint.node, {p.signal["actuator_on"]: 0, p.signal["brake_apply"]: 1})
            self._send("voltage", joint.node, {p.signal["voltage"]: 0.0})

    def _send(self, role: str, node: int, signals: dict) -> None:
        import can
        c0 = time.perf_counter()
        codec = self.protocol.codec[role]
        msg = can.Message(arbitration_id=self.protocol.frame_id(role, node), data=codec.encode(signals),
                          is_extended_id=False, timestamp=time.time(), is_rx=False,
                          channel=self.bus_config.get("channel"))
        self._codec += time.perf_counter() - c0
        if role in ("request", "sync"):
            self.requested[node] = msg.timestamp
        try:
            self.bus.send(msg)
        except can.CanError as e:
            raise HilFault(f"{self.name}: bus error sending {codec.name} to card {node}: {e}") from None
        self.frames_sent += 1
        self._bits += frame_bits(len(msg.data))
        self._trace(msg)

    def _trace(self, msg) -> None:
        for listener in self.listeners:
            listener(msg)

    def _commands(self, switches, clear=False):
        """A command frame to every card whose enable or brake changed (all of them first)."""
        p = self.protocol
        for j, (joint, (enable, brake)) in enumerate(zip(p.joints, switches)):
            if clear or self.sent[j] != (enable, brake):
                signals = {p.signal["actuator_on"]: int(enable), p.signal["brake_apply"]: int(brake)}
                if p.signal["clear_fault"] in p.codec["command"].signals:
                    signals[p.signal["clear_fault"]] = int(clear)
                self._send("command", joint.node, signals)
                self.sent[j] = (enable, brake)

    def _request(self):
        p = self.protocol
        self.sequence = (self.sequence + 1) % 256
        seq = {p.signal["sequence"]: self.sequence}
        if p.sync:
            self._send("sync", 0, seq)
        else:
            for joint in p.joints:
                self._send("request", joint.node, seq)

    def _settle(self) -> int:
        """Lockstep: wait until the emulator has handled every frame sent (no deadline);
        returns how many frames it has sent."""
        if self.lockstep is None:
            return 0
        error, answered = self.lockstep.settle(self.frames_sent)
        if error:
            raise HilFault(f"{self.name}: the card emulator failed: {error}")
        return answered

    def _collect(self, deadline: float) -> dict:
        """One reply per card with this cycle's sequence: the frames received until the deadline
        on the host's clock (in lockstep: once the emulator has answered), then every frame
        already received, so that a host that woke late does not miss replies that came in time.
        A reply is on time if its receive timestamp is within the deadline of its request."""
        want = {joint.node: j for j, joint in enumerate(self.protocol.joints)}
        self._settle()
        replies, late = {}, {}
        while len(replies) + len(late) < len(want):
            left = 0.0 if self.lockstep is not None else max(0.0, deadline - time.perf_counter())
            msg = self._receive(left)
            if msg is None:
                break
            self._take(msg, want, replies, late)
        stall = time.time() - (max(self.requested.values()) + self.allowed)
        missing = [n for n in want if n not in replies]
        if missing:
            raise HilFault(self._no_reply(missing, want, late, stall))
        if stall > 0:  # the replies came in time; the gateway did not
            self.stats.stalls.append(stall)
        return {want[n]: r for n, r in replies.items()}

    def _receive(self, timeout: float):
        import can
        try:
            msg = self.bus.recv(timeout=timeout)
        except can.CanError as e:
            raise HilFault(f"{self.name}: bus error receiving: {e}") from None
        if msg is not None:
            self.frames_received += 1
        return msg

    def _take(self, msg, want, replies, late) -> None:
        """One received frame: the trace gets it; a reply of this cycle on time counts."""
        p = self.protocol
        self._trace(msg)
        if msg.is_error_frame:
            self._error_frame(msg)
            return
        node = p.node_of("reply", msg.arbitration_id)
        if node not in want:
            return
        self._bits += frame_bits(len(msg.data))
        c0 = time.perf_counter()
        try:
            reply = p.codec["reply"].decode(msg.data)
        except ProtocolError as e:
            raise HilFault(f"{self.name}: card {node} (joint {want[node] + 1}) sent a malformed reply: {e}") from None
        self._codec += time.perf_counter() - c0
        if reply[p.signal["sequence"]] != self.sequence:
            self.stats.stale += 1  # the answer to an earlier request, too late
            return
        lag = _stamp(msg) - self.requested[0 if p.sync else node]
        if lag > self.allowed:
            late[node] = lag
        else:
            replies[node] = reply

    def _error_frame(self, msg) -> None:
        """Counted, the bus state and error counters kept; only bus-off stops the loop (a
        warning or error passive still carries the frames, and a lost reply stops it anyway)."""
        e = self._count_error(msg)
        if e.state == 3:
            raise HilFault(f"{self.name}: the CAN controller is bus-off ({e.what})")

    def _count_error(self, msg):
        """An error frame decoded into the statistics: the bus state now and at worst, the counters."""
        e = decode_error(msg)
        st = self.stats
        st.error_frames += 1
        st.state = e.state
        st.bus_state = max(st.bus_state, e.state)
        if e.counters:
            st.counters = e.counters
        return e

    def _no_reply(self, missing, want, late, stall) -> str:
        """Which devices did not answer in time (want: device -> joint index), and what to raise
        if they are just slow. The words are the class's: DEVICE, REPLY and what a reply is
        late AFTER."""
        device = lambda n: f"{self.DEVICE} {n} (joint {want[n] + 1})"  # noqa: E731
        if self.emulated is not None and self.emulated.error:
            return f"{self.name}: the {self.DEVICE} emulator failed: {self.emulated.error}"
        silent = [device(n) for n in missing if n not in late]
        text = [f"no {self.REPLY} from {', '.join(silent)} within {self.allowed * 1e3:g} ms"] if silent else []
        text += [f"{device(n)} replied {late[n] * 1e3:.1f} ms after {self.AFTER}, past the "
                 f"{self.allowed * 1e3:g} ms deadline" for n in missing if n in late]
        advice = (f" (deadline = {self.deadline_fraction:g} of the period: raise it if the {self.DEVICE}s "
                  "are this slow)")
        if stall > self.allowed:
            advice += f"; the gateway itself was {stall * 1e3:.1f} ms late (a host stall)"
        return f"{self.name}: {'; '.join(text)}{advice}"

    def _sense(self) -> None:
        for call in self.on_sample:
            call()
        start = time.perf_counter()
        # the first request gets STARTUP_GRACE: the cards (or their emulator) may be coming up
        self.allowed = self.deadline if self.last_reply is not None else max(self.deadline, STARTUP_GRACE)
        readings = self._read_cards(start + self.allowed)
        self.last_reply = time.perf_counter()
        self.stats.reply.append(self.last_reply - start)
        first = [c is None for c in self.counts]  # no period before: nothing to check the motion of
        deltas = [self._take_reading(j, r) for j, r in enumerate(readings)]
        q = [self.initial[j] + self.unwrapped[j] * self.rad_per_count[j] for j in range(self.n)]
        load = self.gravity(q)  # what gravity asks of each joint at the pose the encoders give
        switches, h = self._switches(), self.period
        for j, (r, delta) in enumerate(zip(readings, deltas)):
            if not first[j]:
                self._stuck(j, delta, q, load[j], r)
            if self.limits and not self.limits[j][0] <= q[j] <= self.limits[j][1]:
                raise HilFault(f"{self.name}: joint {j + 1} at {q[j]:.4g} rad is past its soft "
                               f"limits [{self.limits[j][0]:.4g}, {self.limits[j][1]:.4g}]")
            d = self.robot.drives[j]
            qd = delta * self.rad_per_count[j] / h
            v, on = self.volts[j], switches[j][0]  # what went out, as the operator switched it
            self.values.update({
                f"encoder[{j + 1}]": self.counts[j], f"index[{j + 1}]": r.index,
                f"q[{j + 1}]": q[j], f"qd[{j + 1}]": qd,
                f"tau_motor[{j + 1}]": d["GearRatio"] * d["Kt"] * (v - d["Kb"] * d["GearRatio"] * qd) / d["R"] if on else 0.0})

    def _take_reading(self, j: int, r: Reading) -> int:
        """Card j's reading taken: its fault bits, its count unwrapped; returns the counts since
        the last reading, after checking no joint could have turned that far in a period."""
        self.status[j] = r
        count = self.protocol.joints[j].encoder * r.count  # in the joint's direction, as the Plant counts
        if r.fault or r.watchdog:
            what = "a tripped watchdog" if r.watchdog else "a fault"
            raise HilFault(f"{self.name}: {self.DEVICE} {self.protocol.joints[j].node} (joint {j + 1}) reports {what}"
                           f"{self._fault_detail(j)}")
        if self.counts[j] is None:
            delta, self.unwrapped[j] = 0, count
        else:
            delta = ((count - self.counts[j] + 2 ** 31) % 2 ** 32) - 2 ** 31  # it wraps
            self.unwrapped[j] += delta
        dq = delta * self.rad_per_count[j]
        if abs(dq) > self.max_speed[j] * self.period:
            raise HilFault(f"{self.name}: joint {j + 1}'s encoder jumped {delta} counts "
                           f"({dq:.3g} rad) in one period: no joint moves that fast")
        self.counts[j] = count
        return delta

    def _fault_detail(self, j: int) -> str:
        """What the card says of its fault, beyond its status bits (nothing, for the AIC cards)."""
        return ""

    def _stuck(self, j: int, delta: int, q: list, load: float, reading: Reading) -> None:
        """An encoder that does not count where the motor's model says the free joint must have
        turned (hil/motion.py): stuck, or a joint blocked; either way not a loop to go on with.
        Not free: disabled or braked (by the system or the operator); nor is a joint pushed
        into its stop. load: the gravity torque at the pose q."""
        v = max(-self.v_max[j], min(self.v_max[j], self.values[f"voltage[{j + 1}]"] or 0.0))
        enable, brake = self._switches()[j]
        lo, hi = self.stops[j]
        free = enable and not brake and reading.actuator_on and not reading.brake_on
        stops = (q[j] >= hi - STOP_MARGIN, q[j] <= lo + STOP_MARGIN)
        why = self.motion[j].sample(delta, v, load, free, self.period, stops)
        if why:
            raise HilFault(f"{self.name}: joint {j + 1}'s encoder {why}")

    def safe_state(self) -> bool:
        """Power stages off and brakes on at every card, now; repeated every period until every
        card's status confirms it or safe_timeout passes. Returns whether they confirmed."""
        end = time.perf_counter() + self.safe_timeout
        while True:
            try:  # nothing that goes wrong now may stop the repetition
                self._safe_round()
                self.allowed = self.deadline
                readings = self._read_cards(min(end, time.perf_counter() + self.deadline))
            except Exception:
                readings = []
                time.sleep(min(self.period, max(0.0, end - time.perf_counter())))
            if readings and all(not r.actuator_on and r.brake_on for r in readings):
                return True
            if time.perf_counter() >= end:
                return False
