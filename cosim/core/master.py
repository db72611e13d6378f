"""The master algorithm: the paper's Sampler.

Every sample t_k = k h it
1. runs the scenario's commands that are due;
2. moves values along the connections in port order: an output is read only once every input
   it depends on directly (the components' declared ModelStructure) has been written, so a
   sensor value read at t_k reaches the voltage applied at t_k, as on the robot. Outputs that
   depend on no input (the plant's encoders) come first: that breaks the loop;
3. records a row of the chosen signals;
4. steps every component from t_k to t_k + h (the plant integrates under zero-order hold,
   the discrete blocks latch their state).

In Jacobi mode step 2 reads every output before writing any input: each block then sees the
values of the previous sample from blocks that feed it directly, one sample of delay per
block, as masters that exchange values only between steps (FMPy's SSP simulation) do.
"""
from __future__ import annotations

import contextlib
import gc
import math
import os
import signal
import sys
import threading
import time
from collections import defaultdict
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .component import Component, ComponentError, ConfigurationError, Stopped, TerminateRequested, convert
from .joints import check_move
from .names import vector_elements
from .realtime import RealTime

PORT_ORDER, JACOBI = "port-order", "jacobi"
#: the longest the unpaced compiled cycle runs before the Python side (the results sink, the
#: console's commands, signals) runs again; a paced one runs the whole run in one thread of its
#: own, the console's commands in it between its runs of samples, the sink fed beside it
#: (_CompiledLoop). The scenario's commands are the cycle's own writes at their samples.
PACED_SECONDS = 0.2
#: how soon a console command reaches a paced compiled run (the drainer looks at the inbox)
CONSOLE_SECONDS = 0.1
#: a run without a sink keeps its samples in memory (the Results it returns): a bound on them
MAX_RESULTS_BYTES = 4 * 2 ** 30


class StopRequests:
    """While a run goes (in the main thread): SIGINT and SIGTERM only note that a stop was
    asked for, and the loop stops after the sample in which it came, so that no component
    call or results write is cut in the middle. The previous handlers are restored after.
    Nested requests share what they noted (the command's around its writes and the Sampler's
    around its loop): a signal just before the loop stops it, one just after is still
    `pending` for the command."""

    pending = None  # the signal noted and not yet acted on
    _depth = 0

    def __init__(self):
        self._previous = {}

    def __enter__(self):
        if StopRequests._depth == 0:
            StopRequests.pending = None
        StopRequests._depth += 1
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) not in (signal.SIG_IGN, None):
                    self._previous[sig] = signal.signal(sig, self._note)
        return self

    @staticmethod
    def _note(signum, frame):
        """The first signal is noted; one that comes while it is still pending (a component's
        call that never returns holds the loop) ends the process at once, as it would have."""
        if StopRequests.pending is not None:
            os.write(2, f"cosim: a second {signal.Signals(signum).name}: stopping at once (the rows "
                        "written so far are kept)\n".encode())
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
        StopRequests.pending = signum

    @staticmethod
    def note(signum: int) -> None:
        """A signal noted elsewhere (the command's handler, whose exception Python dropped): the
        loop stops for it as for its own."""
        if StopRequests.pending is None:
            StopRequests.pending = signum

    def check(self):
        signum, StopRequests.pending = StopRequests.pending, None
        if signum is not None:
            raise Stopped.by_signal(signum)

    def __exit__(self, *exc):
        StopRequests._depth -= 1
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


class AlgebraicLoop(ConfigurationError):
    """The direct-feedthrough graph has a cycle."""


class RunError(ComponentError):
    """A run that stopped early (a component failed, or a signal); `results` holds the samples
    computed before, `exit_status` is what a command exits with (1, or 128 + the signal)."""

    def __init__(self, message: str, results, exit_status: int = 1):
        super().__init__(message)
        self.results = results
        self.exit_status = exit_status


@dataclass
class Connection:
    source: str
    output: str
    target: str
    input: str

    def __str__(self):
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


def _elements(comp: Component, port: str) -> list[str]:
    found = vector_elements(comp.ports, port)
    if not found:
        raise ConfigurationError(f"{comp.name} has no port {port!r}")
    return found


