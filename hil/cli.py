"""Hardware in the loop: run a system against joint cards on a CAN bus or emulated ones.

`hil run` paces a system file's Sampler in real time with a CAN gateway as its plant, `hil
emulate` plays the cards for another process, `hil console` attaches to a running loop."""
from __future__ import annotations

import argparse
import copy
import os
import sys
import time
from pathlib import Path

from cosim.cli import Parser, UsageError, dispatch
from cosim.cli.common import positive_seconds, positive_whole
from cosim.cli.run import add_run_options, execute_run, load_run, realtime_host

from .emulator import WATCHDOG_PERIODS, CardEmulator, Faults, FaultSpecError
from .gateway import profile_of
from .protocol import ProtocolError


def _gateways(spec):
    """The system's components that are CAN gateways (spec entries)."""
    import importlib

    from .gateway import Gateway
    found = []
    for name, c in spec.components.items():
        if c.python:
            module, _, attr = c.python.partition(":")
            try:
                cls = getattr(importlib.import_module(module), attr)
            except (ImportError, AttributeError):
                continue  # system.instantiate reports it
            if isinstance(cls, type) and issubclass(cls, Gateway):
                found.append(name)
    return found


def _plant(fmus: Path, name: str = "Plant_fmi2.fmu", parameters=None):
    from cosim.core.fmu import FMU
    path = fmus / name
    if not path.is_file():
        raise UsageError(f"{path} not found: the emulator runs the Plant FMU of `cosim build --robot` "
                         "(give --fmus DIR)")
    return FMU(path).instantiate("emulated-cards", parameters or {})


def cmd_run(args) -> int:
    spec, sc, stop, out = load_run(args)
    gateways = _gateways(spec)
    if not gateways:
        raise UsageError(f"{args.system} has no hil.gateway component: nothing talks to the cards")
    faults, bus = _bus(args)
    _free_run(args, spec, gateways)
    for name in gateways:
        spec.components[name].parameters.update(bus)
    if not args.emulate:
        _bus_opens(spec, gateways)
    plant = _plant(Path(args.fmus) if args.fmus else spec.fmu_dir) if args.emulate else None
    args.realtime = True
    realtime_host(args)
    held = {"trace": Trace(out / args.trace, 0 if args.emulate else bus.get("channel"))}
    setup = _setup(args, spec, sc, out, gateways, plant, bus, faults, held)
    after = _after(spec, out, gateways, held)
    import gc
    gc.collect()
    gc.freeze()    # what is loaded stays out of the collector's way,
    gc.disable()   # and no collection stops the loop (and the emulated cards) mid-cycle
    try:
        return execute_run(args, spec, sc, stop, out, setup, after)
    finally:
        gc.enable()
        gc.unfreeze()
        _release(held, plant)


def _bus(args) -> tuple:
    """The faults to inject and the bus of the run: --emulate's own virtual bus, or
    --interface/--channel (else python-can's configuration), with --bitrate."""
    if args.emulate and (args.interface or args.channel):
        raise UsageError("--emulate runs its own bus: give it or --interface/--channel, not both")
    faults = Faults.parse(args.fault) if args.fault else None
    if faults and not args.emulate:
        raise UsageError("--fault injects faults into emulated cards: it needs --emulate")
    bus = {"interface": "virtual", "channel": f"robocosim-emulated-{os.getpid()}"} if args.emulate else \
        {k: v for k, v in (("interface", args.interface), ("channel", args.channel)) if v}
    if args.bitrate:
        bus["bitrate"] = args.bitrate
    return faults, bus


FREE_RUN_402 = "--free-run: the emulated CiA 402 drives advance on SYNC only"


def _free_run(args, spec, gateways) -> None:
    """--free-run shapes emulated cards, the first gateway's; CiA 402 drives advance on SYNC."""
    if not args.free_run:
        return
    if not args.emulate:
        raise UsageError("--free-run runs the emulated cards on the wall clock: it needs --emulate")
    mapping = spec.components[gateways[0]].parameters.get("mapping")
    if mapping and profile_of(mapping) == "cia402":
        raise UsageError(FREE_RUN_402)


