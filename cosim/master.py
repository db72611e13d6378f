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

import re
from collections import defaultdict
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .component import Component, ComponentError

PORT_ORDER, JACOBI = "port-order", "jacobi"


class AlgebraicLoop(ComponentError):
    """The direct-feedthrough graph has a cycle."""


class RunError(ComponentError):
    """A component failed mid-run; `results` holds the samples computed before."""

    def __init__(self, message: str, results):
        super().__init__(message)
        self.results = results


@dataclass
class Connection:
    source: str
    output: str
    target: str
    input: str

    def __str__(self):
        return f"{self.source}.{self.output} -> {self.target}.{self.input}"


def vector_elements(names, port: str) -> list[str]:
    """A port name, or the elements of a vector port ('reference' -> reference[1..n]);
    empty if there is no such port among names."""
    if port in names:
        return [port]
    pattern = re.compile(re.escape(port) + r"\[(\d+)\]$")
    found = []
    for n in names:
        m = pattern.match(n)
        if m:
            found.append((int(m.group(1)), n))
    return [n for _, n in sorted(found)]


def _elements(comp: Component, port: str) -> list[str]:
    found = vector_elements(comp.ports, port)
    if not found:
        raise ComponentError(f"{comp.name} has no port {port!r}")
    return found


def expand(components: dict[str, Component], connections) -> list[Connection]:
    """Check the connections and expand vector ones into scalars."""
    out, into = [], {}
    for source, output, target, input_ in connections:
        src, dst = components[source], components[target]
        outs, ins = _elements(src, output), _elements(dst, input_)
        where = f"{source}.{output} -> {target}.{input_}"
        if len(outs) != len(ins):
            raise ComponentError(f"connection {where}: {len(outs)} elements into {len(ins)}")
        for o, i in zip(outs, ins):
            po, pi = src.ports[o], dst.ports[i]
            if po.causality != "output":
                raise ComponentError(f"connection {where}: {source}.{o} is an {po.causality}, not an output")
            if pi.causality != "input":
                raise ComponentError(f"connection {where}: {target}.{i} is an {pi.causality}, not an input")
            if po.type != pi.type:
                raise ComponentError(f"connection {where}: type mismatch, {source}.{o} is {po.type} "
                                     f"and {target}.{i} is {pi.type}")
            if (target, i) in into:
                raise ComponentError(f"{target}.{i} has two connections: {into[(target, i)]} and "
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
                 algorithm: str = PORT_ORDER):
        if algorithm not in (PORT_ORDER, JACOBI):
            raise ComponentError(f"unknown algorithm {algorithm!r} ({PORT_ORDER} or {JACOBI})")
        if not period > 0:
            raise ComponentError(f"the period must be positive, not {period}")
        self.components = components
        self.period = float(period)
        self.algorithm = algorithm
        self.connections = expand(components, connections)
        rank = ranks(components, self.connections)  # refuses loops in both algorithms
        if algorithm == JACOBI:
            rank = {o: 0 for o in rank}
        self.order = sorted(rank, key=lambda o: (rank[o], o))
        self.calls = self._plan(rank)

    def _plan(self, rank) -> list[tuple[str, Callable[[], None]]]:
        """The exchange as a sequence of calls, each naming the component it calls: one read
        per (rank, component), then one write per (rank, target component)."""
        buf: list = []
        slot = {}
        by_group = defaultdict(list)
        for o in self.order:
            by_group[(rank[o], o[0])].append(o[1])
        reads = defaultdict(list)
        for (r, comp), ports in sorted(by_group.items()):
            reads[r].append((comp, self.components[comp].reader(ports), len(slot)))
            for p in ports:
                slot[(comp, p)] = len(slot)
        writes = defaultdict(list)
        targets = defaultdict(list)
        for c in self.connections:
            targets[(rank[(c.source, c.output)], c.target)].append(c)
        for (r, target), conns in sorted(targets.items()):
            writer = self.components[target].writer([c.input for c in conns])
            writes[r].append((target, writer, [slot[(c.source, c.output)] for c in conns]))
        buf.extend([None] * len(slot))

        def read_call(read, offset):
            def call():
                values = read()
                buf[offset:offset + len(values)] = values
            return call

        def write_call(write, indices):
            return lambda: write([buf[i] for i in indices])

        calls = []
        for r in sorted(set(reads) | set(writes)):
            calls += [(comp, read_call(read, offset)) for comp, read, offset in reads[r]]
            calls += [(comp, write_call(write, idx)) for comp, write, idx in writes[r]]
        return calls

    def exchange(self) -> None:
        """Step 2 of the cycle: move the values along the connections."""
        for _, call in self.calls:
            call()

    def describe(self) -> str:
        return "\n".join(f"  {c}.{p}" for c, p in self.order)

    def run(self, stop_time: float, record: Sequence[tuple[str, str]] = (),
            scenario=None, progress: Callable[[float], None] | None = None, start_time: float = 0.0,
            profile: bool = False, realtime: bool = False):
        """Run from start_time to stop_time; returns the recorded Results. With profile, the
        results carry `timing` (every call of every sample timed); with realtime, samples are
        paced to the wall clock and the results carry `pacing`."""
        from .results import Results
        from .timing import Pacer, Profile
        h = self.period
        steps = int(round((stop_time - start_time) / h))
        if steps < 1 or abs(start_time + steps * h - stop_time) > 1e-9 * max(1.0, stop_time):
            raise ComponentError(f"the stop time {stop_time:g} s is not a positive multiple of the "
                                 f"period {h:g} s")
        names = [f"{c}.{p}" for c, p in record]
        readers = []
        by_comp = defaultdict(list)
        for k, (c, p) in enumerate(record):
            if c not in self.components:
                raise ComponentError(f"record: no component {c!r}")
            _elements(self.components[c], p)  # checks the port exists
            by_comp[c].append((k, p))
        for c, items in by_comp.items():
            readers.append((self.components[c].reader([p for _, p in items]), [k for k, _ in items]))
        actions = _scenario_actions(self.components, scenario) if scenario else []
        rows = np.empty((steps + 1, len(names) + 1))
        timing = Profile(self.calls, list(self.components.values()), steps + 1) if profile else None
        pacer = Pacer(h, steps + 1) if realtime else None
        components = list(self.components.values())
        done = 0

        def results(n):
            r = Results(names, rows[:n])
            r.timing = timing.trimmed(n) if timing else None
            r.pacing = pacer.trimmed(n) if pacer else None
            return r
        try:
            for comp in components:
                comp.initialize(start_time, h)
            next_action = 0
            for k in range(steps + 1):
                t = start_time + k * h
                if pacer:
                    pacer.wait(k)
                while next_action < len(actions) and actions[next_action][0] <= t + 1e-9 * h:
                    actions[next_action][1]()
                    next_action += 1
                if timing:
                    timing.exchange(k)
                else:
                    self.exchange()
                row = rows[k]
                row[0] = t
                for read, columns in readers:
                    for col, v in zip(columns, read()):
                        row[col + 1] = v
                done = k + 1
                if k == steps:
                    break
                if timing:
                    timing.step(k, t, h)
                else:
                    for comp in components:
                        comp.step(t, h)
                if progress is not None:
                    progress(t + h)
        except ComponentError as e:
            t_fail = start_time + done * h
            raise RunError(f"at t = {t_fail:g} s: {e}", results(done)) from None
        finally:
            for comp in components:
                comp.terminate()
        return results(steps + 1)


