"""The Sampler's cycle compiled: when every component is an FMU, the master hands its
port-order plan to schedule.c, which makes the same FMI calls with the same arrays of value
references in one native call per run of samples. The Python loop stays for systems with
Python components (the CAN gateway) and is what this replaces call for call.

schedule.c is compiled with CMake on first use into the cache (~/.cache/robocosim)."""
from __future__ import annotations

import ctypes as C
import hashlib
import logging
import math
import subprocess
import time
from pathlib import Path

from dataclasses import dataclass

import numpy as np

from ..component import TYPES as component_types
from ..names import function_name

log = logging.getLogger("cosim.core.native")
log.addHandler(logging.NullHandler())

HERE = Path(__file__).resolve().parent
TYPES = {t: k for k, t in enumerate(component_types)}  # schedule.c's T_REAL, T_INTEGER, T_BOOLEAN
READ, WRITE, STEP, SET = 0, 1, 2, 3
RC_TERMINATE = 100  # schedule.c: an FMI 3 doStep that asked to terminate


class _Component(C.Structure):
    _fields_ = [("version", C.c_int), ("instance", C.c_void_p), ("get", C.c_void_p * 3),
                ("set", C.c_void_p * 3), ("do_step", C.c_void_p),
                ("early", C.c_void_p), ("last", C.c_void_p)]  # where FMI 3's doStep writes earlyReturn, lastSuccessfulTime


class _Op(C.Structure):
    _fields_ = [("kind", C.c_int), ("comp", C.c_int), ("type", C.c_int), ("n", C.c_int),
                ("vr", C.POINTER(C.c_uint)), ("slot", C.POINTER(C.c_int)), ("values", C.c_void_p)]


class _Commands(C.Structure):  # schedule.c's Commands
    _fields_ = [("ops", C.POINTER(_Op)), ("sample", C.POINTER(C.c_long)), ("n", C.c_int), ("next", C.c_int)]


class _Pacer(C.Structure):  # schedule.c's Pacer
    _fields_ = [("period_ns", C.c_int64), ("spin_ns", C.c_int64), ("clock", C.c_void_p),
                ("sleep_until", C.c_void_p), ("faults", C.c_void_p), ("resolution_ns", C.c_double),
                ("limit_ns", C.c_double), ("growth", C.c_double), ("nlinear", C.c_int), ("nlog", C.c_int),
                ("linear", C.c_void_p), ("log", C.c_void_p), ("first", C.c_long), ("origin_ns", C.c_int64),
                ("first_start_ns", C.c_int64), ("last_start_ns", C.c_int64), ("work_end_ns", C.c_int64),
                ("faults_at_start", C.c_int64), ("samples", C.c_int64), ("overruns", C.c_int64),
                ("max_late_ns", C.c_int64), ("worst_sample", C.c_long), ("worst_cause", C.c_int),
                ("worst_faults", C.c_int64), ("worst_work_ns", C.c_int64), ("entered", C.c_int),
                ("worked", C.c_int64), ("work_total_ns", C.c_int64), ("work_max_ns", C.c_int64),
                ("spin_max_ns", C.c_int64), ("wake_q_ns", C.c_double), ("switches", C.c_void_p),
                ("switches_at_start", C.c_int64), ("worst_switches", C.c_int64), ("cpu_clock", C.c_void_p),
                ("cpu_at_start", C.c_int64), ("work_cpu_ns", C.c_int64), ("worst_work_cpu_ns", C.c_int64),
                ("python_overruns", C.c_int64), ("ring_waits", C.c_int64), ("ring_waited", C.c_int)]


class Ring(C.Structure):
    """schedule.c's Ring: the rows of a paced run between the cycle's thread, which writes them,
    and the main thread, which hands them to the results sink (row i in rows[i % capacity]).
    Its counters are read and written through the library's rc_ring_* (C atomics)."""
    _fields_ = [("rows", C.c_void_p), ("capacity", C.c_int64), ("written", C.c_int64),
                ("handed", C.c_int64), ("pause", C.c_int)]


# the C type of one value in an FMI call, by schedule.c's type and the FMI version
_VALUE_TYPES = {(0, 2): C.c_double, (1, 2): C.c_int32, (2, 2): C.c_int,
                (0, 3): C.c_double, (1, 3): C.c_int32, (2, 3): C.c_bool}


_library = None


