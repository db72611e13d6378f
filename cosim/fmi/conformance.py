"""`cosim validate --conformance`: the FMI 2 / FMI 3 call sequences of the standard tried on
any FMU (co-simulation and model exchange), on the engine of cosim.fmi.calls (the shadow state
machine and its invariants, which the test suite's property-based fuzzer drives too).

Each check is a short program of FMI calls on fresh instances. The checks of one FMU run in a
child process, one after the other, each announced before it starts: a crash (a signal, an
abort) or a hang (no answer within the timeout) of the child is that check's verdict, and a new
child goes on with the next check. Verdicts: pass, wrong status (the FMU answered what the
standard does not allow: OK for a call in the wrong state or an unknown value reference, an
error in a legal run, a wrong instantiation token accepted...; each finding names its clause,
cosim.calls.CLAUSES), crash, hang (no answer, the child waiting without using the CPU), slow
(no answer, the child computing all along: an endless loop, or a call that needs more than the
timeout), leak (instances not freed). Advice, apart from the verdict, is what no clause forbids
but this project asks of its own FMUs (finite values with OK). The calls are those a master
makes (its own step sizes, no NaN times): what the standard leaves undefined is the test
suite's fuzzer's subject, not conformance. The random part is seeded (--seed): a failing
sequence is printed with its seed and replays exactly.
"""
from __future__ import annotations

import ctypes as C
import json
import math
import os
import selectors
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .calls import (AFTER_ERROR, ALLOWED, CONTINUOUS, ERROR, EVENT, FAILED, INITIALIZATION, FINITE_RULE,
                    INSTANTIATED, ME_ONLY, STEP, TERMINATED, WARNING, Binary, Call, Chooser, Instance,
                    clause, run_sequence)

PASS, WRONG, CRASH, HANG, SLOW, LEAK = "pass", "wrong status", "crash", "hang", "slow", "leak"


@dataclass
class Result:
    """The verdict of one check on one FMU and interface."""
    fmu: str
    interface: str
    check: str
    verdict: str
    findings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    calls: list[str] = field(default_factory=list)  # of the first failing instance, for replay
    advice: list[str] = field(default_factory=list)  # beyond the standard: not a failure


# ------------------------------------------------------------------ the checks (child side)

class Context:
    """What a check works with: the binary, the interface, the seed, a communication step, and
    the instances it made (each with the findings of its calls)."""

    def __init__(self, binary: Binary, interface: str, seed: int):
        self.bin, self.interface, self.seed = binary, interface, seed
        self.h = binary.step
        self.findings: list[str] = []   # the check's own; the instances' are added at the end
        self.advice: list[str] = []
        self.instances: list[Instance] = []
        self.failing_calls: list[str] = []  # the calls that led to the check's own findings

    def instance(self, name: str = "conformance") -> Instance:
        inst = Instance(self.bin, self.interface, name)
        self.instances.append(inst)
        return inst

    def report(self) -> tuple[list[str], list[str], list[str]]:
        """All findings, the calls of the first instance with one (for replay), and advice."""
        failing = self.failing_calls or next((i.outcome.calls for i in self.instances if i.outcome.findings), [])
        return (self.findings + [f for i in self.instances for f in i.outcome.findings], failing,
                self.advice + [a for i in self.instances for a in i.outcome.advice])

    def call(self, inst: Instance, kind: str, *args) -> int | None:
        return inst.call(Call(kind, args))

    def legal(self, inst: Instance, kind: str, *args) -> int | None:
        """A call the standard allows here, with good arguments: an Error is a finding."""
        status = inst.call(Call(kind, args))
        if status is not None and status >= ERROR:
            inst.outcome.findings.append(f"{Call(kind, args)}: status {status} in a legal sequence "
                                         f"({clause('legal run', self.bin.version)})")
        return status

    def drive(self, inst: Instance, state: str) -> bool:
        """Legal calls that bring a fresh instance to `state`; False if it did not get there."""
        if state == INSTANTIATED:
            return True
        self.legal(inst, "enter_init", 0.0)
        if state != INITIALIZATION:
            self.legal(inst, "exit_init")
            if self.interface == "ME" and state in (CONTINUOUS, TERMINATED):
                self.event_iteration(inst)
                self.legal(inst, "enter_continuous")
            if state == TERMINATED:
                self.legal(inst, "terminate")
        return inst.state == state

    def event_iteration(self, inst: Instance, limit: int = 100) -> None:
        """newDiscreteStates (FMI 3: updateDiscreteStates) until no more are needed."""
        for _ in range(limit):
            status = self.legal(inst, "update_discrete")
            if status is None or status >= ERROR or not inst.discrete_needed:
                return
        inst.outcome.findings.append(f"the event iteration did not end after {limit} calls "
                                     "(newDiscreteStatesNeeded stays true)")

    def inputs(self):
        return [v for v in self.bin.variables if v.causality == "input"]

    def outputs(self):
        return [v for v in self.bin.variables if v.causality in ("output", "local")]