def expand(components: dict[str, Component], connections) -> list[Connection]:
    """Check the connections and expand vector ones into scalars."""
    out, into = [], {}
    for source, output, target, input_ in connections:
        src, dst = components[source], components[target]
        outs, ins = _elements(src, output), _elements(dst, input_)
        where = f"{source}.{output} -> {target}.{input_}"
        if len(outs) != len(ins):
            raise ConfigurationError(f"connection {where}: {len(outs)} elements into {len(ins)}")
        for o, i in zip(outs, ins):
            po, pi = src.ports[o], dst.ports[i]
            if po.causality != "output":
                raise ConfigurationError(f"connection {where}: {source}.{o} is an {po.causality}, not an output")
            if pi.causality != "input":
                raise ConfigurationError(f"connection {where}: {target}.{i} is an {pi.causality}, not an input")
            if po.type != pi.type:
                raise ConfigurationError(f"connection {where}: type mismatch, {source}.{o} is {po.type} "
                                     f"and {target}.{i} is {pi.type}")
            if (target, i) in into:
                raise ConfigurationError(f"{target}.{i} has two connections: {into[(target, i)]} and "
                                     f"{source}.{o} -> {target}.{i}")
            c = Connection(source, o, target, i)
            into[(target, i)] = c
            out.append(c)
    return out


def ranks(components: dict[str, Component], connections: list[Connection]) -> dict[tuple[str, str], int]:
    """The port-order rank of every connected output: 0 if it depends on no connected input,
    else one more than the outputs feeding the inputs it depends on. Refuses a cycle."""
    feeding = {(c.target, c.input): (c.source, c.output) for c in connections}
    outputs = {(c.source, c.output) for c in connections}
    # output -> the outputs it waits for
    waits = {o: [feeding[(o[0], i)] for i in components[o[0]].dependencies().get(o[1], ())
                 if (o[0], i) in feeding] for o in outputs}
    rank: dict = {}
    state: dict = {}

    def visit(node, path):
        if state.get(node) == "done":
            return rank[node]
        if state.get(node) == "active":
            cycle = path[path.index(node):] + [node]
            text = " -> ".join(f"{c}.{p}" for c, p in cycle)
            raise AlgebraicLoop(f"algebraic loop: {text} (each output depends directly on the "
                                "next one's inputs; break it with a block that has no feedthrough)")
        state[node] = "active"
        r = 0
        for up in waits.get(node, ()):
            r = max(r, visit(up, path + [node]) + 1)
        state[node] = "done"
        rank[node] = r
        return r

    for o in sorted(outputs):
        visit(o, [])
    return rank