def library():
    """The compiled schedule.c, or None if it cannot be built here (the Python loop runs)."""
    global _library
    if _library is not None:
        return _library or None
    from ...fmi.build import BuildError, cached_build
    source = (HERE / "schedule.c").read_bytes() + (HERE / "CMakeLists.txt").read_bytes()
    try:
        lib = cached_build(f"schedule-{hashlib.sha256(source).hexdigest()[:16]}", HERE,
                           "libschedule.so", [], "schedule.c")
        dll = C.CDLL(str(lib))
    except (BuildError, OSError, subprocess.SubprocessError) as e:
        log.warning("the native cycle is not available, the Python loop runs: %s", e)
        _library = False
        return None
    dll.rc_run.restype = C.c_int
    dll.rc_run.argtypes = [C.POINTER(_Component), C.POINTER(_Op), C.c_int, C.c_int,
                           C.c_void_p, C.c_void_p, C.c_void_p, C.c_int, C.c_void_p, C.c_void_p,
                           C.c_double, C.c_double, C.c_long, C.c_int, C.c_int, C.c_void_p,
                           C.c_void_p, C.c_int64, C.POINTER(_Pacer), C.POINTER(Ring),
                           C.POINTER(_Commands), C.POINTER(C.c_int), C.POINTER(C.c_int), C.POINTER(C.c_int)]
    dll.rc_pace_wait.restype = dll.rc_pace_worked.restype = None
    dll.rc_pace_wait.argtypes = [C.POINTER(_Pacer), C.c_long]
    dll.rc_pace_worked.argtypes = [C.POINTER(_Pacer)]
    dll.rc_ring_written.restype = C.c_int64
    dll.rc_ring_written.argtypes = [C.POINTER(Ring)]
    dll.rc_ring_hand.restype = dll.rc_ring_pause.restype = None
    dll.rc_ring_hand.argtypes = [C.POINTER(Ring), C.c_int64]
    dll.rc_ring_pause.argtypes = [C.POINTER(Ring), C.c_int]
    _library = dll
    return dll


@dataclass
class Failure:
    """An op of the compiled cycle that did not return OK or Warning."""
    component: object    # the component (an FMUComponent: a table never fails)
    index: int           # its place in the step order
    function: str        # the FMI function of the op
    status: int
    sample: int
    time: float
    h: float
    step: bool           # a doStep (its sample's row is there)

    def error(self):  # the RunError says when
        return self.component.error(self.function, self.status)

    def step_outcome(self):
        """A doStep's: TerminateRequested if the FMU asked to end the run, else raised."""
        from ..component import TerminateRequested
        outcome = self.component.step_status(0 if self.status == RC_TERMINATE else self.status,
                                             self.time, self.h)
        if not isinstance(outcome, TerminateRequested):
            raise outcome
        return outcome


class _Ops:
    """The ops of a cycle as they are added: the global slots of the Python plan become slots
    of one buffer per type, each op's arrays kept alive here."""

    FMI_TYPES = [("Real", "Integer", "Boolean"), ("Float64", "Int32", "Boolean")]

    def __init__(self, sampler, versions: dict, index: dict):
        self.sampler, self.versions, self.index = sampler, versions, index
        self.typed, self.counts = {}, [0, 0, 0]
        self.ops, self.components, self.functions, self.keep = [], [], [], []

    def typed_slot(self, comp, port, slot):
        if slot not in self.typed:
            t = TYPES[self.sampler.components[comp].ports[port].type]
            self.typed[slot] = (t, self.counts[t])
            self.counts[t] += 1
        return self.typed[slot]

    def add(self, kind, comp, ports, slots) -> None:
        """One op per type of the ports: a read or a write of one component."""
        def typed(port, s):
            return self.typed_slot(comp, port, s) if kind != WRITE else self.typed[s]
        self._add(kind, comp, ports, [typed(p, s) for p, s in zip(ports, slots)])

    def add_set(self, comp, ports, values) -> None:
        """One op per type that sets the ports to these values (a scenario command)."""
        types = [TYPES[self.sampler.components[comp].ports[p].type] for p in ports]
        self._add(SET, comp, ports, list(zip(types, values)))

    def _add(self, kind, comp, ports, typed) -> None:
        """One op per type; typed: each port's (type, slot), or (type, value) to SET."""
        by_type = {}
        for port, (t, x) in zip(ports, typed):
            vr = self.sampler.components[comp].native_reference(port)  # LookupError: not native
            vrs, xs = by_type.setdefault(t, ([], []))
            vrs.append(vr)
            xs.append(x)
        version = self.versions[comp]
        for t, (vrs, xs) in by_type.items():
            vr = (C.c_uint * len(vrs))(*vrs)
            sl = None if kind == SET else (C.c_int * len(xs))(*xs)
            values = (_VALUE_TYPES[t, version] * len(vrs))(*(xs if kind == SET else ()))
            self.keep.extend([vr, sl, values])
            self.ops.append(_Op(kind, self.index[comp], t, len(vrs), vr, sl, C.cast(values, C.c_void_p)))
            self.components.append(comp)
            name = function_name(version, self.FMI_TYPES[version - 2][t], kind == READ)
            self.functions.append(name)

    def add_step(self, comp: str) -> None:
        self.ops.append(_Op(STEP, self.index[comp], 0, 0, None, None))
        self.components.append(comp)
        self.functions.append(f"fmi{self.versions[comp]}DoStep")


