"""Joint cards emulated: the Plant FMU behind the cards' CAN protocol, one emulated card per
joint, so that every HIL path runs without hardware (python-can's virtual bus in one process,
udp_multicast across processes, or a real interface).

Synchronous mode (the default): the plant advances by one period at each new cycle's sensor
request, with the voltages received during the cycle before, and every card replies with what
its encoder latched: exactly the order of `cosim run`, so a HIL run against the emulator equals
the simulation but for the voltage frames' 1 mV resolution. Free-running mode advances the
plant on the wall clock, as real cards do.

Lockstep (synchronous mode with the gateway in the same process, on the virtual bus): the
gateway waits until the emulator has handled every frame it sent (`settle`), not for a time,
and the cards answer in zero time on the bus's clock: a reply is stamped with its request's
timestamp (plus an injected delay). Nothing then depends on how busy the host is, and a
deadline is judged on the frames' timestamps, as the gateway judges real cards.

A card's watchdog: no VoltageSet for 3 periods switches its power stage off and applies its
brake until a ClearFault command; periods of the plant, and outside lockstep also of the wall
clock, so that cards whose gateway was killed still trip. The bits on the wire are counted (frame_bits) for the bus load.
Faults are injected by `Faults`."""
from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass

from .protocol import Protocol, frame_bits, open_bus

WATCHDOG_PERIODS = 3


class FaultSpecError(ValueError):
    """A --fault option that does not parse."""


@dataclass
class Faults:
    """What goes wrong, and from when (plant time, s). Nodes are card nodes."""
    drop: float = 0.0                  # probability that a reply is lost (from `start`)
    delay: float = 0.0                 # s before every reply (from `start`)
    start: float = 0.0                 # t from which drop and delay apply
    silent: tuple | None = None        # (node, t): the card stops replying from t
    stuck: tuple | None = None         # (node, t): the card's encoder stops counting from t
    corrupt: tuple | None = None       # (node, t): the card's encoder reports garbage from t
    bus_off: float | None = None       # t: every card goes off the bus
    seed: int = 0

    @classmethod
    def parse(cls, texts: list[str]) -> "Faults":
        """From `--fault` options: drop=0.05, delay=0.004, start=1, silent=2@1.5, stuck=1@2,
        corrupt=2@3, bus_off=4, seed=7."""
        f = cls()
        for text in texts:
            key, _, value = text.partition("=")
            key = key.strip().replace("-", "_")
            if key not in cls.__dataclass_fields__ or not value:
                raise FaultSpecError(f"--fault {text!r}: one of {', '.join(cls.__dataclass_fields__)}=VALUE")
            try:
                if key in ("silent", "stuck", "corrupt"):
                    node, _, t = value.partition("@")
                    setattr(f, key, (int(node), float(t or 0)))
                else:
                    setattr(f, key, int(value) if key == "seed" else float(value))
            except ValueError:
                raise FaultSpecError(f"--fault {text!r}: {key} takes "
                                 f"{'NODE@TIME' if key in ('silent', 'stuck', 'corrupt') else 'a number'}") from None
        return f


class Card:
    """What one card holds."""

    def __init__(self, node: int, joint: int):
        self.node, self.joint = node, joint
        self.voltage = 0.0
        self.enable, self.brake = True, False
        self.since_voltage = 0
        self.last_voltage = None  # when the last VoltageSet came (wall clock), once one came
        self.watchdog = False
        self.stuck_at = None