def _bus_opens(spec, gateways) -> None:
    """Refused before the run, in one sentence: a gateway with no CAN interface from the
    command line, its parameters or python-can's configuration, or one whose bus does not open
    (a vendor library missing, no such channel). Each is opened once and closed again."""
    from .protocol import BusConfigError, open_bus
    for name in gateways:
        p = spec.components[name].parameters
        try:
            open_bus({k: p[k] for k in ("interface", "channel", "bitrate") if p.get(k)}).shutdown()
        except BusConfigError as e:
            raise UsageError(f"{name}: {e}") from None


def _setup(args, spec, sc, out, gateways, plant, bus, faults, held):
    """What execute_run calls before the run: the trace on every gateway, the emulated cards,
    the console; returns the console's inbox (or None)."""
    from cosim.core.measures import cpu_times

    from .console import Console
    held["cpu"] = cpu_times()

    def setup(components, sampler):
        for name in gateways:
            components[name].listeners.append(held["trace"])
        if plant is not None:  # the cards of the first gateway, listening before it sends
            held["emulator"] = components[gateways[0]].emulator(plant, spec.period, bus, free_run=args.free_run,
                                                                faults=faults, watchdog=args.watchdog).start()
        if args.console:
            console = held["console"] = Console(sampler, sc.generator if sc else "generator", spec.joints)
            console.serve_socket(out / "console.sock")
            if sys.stdin.isatty() or args.console_stdin:
                console.serve_stdin()
            return console.inbox
        return None
    return setup


def _after(spec, out, gateways, held):
    """What execute_run calls after the run: hil_timing.csv, each gateway's summary, a safe
    state not confirmed (a failure: exit 1 where the run had ended well); how the run ended,
    for the console's clients."""
    from cosim.core.measures import cpu_times, steal_fraction

    def after(components, res, failure):
        steal = steal_fraction(held["cpu"], cpu_times())
        gws = [components[n] for n in gateways]
        _write_timing(out / "hil_timing.csv", gws, spec.period)
        for g in gws:
            print(_summary(g, spec.period, steal))
            if unconfirmed(g):
                print(f"hil run: {unconfirmed(g)}", file=sys.stderr)
        unsafe = any(unconfirmed(g) for g in gws)
        held["ended"] = f"{failure} (exit status {failure.exit_status})" if failure else \
            "ended, but the safe state was not confirmed (exit status 1)" if unsafe else \
            f"ended at t = {res.end_time:g} s (exit status 0)"
        return unsafe
    return after


def unconfirmed(g) -> str | None:
    """The sentence for a gateway whose devices did not confirm the safe state (None if they did)."""
    if g.safe is not False:
        return None
    return f"{g.name}: the {g.DEVICE}s did not confirm the safe state within {g.safe_timeout:g} s: check them"


def _release(held, plant) -> None:
    """The trace closed, the console's clients told how the run ended, the emulator stopped."""
    held["trace"].stop()
    if "console" in held:
        held["console"].close(held.get("ended", "ended in an error (hil run's output says which)"))
    if "emulator" in held:
        held["emulator"].stop()
    elif plant is not None:
        plant.terminate()


class Trace:
    """The CAN trace (.blf or .asc, python-can's writers): the frames in the order the gateway
    saw them, timestamps that never go backwards, written out every second so that a killed run
    loses at most its last second. Every frame is on `channel`: the one the user named (can0 is
    BLF's and ASC's channel 1, python-can's numbering), 0 for the emulated bus (the first
    channel; its name is no CAN channel), None: as the interface says."""

    def __init__(self, path: Path, channel=None):
        import can
        self.writer = can.Logger(str(path))
        self.channel = channel
        self.last = 0.0
        self.written = time.monotonic()

    def __call__(self, msg) -> None:
        if msg.timestamp < self.last or (self.channel is not None and msg.channel != self.channel):
            msg = copy.copy(msg)  # a reply stamped by its card before the gateway's last frame
            msg.timestamp = max(msg.timestamp, self.last)
            msg.channel = self.channel if self.channel is not None else msg.channel
        self.last = msg.timestamp
        self.writer(msg)
        if time.monotonic() - self.written >= 1.0:
            self.written = time.monotonic()
            getattr(self.writer, "_flush", lambda: None)()  # BLF: the container it holds
            self.writer.file.flush()

    def stop(self) -> None:
        self.writer.stop()


