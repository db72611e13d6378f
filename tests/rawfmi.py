"""The FMI C API of one FMU binary through ctypes, without FMPy's checks in between: for the
tests that make illegal calls on purpose and look at the returned status and the messages."""
from __future__ import annotations

import ctypes as C
from pathlib import Path

import fmpy


class Raw:
    """Both shells behind one small API; `messages` collects (status, category, text)."""

    def __init__(self, fmu: Path, tmp: Path):
        fmpy.extract(str(fmu), str(tmp))
        self.md = fmpy.read_model_description(str(fmu))
        self.version = int(self.md.fmiVersion[0])
        self.token = (self.md.guid if self.version == 2 else self.md.instantiationToken).encode()
        ident = self.md.coSimulation.modelIdentifier
        self.lib = C.CDLL(str(next(tmp.glob(f"binaries/*/{ident}.so"))))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        self._keep = []
        L = self.lib
        if self.version == 2:
            from cosim.fmi.calls import fmi2_callbacks
            cb = fmi2_callbacks(lambda status, category, message: self.messages.append((status, category, message)))
            self._keep.append(cb)
            self.callbacks = cb
            L.fmi2Instantiate.restype = C.c_void_p
            L.fmi2Instantiate.argtypes = [C.c_char_p, C.c_int, C.c_char_p, C.c_char_p, C.c_void_p,
                                          C.c_int, C.c_int]
            L.fmi2SetupExperiment.argtypes = [C.c_void_p, C.c_int, C.c_double, C.c_double, C.c_int, C.c_double]
            for f in ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate"):
                getattr(L, f).argtypes = [C.c_void_p]
            L.fmi2DoStep.argtypes = [C.c_void_p, C.c_double, C.c_double, C.c_int]
            for f in ("fmi2SetReal", "fmi2GetReal"):
                getattr(L, f).argtypes = [C.c_void_p, C.POINTER(C.c_uint), C.c_size_t, C.POINTER(C.c_double)]
            for f in ("fmi2SetInteger", "fmi2GetInteger"):
                getattr(L, f).argtypes = [C.c_void_p, C.POINTER(C.c_uint), C.c_size_t, C.POINTER(C.c_int)]
            L.fmi2FreeInstance.argtypes = [C.c_void_p]
            L.fmi2FreeInstance.restype = None
            L.fmi2SetDebugLogging.argtypes = [C.c_void_p, C.c_int, C.c_size_t, C.POINTER(C.c_char_p)]
        else:
            import fmpy.fmi3 as f3

            def log3(env, status, category, message):
                self.messages.append((status, category.decode(), message.decode()))
            self.log3 = f3.fmi3LogMessageCallback(log3)
            L.fmi3InstantiateCoSimulation.restype = C.c_void_p
            L.fmi3InstantiateCoSimulation.argtypes = [
                C.c_char_p, C.c_char_p, C.c_char_p, C.c_bool, C.c_bool, C.c_bool, C.c_bool,
                C.c_void_p, C.c_size_t, C.c_void_p, f3.fmi3LogMessageCallback, C.c_void_p]
            L.fmi3EnterInitializationMode.argtypes = [C.c_void_p, C.c_bool, C.c_double, C.c_double,
                                                      C.c_bool, C.c_double]
            for f in ("fmi3ExitInitializationMode", "fmi3Terminate"):
                getattr(L, f).argtypes = [C.c_void_p]
            L.fmi3DoStep.argtypes = [C.c_void_p, C.c_double, C.c_double, C.c_bool, C.c_void_p,
                                     C.c_void_p, C.c_void_p, C.c_void_p]
            for f in ("fmi3SetFloat64", "fmi3GetFloat64"):
                getattr(L, f).argtypes = [C.c_void_p, C.POINTER(C.c_uint), C.c_size_t,
                                          C.POINTER(C.c_double), C.c_size_t]
            for f in ("fmi3SetInt32", "fmi3GetInt32"):
                getattr(L, f).argtypes = [C.c_void_p, C.POINTER(C.c_uint), C.c_size_t,
                                          C.POINTER(C.c_int32), C.c_size_t]
            L.fmi3FreeInstance.argtypes = [C.c_void_p]
            L.fmi3FreeInstance.restype = None
            L.fmi3SetDebugLogging.argtypes = [C.c_void_p, C.c_bool, C.c_size_t, C.POINTER(C.c_char_p)]

    # -- calls; each returns the FMI status (or the handle)
    def instantiate(self, name=b"x", token=None, resources=None, logging_on=False, null_logger=False):
        token = self.token if token is None else token
        if self.version == 2:
            return self.lib.fmi2Instantiate(name, 1, token, resources, C.byref(self.callbacks),
                                            0, int(logging_on))
        logger = C.cast(None, type(self.log3)) if null_logger else self.log3
        return self.lib.fmi3InstantiateCoSimulation(name, token, resources, False, logging_on,
                                                    False, False, None, 0, None, logger, None)

    def instantiate_me(self, name=b"x"):
        """A model-exchange instance (the Plant's)."""
        if self.version == 2:
            return self.lib.fmi2Instantiate(name, 0, self.token, None, C.byref(self.callbacks), 0, 0)
        f = self.lib.fmi3InstantiateModelExchange
        f.restype = C.c_void_p
        f.argtypes = [C.c_char_p, C.c_char_p, C.c_char_p, C.c_bool, C.c_bool, C.c_void_p,
                      type(self.log3)]
        return f(name, self.token, None, False, False, None, self.log3)

    def initialize(self, h):
        if self.version == 2:
            s = self.lib.fmi2SetupExperiment(h, 0, 0.0, 0.0, 0, 0.0)
            return max(s, self.lib.fmi2EnterInitializationMode(h), self.lib.fmi2ExitInitializationMode(h))
        return max(self.lib.fmi3EnterInitializationMode(h, False, 0.0, 0.0, False, 0.0),
                   self.lib.fmi3ExitInitializationMode(h))

    def do_step(self, h, t, dt):
        if self.version == 2:
            return self.lib.fmi2DoStep(h, t, dt, 1)
        flags = [C.c_bool() for _ in range(3)]
        last = C.c_double()
        return self.lib.fmi3DoStep(h, t, dt, True, *[C.byref(f) for f in flags], C.byref(last))

    def set_real(self, h, vr, value):
        vrs, vals = (C.c_uint * 1)(vr), (C.c_double * 1)(value)
        if self.version == 2:
            return self.lib.fmi2SetReal(h, vrs, 1, vals)
        return self.lib.fmi3SetFloat64(h, vrs, 1, vals, 1)

    def get_real(self, h, vr):
        vrs, vals = (C.c_uint * 1)(vr), (C.c_double * 1)()
        s = self.lib.fmi2GetReal(h, vrs, 1, vals) if self.version == 2 else \
            self.lib.fmi3GetFloat64(h, vrs, 1, vals, 1)
        return s, vals[0]

    def set_integer(self, h, vr, value):
        vrs, vals = (C.c_uint * 1)(vr), (C.c_int * 1)(value)
        if self.version == 2:
            return self.lib.fmi2SetInteger(h, vrs, 1, vals)
        return self.lib.fmi3SetInt32(h, vrs, 1, vals, 1)

    def set_logging(self, h, on, categories):
        arr = (C.c_char_p * len(categories))(*[c.encode() for c in categories])
        f = self.lib.fmi2SetDebugLogging if self.version == 2 else self.lib.fmi3SetDebugLogging
        return f(h, on, len(categories), arr)

    def reset(self, h):
        f = self.lib.fmi2Reset if self.version == 2 else self.lib.fmi3Reset
        f.argtypes = [C.c_void_p]
        return f(h)

    def free(self, h):
        (self.lib.fmi2FreeInstance if self.version == 2 else self.lib.fmi3FreeInstance)(h)

    def errors(self):
        return [m for s, c, m in self.messages if s >= 3]