class CardEmulator:
    """The cards of one robot on one bus, in a thread of their own."""

    def __init__(self, plant, protocol: Protocol, period: float, bus_config: dict | None = None,
                 free_run: bool = False, faults: Faults | None = None, start_time: float = 0.0,
                 watchdog: int = WATCHDOG_PERIODS, clock=time.perf_counter):
        self.plant = plant  # a cosim Component with the Plant's ports, not yet initialized
        self.protocol = protocol
        self.period = period
        self.bus_config = bus_config or {}
        self.free_run = free_run
        self.watchdog_periods = watchdog
        self.clock = clock  # outside lockstep the cards' wall clock, perf_counter's scale (a test's own)
        self.faults = faults or Faults()
        self.t = start_time
        self.cards = {joint.node: Card(joint.node, j) for j, joint in enumerate(protocol.joints)}
        self.bits = 0
        self.cycles = 0
        self.error = None
        self.lockstep = False
        self.handled = 0    # frames received and acted on
        self.sent = 0       # frames sent
        self._settled = threading.Condition()
        self._stamp = None  # lockstep: the timestamp of the request being answered
        self.on_trip = None  # called with a sentence when a card's watchdog trips
        self._rng = random.Random(self.faults.seed)
        self._stop = threading.Event()
        self._sequence = None
        n = len(protocol.joints)
        self._set = plant.writer([f"{k}[{j}]" for k in ("voltage", "enable", "brake") for j in range(1, n + 1)])
        self._get = plant.reader([f"{k}[{j}]" for k in ("encoder", "index") for j in range(1, n + 1)])

    def bus_options(self) -> dict:
        """Lockstep stamps frames itself: the virtual bus must keep the stamps."""
        config = {"bitrate": int(self.protocol.bitrate), **self.bus_config}
        return {**config, "preserve_timestamps": True} if self.lockstep else config

    def settle(self, sent: int, timeout: float = 60.0) -> tuple[str | None, int]:
        """Lockstep: wait until every one of the `sent` frames of the gateway was handled;
        returns (the emulator's failure or None, the frames it has sent). The timeout only
        guards against a hang: it is no deadline."""
        with self._settled:
            self._settled.wait_for(lambda: self.handled >= sent or self.error is not None, timeout)
            if self.error is None and self.handled < sent:
                return f"no answer to {sent - self.handled} frame(s) within {timeout:g} s", self.sent
            return self.error, self.sent

    def _done(self, received: int = 1) -> None:
        with self._settled:
            self.handled += received
            self._settled.notify_all()

    def _fail(self, e: Exception) -> None:
        with self._settled:
            self.error = f"{type(e).__name__}: {e}"
            self._settled.notify_all()

    def _stamp_now(self) -> float:
        """The timestamp of a frame sent now: the request's, in lockstep (zero time on the bus)."""
        return self._stamp if self.lockstep and self._stamp is not None else time.time()

    def start(self) -> "CardEmulator":
        self.plant.initialize(self.t, self.period)
        self.bus = open_bus(self.bus_options())
        self._thread = threading.Thread(target=self._run, name="card-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.bus.shutdown()
        self.plant.terminate()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # -- the cards' loop
    def _run(self):
        """Free-running cards take the frames stamped before a period's end in that period, even
        when this thread comes late (the host, the GIL): real cards have a CPU of their own."""
        try:
            tick, held = self.clock() + self.period, None
            while not self._stop.is_set():
                msg = held or self.bus.recv(timeout=max(0.0, tick - self.clock()) if self.free_run else self.period)
                due = self.free_run and self.clock() >= tick
                held = msg if due and msg is not None and self._arrival(msg.timestamp) > tick else None
                if msg is not None and held is None:
                    self._handle(msg)
                    self._done()
                elif due:
                    self._advance()
                    tick += self.period
                if not self.free_run and not self.lockstep:
                    self._wall_watchdog(self.clock() if msg is None else self._arrival(msg.timestamp))
        except Exception as e:  # the gateway, the test or `hil emulate` hears of it
            self._fail(e)

    def _arrival(self, timestamp: float) -> float:
        """When a frame came, on the cards' clock (the scale of perf_counter), from its stamp
        (time.time()'s); now for a bus that stamps on a clock of its own (a device's uptime)."""
        now = self.clock()
        stamp = timestamp - (time.time() - time.perf_counter())
        return stamp if abs(stamp - now) < 60.0 else now

    def _wall_watchdog(self, now: float) -> None:
        """Synchronous cards whose gateway stopped sending anything still trip on time; `now` is
        when the frame just handled came (frames waiting for this thread came on time)."""
        for c in self.cards.values():
            if c.enable and not c.watchdog and c.last_voltage is not None and \
                    now - c.last_voltage >= self.watchdog_periods * self.period:
                self._trip(c)

    def _trip(self, card) -> None:
        card.watchdog = True
        if self.on_trip is not None:
            self.on_trip(f"card {card.node} (joint {card.joint + 1}): watchdog tripped at t = {self.t:g} s, "
                         "power stage off, brake on")

    def _handle(self, msg):
        p = self.protocol
        self.bits += frame_bits(len(msg.data))
        fid = msg.arbitration_id
        self._stamp = msg.timestamp
        if self._off_bus():
            return  # a card off the bus hears nothing either
        if p.sync and fid == p.frame_id("sync", 0):
            self._cycle(p.codec["sync"].decode(msg.data)[p.signal["sequence"]], list(self.cards.values()))
            return
        for role in ("request", "command", "voltage"):
            node = p.node_of(role, fid)
            if node in self.cards:
                card = self.cards[node]
                values = p.codec[role].decode(msg.data)
                if role == "request":
                    self._cycle(values[p.signal["sequence"]], [card])
                elif role == "command":
                    card.enable = bool(values[p.signal["actuator_on"]])
                    card.brake = bool(values[p.signal["brake_apply"]])
                    if values.get(p.signal["clear_fault"]):
                        card.watchdog, card.since_voltage, card.last_voltage = False, 0, None
                elif not card.watchdog:
                    card.voltage = p.joints[card.joint].polarity * values[p.signal["voltage"]]
                    card.since_voltage = 0
                    card.last_voltage = self._arrival(msg.timestamp)
                return

    def _cycle(self, sequence, cards):
        """A sensor request: a new cycle advances the plant first (synchronous mode)."""
        if sequence != self._sequence:
            if self._sequence is not None and not self.free_run:
                self._advance()
            self._sequence = sequence
        for card in cards:
            self._reply(card, sequence)

    def _advance(self):
        """One period of the plant under the voltages held, and the watchdogs."""
        cards = sorted(self.cards.values(), key=lambda c: c.joint)
        for c in cards:
            c.since_voltage += 1
            if c.since_voltage >= self.watchdog_periods and c.enable and not c.watchdog:
                self._trip(c)
        self._set([c.voltage for c in cards] + [c.enable and not c.watchdog for c in cards] +
                  [c.brake or c.watchdog for c in cards])
        self.plant.step(self.t, self.period)
        self.t += self.period
        self.cycles += 1

    def _off_bus(self) -> bool:
        return self.faults.bus_off is not None and self.t >= self.faults.bus_off

    def _reading(self, card):
        """(count, index) that the card reports now, faults applied; None if it stays silent."""
        f = self.faults
        if self._off_bus() or \
                (f.silent and f.silent[0] == card.node and self.t >= f.silent[1]) or \
                (f.drop and self.t >= f.start and self._rng.random() < f.drop):
            return None
        values = self._get()
        n = len(self.cards)
        count, index = values[card.joint], values[n + card.joint]
        if f.stuck and f.stuck[0] == card.node and self.t >= f.stuck[1]:
            card.stuck_at = count if card.stuck_at is None else card.stuck_at
            count = card.stuck_at
        if f.corrupt and f.corrupt[0] == card.node and self.t >= f.corrupt[1]:
            count ^= 0x5A5A5A5A
        if f.delay and self.t >= f.start and not self.lockstep:
            time.sleep(f.delay)
        return count, index

    def _latency(self) -> float:
        """Lockstep: the injected delay, as time on the bus's clock."""
        f = self.faults
        return f.delay if f.delay and self.t >= f.start else 0.0

    def _reply(self, card, sequence):
        import can
        p, s = self.protocol, self.protocol.signal
        reading = self._reading(card)
        if reading is None:
            return
        count, index = reading
        data = p.codec["reply"].encode({
            s["encoder"]: count, s["index"]: int(index), s["actuator_on"]: int(card.enable and not card.watchdog),
            s["brake_on"]: int(card.brake or card.watchdog), s["fault"]: 0, s["watchdog"]: int(card.watchdog),
            s["sequence"]: sequence})
        msg = can.Message(arbitration_id=p.frame_id("reply", card.node), data=data, is_extended_id=False,
                          timestamp=self._stamp_now() + (self._latency() if self.lockstep else 0.0))
        self.bus.send(msg)
        self.sent += 1
        self.bits += frame_bits(len(data))
