"""FMI call sequences on any FMU's binary, checked against the standard's state machine: the
engine under the robustness fuzzer of the test suite and of `cosim validate --conformance`
(cosim.fmi.conformance).

A sequence is a list of calls (`Call`), made on one instance through ctypes with nothing in
between (no FMPy checks), while a shadow of the standard's state machine follows them. Each
call is checked for what the standard makes certain, whatever the FMU, and each finding names
the clause it rests on (`CLAUSES`):
- the status is one of OK, Warning, Discard, Error, Fatal;
- a call that the state machine does not have in the current state is not answered with OK or
  Warning: those would claim a transition that does not exist (the refusal is Error);
- after an Error only the calls the standard leaves open are answered with OK;
- a get or set of a value reference that is no variable's is not answered with OK.
Beyond the standard, and reported apart as advice (`Outcome.advice`): a Real output, local,
state or derivative read as NaN or infinite with status OK. No FMI clause forbids it; it is
this project's rule for its own FMUs, which the test suite holds them to.
Where the standard leaves the FMU a choice (refusing a value, say), any status is accepted and
the shadow follows what the FMU answered. The calls are chosen by a `Chooser`: random with a
seed, or hypothesis's data for shrinking to the shortest failing sequence.
"""
from __future__ import annotations

import ctypes as C
import math
import random
from dataclasses import dataclass, field
from pathlib import Path

OK, WARNING, DISCARD, ERROR, FATAL = range(5)
INSTANTIATED, INITIALIZATION, STEP, EVENT, CONTINUOUS, TERMINATED, FAILED = (
    "Instantiated", "Initialization", "StepComplete", "Event", "ContinuousTime", "Terminated", "Error")
_TYPES = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer", "Boolean": "Boolean"}

#: where each kind of call is allowed (both versions; FMI 2's setupExperiment as enterInit's part)
ALLOWED = {
    "enter_init": {INSTANTIATED},
    "set": {INSTANTIATED, INITIALIZATION, STEP, EVENT, CONTINUOUS},
    "exit_init": {INITIALIZATION},
    "do_step": {STEP},
    "terminate": {STEP, EVENT, CONTINUOUS},
    "enter_event": {EVENT, CONTINUOUS},
    "update_discrete": {EVENT},
    "enter_continuous": {EVENT},
    "set_time": {EVENT, CONTINUOUS},
    "set_states": {CONTINUOUS},
    "completed_step": {CONTINUOUS},
}
#: calls that no state forbids outright (each may still refuse its arguments)
ANY_STATE = {"get", "reset", "set_logging", "get_states", "get_derivatives"}
AFTER_ERROR = {"get", "reset", "set_logging", "get_states", "get_derivatives"}
#: the clause each kind of finding rests on, per FMI version (section numbers of FMI 2.0.5 and
#: FMI 3.0.2, with their titles)
CLAUSES = {
    "state": {2: "FMI 2.0.5 §3.2.3 and §4.2.4, the state machines of Model Exchange and Co-Simulation",
              3: "FMI 3.0.2 §2.3, §3.2 and §4.2, the common, Model Exchange and Co-Simulation states"},
    "event mode": {3: "FMI 3.0.2 §4.2.1 Step Mode: fmi3EnterEventMode must not be called when "
                      "eventModeUsed = false"},
    "after error": {2: "FMI 2.0.5 §2.1.3 Status Returned by Functions: after fmi2Error only fmi2Get*, "
                       "fmi2Reset, fmi2FreeInstance and fmi2SetFMUstate",
                    3: "FMI 3.0.2 §2.3.1 FMU State Setable: an fmi3Error takes the instance to Terminated"},
    "status": {2: "FMI 2.0.5 §2.1.3 Status Returned by Functions", 3: "FMI 3.0.2 §2.2.3 Status Returned by Functions"},
    "value reference": {2: "FMI 2.0.5 §2.1.7 Getting and Setting Variable Values: the value references "
                           "of modelDescription.xml",
                        3: "FMI 3.0.2 §2.2.6 Getting and Setting Variable Values: the value references "
                           "of modelDescription.xml"},
    "instantiate": {2: "FMI 2.0.5 §2.1.5 Creation, Destruction and Logging of FMU Instances",
                    3: "FMI 3.0.2 §2.3.1 FMU State Setable: fmi3Instantiate*, fmi3FreeInstance"},
    "legal run": {2: "FMI 2.0.5 §3.2.3 and §4.2.4: a legal calling sequence",
                  3: "FMI 3.0.2 §2.3, §3.2 and §4.2: a legal calling sequence"},
}
#: what no clause requires: this project's rule for its own FMUs, reported as advice
FINITE_RULE = "robocosim's rule for its own FMUs (no FMI clause forbids it): values read with OK are finite"