class NativeCycle:
    """A Sampler's plan, its recorded signals and its steps as ops for schedule.c."""

    def __init__(self, sampler, record):
        self.lib = library()
        comps = list(sampler.components.values())
        if self.lib is None or not all(hasattr(c, "native_functions") for c in comps):
            raise LookupError("no native cycle for this system")
        self.names = [c.name for c in comps]
        self.comps = comps
        ops = _Ops(sampler, self._components(comps), {c.name: k for k, c in enumerate(comps)})
        for kind, comp, ports, slots in sampler.plan:
            ops.add(READ if kind == "read" else WRITE, comp, ports, slots)
        self.exchange_ops = len(ops.ops)
        record_slots = self._record_ops(ops, sampler, record)
        self.first_step = len(ops.ops)
        for comp in comps:
            ops.add_step(comp.name)
        self.op_components, self.op_functions = ops.components, ops.functions  # what a failure names
        # --profile's labels: a read's or a write's count their values too
        self.op_labels = [f if op.kind in (SET, STEP) else f"{f} ({op.n})" for f, op in zip(ops.functions, ops.ops)]
        self._ops = (_Op * len(ops.ops))(*ops.ops)
        self._keep = ops.keep
        self.nops = len(ops.ops)
        self._builder, self._commands = ops, None
        counts = ops.counts
        self.buffers = [np.zeros(max(1, counts[0])), np.zeros(max(1, counts[1]), dtype=np.int32),
                        np.zeros(max(1, counts[2]), dtype=np.int32)]
        self.nrecord = len(record)
        self.stopped = 0  # why the last run returned early (run)
        self._rtype = (C.c_int * max(1, len(record)))(*[t for t, _ in record_slots])
        self._rslot = (C.c_int * max(1, len(record)))(*[s for _, s in record_slots])

    def _components(self, comps) -> dict:
        """The components' FMI functions for schedule.c; their FMI versions by name."""
        self._comps = (_Component * len(comps))()
        versions = {}
        for k, c in enumerate(comps):  # LookupError: this one cannot
            version, instance, get, set_, step, (early, last) = c.native_functions()
            versions[c.name] = version
            self._comps[k] = _Component(version, instance, (C.c_void_p * 3)(*get),
                                        (C.c_void_p * 3)(*set_), step, early, last)
        return versions

    def compile_commands(self, due: list) -> list:
        """(sample, write) pairs in the order they run, each write a component's `ports` set to
        `values`: ops (after the cycle's, op nops + i in op_components and op_functions) that
        rc_run runs at the start of their samples. Returns the writes left to Python: those it
        cannot run (a port not native), and every other one due at their samples, so that the
        writes of a sample still run in their order (Python's run before the cycle's own)."""
        ops, left, samples = self._builder, [], []
        in_python = {sample for sample, w in due if not self._native(w)}
        for sample, w in due:
            if sample in in_python:
                left.append(w)
                continue
            before = len(ops.ops)
            ops.add_set(w.component, w.ports, w.values)
            samples += [sample] * (len(ops.ops) - before)
        n = len(samples)
        if n:
            arrays = (_Op * n)(*ops.ops[self.nops:]), (C.c_long * n)(*samples)
            self._keep.extend(arrays)
            self._commands = _Commands(*arrays, n, 0)
        return left

    def _native(self, write) -> bool:
        """Whether the cycle can make this write (each of its ports one it moves)."""
        comp = self._builder.sampler.components[write.component]
        try:
            for port in write.ports:
                comp.native_reference(port)
        except LookupError:
            return False
        return True

    @staticmethod
    def _record_ops(ops: _Ops, sampler, record) -> list:
        """One read per component of the recorded signals, as in Python, into slots after the
        plan's; the typed slot of each recorded signal."""
        record_slot, by_comp = {}, {}
        for k, (comp, port) in enumerate(record):
            record_slot[k] = sampler.slots + k
            by_comp.setdefault(comp, []).append((port, record_slot[k]))
        for comp, items in by_comp.items():
            ops.add(READ, comp, [p for p, _ in items], [s for _, s in items])
        return [ops.typed[record_slot[k]] for k in range(len(record))]

    def run(self, rows: np.ndarray | None, k0: int, n: int, t0: float, h: float, last_step: bool,
            op_ns: np.ndarray | None = None, seconds: float | None = 0.2,
            pacing: Pacing | None = None, ring: Ring | None = None) -> tuple[int, Failure | None]:
        """Samples k0 .. k0+n-1 into rows[:n] (or, with a ring, its next rows), each started at
        its deadline if paced, or fewer: it returns after about `seconds` of wall time (None:
        no limit), once the ring's pause is set, or at once after the sample in which SIGINT or
        SIGTERM arrived (Python's handler then runs). The GIL is released for the whole call
        (ctypes), so that it may run in a thread of its own. Returns the rows written and, if
        an FMI call failed or a doStep asked to terminate, what and where; `stopped` says why
        it returned early (1: a signal, 2: the ring's pause, 0: neither)."""
        failed, status, stopped = C.c_int(-1), C.c_int(0), C.c_int(0)
        deadline = 2 ** 63 - 1 if seconds is None else time.monotonic_ns() + int(seconds * 1e9)
        if ring is None:
            assert rows.flags.c_contiguous and rows.shape[1] == self.nrecord + 1 and len(rows) >= n
        ns = None if op_ns is None else op_ns[k0:].ctypes.data
        done = self.lib.rc_run(self._comps, self._ops, self.nops, self.first_step,
                               self.buffers[0].ctypes.data, self.buffers[1].ctypes.data,
                               self.buffers[2].ctypes.data, self.nrecord, self._rtype, self._rslot,
                               t0, h, k0, n, int(last_step), None if ring else rows.ctypes.data, ns, deadline,
                               None if pacing is None else C.byref(pacing.c), None if ring is None else C.byref(ring),
                               self._commands, C.byref(failed), C.byref(status), C.byref(stopped))
        self.stopped = stopped.value
        if failed.value < 0:
            return done, None
        op = failed.value
        in_step = self.first_step <= op < self.nops  # its sample's row was written
        sample = k0 + done - (1 if in_step else 0)
        index = self.names.index(self.op_components[op])
        return done, Failure(self.comps[index], index, self.op_functions[op], status.value, sample,
                             t0 + sample * h, h, in_step)