def _write_timing(path: Path, gateways, period: float, block: int = 65536) -> None:
    """hil_timing.csv: a row per sample, each gateway's per-cycle times, read from their
    Series a block at a time (a run of hours needs no more memory than a short one)."""
    import numpy as np
    series, scales, names = [], [], []
    for g in gateways:
        st = g.stats
        series += [st.reply, st.compute, st.codec, st.bits, st.bus_now, st.tx_errors, st.rx_errors]
        scales += [1e6, 1e6, 1e6, 100 / (g.protocol.bitrate * period), 1, 1, 1]
        # the bus state: 0 active, 1 warning, 2 passive, 3 bus-off (the last error frame's); the
        # error counters as the last error frame that carried them gave them (nan: none yet)
        names += [f"{g.name}.{x}" for x in ("reply_us", "compute_us", "codec_us", "bus_load_pct", "bus_state",
                                            "tx_errors", "rx_errors")]
    if not series:
        return
    # a stopped run's last cycle may lack its compute and codec times: those cells are nan
    n = min(min(len(g.stats.reply), len(g.stats.compute) + 1, len(g.stats.bits) + 1) for g in gateways)
    readers = [s.blocks(block) for s in series]
    pending = [np.empty(0) for _ in series]
    with open(path, "w") as f:
        f.write(",".join(f'"{x}"' for x in ["time"] + names) + "\n")
        for start in range(0, n, block):
            m = min(block, n - start)
            columns = [np.arange(start, start + m) * period]
            for j, scale in enumerate(scales):
                while len(pending[j]) < m:
                    more = next(readers[j], None)
                    if more is None:
                        pending[j] = np.concatenate([pending[j], np.full(m - len(pending[j]), np.nan)])
                        break
                    pending[j] = np.concatenate([pending[j], more])
                columns.append(pending[j][:m] * scale)
                pending[j] = pending[j][m:]
            np.savetxt(f, np.column_stack(columns), delimiter=",", fmt="%.6g")


def _summary(g, period: float, steal) -> str:
    st = g.stats
    if not st.reply:
        return f"{g.name}: no cycle completed"
    load = 100 / (g.protocol.bitrate * period)
    codec = st.codec.percentile(50) if st.codec else 0.0
    text = (f"{g.name}: request -> last reply p50 {st.reply.percentile(50):.0f} us, p99 "
            f"{st.reply.percentile(99):.0f} us, max {st.reply.max:.0f} us; gateway encode+decode p50 "
            f"{codec:.0f} us for {g.n} cards; bus load "
            f"{(st.bits.percentile(50) if st.bits else 0.0) * load:.1f} % at "
            f"{g.protocol.bitrate / 1e6:g} Mbit/s; {st.stale} stale replies")
    if st.error_frames:
        from .protocol import BUS_STATES
        text += f"; {st.error_frames} error frames, the bus at worst {BUS_STATES[st.bus_state]}"
        if st.counters:
            text += f" (error counters: transmit {st.counters[0]}, receive {st.counters[1]})"
    if st.stalls:
        text += (f"; {len(st.stalls)} host stalls (the replies on time, the gateway up to "
                 f"{st.stalls.max / 1e3:.1f} ms past its deadline)")
    if st.compute:
        text += f"; last reply -> voltages out p50 {st.compute.percentile(50):.0f} us"
    if steal is not None:
        text += f"; host CPU steal {100 * steal:.1f} %"
    return text