def clause(topic: str, version: int) -> str:
    return CLAUSES[topic].get(version) or CLAUSES[topic][max(CLAUSES[topic])]


ME_ONLY = {"enter_event", "update_discrete", "enter_continuous", "set_time", "set_states",
           "completed_step", "get_states", "get_derivatives"}


@dataclass(frozen=True)
class Variable:
    name: str
    vr: int
    type: str          # Real | Integer | Boolean
    causality: str
    variability: str


@dataclass
class Call:
    kind: str
    args: tuple = ()

    def __str__(self):
        return f"{self.kind}({', '.join(map(repr, self.args))})"


@dataclass
class Outcome:
    calls: list[str] = field(default_factory=list)     # "call -> status" in order
    findings: list[str] = field(default_factory=list)  # violations of the standard
    advice: list[str] = field(default_factory=list)    # beyond the standard (FINITE_RULE)
    messages: list[str] = field(default_factory=list)  # what the FMU logged


class Chooser:
    """Random choices from a seed; hypothesis's test data can stand in (tests/test_fuzz.py)."""

    def __init__(self, seed: int):
        self.rng = random.Random(seed)

    def pick(self, options):
        return self.rng.choice(list(options))

    def integer(self, low: int, high: int) -> int:
        return self.rng.randint(low, high)

    def real(self) -> float:
        if self.rng.random() < 0.6:
            return self.rng.uniform(-10, 10)
        return self.pick([0.0, 1.0, -1.0, 1e-300, 1e300, 1e308, -1e308, math.inf, -math.inf, math.nan])