def check_instantiate_and_free(ctx: Context) -> str | None:
    """Instantiate, free; twice at once with the same instance name; free of NULL, which the
    FMU must ignore."""
    a, b = ctx.instance("twin"), ctx.instance("twin")
    a.free()
    b.free()
    ctx.bin.function("FreeInstance")(None)
    return None


def check_wrong_token(ctx: Context) -> str | None:
    """Instantiate with a GUID / instantiationToken that is not the modelDescription's: the FMU
    checks it and refuses (returns NULL), or it would run with a model description that is
    not its own."""
    wrong = b"{00000000-0000-0000-0000-000000000000}" if ctx.bin.token != b"{00000000-0000-0000-0000-000000000000}" else b"{1}"
    inst = Instance(ctx.bin, ctx.interface, "wrong-token", token=wrong, expect_failure=True)
    ctx.instances.append(inst)
    if inst.handle:
        what = "GUID" if ctx.bin.version == 2 else "instantiationToken"
        ctx.findings.append(f"instantiated with the wrong {what} {wrong.decode()!r} "
                            f"({clause('instantiate', ctx.bin.version)}: the {what} is there for the FMU "
                            "to check that modelDescription.xml is its own)")
    return None


def check_a_whole_run(ctx: Context) -> str | None:
    """A master's run: inputs at their start values, initialization, 100 steps (CS) or a
    fixed-step integration with event handling (ME), every variable read each step, terminate.
    Every call must succeed and every Real read be finite."""
    inst = ctx.instance()
    ctx.drive(inst, EVENT if ctx.interface == "ME" else STEP)
    if ctx.interface == "CS":
        for k in range(100):
            if inst.state != STEP:
                break
            _read_all(ctx, inst)
            status = ctx.call(inst, "do_step", k * ctx.h, ctx.h)
            if status == 2 or inst.terminate_requested:  # fmi2Discard or FMI 3's terminateSimulation:
                break                                    # the FMU asks to end; the run ends here
            if status is not None and status >= ERROR:
                inst.outcome.findings.append(f"do_step({k * ctx.h:g}, {ctx.h:g}): status {status} in a legal run "
                                             f"({clause('legal run', ctx.bin.version)})")
    else:
        _integrate(ctx, inst, 100)
    if inst.state in (STEP, CONTINUOUS, EVENT):
        ctx.legal(inst, "terminate")
    inst.free()
    return None


def _read_all(ctx: Context, inst: Instance) -> None:
    for type_ in sorted({v.type for v in ctx.bin.variables}):
        vrs = [v.vr for v in ctx.bin.variables if v.type == type_]
        ctx.legal(inst, "get", type_, vrs)


#: the integration step of the model-exchange run: small, so that explicit Euler is stable
#: on stiff models too (the check is about the calls, not the numerics)
ME_STEP = 1e-5


def _integrate(ctx: Context, inst: Instance, steps: int) -> None:
    """ME: explicit Euler with time events, state events (a sign change of an event indicator)
    and step events, each iterated in Event Mode."""
    b = inst.bin
    ctx.event_iteration(inst)
    ctx.legal(inst, "enter_continuous")
    z_prev = _indicators(inst)
    t = 0.0
    for _ in range(steps):
        if inst.state != CONTINUOUS:
            return
        x = _vector(inst, "GetContinuousStates", b.nx)
        dx = _vector(inst, "GetDerivatives" if b.version == 2 else "GetContinuousStateDerivatives", b.nx)
        h = ME_STEP if inst.next_event is None else min(ME_STEP, max(inst.next_event - t, 0.0))
        t += h
        ctx.legal(inst, "set_time", t)
        ctx.legal(inst, "set_states", [xi + h * di for xi, di in zip(x, dx)])
        step_event = ctx.legal(inst, "completed_step") is None or inst.step_event
        z = _indicators(inst)
        crossed = any((p < 0) != (q < 0) for p, q in zip(z_prev, z))
        time_event = inst.next_event is not None and t >= inst.next_event
        if crossed or step_event or time_event:
            ctx.legal(inst, "enter_event")
            ctx.event_iteration(inst)
            ctx.legal(inst, "enter_continuous")
        z_prev = _indicators(inst)