def cmd_emulate(args) -> int:
    import tempfile
    import time

    from .protocol import Protocol
    if bool(args.robot) == bool(args.fmus):
        raise UsageError("give --robot URDF or --fmus DIR")
    drives = bool(args.mapping) and profile_of(args.mapping) == "cia402"
    if drives and args.free_run:
        raise UsageError(FREE_RUN_402)
    with tempfile.TemporaryDirectory(prefix="hil-emulate-") as tmp:
        if args.robot:
            from cosim.fmi import build
            from cosim.robot import urdf as robot
            data = robot.load(args.robot, args.motors)
            build.build([build.Request("Plant", data.n, data.starts("Plant"))], tmp, (2,))
            fmus = Path(tmp)
        else:
            fmus = Path(args.fmus)
        plant = _plant(fmus)
        n = sum(1 for p in plant.ports if p.startswith("encoder["))
        bus = {k: v for k, v in (("interface", args.interface), ("channel", args.channel), ("bitrate", args.bitrate))
               if v}
        faults = Faults.parse(args.fault or [])
        if drives:
            from .drive402 import Cia402Profile, Drive402Emulator
            protocol = Cia402Profile.load(args.mapping, n)
            emulator = Drive402Emulator(plant, protocol, args.period, bus, faults=faults, watchdog=args.watchdog)
        else:
            protocol = Protocol(args.mapping, n)
            emulator = CardEmulator(plant, protocol, args.period, bus, free_run=args.free_run, faults=faults,
                                    watchdog=args.watchdog)
        emulator.on_trip = lambda text: print(f"hil emulate: {text}", flush=True)
        with emulator:
            clock = "on SYNC" if drives else "free-running" if args.free_run else "synchronous"
            print(f"hil emulate: {n} {'CiA 402 drives' if drives else 'cards'} (nodes "
                  f"{', '.join(str(j.node) for j in protocol.joints)}) on {bus or 'python-can config'}, {clock} "
                  f"at {args.period * 1e3:g} ms; Ctrl-C stops", flush=True)
            while emulator.error is None:
                time.sleep(0.2)
    print(f"hil emulate: {emulator.error}", file=sys.stderr)
    return 1


def cmd_replay(args) -> int:
    """The system's controller against the trace's sensor replies; exit 1 if its voltages differ."""
    from .replay import compare
    if not Path(args.trace).is_file():
        raise UsageError(f"{args.trace}: no such trace")
    spec, sc, stop, out = load_run(args)
    gateways = _gateways(spec)
    if not gateways:
        raise UsageError(f"{args.system} has no hil.gateway component to replay")
    for name in gateways:
        spec.components[name].python = "hil.replay:ReplayGateway"
        spec.components[name].parameters["trace"] = str(Path(args.trace).resolve())
    args.realtime = False
    held = {}

    def setup(components, sampler):
        held["gateway"] = components[gateways[0]]
    status = execute_run(args, spec, sc, stop, out, setup)
    if "gateway" not in held or status:
        return status
    result = compare(held["gateway"])
    print(f"hil replay: {result}")
    return 0 if result.first is None else 1


def cmd_dbc(args) -> int:
    from .protocol import Protocol, per_node_dbc
    if args.mapping and profile_of(args.mapping) != "aic":  # a CiA 402 trace decodes with its EDS (canopen)
        raise UsageError(f"{args.mapping} is a CiA 402 mapping: hil dbc writes the AIC cards' DBC")
    text = per_node_dbc(Protocol(args.mapping), _nodes(args.nodes))
    try:
        Path(args.out).write_text(text)
    except OSError as e:
        raise UsageError(f"-o {args.out}: {e.strerror}") from None
    return 0


def _nodes(text: str) -> list[int]:
    """1..N, or a list 1,2,5: each node once."""
    try:
        if ".." in text:
            lo, _, hi = text.partition("..")
            nodes = list(range(int(lo), int(hi) + 1))
        else:
            nodes = [int(x) for x in text.split(",")]
    except ValueError:
        raise UsageError(f"--nodes {text!r}: give 1..N or a list such as 1,2,5") from None
    if not nodes:
        raise UsageError(f"--nodes {text!r}: no nodes (1..N counts up)")
    if len(set(nodes)) != len(nodes):
        raise UsageError(f"--nodes {text!r}: each node once")
    return nodes


def cmd_console(args) -> int:
    from .console import attach
    return attach(args.socket)