class Sampler:
    """Runs a system of components."""

    def __init__(self, components: dict[str, Component], connections, period: float,
                 algorithm: str = PORT_ORDER, native: bool = True):
        if algorithm not in (PORT_ORDER, JACOBI):
            raise ComponentError(f"unknown algorithm {algorithm!r} ({PORT_ORDER} or {JACOBI})")
        if not period > 0:
            raise ComponentError(f"the period must be positive, not {period}")
        self.components = components
        self.period = float(period)
        self.algorithm = algorithm
        self.native = native  # compile the cycle when every component is an FMU
        self.connections = expand(components, connections)
        rank = ranks(components, self.connections)  # refuses loops in both algorithms
        if algorithm == JACOBI:
            rank = {o: 0 for o in rank}
        self.order = sorted(rank, key=lambda o: (rank[o], o))
        self.plan = self._plan(rank)
        self.calls = self._calls(self.plan)

    def _plan(self, rank):
        """The exchange: one read per (rank, component), then one write per (rank, target
        component). Each entry is (kind, component, ports, slots of the value buffer)."""
        slot = {}
        by_group = defaultdict(list)
        for o in self.order:
            by_group[(rank[o], o[0])].append(o[1])
        reads = defaultdict(list)
        for (r, comp), ports in sorted(by_group.items()):
            reads[r].append(("read", comp, ports, list(range(len(slot), len(slot) + len(ports)))))
            for p in ports:
                slot[(comp, p)] = len(slot)
        writes = defaultdict(list)
        targets = defaultdict(list)
        for c in self.connections:
            targets[(rank[(c.source, c.output)], c.target)].append(c)
        for (r, target), conns in sorted(targets.items()):
            writes[r].append(("write", target, [c.input for c in conns],
                              [slot[(c.source, c.output)] for c in conns]))
        self.slots = len(slot)
        return [e for r in sorted(set(reads) | set(writes)) for e in reads[r] + writes[r]]

    def _calls(self, plan) -> list[tuple[str, Callable[[], None]]]:
        """The plan as Python calls, each naming the component it calls."""
        buf = [None] * self.slots

        def read_call(read, offset):
            def call():
                values = read()
                buf[offset:offset + len(values)] = values
            return call

        def write_call(write, indices):
            return lambda: write([buf[i] for i in indices])

        return [(comp, read_call(self.components[comp].reader(ports), slots[0]) if kind == "read"
                 else write_call(self.components[comp].writer(ports), slots))
                for kind, comp, ports, slots in plan]

    def exchange(self) -> None:
        """Step 2 of the cycle: move the values along the connections."""
        for _, call in self.calls:
            call()

    def run(self, stop_time: float, record: Sequence[tuple[str, str]] = (),
            scenario=None, progress: Callable[[float], None] | None = None, start_time: float = 0.0,
            profile: bool = False, realtime: bool = False,
            sink=None, inbox=None):
        """Run from start_time to stop_time; returns the recorded Results. With profile, the
        results carry `timing` (every call of every sample timed); with realtime, samples are
        paced to the wall clock and the results carry `pacing`: the compiled cycle paces in C
        (native.Pacing: absolute deadlines on CLOCK_MONOTONIC, lateness counted there) in one
        thread of its own, the commands run in it, while this one hands its rows to the sink,
        the Python loop with measures.Pacer; Python's garbage collector is off while it runs.
        realtime may be a realtime.RealTime (--rt-priority, --cpu): the cycle's thread takes
        them, or this one for the Python loop. A sink (results.ResultsFile or ParquetFile)
        gets the rows as the run goes, every second of wall time, from a buffer of bounded
        size: a killed run loses at most its last second, and memory does not grow with the
        run; the results are then the sink's (read from the file). inbox (a queue.Queue of
        functions: a console's commands) is emptied at the start of every sample, each
        function called there (in the cycle's thread, paced compiled).

        SIGINT or SIGTERM ends the run after the sample in which it arrived, in the Python loop
        and the compiled cycle alike; that and any failure come as a RunError that says when,
        holds the samples before it and the exit status a command should give. A component
        that asks to terminate (FMI's terminateSimulation) ends the run as FMPy does: every
        component finishes the step, a last row is recorded at the time it stopped, and the
        RunError has exit status 0."""
        run = _Run(self, stop_time, record, scenario, start_time, profile, realtime, sink)
        run.inbox, run.progress = inbox, progress
        if run.host is not None and not run.loop.paces:
            run.host.apply()  # the Python loop runs its samples here
        with StopRequests() as stop, _collector_off(bool(realtime)):
            try:
                for comp in run.components:
                    comp.initialize(start_time, self.period)
                stop.check()  # asked for before the run: no sample
                while run.current <= run.steps:
                    run.sample()
                    if run.requests:
                        raise run.stopped()
                    run.rows.offer()
                    if progress is not None:
                        progress(run.time(min(run.current, run.steps)))
                    stop.check()
            except KeyboardInterrupt as e:  # ours, or one raised before the handlers were in place
                why, status = (str(e), e.exit_status) if isinstance(e, Stopped) else ("interrupted", 130)
                if not run.requests:
                    why += f" at t = {run.time(run.current):g} s"
                raise RunError(why, run.results(), status) from None
            except Exception as e:  # a Python component may raise anything: keep what was computed
                text = str(e) if isinstance(e, (ComponentError, TerminateRequested)) else f"{type(e).__name__}: {e}"
                raise RunError(f"at t = {run.time(run.current):g} s: {text}", run.results()) from None
            finally:
                shutdown = _terminate_all(run.components)
                stopping = sys.exc_info()[1]
                if shutdown and isinstance(stopping, RunError):  # said after the cause
                    stopping.args = (f"{stopping}; then {shutdown}",)
                    shutdown = None
        if shutdown:
            raise RunError(f"at the end of the run: {shutdown}", run.results())
        return run.results()

    def _record_readers(self, record):
        """One read per component of the recorded signals, each with the columns it fills
        (the compiled cycle has its own; the Python loop and a last row use these)."""
        by_comp = defaultdict(list)
        for k, (c, p) in enumerate(record):
            if c not in self.components:
                raise ComponentError(f"record: no component {c!r}")
            self.components[c].port(p)  # refuses an unknown one
            by_comp[c].append((k, p))
        return [(self.components[c].reader([p for _, p in items]), [k for k, _ in items])
                for c, items in by_comp.items()]

    def record_kinds(self, record) -> list[str]:
        """How each recorded signal is kept: Real (a float64 holds it), Int64, UInt64, String
        or Binary (kept exact beside the floats). An unknown one is Real here: run refuses it."""
        ports = [getattr(self.components.get(c), "ports", {}).get(p) for c, p in record]
        return [_record_kind(port) if port is not None else "Real" for port in ports]

    def steps(self, start_time: float, stop_time: float, signals: int, sink=None) -> int:
        """The number of steps to stop_time, refused if it is no whole number of periods or
        would record more than MAX_RESULTS_BYTES in memory, or more than the sink has room for
        (a float64 per value: a CSV row takes more)."""
        h = self.period
        if not (math.isfinite(stop_time) and math.isfinite(start_time)):
            raise ConfigurationError(f"the stop time {stop_time:g} s is not finite")
        steps = int(round((stop_time - start_time) / h))
        if steps < 1 or abs(start_time + steps * h - stop_time) > 1e-9 * max(1.0, stop_time):
            after = f"the start time {start_time:g} s plus " if start_time else ""
            raise ConfigurationError(f"the stop time {stop_time:g} s is not {after}a positive multiple of "
                                     f"the period {h:g} s")
        size = (steps + 1) * (signals + 1) * 8
        limit, where = (MAX_RESULTS_BYTES, "that are kept in memory") if sink is None else sink.room()
        if limit is not None and size > limit:
            raise ConfigurationError(
                f"a run to {stop_time:g} s at a period of {h:g} s is {steps + 1:.3g} samples: "
                f"{size / 2 ** 30:.3g} GiB of results, more than the {limit / 2 ** 30:.3g} GiB {where} "
                "(record fewer signals, or run in parts)")
        return steps

    def native_cycle(self, record):
        """The compiled cycle, if every component is an FMU and it builds here; else None."""
        if not self.native:
            return None
        from .native import NativeCycle
        try:
            return NativeCycle(self, record)
        except LookupError:
            return None