def _vector(inst: Instance, name: str, n: int) -> list[float]:
    f = inst.bin.function(name)
    arr = (C.c_double * max(1, n))()
    if f is None or not n:
        return [0.0] * n
    status = f(inst.handle, arr, n)
    if status >= ERROR:
        inst.outcome.findings.append(f"{name}: status {status} in a legal run ({clause('legal run', inst.bin.version)})")
    for k in range(n):
        if status <= WARNING and not math.isfinite(arr[k]):
            inst.outcome.advice.append(f"{name}[{k}] = {arr[k]} with status {status} ({FINITE_RULE})")
    return list(arr[:n])


def _indicators(inst: Instance) -> list[float]:
    return _vector(inst, "GetEventIndicators", inst.bin.nz)


#: every call the shadow knows, with arguments that would be good in the right state
def _calls_for(ctx: Context) -> dict[str, tuple]:
    b = ctx.bin
    calls = {"enter_init": (0.0,), "exit_init": (), "terminate": ()}
    settable = next((v for v in b.variables if v.causality == "input"), None)
    if settable is not None:  # an input at its start value: refused only for the state
        start = next((x.start for x in b.md.modelVariables if x.valueReference == settable.vr
                      and x.name == settable.name), None)
        value = {"Real": float, "Integer": int, "Boolean": lambda x: int(x in (True, "true", 1, "1"))}[
            settable.type](start if start is not None else 0)
        calls["set"] = (settable.type, [settable.vr], [value])
    if ctx.interface == "CS":
        calls["do_step"] = (0.0, ctx.h)
    else:
        calls.update(enter_event=(), update_discrete=(), enter_continuous=(), set_time=(0.0,),
                     set_states=([0.0] * b.nx,), completed_step=())
    return calls


def check_calls_in_the_wrong_state(ctx: Context) -> str | None:
    """Every call the state machine forbids, in every state a master can reach (and after an
    Error), on a fresh instance each: the answer must be Error."""
    states = [INSTANTIATED, INITIALIZATION] + ([STEP] if ctx.interface == "CS" else [EVENT, CONTINUOUS])
    states += [TERMINATED, FAILED]
    calls = _calls_for(ctx)
    if ctx.interface == "CS":  # a co-simulation instance refuses the model-exchange calls
        calls.update(enter_event=(), enter_continuous=(), set_time=(0.0,), completed_step=())
    for state in states:
        for kind, args in calls.items():
            allowed = ALLOWED.get(kind, set()) if not (kind in ME_ONLY and ctx.interface == "CS") else set()
            if state == FAILED:
                allowed = allowed if kind in AFTER_ERROR else set()
            if state in allowed:
                continue
            inst = ctx.instance()
            if state == FAILED:
                ctx.drive(inst, INSTANTIATED)
                ctx.call(inst, "exit_init")  # not allowed in Instantiated: the instance is in Error
                if inst.state != FAILED:
                    inst.free()
                    continue
            elif not ctx.drive(inst, state):
                inst.free()
                continue
            ctx.call(inst, kind, *args)  # the shadow reports an answer other than Error
            inst.free()
    return None


def check_unknown_value_references(ctx: Context) -> str | None:
    """get and set of value references that are no variable's, in Initialization and Step
    (or Event) Mode: the answer must be Error."""
    bogus = [vr for vr in (99999, 2 ** 31, 2 ** 32 - 1) if vr not in ctx.bin.all_vrs][:2]
    for state in (INITIALIZATION, STEP if ctx.interface == "CS" else EVENT):
        for type_ in sorted({v.type for v in ctx.bin.variables}):
            for kind in ("get", "set"):
                inst = ctx.instance()
                ctx.drive(inst, state)
                args = (type_, bogus) if kind == "get" else (type_, bogus, [0] * len(bogus))
                ctx.call(inst, kind, *args)
                inst.free()
    return None