class Binary:
    """An unpacked FMU's shared library, its variables and the FMI C API declared for ctypes."""

    def __init__(self, unzipdir: str | Path):
        import fmpy
        self.dir = Path(unzipdir)
        md = self.md = fmpy.read_model_description(str(self.dir))
        self.version = int(md.fmiVersion[0])
        self.token = (md.guid if self.version == 2 else md.instantiationToken).encode()
        self.interfaces = [k for k, i in (("CS", md.coSimulation), ("ME", md.modelExchange)) if i]
        ident = (md.coSimulation or md.modelExchange).modelIdentifier
        self.lib = C.CDLL(str(next(self.dir.glob(f"binaries/*/{ident}.so"))))
        self.variables = [Variable(v.name, v.valueReference, _TYPES[v.type], v.causality, v.variability)
                          for v in md.modelVariables if v.type in _TYPES and not getattr(v, "shape", None)]
        self.all_vrs = {v.valueReference for v in md.modelVariables}
        de = md.defaultExperiment
        self.step = float(de.stepSize) if de is not None and de.stepSize else 0.01  # a master's step
        self.nx = sum(math.prod(getattr(d.variable, "shape", None) or (1,)) for d in md.derivatives)
        resources = self.dir / "resources"
        # FMI 2 (§2.1.5): a file URI, mandatory; FMI 3: the folder's path with a separator at the
        # end, or NULL when the FMU has no resources folder
        self.resources = (resources.resolve().as_uri().encode() if self.version == 2 else
                          (f"{resources.resolve()}/".encode() if resources.is_dir() else None))
        self.nz = md.numberOfEventIndicators or 0
        self._declare()

    def _declare(self):
        L, v, p, d, u, z = self.lib, C.c_void_p, C.c_void_p, C.c_double, C.POINTER(C.c_uint), C.c_size_t
        b = C.c_int if self.version == 2 else C.c_bool
        sig = {}
        if self.version == 2:
            sig.update(fmi2Instantiate=(v, [C.c_char_p, C.c_int, C.c_char_p, C.c_char_p, p, C.c_int, C.c_int]),
                       fmi2SetupExperiment=(C.c_int, [v, C.c_int, d, d, C.c_int, d]),
                       fmi2DoStep=(C.c_int, [v, d, d, C.c_int]),
                       fmi2NewDiscreteStates=(C.c_int, [v, p]),
                       fmi2GetReal=(C.c_int, [v, u, z, p]), fmi2SetReal=(C.c_int, [v, u, z, p]),
                       fmi2GetInteger=(C.c_int, [v, u, z, p]), fmi2SetInteger=(C.c_int, [v, u, z, p]),
                       fmi2GetBoolean=(C.c_int, [v, u, z, p]), fmi2SetBoolean=(C.c_int, [v, u, z, p]))
        else:
            sig.update(fmi3InstantiateCoSimulation=(v, [C.c_char_p, C.c_char_p, C.c_char_p, C.c_bool, C.c_bool,
                                                        C.c_bool, C.c_bool, p, z, p, p, p]),
                       fmi3InstantiateModelExchange=(v, [C.c_char_p, C.c_char_p, C.c_char_p, C.c_bool,
                                                         C.c_bool, p, p]),
                       fmi3EnterInitializationMode=(C.c_int, [v, C.c_bool, d, d, C.c_bool, d]),
                       fmi3DoStep=(C.c_int, [v, d, d, C.c_bool, p, p, p, p]),
                       fmi3UpdateDiscreteStates=(C.c_int, [v, p, p, p, p, p, p]),
                       fmi3GetNumberOfContinuousStates=(C.c_int, [v, p]))
            for t in ("Float64", "Int32", "Boolean"):
                sig[f"fmi3Get{t}"] = sig[f"fmi3Set{t}"] = (C.c_int, [v, u, z, p, z])
        f = f"fmi{self.version}"
        for name in ("EnterInitializationMode", "ExitInitializationMode", "Terminate", "Reset",
                     "EnterEventMode", "EnterContinuousTimeMode"):
            sig.setdefault(f + name, (C.c_int, [v]))
        for name in ("SetContinuousStates", "GetContinuousStates", "GetNominalsOfContinuousStates",
                     "GetEventIndicators", "GetDerivatives" if self.version == 2 else "GetContinuousStateDerivatives"):
            sig[f + name] = (C.c_int, [v, p, z])
        sig[f + "SetTime"] = (C.c_int, [v, d])
        sig[f + "CompletedIntegratorStep"] = (C.c_int, [v, b, p, p])
        sig[f + "SetDebugLogging"] = (C.c_int, [v, b, z, p])
        sig[f + "FreeInstance"] = (None, [v])
        for name, (restype, argtypes) in sig.items():
            fn = getattr(L, name, None)
            if fn is not None:
                fn.restype, fn.argtypes = restype, argtypes

    def function(self, name: str):
        return getattr(self.lib, f"fmi{self.version}{name}", None)


def fmi2_callbacks(record):
    """FMI 2 callback functions whose logger hands record(status, category, message) the
    formatted message (FMPy's C proxy formats the variadic call). That proxy keeps one logger
    per process: the newest callbacks get every instance's messages (cosim.core.fmu dispatches)."""
    import fmpy.fmi2 as f2
    from fmpy.logging import addLoggerProxy

    def logger(env, instance, status, category, message):
        record(status, (category or b"").decode(errors="replace"), (message or b"").decode(errors="replace"))
    cb = f2.fmi2CallbackFunctions()
    cb.logger = f2.fmi2CallbackLoggerTYPE(logger)
    cb.allocateMemory = f2.fmi2CallbackAllocateMemoryTYPE(f2.calloc)
    cb.freeMemory = f2.fmi2CallbackFreeMemoryTYPE(f2.free)
    addLoggerProxy(C.byref(cb))
    return cb


