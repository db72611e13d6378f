"""FMUs behind the component interface: any FMI 2.0 or 3.0 co-simulation FMU, loaded with
FMPy. One `FMU` (the file, unpacked once) gives many `FMUComponent`s (instances with their
own parameters), as the paper instantiates many PIDs from one component model."""
from __future__ import annotations

import ctypes
import itertools
import logging
import weakref
from collections import deque
from pathlib import Path
from typing import Sequence

from .component import TYPES, Component, ComponentError, ConfigurationError, Port, convert

log = logging.getLogger("cosim.fmu")
log.addHandler(logging.NullHandler())  # the FMUs' messages reach the user inside ComponentError

# the FMI functions that move values and step, by FMI version: get, set, doStep
_FUNCTIONS = {
    2: ({"Real": "fmi2GetReal", "Integer": "fmi2GetInteger", "Boolean": "fmi2GetBoolean"},
        {"Real": "fmi2SetReal", "Integer": "fmi2SetInteger", "Boolean": "fmi2SetBoolean"}, "fmi2DoStep"),
    3: ({"Real": "fmi3GetFloat64", "Integer": "fmi3GetInt32", "Boolean": "fmi3GetBoolean"},
        {"Real": "fmi3SetFloat64", "Integer": "fmi3SetInt32", "Boolean": "fmi3SetBoolean"}, "fmi3DoStep"),
}

_TYPE = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer",
         "Boolean": "Boolean"}


# FMI 2's logger is variadic, which ctypes cannot receive: FMPy's C proxy formats the message,
# but keeps a single Python logger for the whole process. So there is one, which hands each
# message to its instance by the componentEnvironment it was instantiated with.
_fmi2_instances: "weakref.WeakValueDictionary[int, FMUComponent]"
_fmi2_logger = None
_fmi2_next_key = itertools.count(1)


def _fmi2_dispatch(env, instance, status, category, message):
    component = _fmi2_instances.get(env or 0)
    if component is not None:
        component._record(status, category, message)


def _fmi2_callbacks(component: "FMUComponent"):
    global _fmi2_logger, _fmi2_instances
    import fmpy.fmi2 as f2
    from fmpy.logging import addLoggerProxy
    if _fmi2_logger is None:
        _fmi2_instances = weakref.WeakValueDictionary()
        _fmi2_logger = f2.fmi2CallbackLoggerTYPE(_fmi2_dispatch)
    key = next(_fmi2_next_key)
    _fmi2_instances[key] = component
    callbacks = f2.fmi2CallbackFunctions()
    callbacks.logger = _fmi2_logger
    callbacks.allocateMemory = f2.fmi2CallbackAllocateMemoryTYPE(f2.calloc)
    callbacks.freeMemory = f2.fmi2CallbackFreeMemoryTYPE(f2.free)
    callbacks.componentEnvironment = key
    addLoggerProxy(ctypes.byref(callbacks))
    return callbacks


class FMU:
    """An .fmu file: its model description, unpacked once for all its instances."""

    def __init__(self, path: str | Path):
        import fmpy
        self.path = Path(path)
        if not self.path.is_file():
            raise ComponentError(f"FMU file not found: {self.path}")
        try:
            self.model_description = md = fmpy.read_model_description(str(self.path))
        except Exception as e:
            raise ComponentError(f"{self.path}: not a readable FMU ({e})") from None
        if md.coSimulation is None:
            raise ComponentError(f"{self.path}: no co-simulation interface")
        self.fmi_version = int(md.fmiVersion[0])
        if self.fmi_version not in (2, 3):
            raise ComponentError(f"{self.path}: FMI {md.fmiVersion} is not supported (2.0 or 3.0)")
        import zipfile

        from .unpack import entry_problems, scratch_dir
        with zipfile.ZipFile(self.path) as zf:
            problems = entry_problems(zf)
        if problems:
            raise ComponentError(f"{self.path}: refused: {'; '.join(problems)}")
        self.unzipdir = str(scratch_dir("cosim-fmu-"))
        fmpy.extract(str(self.path), self.unzipdir)
        self.variables = {v.name: v for v in md.modelVariables}
        unsupported = [v.name for v in md.modelVariables if v.causality in ("input", "output")
                       and v.type not in _TYPE]
        if unsupported:
            raise ComponentError(f"{self.path}: ports of unsupported types: {', '.join(unsupported)}")
        self.ports = {v.name: Port(v.name, _TYPE.get(v.type, v.type), v.causality,
                                   getattr(v, "unit", None), v.start, v.description or "")
                      for v in md.modelVariables if v.causality != "independent"}
        inputs = [v.name for v in md.modelVariables if v.causality == "input"]
        self.dependencies = {}
        for u in md.outputs:
            deps = u.dependencies
            self.dependencies[u.variable.name] = tuple(
                inputs if deps is None else [d.name for d in deps if d.causality == "input"])
        de = md.defaultExperiment
        self.default_step = float(de.stepSize) if de is not None and de.stepSize else None

    @property
    def name(self) -> str:
        return self.model_description.modelName

    def instantiate(self, name: str, parameters: dict | None = None) -> "FMUComponent":
        return FMUComponent(self, name, parameters)