def check_null_and_wrong_counts(ctx: Context) -> str | None:
    """NULL arrays where the standard allows none, and (FMI 3) a values count that does not
    match the variables: an Error, never a crash or OK."""
    b = ctx.bin
    v = next((v for v in ctx.outputs() if v.type == "Real"), None) or \
        next((v for v in b.variables if v.type == "Real"), None)
    if v is None:
        return None
    getter = b.function("GetReal" if b.version == 2 else "GetFloat64")
    tail = (1,) if b.version == 3 else ()
    one = (C.c_uint * 1)(v.vr)
    values = (C.c_double * 4)()
    cases = [("NULL value references", (None, 1, values) + tail),
             ("NULL values", (one, 1, None) + tail)]
    if b.version == 3:
        cases.append(("nValues 2 for one scalar", (one, 1, values, 2)))
    for what, args in cases:
        inst = ctx.instance()
        ctx.drive(inst, INITIALIZATION)
        status = getter(inst.handle, *args)
        if status < ERROR:
            inst.outcome.findings.append(f"get of {v.name} with {what}: status {status}, not Error "
                                         f"({clause('value reference', b.version)})")
        inst.free()
    return None


def check_inputs_at_bounds_and_not_finite(ctx: Context) -> str | None:
    """Each Real input and tunable parameter at its declared min and max, then NaN, +Inf and
    -Inf, followed by steps: refusing is allowed, a non-finite output with OK is not."""
    md = ctx.bin.md
    declared = {v.valueReference: v for v in md.modelVariables}
    targets = [v for v in ctx.bin.variables if v.type == "Real"
               and (v.causality == "input" or (v.causality == "parameter" and v.variability == "tunable"))]
    for v in targets:
        d = declared[v.vr]
        values = [float(x) for x in (getattr(d, "min", None), getattr(d, "max", None)) if x is not None]
        for value in values + [math.nan, math.inf, -math.inf]:
            inst = ctx.instance()
            ctx.drive(inst, STEP if ctx.interface == "CS" else EVENT)
            ctx.call(inst, "set", "Real", [v.vr], [value])  # refusing is allowed
            for k in range(3):
                _read_all_unchecked(ctx, inst)
                if ctx.interface == "CS" and inst.state == STEP:
                    ctx.call(inst, "do_step", k * ctx.h, ctx.h)
            inst.free()
    return None


def _read_all_unchecked(ctx: Context, inst: Instance) -> None:
    for type_ in sorted({v.type for v in ctx.bin.variables}):
        ctx.call(inst, "get", type_, [v.vr for v in ctx.bin.variables if v.type == type_])


def _trace(ctx: Context, inst: Instance, steps: int, inputs: dict[int, float]) -> list:
    """Outputs over a short legal run with the given Real inputs (value reference -> value)."""
    out = []
    if inputs:
        ctx.call(inst, "set", "Real", list(inputs), list(inputs.values()))
    ctx.drive(inst, STEP if ctx.interface == "CS" else EVENT)
    watched = [v.vr for v in ctx.outputs() if v.type == "Real"]
    for k in range(steps):
        status, arr = inst._io("Get", "Real", watched, [0.0] * len(watched))
        out.append((status, list(arr[:len(watched)])))
        if ctx.interface == "CS" and inst.state == STEP:
            ctx.call(inst, "do_step", k * ctx.h, ctx.h)
    return out


def check_reset_and_reinitialize(ctx: Context) -> str | None:
    """A run, fmiReset, the same run again: the same outputs; reset from every state (after an
    Error too), then initialization again."""
    inst = ctx.instance()
    first = _trace(ctx, inst, 10, {})
    if ctx.legal(inst, "reset") is not None and inst.state == INSTANTIATED:
        again = _trace(ctx, inst, 10, {})
        if again != first:
            inst.outcome.findings.append("after fmiReset the same run gives other outputs "
                                         f"(first {first[-1]}, again {again[-1]})")
    inst.free()
    states = [INSTANTIATED, INITIALIZATION, STEP if ctx.interface == "CS" else EVENT, TERMINATED, FAILED]
    for state in states:
        inst = ctx.instance()
        if state == FAILED:
            ctx.call(inst, "exit_init")  # not allowed in Instantiated
        else:
            ctx.drive(inst, state)
        ctx.legal(inst, "reset")
        ctx.drive(inst, STEP if ctx.interface == "CS" else EVENT)
        inst.free()
    return None