class Instance:
    """One instance of a Binary and the shadow of its state; `call` makes one Call."""

    #: called with each call's text before it is made (the conformance child tells its parent)
    announce = None

    def __init__(self, binary: Binary, interface: str = "CS", name: str = "fuzzed",
                 token: bytes | None = None, expect_failure: bool = False):
        self.bin, self.interface, self.outcome = binary, interface, Outcome()
        self.state, self.time = INSTANTIATED, 0.0
        self.discrete_needed, self.next_event, self.step_event = False, None, False
        self.terminate_requested = False  # FMI 3 doStep's terminateSimulation
        token = binary.token if token is None else token
        self._keep = []
        out = self.outcome
        if binary.version == 2:
            cb = fmi2_callbacks(lambda status, category, message: out.messages.append(message))
            self._keep.append(cb)
            self.handle = binary.function("Instantiate")(name.encode(), 0 if interface == "ME" else 1,
                                                         token, binary.resources, C.byref(cb), 0, 0)
        else:
            import fmpy.fmi3 as f3

            def log(env, status, category, message):
                out.messages.append((message or b"").decode(errors="replace"))
            cb = f3.fmi3LogMessageCallback(log)
            self._keep.append(cb)
            logger = C.cast(cb, C.c_void_p)
            if interface == "ME":
                self.handle = binary.function("InstantiateModelExchange")(
                    name.encode(), token, binary.resources, False, False, None, logger)
            else:
                self.handle = binary.function("InstantiateCoSimulation")(
                    name.encode(), token, binary.resources, False, False, False, False, None, 0, None, logger, None)
        if not self.handle and not expect_failure:
            out.findings.append(f"instantiate ({interface}) failed: {out.messages[-1:] or 'no message'}")

    # ---------------------------------------------------------------------------- calls
    def call(self, call: Call) -> int | None:
        """Make the call; None if this FMU has no such function. Findings go to outcome."""
        kind = call.kind
        before = self.state
        if Instance.announce is not None:
            Instance.announce(f"{call}")
        result = getattr(self, f"_{kind}")(*call.args)
        if result is None:
            return None
        status, values = result if isinstance(result, tuple) else (result, None)
        self.outcome.calls.append(f"{call} in {before} -> {status}")
        self._check(call, before, status, values)
        return status

    def _check(self, call, before, status, values):
        found, v = self.outcome.findings, self.bin.version
        kind = call.kind
        if status not in (OK, WARNING, DISCARD, ERROR, FATAL):
            found.append(f"{call} in {before}: status {status} is not an FMI status ({clause('status', v)})")
            return
        forbidden = self._forbidden(kind, before)
        if forbidden and status < ERROR:
            found.append(f"{call} in state {before} returned {status}, not Error ({clause(forbidden, v)})")
        if kind in ("get", "set") and status < ERROR:
            unknown = [vr for vr in call.args[1] if vr not in self.bin.all_vrs]
            if unknown:
                found.append(f"{call} in {before}: unknown value reference {unknown[0]} accepted "
                             f"with status {status}, not Error ({clause('value reference', v)})")
        if status >= ERROR:
            self.state = FAILED
        elif status <= WARNING and values is not None and before != FAILED:  # Error: debugging values
            for name, value in values:
                if isinstance(value, float) and not math.isfinite(value):
                    self.outcome.advice.append(f"{call} in {before}: {name} = {value} with status {status} "
                                               f"({FINITE_RULE})")
        if status <= WARNING and not forbidden:
            self._advance(kind, call.args)

    def _forbidden(self, kind: str, before: str) -> str | None:
        """The CLAUSES topic that forbids this call in this state, or None where it is allowed."""
        if before == FAILED and kind not in AFTER_ERROR:
            return "after error"
        if (kind in ME_ONLY and self.interface != "ME") or (kind == "do_step" and self.interface == "ME"):
            return "event mode" if kind == "enter_event" and before == STEP else "state"
        if kind in ALLOWED and before not in ALLOWED[kind]:
            return "state"
        return None

    def _advance(self, kind, args):
        me = self.interface == "ME"
        if kind == "enter_init":
            self.state, self.time = INITIALIZATION, args[0]
        elif kind == "exit_init":
            self.state = EVENT if me else STEP
        elif kind == "do_step":
            self.time = args[0] + args[1]
        elif kind == "terminate":
            self.state = TERMINATED
        elif kind == "reset":
            self.state, self.time = INSTANTIATED, 0.0
        elif kind == "enter_event":
            self.state = EVENT
        elif kind == "enter_continuous":
            self.state = CONTINUOUS
        elif kind == "set_time":
            self.time = args[0]

    def free(self):
        if self.handle:
            self.bin.function("FreeInstance")(self.handle)
            self.handle = None

    # the calls, each returning status or (status, [(name, value)]) or None
    def _f(self, name):
        return self.bin.function(name)

    def _enter_init(self, start):
        v2 = self.bin.version == 2
        if v2:
            s = self._f("SetupExperiment")(self.handle, 0, 0.0, start, 0, 0.0)
            if s >= ERROR:
                return s
            return self._f("EnterInitializationMode")(self.handle)
        return self._f("EnterInitializationMode")(self.handle, False, 0.0, start, False, 0.0)

    def _exit_init(self):
        return self._f("ExitInitializationMode")(self.handle)

    def _do_step(self, t, h):
        if self.bin.version == 2:
            return self._f("DoStep")(self.handle, t, h, 1)
        flags = [C.c_bool() for _ in range(3)]  # eventHandlingNeeded, terminateSimulation, earlyReturn
        last = C.c_double()
        status = self._f("DoStep")(self.handle, t, h, True, *[C.byref(x) for x in flags], C.byref(last))
        self.terminate_requested = bool(flags[1].value) and status <= WARNING
        return status

    def _terminate(self):
        return self._f("Terminate")(self.handle)

    def _reset(self):
        return self._f("Reset")(self.handle)

    def _set_logging(self, on, categories):
        arr = (C.c_char_p * max(1, len(categories)))(*[c.encode() for c in categories])
        return self._f("SetDebugLogging")(self.handle, on, len(categories), arr)

    _CTYPES = {"Real": C.c_double, "Integer": C.c_int32, "Boolean": None}
    _NAMES = {2: {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean"},
              3: {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}}

    def _array(self, type_, values):
        ctype = self._CTYPES[type_] or (C.c_int if self.bin.version == 2 else C.c_bool)
        return (ctype * max(1, len(values)))(*values)

    def _io(self, what, type_, vrs, values):
        f = self._f(f"{what}{self._NAMES[self.bin.version][type_]}")
        refs = (C.c_uint * max(1, len(vrs)))(*vrs)
        arr = self._array(type_, values)
        tail = (len(values),) if self.bin.version == 3 else ()
        return f(self.handle, refs, len(vrs), arr, *tail), arr

    def _set(self, type_, vrs, values):
        return self._io("Set", type_, vrs, values)[0]

    def _get(self, type_, vrs):
        status, arr = self._io("Get", type_, vrs, [0] * len(vrs))
        watched = {v.vr: v.name for v in self.bin.variables
                   if v.type == "Real" and v.causality in ("output", "local")}
        return status, [(watched[vr], float(arr[k])) for k, vr in enumerate(vrs) if vr in watched and type_ == "Real"]

    def _states(self, name, n):
        f = self._f(name)
        if f is None:
            return None
        arr = (C.c_double * max(1, n))()
        return f(self.handle, arr, n), [(f"{name}[{k}]", arr[k]) for k in range(n)]

    def _get_states(self, n):
        return self._states("GetContinuousStates", n)

    def _get_derivatives(self, n):
        return self._states("GetDerivatives" if self.bin.version == 2 else "GetContinuousStateDerivatives", n)

    def _set_states(self, values):
        f = self._f("SetContinuousStates")
        return None if f is None else f(self.handle, (C.c_double * max(1, len(values)))(*values), len(values))

    def _set_time(self, t):
        f = self._f("SetTime")
        return None if f is None else f(self.handle, t)

    def _enter_event(self):
        f = self._f("EnterEventMode")
        return None if f is None else f(self.handle)

    def _enter_continuous(self):
        f = self._f("EnterContinuousTimeMode")
        return None if f is None else f(self.handle)

    def _update_discrete(self):
        """The event iteration's call; `discrete_needed` and `next_event` (None: not defined)
        keep what it answered."""
        if self.bin.version == 2:
            import fmpy.fmi2 as f2
            info = f2.fmi2EventInfo()
            status = self._f("NewDiscreteStates")(self.handle, C.byref(info))
            needed, defined, nxt = info.newDiscreteStatesNeeded, info.nextEventTimeDefined, info.nextEventTime
        else:
            flags = [C.c_bool() for _ in range(5)]
            t = C.c_double()
            status = self._f("UpdateDiscreteStates")(self.handle, *[C.byref(x) for x in flags], C.byref(t))
            needed, defined, nxt = flags[0].value, flags[4].value, t.value
        self.discrete_needed = bool(needed) and status <= WARNING
        self.next_event = nxt if defined and status <= WARNING else None
        return status

    def _completed_step(self):
        """`step_event` keeps whether the FMU asked for Event Mode."""
        f = self._f("CompletedIntegratorStep")
        if f is None:
            return None
        flags = [(C.c_int if self.bin.version == 2 else C.c_bool)() for _ in range(2)]
        status = f(self.handle, True, *[C.byref(x) for x in flags])
        self.step_event = bool(flags[0].value) and status <= WARNING
        return status


#: what a master would call next in each state; the fuzzer mostly follows it, so that it goes
#: deep into a run, and sometimes calls anything at all
NEXT = {INSTANTIATED: ["set", "enter_init"], INITIALIZATION: ["set", "get", "exit_init"],
        STEP: ["set", "get", "do_step", "do_step"],
        EVENT: ["set", "get", "update_discrete", "enter_continuous"],
        CONTINUOUS: ["set_time", "set_states", "get_derivatives", "get", "completed_step", "enter_event"],
        TERMINATED: ["reset", "get"], FAILED: ["reset", "reset", "get"]}


def random_call(inst: Instance, choose, hostile: bool = True) -> Call:
    """One call for this instance: mostly the next legal one, and calls in the wrong state
    mixed in; hostile, with arguments no importer should pass too (NaN and infinite times,
    steps of zero, of 1e7 s, a communication point that jumps), which the standard leaves
    undefined and a robust FMU refuses."""
    b = inst.bin
    kinds = ["get", "set", "enter_init", "exit_init", "terminate", "reset", "set_logging"]
    kinds += ["do_step"] if inst.interface == "CS" else sorted(ME_ONLY)
    kind = choose.pick(NEXT[inst.state] if choose.pick([True, True, False]) else kinds)
    if kind in ("get", "set"):
        type_ = choose.pick(sorted({v.type for v in b.variables}))
        pool = [v.vr for v in b.variables if v.type == type_]
        computed = [v.vr for v in b.variables if v.type == type_ and v.causality in ("output", "local")]
        bogus = [vr for vr in (2 ** 31, 99999) if vr not in b.all_vrs]  # one in ten is no variable's
        vrs = [choose.pick(pool * (4 * len(pool) // max(1, len(bogus)) + 1) + bogus) for _ in range(choose.integer(0, 3))]
        if kind == "get":
            return Call(kind, (type_, vrs + computed))
        values = [choose.real() if type_ == "Real" else
                  choose.pick([0, 1, -1, 2 ** 31 - 1, -2 ** 31]) if type_ == "Integer" else
                  choose.pick([0, 1]) for _ in vrs]
        return Call(kind, (type_, vrs, values))
    if kind == "enter_init":
        return Call(kind, (choose.pick([0.0] * 8 + [1.5, -1.0] + ([math.nan, math.inf] if hostile else [])),))
    if kind == "do_step":
        if not hostile:  # the steps of a master: its step, a tenth of it, ten of it
            return Call(kind, (inst.time, choose.pick([inst.bin.step] * 6 + [inst.bin.step / 10, inst.bin.step * 10])))
        t = choose.pick([inst.time] * 12 + [inst.time + 1.0, math.nan, math.inf, -math.inf])
        h = choose.pick([0.01] * 8 + [0.001, 0.0, -0.01, 1e7, 1e-300, math.nan, math.inf])
        return Call(kind, (t, h))
    if kind == "set_time":
        return Call(kind, (choose.pick([inst.time, inst.time + 0.01] + ([math.nan, math.inf] if hostile else [])),))
    if kind in ("get_states", "get_derivatives"):
        return Call(kind, (choose.pick([b.nx, b.nx, 0, b.nx + 1]),))
    if kind == "set_states":
        return Call(kind, ([choose.real() for _ in range(choose.pick([b.nx, b.nx, b.nx + 1]))],))
    if kind == "set_logging":
        return Call(kind, (choose.pick([True, False]),
                           choose.pick([[], ["logEvents"], ["logCalls", "logStatusError"], ["logNoSuch"]])))
    return Call(kind)


def run_sequence(binary: Binary, interface: str, choose, length: int, hostile: bool = True) -> Outcome:
    """An instance, `length` chosen calls, then free (always)."""
    inst = Instance(binary, interface)
    try:
        if inst.handle:
            for _ in range(length):
                inst.call(random_call(inst, choose, hostile))
    finally:
        inst.free()
    return inst.outcome