def _scenario_actions(components, scenario):
    """The scenario's commands as (time, function) pairs, checked before the run starts."""
    actions = []
    gen = components.get(scenario.generator)
    counter = [0]
    for cmd in scenario.commands:
        if cmd.move_to is not None:
            if gen is None:
                raise ComponentError(f"scenario: moveTo needs the component {scenario.generator!r}")
            targets = _elements(gen, "target")
            if len(targets) != len(cmd.move_to):
                raise ComponentError(f"scenario: moveTo at t = {cmd.time:g} s has {len(cmd.move_to)} "
                                     f"targets, {scenario.generator} has {len(targets)} joints")
            write = gen.writer(targets + ["duration", "command"])

            def move(write=write, values=list(cmd.move_to) + [cmd.duration]):
                counter[0] += 1
                write(values + [counter[0]])
            actions.append((cmd.time, move))
        for signal, value in cmd.set.items():
            comp_name, _, port = signal.partition(".")
            comp = components.get(comp_name)
            if comp is None or port not in comp.ports:
                raise ComponentError(f"scenario: set {signal!r}: no such port")
            if comp.ports[port].causality not in ("input", "parameter"):
                raise ComponentError(f"scenario: set {signal!r}: it is an {comp.ports[port].causality}")
            write = comp.writer([port])
            actions.append((cmd.time, lambda write=write, value=value: write([value])))
    actions.sort(key=lambda a: a[0])
    return actions