def check_free_in_any_order(ctx: Context) -> str | None:
    """Free without terminate, in every state (after an Error too); three instances freed in
    the middle one's order while the others go on."""
    for state in (INSTANTIATED, INITIALIZATION, STEP if ctx.interface == "CS" else EVENT, TERMINATED):
        inst = ctx.instance()
        ctx.drive(inst, state)
        inst.free()
    inst = ctx.instance()
    ctx.call(inst, "exit_init")  # Error
    inst.free()
    a, b, c = ctx.instance("a"), ctx.instance("b"), ctx.instance("c")
    for i in (a, b, c):
        ctx.drive(i, STEP if ctx.interface == "CS" else EVENT)
    b.free()
    for i in (a, c):
        _read_all(ctx, i)
        if ctx.interface == "CS":
            ctx.legal(i, "do_step", 0.0, ctx.h)
    c.free()
    a.free()
    return None


def check_many_instances(ctx: Context) -> str | None:
    """Eight instances at once, each with other inputs, stepped in turn: the first gives what
    it gives alone (no state shared between instances)."""
    inputs = [v for v in ctx.inputs() if v.type == "Real"]
    base = {v.vr: 0.5 for v in inputs}
    alone = ctx.instance("alone")
    expected = _trace(ctx, alone, 10, base)
    alone.free()
    many = [ctx.instance(f"i{k}") for k in range(8)]
    traces = [[] for _ in many]
    for k, inst in enumerate(many):
        values = base if k == 0 else {vr: 0.5 + k for vr in base}
        if values:
            ctx.call(inst, "set", "Real", list(values), list(values.values()))
        ctx.drive(inst, STEP if ctx.interface == "CS" else EVENT)
    watched = [v.vr for v in ctx.outputs() if v.type == "Real"]
    for step in range(10):
        for k, inst in enumerate(many):
            status, arr = inst._io("Get", "Real", watched, [0.0] * len(watched))
            traces[k].append((status, list(arr[:len(watched)])))
            if ctx.interface == "CS" and inst.state == STEP:
                ctx.call(inst, "do_step", step * ctx.h, ctx.h)
    for inst in many:
        inst.free()
    if traces[0] != expected:
        ctx.findings.append("the outputs of an instance depend on the other instances "
                            f"(alone {expected[-1]}, among eight {traces[0][-1]}; "
                            f"{clause('instantiate', ctx.bin.version)}: instances are independent)")
    return None