def add_watchdog(p) -> None:
    """The emulated cards' watchdog, for `hil emulate` and `hil run --emulate` alike."""
    p.add_argument("--watchdog", type=lambda t: positive_whole(t, "must be a positive whole number of periods"),
                   default=WATCHDOG_PERIODS, metavar="N",
                   help=f"emulated cards: periods without a voltage before a card trips (default {WATCHDOG_PERIODS})")


def parser() -> Parser:
    p = Parser(prog="hil", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a system against the joint cards, paced in real time")
    add_run_options(r)
    r.add_argument("--interface", help="python-can interface (socketcan, pcan, udp_multicast, ...); "
                                       "default: python-can's configuration")
    r.add_argument("--channel", help="python-can channel (can0, ...)")
    r.add_argument("--bitrate", type=int, help="bit/s (default: the mapping's bitrate, 1 Mbit/s for the AIC cards)")
    r.add_argument("--emulate", action="store_true", help="emulated cards on a virtual bus, in this process")
    r.add_argument("--free-run", action="store_true", help="the emulated cards run on the wall clock")
    add_watchdog(r)
    r.add_argument("--fault", action="append", help="inject a fault into the emulated cards (repeat it for "
                   "several): drop=P and delay=S from start=T, silent=NODE@T, stuck=NODE@T, corrupt=NODE@T, "
                   "bus_off=T, seed=N (T in s of simulated time)")
    r.add_argument("--rt-priority", type=int, metavar="P", help="SCHED_FIFO priority P and mlockall")
    r.add_argument("--cpu", type=int, metavar="N", help="run on CPU N alone (affinity)")
    r.add_argument("--trace", default="can.blf", help="the CAN trace in the output folder (.blf or .asc)")
    r.add_argument("--console", action="store_true",
                   help="commands on stdin (a terminal) and on DIR/console.sock (hil console)")
    r.add_argument("--console-stdin", action="store_true", help=argparse.SUPPRESS)
    r.set_defaults(func=cmd_run)

    e = sub.add_parser("emulate", help="emulate the joint cards of a robot on a CAN bus")
    e.add_argument("--robot", help="URDF (builds its Plant FMU)")
    e.add_argument("--motors", help="drive data (default: <robot>.motors.toml)")
    e.add_argument("--fmus", help="folder with Plant_fmi2.fmu instead of --robot")
    e.add_argument("--interface", help="python-can interface (default: python-can's configuration)")
    e.add_argument("--channel", help="python-can channel (udp_multicast: default 239.74.163.2, IPv4)")
    e.add_argument("--bitrate", type=int, help="bit/s (default: the mapping's)")
    e.add_argument("--mapping", help="the cards' protocol and nodes (default: hil/aic.toml)")
    e.add_argument("--period", type=positive_seconds, default=0.01, help="s, the Sampler's period")
    e.add_argument("--free-run", action="store_true", help="advance on the wall clock, not per request")
    e.add_argument("--fault", action="append", help="as for hil run")
    add_watchdog(e)
    e.set_defaults(func=cmd_emulate)

    y = sub.add_parser("replay", help="re-run the controller offline against a recorded trace's sensor replies")
    y.add_argument("trace", help="the run's can.blf or can.asc")
    add_run_options(y)
    y.set_defaults(func=cmd_replay)

    d = sub.add_parser("dbc", help="the cards' DBC with per-node messages expanded, for cantools and analysers")
    d.add_argument("--mapping", help="the cards' protocol (default: hil/aic.toml)")
    d.add_argument("--nodes", required=True, help="the card nodes: 1..N or a list 1,2,5")
    d.add_argument("-o", "--out", required=True, help="the DBC file to write")
    d.set_defaults(func=cmd_dbc)

    c = sub.add_parser("console", help="attach to a running `hil run --console`")
    c.add_argument("socket", help="DIR/console.sock of the run")
    c.set_defaults(func=cmd_console)
    return p


def main(argv=None) -> int:
    return dispatch(parser, argv, "hil", (ProtocolError, FaultSpecError))  # BusConfigError too


if __name__ == "__main__":
    sys.exit(main())