class _Run:
    """One run of a Sampler: what it records (a Recorder), the scenario's commands, the loop
    that advances the samples (a Python one or the compiled cycle: one shape), the timing,
    and where it is (`current`, the sample being computed)."""

    def __init__(self, sampler: Sampler, stop_time, record, scenario, start_time, profile, realtime, sink):
        from .results import Recorder
        freed = [c.name for c in sampler.components.values() if getattr(c, "freed", False)]
        if freed:
            raise ConfigurationError(f"{', '.join(freed)}: freed at the end of an earlier run (an FMU "
                                     "runs once unless reusable, as a sweep's are: instantiate it again)")
        self.sampler, self.start_time, self.h = sampler, start_time, sampler.period
        self.steps = sampler.steps(start_time, stop_time, len(record), sink)
        self.readers = sampler._record_readers(record)
        exact = [k for k, kind in enumerate(sampler.record_kinds(record)) if kind != "Real"]
        self.rows = Recorder([f"{c}.{p}" for c, p in record], self.steps + 1, exact, sink)
        self.components = list(sampler.components.values())
        self.requests: list[TerminateRequested] = []  # components that asked to end the run
        self.steppers = [_stepper(c, self.requests) for c in self.components]
        cycle = sampler.native_cycle(record)
        self.loop = (_PythonLoop(self, profile) if cycle is None else _CompiledLoop(self, cycle, profile))
        writes = _scenario_writes(sampler.components, scenario, sampler.connections) if scenario else []
        # those due after the last sample never run: not planned either (however far off)
        writes = [w for w in writes if w.time <= self.time(self.steps) + 1e-9 * self.h]
        # the commands the compiled cycle runs itself, at their samples; the rest in Python
        self.actions = [(w.time, w.action(sampler.components)) for w in self.loop.compile(writes)]
        self.next_action = 0
        self.pacer = self.loop.pacer() if realtime else None  # in C for the compiled cycle
        self.host = realtime if isinstance(realtime, RealTime) else None
        self.inbox = None  # a console's commands
        self.progress = None  # called with the time reached (a paced compiled run: by the drainer)
        self.current = 0

    def time(self, k: int) -> float:
        return self.start_time + k * self.h

    def sample(self) -> None:
        """The commands due at the current sample, then the loop from it: one sample paced by
        the Python loop, else up to the next scenario command. A paced compiled run goes on to
        its end (or a stop) at once, its commands run in the cycle's thread (_CompiledLoop.paced)."""
        if self.pacer is not None and self.loop.paces:
            self.loop.paced()
            return
        k = self.current
        if self.pacer is not None:
            self.pacer.wait(k)
        self.commands()
        n = 1 if self.pacer is not None else self.stretch()
        self.current = k + self.loop.advance(k, n)

    def commands(self) -> None:
        """The commands due at the current sample: the console's (the inbox), then the scenario's
        that run in Python (all in the Python loop; in the compiled cycle those it cannot run)."""
        inbox, t = self.inbox, self.time(self.current)
        while inbox is not None and not inbox.empty():
            inbox.get_nowait()()
        while self.next_action < len(self.actions) and self.actions[self.next_action][0] <= t + 1e-9 * self.h:
            self.actions[self.next_action][1]()
            self.next_action += 1

    def next_command(self) -> float | None:
        """When the next scenario command in Python is due, or None (also read from the drainer's thread)."""
        i = self.next_action
        return self.actions[i][0] if i < len(self.actions) else None

    def stretch(self) -> int:
        """How many samples the compiled cycle may run from the current one: up to the next
        scenario command in Python, at least one."""
        return _samples_until(self.current, self.steps, self.next_command(), self.start_time, self.h)

    def stopped(self) -> Stopped:
        """A component asked to terminate: the last row, what the components hold when they
        stopped, and the Stopped that ends the run (exit status 0)."""
        stopped_at = _stop_time(self.requests[0], self.time(self.current), self.start_time, self.h)
        if self.rows.count <= self.steps:
            self.rows.record(stopped_at, self.readers)
        return Stopped(f"{self.requests[0]} at t = {stopped_at:g} s", 0)

    def results(self):
        """Every row recorded, with the timing and the pacing."""
        r = self.rows.results()
        r.timing = self.loop.timing(self.rows.count)
        r.pacing = self.pacer
        return r