#: the spin before a deadline at the start: then learnt from how late the sleeps return
#: (schedule.c's learn_spin), at most a quarter of the period
SPIN = 50e-6
_CAUSES = [(1, "the Python side ran before it (console commands, or scenario commands the cycle cannot make)"),
           (2, "the previous sample's work took {work}"), (4, "{faults} page faults in the period before it"),
           (8, "a late wake-up from a wait begun in time (the scheduler: other processes, the host's steal)"),
           (16, "another thread took the CPU {switches} times in the period before it"),
           (32, "its thread ran for {cpu} of it, and no other thread did: the (virtual) CPU was "
                "taken from under it (the hypervisor's steal)"),
           (64, "its row waited for room in the ring of rows (the results sink had not taken them)")]


class Pacing:
    """The compiled cycle's real time (schedule.c's Pacer): sample k starts at k periods after
    the first on CLOCK_MONOTONIC, to the nanosecond of the clock; a sample whose wait begins
    after its deadline is an overrun, and later samples catch up (the schedule never slips).
    The sleep ends `spin` before each deadline and the rest is spun: given, or (None) learnt
    from how late the sleeps return, within a quarter period.
    Each sample's lateness (start minus deadline) is counted in C into a Distribution in 0.1 us
    bins, so memory does not grow with the run; the latest start, its sample and what caused
    it are kept. clock, sleep_until, faults, switches and cpu_clock (ctypes functions: ns,
    ns -> None, the thread's page faults, its involuntary context switches, its CPU time in ns)
    replace the real ones, for tests that feed them."""

    def __init__(self, period: float, start_time: float = 0.0, spin: float | None = None,
                 clock=None, sleep_until=None, faults=None, switches=None, cpu_clock=None):
        from ..measures import Distribution
        self.lib = library()
        if self.lib is None:
            raise LookupError("no native cycle here")
        self.period, self.start_time = period, start_time
        self.dist = Distribution(0.1, 10_000.0)  # us
        self._functions = (clock, sleep_until, faults, switches, cpu_clock)  # alive while C may call them
        learnt, spin = spin is None, min(SPIN, period / 4) if spin is None else spin
        pointer = [None if f is None else C.cast(f, C.c_void_p).value for f in self._functions]
        self.c = _Pacer(period_ns=round(period * 1e9), spin_ns=round(spin * 1e9), clock=pointer[0],
                        sleep_until=pointer[1], faults=pointer[2], resolution_ns=self.dist.resolution * 1e3,
                        limit_ns=self.dist.limit * 1e3, growth=self.dist.GROWTH,
                        nlinear=len(self.dist.linear), nlog=len(self.dist.log),
                        linear=self.dist.linear.ctypes.data, log=self.dist.log.ctypes.data, first=-1,
                        spin_max_ns=round(period / 4 * 1e9) if learnt else 0, wake_q_ns=spin * 1e9,
                        switches=pointer[3], cpu_clock=pointer[4])

    def wait(self, k: int) -> None:
        """Sample k's wait, as the cycle makes it (rc_run calls it in C)."""
        self.lib.rc_pace_wait(C.byref(self.c), k)

    def worked(self) -> None:
        """The end of a sample's work, as the cycle notes it."""
        self.lib.rc_pace_worked(C.byref(self.c))

    @property
    def samples(self) -> int:
        return self.c.samples

    @property
    def spin(self) -> float:
        """The spin before each deadline now (s): learnt from the wake-ups, unless given."""
        return self.c.spin_ns / 1e9

    @property
    def overruns(self) -> int:
        return self.c.overruns

    @property
    def python_overruns(self) -> int:
        """The overruns whose wait began right after the Python side ran (scenario and console
        commands: the results sink runs beside the cycle): each such entry that took longer
        than the time left to its deadline."""
        return self.c.python_overruns

    @property
    def ring_waits(self) -> int:
        """The samples whose row waited for room in the ring (the results sink was behind)."""
        return self.c.ring_waits

    @property
    def lateness(self):
        """The samples' lateness in us (a Distribution: its counts are the C ones)."""
        self.dist.n = self.c.samples
        self.dist.max = self.c.max_late_ns / 1e3 if self.c.samples else -math.inf
        return self.dist

    def work(self) -> tuple[float, float]:
        """The samples' own work (start to the end of their step, the cycle's cost that bounds
        the period), mean and maximum in s."""
        c = self.c
        return (c.work_total_ns / c.worked / 1e9 if c.worked else math.nan, c.work_max_ns / 1e9)

    @property
    def wall_time(self) -> float:
        return (self.c.last_start_ns - self.c.first_start_ns) / 1e9 if self.c.samples > 1 else 0.0

    def worst(self) -> dict | None:
        """The latest start: its sample, time, lateness (s) and causes (sentences), or None."""
        c = self.c
        if not c.samples:
            return None
        work = f"{c.worst_work_ns / 1e3:.1f} us, past the deadline"
        causes = [text.format(work=work, faults=c.worst_faults, switches=c.worst_switches,
                              cpu=f"{c.worst_work_cpu_ns / 1e3:.1f} us")
                  for bit, text in _CAUSES if c.worst_cause & bit]
        return {"sample": c.worst_sample, "time": self.start_time + c.worst_sample * self.period,
                "late": c.max_late_ns / 1e9, "causes": causes}

    def summary(self) -> str:
        d = self.lateness
        j = d.summary() if d.n else {"p50": 0, "p99": 0, "max": 0}
        w = self.worst()
        text = (f"real time at {self.period * 1e3:g} ms (compiled cycle): {self.samples} samples in "
                f"{self.wall_time:.3f} s of wall time, {self.overruns} overruns "
                f"({self.python_overruns} right after the Python side ran, {self.ring_waits} samples waited for "
                f"the results sink); lateness p50 {j['p50']:.1f} us, "
                f"p99 {j['p99']:.1f} us, max {j['max']:.1f} us; spin {self.spin * 1e6:.0f} us before each deadline")
        if w and w["late"] > 0:
            text += (f"; the latest start: sample {w['sample']} (t = {w['time']:g} s), "
                     f"{'; '.join(w['causes']) or 'the first sample'}")
        return text
