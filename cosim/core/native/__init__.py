"""The Sampler's cycle compiled: when every component is an FMU, the master hands its
port-order plan to schedule.c, which makes the same FMI calls with the same arrays of value
references in one native call per run of samples. The Python loop stays for systems with
Python components (the CAN gateway) and is what this replaces call for call.

schedule.c is compiled with CMake on first use into the cache (~/.cache/robocosim)."""
from __future__ import annotations

import ctypes as C
import hashlib
import logging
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
READ, WRITE, STEP = 0, 1, 2
RC_TERMINATE = 100  # schedule.c: an FMI 3 doStep that asked to terminate


class _Component(C.Structure):
    _fields_ = [("version", C.c_int), ("instance", C.c_void_p), ("get", C.c_void_p * 3),
                ("set", C.c_void_p * 3), ("do_step", C.c_void_p)]


class _Op(C.Structure):
    _fields_ = [("kind", C.c_int), ("comp", C.c_int), ("type", C.c_int), ("n", C.c_int),
                ("vr", C.POINTER(C.c_uint)), ("slot", C.POINTER(C.c_int)), ("values", C.c_void_p)]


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
                           C.c_void_p, C.c_int64, C.POINTER(C.c_int), C.POINTER(C.c_int),
                           C.POINTER(C.c_int)]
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

    def error(self):
        return self.component.error(self.function, self.status, self.time)

    def step_outcome(self):
        """A doStep's: TerminateRequested if the FMU asked to end the run, else raised."""
        from ..component import TerminateRequested
        outcome = self.component.step_status(0 if self.status == RC_TERMINATE else self.status,
                                             self.time, self.h)
        if not isinstance(outcome, TerminateRequested):
            raise outcome
        return outcome


class NativeCycle:
    """A Sampler's plan, its recorded signals and its steps as ops for schedule.c."""

    def __init__(self, sampler, record):
        self.lib = library()
        comps = list(sampler.components.values())
        if self.lib is None or not all(hasattr(c, "native_functions") for c in comps):
            raise LookupError("no native cycle for this system")
        index = {c.name: k for k, c in enumerate(comps)}
        self.names = [c.name for c in comps]
        self.comps = comps
        self._comps = (_Component * len(comps))()
        versions = {}
        for k, c in enumerate(comps):  # LookupError: this one cannot
            version, instance, get, set_, step = c.native_functions()
            versions[c.name] = version
            self._comps[k] = _Component(version, instance, (C.c_void_p * 3)(*get),
                                        (C.c_void_p * 3)(*set_), step)
        # the global slots of the Python plan become slots of one buffer per type
        typed = {}
        counts = [0, 0, 0]

        def typed_slot(comp, port, slot):
            if slot not in typed:
                t = TYPES[sampler.components[comp].ports[port].type]
                typed[slot] = (t, counts[t])
                counts[t] += 1
            return typed[slot]
        ops, self.op_components, self.op_functions, keep = [], [], [], []
        fmi_types = [("Real", "Integer", "Boolean"), ("Float64", "Int32", "Boolean")]

        def add(kind, comp, ports, slots):
            by_type = {}
            for port, s in zip(ports, slots):
                vr = sampler.components[comp].native_reference(port)  # LookupError: not native
                t, ts = typed_slot(comp, port, s) if kind != WRITE else typed[s]
                by_type.setdefault(t, ([], []))
                by_type[t][0].append(vr)
                by_type[t][1].append(ts)
            for t, (vrs, tslots) in by_type.items():
                vr = (C.c_uint * len(vrs))(*vrs)
                sl = (C.c_int * len(tslots))(*tslots)
                values = (_VALUE_TYPES[t, versions[comp]] * len(vrs))()
                keep.extend([vr, sl, values])
                ops.append(_Op(kind, index[comp], t, len(vrs), vr, sl, C.cast(values, C.c_void_p)))
                self.op_components.append(comp)
                version = versions[comp]
                self.op_functions.append(f"{function_name(version, fmi_types[version - 2][t], kind == READ)} "
                                         f"({len(vrs)})")
        for kind, comp, ports, slots in sampler.plan:
            add(READ if kind == "read" else WRITE, comp, ports, slots)
        self.exchange_ops = len(ops)
        record_slot = {}
        by_comp = {}
        for k, (comp, port) in enumerate(record):  # one read per component, as in Python
            record_slot[k] = sampler.slots + k
            by_comp.setdefault(comp, []).append((port, record_slot[k]))
        for comp, items in by_comp.items():
            add(READ, comp, [p for p, _ in items], [s for _, s in items])
        record_slots = [typed[record_slot[k]] for k in range(len(record))]
        self.first_step = len(ops)
        for comp in comps:
            ops.append(_Op(STEP, index[comp.name], 0, 0, None, None))
            self.op_components.append(comp.name)
            self.op_functions.append(f"fmi{versions[comp.name]}DoStep")
        self._ops = (_Op * len(ops))(*ops)
        self._keep = keep
        self.nops = len(ops)
        self.buffers = [np.zeros(max(1, counts[0])), np.zeros(max(1, counts[1]), dtype=np.int32),
                        np.zeros(max(1, counts[2]), dtype=np.int32)]
        self.nrecord = len(record)
        self._rtype = (C.c_int * max(1, len(record)))(*[t for t, _ in record_slots])
        self._rslot = (C.c_int * max(1, len(record)))(*[s for _, s in record_slots])

    def run(self, rows: np.ndarray, k0: int, n: int, t0: float, h: float, last_step: bool,
            op_ns: np.ndarray | None = None, seconds: float = 0.2) -> tuple[int, Failure | None]:
        """Samples k0 .. k0+n-1 into rows[:n], or fewer: it returns after about `seconds` of
        wall time, or at once after the sample in which SIGINT or SIGTERM arrived (Python's
        handler then runs). Returns the rows written and, if an FMI call failed or a doStep
        asked to terminate, what and where."""
        failed, status, stopped = C.c_int(-1), C.c_int(0), C.c_int(0)
        deadline = time.monotonic_ns() + int(seconds * 1e9)
        target = rows
        assert target.flags.c_contiguous and target.shape[1] == self.nrecord + 1 and len(target) >= n
        ns = None if op_ns is None else op_ns[k0:].ctypes.data
        done = self.lib.rc_run(self._comps, self._ops, self.nops, self.first_step,
                               self.buffers[0].ctypes.data, self.buffers[1].ctypes.data,
                               self.buffers[2].ctypes.data, self.nrecord, self._rtype, self._rslot,
                               t0, h, k0, n, int(last_step), target.ctypes.data, ns, deadline,
                               C.byref(failed), C.byref(status), C.byref(stopped))
        if failed.value < 0:
            return done, None
        op = failed.value
        in_step = op >= self.first_step  # its sample's row was written
        sample = k0 + done - (1 if in_step else 0)
        index = self.names.index(self.op_components[op])
        return done, Failure(self.comps[index], index, self.op_functions[op], status.value, sample,
                             t0 + sample * h, h, in_step)