class _PythonLoop:
    """The Sampler's plan as Python calls, one sample per advance (no step after the last);
    paced by the Python Pacer, one sample at a time."""

    paces = False

    def pacer(self):
        from .measures import Pacer
        return Pacer(self.run.h)

    def __init__(self, run: _Run, profile: bool):
        from .measures import Profile
        self.run, s = run, run.sampler
        labels = [f"{kind} ({len(ports)})" for kind, _, ports, _ in s.plan]
        self.profile = Profile([c for c, _ in s.calls], list(s.components), run.steps + 1, labels) if profile else None

    @staticmethod
    def compile(writes: list) -> list:
        """The scenario's writes it leaves to Python: all of them."""
        return writes

    def advance(self, k: int, n: int) -> int:
        run, s, profile = self.run, self.run.sampler, self.profile
        t = run.time(k)
        if profile:
            profile.exchange(k, s.calls)
        else:
            s.exchange()
        run.rows.record(t, run.readers)
        if k < run.steps:
            if profile:
                profile.step(k, t, run.h, run.steppers)
            else:
                for step in run.steppers:
                    step(t, run.h)
        return 1

    def timing(self, n: int):
        return self.profile.trimmed(n) if self.profile else None


class _CompiledLoop:
    """schedule.c: up to n samples per call, into the Recorder's buffer. Unpaced (advance), in
    this thread for up to PACED_SECONDS at a time. Paced (paced: each sample started at its
    deadline in C), the whole run in one thread of its own, the cycle's, which takes the
    run's priority and CPU once (_Drain): the console's commands run in it between two runs of
    samples, where the drainer pauses the cycle for one, while this thread only drains the
    rows to the sink. A command so costs its own writes, not a thread started and joined, an
    affinity changed or rows handed to the sink. The scenario's commands are the cycle's own
    (compile): rc_run makes their writes at the start of their samples, paced or not, with no
    Python between; a command it cannot make (a port of a type it does not move) runs in
    Python at its sample, as the console's do."""

    paces = True

    def __init__(self, run: _Run, cycle, profile: bool):
        from .measures import Profile
        self.run, self.cycle = run, cycle
        self.profile = Profile(cycle.op_components[:cycle.exchange_ops], cycle.names, run.steps + 1,
                               cycle.op_labels[:cycle.exchange_ops]) if profile else None
        self.op_ns = np.zeros((run.steps + 1, cycle.nops), dtype=np.int64) if profile else None
        self.pacing = None

    def pacer(self):
        from .native import Pacing
        self.pacing = Pacing(self.run.h, self.run.start_time)
        return self.pacing

    def compile(self, writes: list) -> list:
        """The scenario's writes run by the cycle itself at the start of their samples, where
        _Run.commands would run them (no return to Python for them); those it leaves to Python
        (a port it cannot move)."""
        run = self.run
        return self.cycle.compile_commands([(_due_sample(w.time, run.start_time, run.h), w) for w in writes])

    def advance(self, k: int, n: int) -> int:
        """Unpaced: the samples done from k, in this thread."""
        run = self.run
        space = run.rows.space()
        n = min(n, len(space))
        written, failure = self.cycle.run(space, k, n, run.start_time, run.h, k + n - 1 < run.steps, self.op_ns,
                                          PACED_SECONDS)
        run.rows.commit(written)
        return self._done(k, written, failure)

    def paced(self) -> None:
        """Paced: the rest of the run in the cycle's thread, every row it wrote drained here;
        run.current is where it ended (what ended it is raised, or in run.requests)."""
        _Drain(self.run, self.cycle).drained(self._stretches)

    def _stretches(self, drain: _Drain) -> None:
        """In the cycle's thread, to the run's end: the commands due in Python, then the samples
        up to the next of them (or a pause). It ends early for a terminate request, a signal or
        a sink that failed (drain.stopping), the main thread saying why. Python runs here only
        between two rc_run calls, and rc_run notes on entry that it did (the Pacer's
        `entered`), so the overruns right after the Python side (python_overruns) are the
        commands' (and a pause's)."""
        run = self.run
        while run.current <= run.steps and not drain.stopping():
            run.commands()
            k, n = run.current, run.stretch()
            written, failure = self.cycle.run(None, k, n, run.start_time, run.h, k + n - 1 < run.steps,
                                              self.op_ns, None, self.pacing, drain.ring)
            run.current = k + self._done(k, written, failure)
            if run.requests or self.cycle.stopped == 1:  # a signal: the main thread raises it
                return
            drain.resume()

    def _done(self, k: int, written: int, failure) -> int:
        """The samples done from k; a failed call raises (with run.current at its sample), a
        doStep's terminate request is noted and the other components finish the step."""
        if failure is None:
            return written
        run = self.run
        run.current = failure.sample
        if not failure.step:
            raise failure.error()
        run.requests.append(failure.step_outcome())  # or raised, if a failure
        for step in run.steppers[failure.index + 1:]:  # the rest of the step
            step(run.time(failure.sample), run.h)
        return failure.sample + 1 - k

    def timing(self, n: int):
        if self.profile is None:
            return None
        c = self.cycle
        self.profile.exchange_ns[:] = self.op_ns[:, :c.exchange_ops]
        self.profile.step_ns[:] = self.op_ns[:, c.first_step:]
        return self.profile.trimmed(n)