def _heap_in_use() -> int | None:
    """glibc's bytes in use by malloc (mallinfo2), or None where it is not there."""
    try:
        libc = C.CDLL(None)

        class Mallinfo2(C.Structure):
            _fields_ = [(n, C.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd",
                                                   "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
        libc.mallinfo2.restype = Mallinfo2
        info = libc.mallinfo2()
        return info.uordblks + info.hblkhd
    except (AttributeError, OSError):
        return None


def check_repeated_instantiation(ctx: Context) -> str | None:
    """Instantiate, initialize and free 300 times: the memory in use must not grow with it."""
    def cycle():
        inst = Instance(ctx.bin, ctx.interface, "again")
        if inst.handle:
            inst.call(Call("enter_init", (0.0,)))
            inst.call(Call("exit_init"))
        inst.free()
    for _ in range(30):  # the allocator and Python settle first
        cycle()
    before = _heap_in_use()
    n = 300
    for _ in range(n):
        cycle()
    after = _heap_in_use()
    if before is None or after is None:
        return None
    per_instance = (after - before) / n
    if per_instance >= 16:
        ctx.findings.append(f"{per_instance:.0f} bytes per instance are not freed by "
                            f"fmi{ctx.bin.version}FreeInstance ({n} instances; {clause('instantiate', ctx.bin.version)}: "
                            "it frees all the memory the instance allocated)")
        return LEAK
    return None


def check_random_sequences(ctx: Context, count: int = 25, length: int = 30) -> str | None:
    """Random call sequences (mostly legal progress, with bad arguments and calls in the wrong
    state mixed in), seeded: each is replayable from the seed printed with a finding."""
    for k in range(count):
        outcome = run_sequence(ctx.bin, ctx.interface, Chooser(ctx.seed * 1000 + k), length, hostile=False)
        ctx.advice += outcome.advice
        if outcome.findings:  # one failing sequence is enough to report
            ctx.findings += [f"{outcome.findings[0]} (random sequence {k} of seed {ctx.seed})",
                             *outcome.findings[1:]]
            ctx.failing_calls = outcome.calls
            return None
    return None


CHECKS = [
    ("instantiate and free", check_instantiate_and_free),
    ("a wrong GUID or instantiationToken", check_wrong_token),
    ("a whole run", check_a_whole_run),
    ("calls in the wrong state", check_calls_in_the_wrong_state),
    ("unknown value references", check_unknown_value_references),
    ("NULL arrays and wrong counts", check_null_and_wrong_counts),
    ("inputs at bounds, NaN and Inf", check_inputs_at_bounds_and_not_finite),
    ("reset and re-initialization", check_reset_and_reinitialize),
    ("free in any order", check_free_in_any_order),
    ("many instances at once", check_many_instances),
    ("repeated instantiation (leaks)", check_repeated_instantiation),
    ("random call sequences", check_random_sequences),
]


def _child(unzipdir: str, interface: str, seed: int, start: int) -> int:
    """Runs CHECKS[start:] and writes one JSON line as each starts and as it ends."""
    binary = Binary(unzipdir)
    Instance.announce = lambda text: print(json.dumps({"call": text}), flush=True)
    for k, (name, fn) in enumerate(CHECKS[start:], start=start):
        print(json.dumps({"start": k}), flush=True)
        ctx = Context(binary, interface, seed)
        begin = time.monotonic()
        verdict = fn(ctx)
        for inst in ctx.instances:
            inst.free()
        findings, calls, advice = ctx.report()
        print(json.dumps({"done": k, "verdict": verdict or (WRONG if findings else PASS),
                          "findings": findings[:20], "calls": calls[-40:], "advice": advice[:20],
                          "seconds": time.monotonic() - begin}), flush=True)
    return 0


# ------------------------------------------------------------------- the parent side

def _read_line(proc, selector, deadline: float):
    """The child's next line (a check's start or end), None at its end, or "timeout". The
    announced calls in between are kept in proc._conformance_call."""
    while True:
        buffer = proc._conformance_buffer
        while b"\n" not in buffer:
            left = deadline - time.monotonic()
            if left <= 0 or not selector.select(left):
                return "timeout"
            chunk = os.read(proc.stdout.fileno(), 65536)
            if not chunk:
                return None
            buffer += chunk
        line, _, proc._conformance_buffer = buffer.partition(b"\n")
        message = json.loads(line)
        if "call" not in message:
            return message
        proc._conformance_call = message["call"]


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (/proc/PID/stat), 0 where it cannot be read."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _unanswered(proc, timeout: float) -> tuple[str, str]:
    """The verdict and finding of a child that did not answer: slow if it is computing (its CPU
    time grows over a second), hung if it waits for something that never comes."""
    before = _cpu_seconds(proc.pid)
    time.sleep(1.0)
    computing = _cpu_seconds(proc.pid) > before
    call = proc._conformance_call or "the check's first call"
    how = ("still computing: an endless loop, or a call that needs more than --timeout" if computing
           else "blocked, using no CPU")
    return (SLOW if computing else HANG), f"no answer within {timeout:g} s from {call}: {how}"


def _how_it_died(proc) -> str:
    code = proc.wait()
    err = proc.stderr.read().decode(errors="replace").strip().splitlines()[-3:]
    how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exited with status {code}"
    return how + (f": {' | '.join(err)}" if err else "")


def run_interface(unzipdir: Path, fmu: str, interface: str, seed: int, timeout: float) -> list[Result]:
    """Every check of one FMU interface, a new child after a crash or a hang."""
    results: list[Result] = []
    k = 0
    while k < len(CHECKS):
        # -P: the installed package, not a source tree in the working directory
        proc = subprocess.Popen([sys.executable, "-P", "-m", "cosim.fmi.conformance", str(unzipdir), interface,
                                 str(seed), str(k)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        proc._conformance_buffer, proc._conformance_call = b"", None
        selector = selectors.DefaultSelector()
        selector.register(proc.stdout, selectors.EVENT_READ)
        current, begin = None, time.monotonic()
        try:
            while True:
                line = _read_line(proc, selector, time.monotonic() + (timeout if current is not None else 60))
                if line == "timeout":
                    if current is None:
                        proc.kill()
                        raise RuntimeError("the conformance child did not start")
                    verdict, finding = _unanswered(proc, timeout)
                    proc.kill()
                    proc.wait()
                    results.append(Result(fmu, interface, CHECKS[current][0], verdict, [finding],
                                          time.monotonic() - begin))
                    k = current + 1
                    break
                if line is None:  # the child ended
                    if current is None:
                        k = len(CHECKS)
                        break
                    results.append(Result(fmu, interface, CHECKS[current][0], CRASH, [_how_it_died(proc)],
                                          time.monotonic() - begin))
                    k = current + 1
                    break
                if "start" in line:
                    current, begin = line["start"], time.monotonic()
                    proc._conformance_call = None
                else:
                    results.append(Result(fmu, interface, CHECKS[line["done"]][0], line["verdict"],
                                          line["findings"], line["seconds"], line["calls"], line["advice"]))
                    current = None
                    k = line["done"] + 1
        finally:
            selector.close()
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            proc.stdout.close()
            proc.stderr.close()
    return results


def conformance(path: str | Path, seed: int = 0, timeout: float = 10.0) -> list[Result]:
    """Every check on every interface of the FMU at path (co-simulation, model exchange)."""
    import shutil
    import zipfile

    import fmpy

    from .unpack import entry_problems, extract, scratch_dir
    path = Path(path)
    with zipfile.ZipFile(path) as z:
        problems = entry_problems(z)
        if problems:
            raise ValueError(f"{path}: refused: {'; '.join(problems)}")
        folder = scratch_dir("cosim-conformance-")
        extract(z, z.namelist(), folder)
    try:
        md = fmpy.read_model_description(str(path), validate=False)
        interfaces = [k for k, i in (("CS", md.coSimulation), ("ME", md.modelExchange)) if i]
        return [r for i in interfaces for r in run_interface(folder, str(path), i, seed, timeout)]
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def junit(results: list[Result], target: Path) -> None:
    """JUnit XML: one testsuite per FMU and interface, one testcase per check."""
    from xml.sax.saxutils import escape, quoteattr
    suites: dict[tuple, list[Result]] = {}
    for r in results:
        suites.setdefault((r.fmu, r.interface), []).append(r)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<testsuites>"]
    for (fmu, interface), rs in suites.items():
        failures = sum(r.verdict in (WRONG, LEAK) for r in rs)
        errors = sum(r.verdict in (CRASH, HANG, SLOW) for r in rs)
        label = f"{fmu} ({interface})" if interface else fmu
        lines.append(f'  <testsuite name={quoteattr(label)} tests="{len(rs)}" '
                     f'failures="{failures}" errors="{errors}" time="{sum(r.seconds for r in rs):.3f}">')
        for r in rs:
            case = f'    <testcase classname={quoteattr(label)} name={quoteattr(r.check)} time="{r.seconds:.3f}"'
            advice = f"<system-out>{escape(chr(10).join(r.advice))}</system-out>" if r.advice else ""
            if r.verdict == PASS:
                lines.append(case + (f">{advice}</testcase>" if advice else "/>"))
                continue
            tag = "error" if r.verdict in (CRASH, HANG, SLOW) else "failure"
            text = escape("\n".join(r.findings + (["calls:"] + r.calls if r.calls else [])))
            lines += [case + ">", f'      <{tag} type={quoteattr(r.verdict)} message={quoteattr(r.findings[0] if r.findings else r.verdict)}>'
                      f"{text}</{tag}>{advice}", "    </testcase>"]
        lines.append("  </testsuite>")
    lines.append("</testsuites>")
    target.write_text("\n".join(lines) + "\n")


def as_json(results: list[Result]) -> list[dict]:
    return [asdict(r) for r in results]


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])))