class FMUComponent(Component):
    """One instance of an FMU (co-simulation)."""

    def __init__(self, fmu: FMU, name: str, parameters: dict | None = None):
        import fmpy.fmi2 as f2
        import fmpy.fmi3 as f3
        self.fmu = fmu
        self.name = name
        self.ports = fmu.ports
        self.messages: deque[str] = deque(maxlen=50)
        self.parameters = {}
        for key, value in (parameters or {}).items():
            port = self.ports.get(key)
            if port is None:
                raise ConfigurationError(f"{name}: {fmu.path.name} has no parameter {key!r}")
            if port.causality not in ("parameter", "input"):
                raise ConfigurationError(f"{name}: {key!r} is an {port.causality}, not a parameter")
            self.parameters[key] = convert(name, port, value)
        md = fmu.model_description
        kwargs = dict(modelIdentifier=md.coSimulation.modelIdentifier, unzipDirectory=fmu.unzipdir,
                      instanceName=name)
        self._v3 = fmu.fmi_version == 3
        if self._v3:
            self._fmu = f3.FMU3Slave(guid=md.instantiationToken, **kwargs)
            self._logger = f3.fmi3LogMessageCallback(self._log3)
            self._call(lambda: self._fmu.instantiate(logMessage=self._logger), "instantiate")
            self._ctype = {"Real": f3.fmi3Float64, "Integer": f3.fmi3Int32, "Boolean": f3.fmi3Boolean}
            self._flags = [f3.fmi3Boolean() for _ in range(3)]
            self._last = f3.fmi3Float64()
        else:
            self._fmu = f2.FMU2Slave(guid=md.guid, **kwargs)
            callbacks = _fmi2_callbacks(self)
            self._callbacks = callbacks
            self._call(lambda: self._fmu.instantiate(callbacks=callbacks), "instantiate")
            self._ctype = {"Real": f2.fmi2Real, "Integer": f2.fmi2Integer, "Boolean": f2.fmi2Boolean}
        if self._fmu.component is None:
            raise ComponentError(f"{name}: {fmu.path.name} could not be instantiated"
                                 + self._last_errors())
        get, set_, _ = _FUNCTIONS[fmu.fmi_version]
        self._get = {t: getattr(self._fmu, f) for t, f in get.items()}  # FMPy's checked wrappers
        self._set = {t: getattr(self._fmu, f) for t, f in set_.items()}
        self._initialized = self._terminated = self._failed = False
        self.reusable = False

    # -- logging: the FMU's messages are kept for error reports and passed to `logging`
    def _record(self, status: int, category: bytes, message: bytes) -> None:
        text = (message or b"").decode(errors="replace")
        self.messages.append(text)
        log.log(logging.ERROR if status >= 3 else logging.WARNING if status else logging.DEBUG,
                "%s: %s", self.name, text)

    def _log3(self, env, status, category, message):
        self._record(status, category, message)

    def _last_errors(self) -> str:
        return f": {self.messages[-1]}" if self.messages else ""

    def _call(self, f, what: str):
        from fmpy.fmi1 import FMICallException
        try:
            return f()
        except FMICallException as e:
            raise self.error(e.function) from None
        except OSError as e:
            raise ComponentError(f"{self.name}: {what} crashed the FMU ({e})") from None

    # -- the component interface
    def dependencies(self) -> dict[str, tuple[str, ...]]:
        return self.fmu.dependencies

    def initialize(self, start_time: float = 0.0, step: float | None = None) -> None:
        if self.parameters:
            self.writer(list(self.parameters))(list(self.parameters.values()))
        if self._v3:
            self._call(lambda: self._fmu.enterInitializationMode(startTime=start_time), "initialize")
        else:
            self._call(lambda: self._fmu.setupExperiment(startTime=start_time), "initialize")
            self._call(self._fmu.enterInitializationMode, "initialize")
        self._call(self._fmu.exitInitializationMode, "initialize")
        self._initialized = True

    def _groups(self, names: Sequence[str]):
        """Split names by type into (type, positions, vr array, value array)."""
        groups = {}
        for k, n in enumerate(names):
            v = self.fmu.variables.get(n)
            if v is None:
                raise ComponentError(f"{self.name}: {self.fmu.path.name} has no variable {n!r}")
            t = _TYPE.get(v.type)
            if t is None:
                raise ComponentError(f"{self.name}: {n!r} has the unsupported type {v.type}")
            groups.setdefault(t, []).append((k, v.valueReference))
        out = []
        for t, items in groups.items():
            m = len(items)
            vrs = (ctypes.c_uint32 * m)(*[vr for _, vr in items])
            vals = (self._ctype[t] * m)()
            out.append((t, [k for k, _ in items], vrs, vals, m))
        return out

    def writer(self, names: Sequence[str]):
        groups = self._groups(names)
        comp = self._fmu.component
        extra = (lambda m: (m,)) if self._v3 else (lambda m: ())
        calls = [(self._set[t], pos, vrs, vals, m, extra(m)) for t, pos, vrs, vals, m in groups]
        from fmpy.fmi1 import FMICallException

        def write(values):
            try:
                for f, pos, vrs, vals, m, tail in calls:
                    for j, k in enumerate(pos):
                        vals[j] = values[k]
                    f(comp, vrs, m, vals, *tail)
            except FMICallException as e:
                raise self.error(e.function) from None
            except TypeError as e:
                raise ComponentError(f"{self.name}: a value of the wrong type for {list(names)} ({e})") from None
        return write

    def reader(self, names: Sequence[str]):
        groups = self._groups(names)
        comp = self._fmu.component
        n = len(names)
        extra = (lambda m: (m,)) if self._v3 else (lambda m: ())
        calls = [(self._get[t], pos, vrs, vals, m, extra(m), t == "Boolean")
                 for t, pos, vrs, vals, m in groups]
        from fmpy.fmi1 import FMICallException

        def read():
            out = [None] * n
            try:
                for f, pos, vrs, vals, m, tail, boolean in calls:
                    f(comp, vrs, m, vals, *tail)
                    for j, k in enumerate(pos):
                        out[k] = bool(vals[j]) if boolean else vals[j]
            except FMICallException as e:
                raise self.error(e.function) from None
            return out
        return read

    def value_reference(self, name: str) -> int:
        return self.fmu.variables[name].valueReference

    def native_functions(self):
        """What the native cycle calls: (FMI version, instance, get and set functions for
        Real, Integer, Boolean, doStep), as addresses."""
        get, set_, step = _FUNCTIONS[self.fmu.fmi_version]

        def address(f):  # the C function itself, not FMPy's wrapper
            return ctypes.cast(getattr(self._fmu.dll, f), ctypes.c_void_p).value
        return (self.fmu.fmi_version, self._fmu.component, [address(get[t]) for t in TYPES],
                [address(set_[t]) for t in TYPES], address(step))

    def error(self, what: str) -> ComponentError:
        self._failed = True  # after fmiError the standard allows only getters, reset and free
        return ComponentError(f"{self.name}: {what} failed{self._last_errors()}")

    def step(self, t: float, h: float) -> None:
        from fmpy.fmi1 import FMICallException
        try:
            if self._v3:
                ev, term, early = self._flags
                self._fmu.fmi3DoStep(self._fmu.component, t, h, True, ctypes.byref(ev),
                                     ctypes.byref(term), ctypes.byref(early), ctypes.byref(self._last))
            else:
                self._fmu.fmi2DoStep(self._fmu.component, t, h, 1)
        except FMICallException as e:
            raise self.error(f"{e.function} at t = {t:g} s") from None

    def terminate(self) -> None:
        """End of a run: fmiTerminate, and the instance freed unless `reusable` (a sweep's
        worker resets it for the next point instead)."""
        if self._terminated:
            return
        self._terminated = True
        if self._initialized and not self._failed:
            try:
                self._fmu.terminate()
            except Exception:
                pass  # it is freed all the same
        if not self.reusable:
            self.free()

    def free(self) -> None:
        if self._fmu is not None:
            self._fmu.freeInstance()
            self._fmu = None

    def reset(self, parameters: dict | None = None) -> None:
        """Back to the state after instantiation (fmiReset), with these parameters for the
        next initialize: what a new instance would be, without loading it again."""
        if self._fmu is None:
            raise ComponentError(f"{self.name}: the instance was freed")
        self._call(self._fmu.reset, "reset")
        self.parameters = {k: convert(self.name, self.ports[k], v) for k, v in (parameters or {}).items()}
        self._initialized = self._terminated = self._failed = False