class _Drain:
    """A paced compiled run in a thread of its own, its rows drained here. Why a Python thread
    (ctypes releases the GIL for the whole rc_run) rather than a pthread in schedule.c: the
    FMUs are called from one thread either way, the priority and CPU are the thread's own on
    Linux (realtime.RealTime, applied in it once, before its first sample), and a failure
    comes back as a call's result, not across threads in C.
    Which thread runs what: the cycle's thread runs the samples and, between two runs of them,
    the console's commands and the scenario's left to Python (they write FMU inputs: the FMUs
    stay one thread's, and a command lands at a sample boundary as in the Python loop). This thread
    (the drainer) wakes every half ring's worth of samples, the Recorder's interval or
    CONSOLE_SECONDS, whichever is shortest; it hands the rows written (the ring's counter,
    published by the cycle) to the sink when due or when the ring is half full, then publishes
    how many the sink has. Due rows wait while a scenario command in Python comes within two wakes
    (the command would wait for the GIL the sink's write holds), three wakes at most. A
    console command in the inbox, or a signal noted, pauses the cycle after its current
    sample: its thread runs the command there (or ends, for a signal) and goes on. It keeps
    draining until the cycle's thread has returned (a cycle waiting for room must get it).
    Nothing it does sits between two samples."""

    def __init__(self, run: _Run, cycle):
        from .native import Ring
        self.run, self.lib, rows = run, cycle.lib, run.rows
        self.ring = Ring(rows.buffer.ctypes.data, rows.capacity, rows.count, rows.handed, 0)
        self.wait = max(1e-3, min(rows.interval, rows.capacity // 2 * run.h, CONSOLE_SECONDS))
        self.done = threading.Event()
        self.failed = False  # the sink failed: the cycle's thread ends after its sample
        self.outcome: dict = {}

    def stopping(self) -> bool:
        """Whether the cycle's thread is to end: a signal noted, or the sink failed."""
        return self.failed or StopRequests.pending is not None

    def resume(self) -> None:
        """The cycle's thread, between two runs of samples: a pause is taken."""
        self.lib.rc_ring_pause(self.ring, 0)

    def _cycle(self, call) -> None:
        try:
            if self.run.host is not None:
                self.run.host.apply()
            call(self)
        except BaseException as e:  # noqa: B036 (handed to the drainer, which raises it)
            self.outcome["error"] = e
        finally:
            self.done.set()

    def drained(self, call) -> None:
        """call(self) in the cycle's thread; returns (or raises what it raised) once it
        returned, every row it wrote drained."""
        thread = threading.Thread(target=self._cycle, args=(call,), name="cosim cycle", daemon=True)
        thread.start()
        released = False
        try:
            self._drain()
        except BaseException:
            self.failed = True  # the sink failed: the cycle stops after its sample,
            self.lib.rc_ring_pause(self.ring, 1)
            self.lib.rc_ring_hand(self.ring, 2 ** 62)  # with room: its rows go nowhere now
            released = True
            self.done.wait()
            raise
        finally:
            thread.join()
            rows = self.run.rows
            rows.count = self.lib.rc_ring_written(self.ring)
            if released:  # what a failure says: the sample the cycle stopped at
                rows.handed = self.run.current = rows.count
        if "error" in self.outcome:
            raise self.outcome["error"]

    def _drain(self) -> None:
        rows, ring, lib, inbox = self.run.rows, self.ring, self.lib, self.run.inbox
        while not self.done.wait(self.wait):
            rows.count = lib.rc_ring_written(ring)
            if self.hand_now(rows):
                rows.flush()
                lib.rc_ring_hand(ring, rows.handed)
                if self.run.progress is not None and rows.count:
                    self.run.progress(self.run.time(rows.count - 1))
            if (inbox is not None and not inbox.empty()) or StopRequests.pending is not None:
                lib.rc_ring_pause(ring, 1)

    def hand_now(self, rows) -> bool:
        """Whether the rows go to the sink at this wake: the ring half full, or they are due and
        no scenario command comes within two wakes, or they have waited three (so a killed run
        loses little more than the interval)."""
        if rows.count - rows.handed >= rows.capacity // 2:
            return True
        if not rows.due():
            return False
        due = self.run.next_command()
        return due is None or due - self.run.time(rows.count) > 2 * self.wait or \
            time.monotonic() - rows.last >= rows.interval + 3 * self.wait


@contextlib.contextmanager
def _collector_off(realtime: bool):
    """Python's garbage collector out of a paced loop (as `hil run` keeps it): what is loaded
    is frozen out of its way and no collection stops a sample; restored after, unless the
    caller had it off already."""
    if not realtime or not gc.isenabled():
        yield
        return
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()
        gc.unfreeze()


def _terminate_all(components) -> str | None:
    """Every component's terminate, whatever the others' do (a HIL gateway's safe state must not
    depend on a component before it); what failed, said after all of them ran, or None."""
    failed = []
    for comp in components:
        try:
            comp.terminate()
        except Exception as e:
            failed.append(f"{getattr(comp, 'name', '?')}: terminate failed: {e}")
    return "; ".join(failed) or None


def _samples_until(k: int, steps: int, due: float | None, start_time: float, h: float) -> int:
    """How many samples from sample k the compiled cycle may run before the scenario command
    due at `due` (None: none left), at least one."""
    n = steps + 1 - k
    if due is not None:
        n = min(n, max(1, _due_sample(due, start_time, h) - k))
    return n


def _due_sample(due: float, start_time: float, h: float) -> int:
    """The sample at whose start a command due at `due` runs: the first whose time is due
    (_Run.commands' test, within a billionth of a period). Searched by doubling, then halving,
    from the estimate: far off, many samples share one float time, and a walk one sample at a
    time from the estimate never got past them."""
    def reached(k):
        return due <= start_time + k * h + 1e-9 * h
    k = max(0, int(math.ceil((due - start_time) / h - 1e-9)))
    lo, hi, step = k - 1, k, 1  # until reached(hi) and not reached(lo) (lo -1: before the first)
    while not reached(hi):
        lo, hi, step = hi, hi + step, 2 * step
    while lo >= 0 and reached(lo):
        hi, lo, step = lo, max(-1, lo - step), 2 * step
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if reached(mid) else (mid, hi)
    return hi


def _record_kind(port) -> str:
    """What results need to keep a port's values exact: Int64, UInt64, String, Binary, or
    Real (a float64 holds them)."""
    if port.type in ("String", "Binary"):
        return port.type
    if port.type == "Integer" and port.fmi_type in ("Int64", "UInt64"):
        return port.fmi_type
    return "Real"


def _stop_time(request: TerminateRequested, grid: float, start_time: float, h: float) -> float:
    """When a terminate request's run ends: the sample after the step (grid) if the component
    gave no time; else its last successful time, or the time of the sample it is (within a
    billionth of a period: the FMU's clock, a sum of steps, drifts from k h by round-off)."""
    if request.time is None:
        return grid
    sample = start_time + round((request.time - start_time) / h) * h  # as _Run.time computes it
    return sample if abs(request.time - sample) <= 1e-9 * h else request.time


def _stepper(comp: Component, requests: list):
    """comp.step, a request to terminate noted in requests for after the step."""
    def step(t, h):
        try:
            comp.step(t, h)
        except TerminateRequested as e:
            requests.append(e)
    return step


@dataclass
class _ScenarioWrite:
    """A scenario command as what it does: ports of one component set to values at a time."""
    time: float
    component: str
    ports: list[str]
    values: list
    move: bool = False  # a moveTo: its command number follows the values

    def action(self, components):
        """The command as a Python function (the Python loop's, or one the cycle cannot run)."""
        write = components[self.component].writer(self.ports)
        return lambda: write(self.values)


def _scenario_writes(components, scenario, connections=()) -> list[_ScenarioWrite]:
    """The scenario's commands as writes in time order, checked before the run starts (a
    moveTo also against the limits of the joints it moves); the moves numbered 1, 2, ... in
    the order they run (a new number starts the Generator's move)."""
    writes = []
    gen = components.get(scenario.generator)
    for cmd in scenario.commands:
        if cmd.move_to is not None:
            if gen is None:
                raise ComponentError(f"scenario: moveTo needs the component {scenario.generator!r}")
            targets = _elements(gen, "target")
            if len(targets) != len(cmd.move_to):
                raise ComponentError(f"scenario: moveTo at t = {cmd.time:g} s has {len(cmd.move_to)} "
                                     f"targets, {scenario.generator} has {len(targets)} joints")
            check_move(components, connections, cmd.move_to, scenario.generator,
                       f"scenario: moveTo at t = {cmd.time:g} s")
            writes.append(_ScenarioWrite(cmd.time, scenario.generator, targets + ["duration", "command"],
                                         list(cmd.move_to) + [cmd.duration], move=True))
        for target, value in cmd.set.items():
            comp_name, _, port = target.partition(".")
            comp = components.get(comp_name)
            if comp is None or port not in comp.ports:
                raise ConfigurationError(f"scenario: set {target!r}: no such port")
            if comp.ports[port].causality not in ("input", "parameter"):
                raise ConfigurationError(f"scenario: set {target!r}: it is an {comp.ports[port].causality}")
            value = convert(f"scenario: set at t = {cmd.time:g} s: {comp_name}", comp.ports[port], value)
            writes.append(_ScenarioWrite(cmd.time, comp_name, [port], [value]))
    writes.sort(key=lambda w: w.time)
    for number, w in enumerate((w for w in writes if w.move), start=1):
        w.values.append(number)
    return writes
