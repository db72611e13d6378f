"""FMUs behind the component interface: any FMI 2.0 or 3.0 FMU, loaded with FMPy. One `FMU`
(the file, unpacked once) gives many instances with their own start values, as the paper
instantiates many PIDs from one component model: `FMUComponent` for co-simulation, and
`ModelExchangeComponent` (integrated by the master's own explicit Euler, with events) for
FMUs that offer only model exchange.

Ports are the FMU's variables of every type but Clock; an FMI 3 array variable `a` appears as
its elements `a[1]`, `a[2]`... (`a[1,2]` for more dimensions), so vector connections reach them
as they reach the generated blocks' scalars."""
from __future__ import annotations

import ctypes
import itertools
import logging
import math
import weakref
from collections import deque
from pathlib import Path
from typing import Sequence

from .component import Component, ComponentError, ConfigurationError, Port, TerminateRequested, convert
from .names import element_names, function_name, vector_elements

log = logging.getLogger("cosim.core.fmu")
log.addHandler(logging.NullHandler())  # the FMUs' messages reach the user inside ComponentError

# an FMI variable type -> the port's kind
_KIND = {"Real": "Real", "Float64": "Real", "Float32": "Real", "Integer": "Integer",
         "Enumeration": "Integer", "Boolean": "Boolean", "String": "String", "Binary": "Binary",
         **{f"{u}Int{b}": "Integer" for u in ("", "U") for b in (8, 16, 32, 64)}}
#: the FMI types the compiled cycle moves (FMI 2's Real/Integer/Boolean, FMI 3's equivalents)
NATIVE = {"Real": "Real", "Float64": "Real", "Integer": "Integer", "Int32": "Integer",
          "Boolean": "Boolean"}
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")


def _c_type(version: int, fmi_type: str):
    C = ctypes
    if version == 2:
        return {"Real": C.c_double, "Integer": C.c_int, "Enumeration": C.c_int,
                "Boolean": C.c_int, "String": C.c_char_p}[fmi_type]
    from fmpy.fmi3 import fmi3Binary
    return {"Float64": C.c_double, "Float32": C.c_float, "Int8": C.c_int8, "UInt8": C.c_uint8,
            "Int16": C.c_int16, "UInt16": C.c_uint16, "Int32": C.c_int32, "UInt32": C.c_uint32,
            "Int64": C.c_int64, "UInt64": C.c_uint64, "Boolean": C.c_bool, "String": C.c_char_p,
            "Enumeration": C.c_int64, "Binary": fmi3Binary}[fmi_type]


def status_name(version: int, status: int) -> str:
    return f"fmi{version}{_STATUS[status]}" if 0 <= status < len(_STATUS) else f"status {status}"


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


def _start_values(v, size: int) -> list:
    """A variable's start as a list of `size` values of its type (FMPy keeps FMI 3 array
    starts as text, '1 2 3')."""
    start = v.start
    if start is None:
        return [None] * size
    if isinstance(start, str) and v.type not in ("String",):
        parts = start.split()
    else:
        parts = [start]
    kind = _KIND[v.type]
    conv = {"Real": float, "Integer": lambda x: int(float(x)),
            "Boolean": lambda x: x in (True, 1, "true", "1"), "String": str,
            "Binary": lambda x: bytes.fromhex(x) if isinstance(x, str) else bytes(x)}[kind]
    try:
        values = [conv(p) for p in parts]
    except (TypeError, ValueError):
        return [None] * size
    return (values * size)[:size] if len(values) == 1 else values[:size] + [None] * (size - len(values))


def _check_binary(path: Path, unzipdir: str, version: int, identifier: str) -> None:
    """The FMU carries a binary for this platform (FMI 2: linux64, FMI 3: x86_64-linux)."""
    from fmpy import platform, platform_tuple, sharedLibraryExtension
    folder = platform if version == 2 else platform_tuple
    name = f"binaries/{folder}/{identifier}{sharedLibraryExtension}"
    if not Path(unzipdir, name).is_file():
        raise ConfigurationError(f"{path} has no binary for {folder} ({name})")


def _read_model_description(path: Path, validate: bool):
    """The FMU's model description and, with validate=False, what FMPy's validation found
    wrong with it (with validate=True that is refused). A file that is no FMU, or whose model
    description fails validation, is bad input (ConfigurationError), as a missing one is."""
    import fmpy
    from fmpy.model_description import ValidationError

    from ..fmi.description import structure_problem, unreadable
    found = structure_problem(path)
    if found:
        raise ConfigurationError(f"{path}: not a readable FMU ({found})")
    try:
        try:
            return fmpy.read_model_description(str(path)), []
        except ValidationError as e:
            if validate:
                raise ConfigurationError(f"{path}: modelDescription.xml fails validation: "
                                         f"{'; '.join(e.problems)} (--no-validate loads it anyway)") from None
            return fmpy.read_model_description(str(path), validate=False), list(e.problems)
    except ComponentError:
        raise
    except Exception as e:
        raise ConfigurationError(f"{path}: not a readable FMU ({unreadable(path, e)})") from None


def _interface(path: Path, md, interface: str | None):
    """The interface the instances use: co-simulation where the FMU offers it, else model
    exchange; interface="ModelExchange" asks for model exchange. None to use is bad input
    (ConfigurationError: refused before anything runs)."""
    if interface not in (None, "CoSimulation", "ModelExchange"):
        raise ConfigurationError(f"unknown interface {interface!r} (CoSimulation or ModelExchange)")
    if interface == "ModelExchange" and md.modelExchange is None:
        raise ConfigurationError(f"{path}: no model exchange interface")
    if interface == "ModelExchange":
        return md.modelExchange
    if md.coSimulation is not None:
        return md.coSimulation
    if md.modelExchange is not None:
        return md.modelExchange
    if getattr(md, "scheduledExecution", None) is not None:
        raise ConfigurationError(f"{path}: offers only Scheduled Execution, which the Sampler "
                                 "does not run (it needs co-simulation or model exchange)")
    raise ConfigurationError(f"{path}: neither co-simulation nor model exchange")


def _unpack(path: Path) -> str:
    """The FMU unpacked into a scratch folder, once its zip entries are found safe."""
    import zipfile

    import fmpy

    from ..fmi.unpack import entry_problems, scratch_dir
    with zipfile.ZipFile(path) as zf:
        problems = entry_problems(zf)
    if problems:
        raise ComponentError(f"{path}: refused: {'; '.join(problems)}")
    unzipdir = str(scratch_dir("cosim-fmu-"))
    try:
        fmpy.extract(str(path), unzipdir)
    except zipfile.BadZipFile as e:
        raise ConfigurationError(f"{path}: a damaged zip file ({e})") from None
    return unzipdir


def _output_dependencies(md, inputs: list[str]) -> dict[str, tuple[str, ...]]:
    """Each output element's inputs (every input where ModelStructure declares none)."""
    dependencies = {}
    for u in md.outputs:
        deps = u.dependencies
        on = inputs if deps is None else [n for d in deps if d.causality == "input"
                                          for n in element_names(d)]
        for n in element_names(u.variable):
            dependencies[n] = tuple(on)
    return dependencies


class FMU:
    """An .fmu file: its model description, unpacked once for all its instances. With
    validate=False a model description that fails FMPy's validation is still used, and
    `problems` lists what is wrong with it. Its instances use co-simulation where the FMU
    offers it, else model exchange; interface="ModelExchange" asks for model exchange."""

    def __init__(self, path: str | Path, validate: bool = True, interface: str | None = None):
        self.path = Path(path)
        if not self.path.is_file():
            raise ConfigurationError(f"FMU file not found: {self.path}")
        md, self.problems = _read_model_description(self.path, validate)
        self.model_description = md
        self.fmi_version = int(md.fmiVersion[0])
        if self.fmi_version not in (2, 3):
            raise ComponentError(f"{self.path}: FMI {md.fmiVersion} is not supported (2.0 or 3.0)")
        self.interface = _interface(self.path, md, interface)
        clocks = [v.name for v in md.modelVariables if v.type == "Clock"]
        if clocks:
            raise ComponentError(f"{self.path}: has clocks ({', '.join(clocks[:5])}): clocked "
                                 "co-simulation (event mode) is not supported by the Sampler")
        self.unzipdir = _unpack(self.path)
        _check_binary(self.path, self.unzipdir, self.fmi_version, self.interface.modelIdentifier)
        # every port: (the variable, the element's index in it); a scalar is its own element
        self.elements: dict[str, tuple[object, int]] = {}
        self.variables = {v.name: v for v in md.modelVariables}
        self.ports = {}
        for v in md.modelVariables:
            if v.causality != "independent":
                self._add_ports(v)
        inputs = [n for n, p in self.ports.items() if p.causality == "input"]
        self.dependencies = _output_dependencies(md, inputs)
        de = md.defaultExperiment
        self.default_step = float(de.stepSize) if de is not None and de.stepSize else None

    def _add_ports(self, v) -> None:
        """The ports of variable v, one per element, with their start values."""
        names = element_names(v)
        starts = _start_values(v, len(names))
        items = ()
        if v.type == "Enumeration" and v.declaredType is not None:
            items = tuple((i.name, int(i.value)) for i in v.declaredType.items)
        for k, (n, start) in enumerate(zip(names, starts)):
            self.elements[n] = (v, k)
            self.ports[n] = Port(n, _KIND[v.type], v.causality, getattr(v, "unit", None),
                                 start, v.description or "", v.type, items)

    @property
    def name(self) -> str:
        return self.model_description.modelName

    @property
    def model_exchange(self) -> bool:
        return self.interface is self.model_description.modelExchange

    def instantiate(self, name: str, parameters: dict | None = None) -> "FMUComponent":
        cls = ModelExchangeComponent if self.model_exchange else FMUComponent
        return cls(self, name, parameters)


def settable_problem(v, version: int) -> str | None:
    """Why the start value of variable v cannot be set before initialization (None: it can).
    FMI 2 section 3.2.3 / FMI 3 section 2.4.7: inputs, and variables that are not constant with
    initial exact or approx (FMPy's default `initial` applied when the file gives none)."""
    if v.causality == "independent":
        return "is the independent variable"
    if v.variability == "constant":
        return "is a constant"
    if v.causality == "structuralParameter":
        return "is a structural parameter (configuration mode is not supported)"
    if v.causality == "input" or v.initial in ("exact", "approx"):
        return None
    return (f"is {'an' if v.causality[0] in 'aeiou' else 'a'} {v.causality} with initial="
            f"\"{v.initial}\": FMI {version} lets an importer set the start of inputs and of "
            "variables with initial exact or approx only")


class _Call:
    """One FMI get or set call: the variables of one type among a list of port names. An
    array variable is moved whole; a write of some of its elements keeps the others at the
    values last written (the instance's shadow copy, from the start values)."""

    def __init__(self, component: "FMUComponent", fmi_type: str, items, get: bool):
        # items: (position among the names, variable, element index)
        self.fmi_type = fmi_type
        self.kind = _KIND[fmi_type]
        self.function = function_name(component.fmu.fmi_version, fmi_type, get)
        self.f = getattr(component._fmu, self.function)
        self.version = component.fmu.fmi_version
        variables = list({id(v): v for _, v, _ in items}.values())
        self.sizes = [max(1, math.prod(getattr(v, "shape", None) or ())) for v in variables]
        offsets = dict(zip((id(v) for v in variables), itertools.accumulate([0] + self.sizes)))
        self.nvr = len(variables)
        self.nvalues = sum(self.sizes)
        self.vrs = (ctypes.c_uint32 * self.nvr)(*[v.valueReference for v in variables])
        self.ctype = _c_type(self.version, fmi_type)
        self.values = (self.ctype * self.nvalues)()
        self.where = [(k, offsets[id(v)] + i) for k, v, i in items]
        self.arrays = self.nvalues != len(self.where) or any(s > 1 for s in self.sizes)
        self.shadow = None
        if not get and self.arrays:
            self.shadow = []
            for v, size in zip(variables, self.sizes):
                self.shadow += component._shadow(v, size)
        if fmi_type == "Binary":
            self.value_sizes = (ctypes.c_size_t * self.nvalues)()
        self.keep: list = []  # the encoded Strings and Binaries of the last write

    def args(self, comp):
        if self.version == 2:
            return (comp, self.vrs, self.nvr, self.values)
        if self.fmi_type == "Binary":
            return (comp, self.vrs, self.nvr, self.value_sizes, self.values, self.nvalues)
        return (comp, self.vrs, self.nvr, self.values, self.nvalues)

    def put(self, values) -> None:
        """The values (by position among the names) into the call's buffer."""
        where = self.where
        if self.shadow is not None:  # arrays: the written elements into the shadow, all of it out
            for k, j in where:
                self.shadow[j][0] = values[k]
            values = [cell[0] for cell in self.shadow]
            where = [(j, j) for j in range(self.nvalues)]
        if self.kind == "String":
            self.keep = [None] * self.nvalues
            for k, j in where:
                self.keep[j] = self.values[j] = str(values[k]).encode()
        elif self.kind == "Binary":
            self.keep = [None] * self.nvalues
            for k, j in where:
                data = bytes(values[k] or b"")
                buf = (ctypes.c_uint8 * max(1, len(data))).from_buffer_copy(data or b"\0")
                self.keep[j] = buf
                self.values[j] = ctypes.cast(buf, self.ctype)
                self.value_sizes[j] = len(data)
        else:
            for k, j in where:
                self.values[j] = values[k]

    def take(self, out) -> None:
        """The buffer's values into out (by position among the names), as Python values."""
        if self.kind == "Boolean":
            for k, j in self.where:
                out[k] = bool(self.values[j])
        elif self.kind == "String":
            for k, j in self.where:
                out[k] = (self.values[j] or b"").decode(errors="replace")
        elif self.kind == "Binary":
            for k, j in self.where:
                out[k] = ctypes.string_at(self.values[j], self.value_sizes[j]) if self.values[j] else b""
        else:
            for k, j in self.where:
                out[k] = self.values[j]


class FMUComponent(Component):
    """One instance of a co-simulation FMU. `parameters` are start values: of parameters,
    inputs, and any variable FMI lets an importer set before initialization."""

    def __init__(self, fmu: FMU, name: str, parameters: dict | None = None):
        self.fmu = fmu
        self.name = name
        self.ports = fmu.ports
        self.messages: deque[str] = deque(maxlen=50)
        self._shadows: dict[int, list] = {}
        self.parameters = self._starts(parameters or {})
        self._v3 = fmu.fmi_version == 3
        self._fmu = None
        self._instantiate()
        if self._fmu.component is None:
            raise ComponentError(f"{name}: {fmu.path.name} could not be instantiated"
                                 + self._last_errors())
        self._initialized = self._terminated = self._failed = False
        self.time = None
        self.reusable = False

    def _instantiate(self) -> None:
        import fmpy.fmi2 as f2
        import fmpy.fmi3 as f3
        md = self.fmu.model_description
        kwargs = dict(modelIdentifier=self.fmu.interface.modelIdentifier,
                      unzipDirectory=self.fmu.unzipdir, instanceName=self.name)
        if self._v3:
            self._fmu = f3.FMU3Slave(guid=md.instantiationToken, **kwargs)
            self._logger = f3.fmi3LogMessageCallback(self._log3)
            self._call(lambda: self._fmu.instantiate(logMessage=self._logger), "fmi3InstantiateCoSimulation")
            self._flags = [f3.fmi3Boolean() for _ in range(3)]
            self._last = f3.fmi3Float64()
        else:
            self._fmu = f2.FMU2Slave(guid=md.guid, **kwargs)
            callbacks = _fmi2_callbacks(self)
            self._callbacks = callbacks
            self._call(lambda: self._fmu.instantiate(callbacks=callbacks), "fmi2Instantiate")

    def _starts(self, parameters: dict) -> dict:
        """The start values asked for, checked against the FMU: a vector's name with a list
        gives its elements."""
        out = {}
        for key, value in parameters.items():
            if key not in self.ports and isinstance(value, list):
                elements = vector_elements(self.ports, key)
                if len(elements) == len(value) and elements:
                    out.update(self._starts(dict(zip(elements, value))))
                    continue
            port = self.ports.get(key)
            if port is None:
                raise ConfigurationError(f"{self.name}: {self.fmu.path.name} has no variable {key!r}")
            why = settable_problem(self.fmu.elements[key][0], self.fmu.fmi_version)
            if why:
                raise ConfigurationError(f"{self.name}: {key!r} {why}")
            out[key] = convert(self.name, port, value)
        return out

    def _shadow(self, v, size: int) -> list:
        """The values last written to array variable v (one list cell per element, shared by
        every writer of this instance), starting from its start values."""
        if id(v) not in self._shadows:
            zero = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": "", "Binary": b""}[_KIND[v.type]]
            self._shadows[id(v)] = [[zero if x is None else x] for x in _start_values(v, size)]
        return self._shadows[id(v)]

    # -- logging: the FMU's messages are kept for error reports and passed to `logging`
    def _record(self, status: int, category: bytes, message: bytes) -> None:
        text = (message or b"").decode(errors="replace")
        self.messages.append(text)
        log.log(logging.ERROR if status >= 3 else logging.WARNING if status else logging.DEBUG,
                "%s: %s", self.name, text)

    def _log3(self, env, status, category, message):
        self._record(status, category, message)

    def _last_errors(self) -> str:
        return f"; its last message: {self.messages[-1]}" if self.messages else ""

    def _call(self, f, what: str):
        from fmpy.fmi1 import FMICallException
        try:
            return f()
        except FMICallException as e:
            raise self.error(e.function, e.status) from None
        except OSError as e:
            raise ComponentError(f"{self.name}: {what} crashed the FMU ({e})") from None

    # -- the component interface
    def dependencies(self) -> dict[str, tuple[str, ...]]:
        return self.fmu.dependencies

    def initialize(self, start_time: float = 0.0, step: float | None = None) -> None:
        if self.parameters:
            self.writer(list(self.parameters))(list(self.parameters.values()))
        self.time = start_time
        if self._v3:
            self._call(lambda: self._fmu.enterInitializationMode(startTime=start_time),
                       "fmi3EnterInitializationMode")
        else:
            self._call(lambda: self._fmu.setupExperiment(startTime=start_time), "fmi2SetupExperiment")
            self._call(self._fmu.enterInitializationMode, "fmi2EnterInitializationMode")
        self._call(self._fmu.exitInitializationMode, f"fmi{self.fmu.fmi_version}ExitInitializationMode")
        self._initialized = True

    def _calls(self, names: Sequence[str], get: bool) -> list[_Call]:
        groups: dict[str, list] = {}
        for k, n in enumerate(names):
            element = self.fmu.elements.get(n)
            if element is None:
                raise ComponentError(f"{self.name}: {self.fmu.path.name} has no variable {n!r}")
            v, i = element
            groups.setdefault(v.type, []).append((k, v, i))
        return [_Call(self, t, items, get) for t, items in groups.items()]

    def writer(self, names: Sequence[str]):
        calls = self._calls(names, get=False)
        comp = self._fmu.component
        from fmpy.fmi1 import FMICallException

        def write(values):
            try:
                for c in calls:
                    c.put(values)
                    c.f(*c.args(comp))
            except FMICallException as e:
                raise self.error(e.function, e.status) from None
            except (TypeError, ctypes.ArgumentError) as e:
                raise ComponentError(f"{self.name}: a value of the wrong type for {list(names)} ({e})") from None
        return write

    def reader(self, names: Sequence[str]):
        calls = self._calls(names, get=True)
        comp = self._fmu.component
        n = len(names)
        from fmpy.fmi1 import FMICallException

        def read():
            out = [None] * n
            try:
                for c in calls:
                    c.f(*c.args(comp))
                    c.take(out)
            except FMICallException as e:
                raise self.error(e.function, e.status) from None
            return out
        return read

    def native_reference(self, name: str) -> int:
        """The value reference of a port the compiled cycle can move (a scalar of FMI 2's
        Real/Integer/Boolean or FMI 3's Float64/Int32/Boolean); LookupError for any other."""
        v, _ = self.fmu.elements[name]
        if v.type not in NATIVE or getattr(v, "shape", None):
            raise LookupError(f"{self.name}.{name} is {v.type}{' array' if getattr(v, 'shape', None) else ''}")
        return v.valueReference

    def native_functions(self):
        """What the native cycle calls: (FMI version, instance, get and set functions for
        Real, Integer, Boolean, doStep), as addresses; and where FMI 3's doStep is to write
        earlyReturn and lastSuccessfulTime (this component's own, which step_status reads)."""
        v = self.fmu.fmi_version
        types = ("Real", "Integer", "Boolean") if v == 2 else ("Float64", "Int32", "Boolean")

        def address(f):  # the C function itself, not FMPy's wrapper
            return ctypes.cast(getattr(self._fmu.dll, f), ctypes.c_void_p).value
        step_out = (ctypes.addressof(self._flags[2]), ctypes.addressof(self._last)) if self._v3 else (None, None)
        return (v, self._fmu.component, [address(function_name(v, t, True)) for t in types],
                [address(function_name(v, t, False)) for t in types], address(f"fmi{v}DoStep"), step_out)

    def error(self, function: str, status: int | None = None, t: float | None = None) -> ComponentError:
        """The error of a failed FMI call: which call, its status, when, the FMU's last message."""
        self._failed = True  # after fmiError the standard allows only getters, reset and free
        returned = f" returned {status_name(self.fmu.fmi_version, status)}" if status is not None else " failed"
        when = f" at t = {t:g} s" if t is not None else ""
        return ComponentError(f"{self.name}: {function}{returned}{when}{self._last_errors()}")

    def step_status(self, status: int, t: float, h: float):
        """After a doStep that did not return OK/Warning (status) or asked to terminate: a
        TerminateRequested if the FMU asked to end the simulation, else the error to raise."""
        if self._v3 and status <= 1:
            early = self._flags[2].value
            return TerminateRequested(self.name, "fmi3DoStep: terminateSimulation",
                                      self._last.value if early else t + h)
        if not self._v3 and status == 2:  # fmi2Discard: the FMU may have asked to terminate
            import fmpy.fmi2 as f2
            try:
                if self._fmu.getBooleanStatus(f2.fmi2Terminated):
                    return TerminateRequested(self.name, "fmi2DoStep: fmi2Discard, fmi2Terminated",
                                              self._fmu.getRealStatus(f2.fmi2LastSuccessfulTime))
            except Exception:
                pass  # an FMU that cannot say: the discard stays a failure
        return self.error(f"fmi{self.fmu.fmi_version}DoStep", status, t)

    def step(self, t: float, h: float) -> None:
        from fmpy.fmi1 import FMICallException
        try:
            if self._v3:
                ev, term, early = self._flags
                self._fmu.fmi3DoStep(self._fmu.component, t, h, True, ctypes.byref(ev),
                                     ctypes.byref(term), ctypes.byref(early), ctypes.byref(self._last))
                if term.value:
                    raise self.step_status(0, t, h)
            else:
                self._fmu.fmi2DoStep(self._fmu.component, t, h, 1)
        except FMICallException as e:
            raise self.step_status(e.status, t, h) from None
        self.time = t + h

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

    @property
    def freed(self) -> bool:
        """Whether the instance is gone (free: the end of a run, unless reusable)."""
        return self._fmu is None

    def free(self) -> None:
        if self._fmu is not None:
            self._fmu.freeInstance()
            self._fmu = None

    def reset(self, parameters: dict | None = None) -> None:
        """Back to the state after instantiation (fmiReset), with these start values for the
        next initialize: what a new instance would be, without loading it again."""
        if self._fmu is None:
            raise ComponentError(f"{self.name}: the instance was freed")
        self._call(self._fmu.reset, f"fmi{self.fmu.fmi_version}Reset")
        self._shadows.clear()
        self.parameters = self._starts(parameters or {})
        self._initialized = self._terminated = self._failed = False


class ModelExchangeComponent(FMUComponent):
    """A model-exchange FMU stepped as a co-simulation block: FMPy's fixed-step algorithm with
    its explicit Euler (`fmpy.simulate_fmu(fmi_type="ModelExchange", solver="Euler")`), one
    Euler step per period, cut at time events; state events are found by a sign change of the
    event indicators at the end of a step (no root finding), then the event is iterated
    (newDiscreteStates / updateDiscreteStates until no more) before continuous time goes on."""

    def _instantiate(self) -> None:
        import fmpy.fmi2 as f2
        import fmpy.fmi3 as f3
        import numpy as np
        md = self.fmu.model_description
        kwargs = dict(modelIdentifier=self.fmu.interface.modelIdentifier,
                      unzipDirectory=self.fmu.unzipdir, instanceName=self.name)
        if self._v3:
            self._fmu = f3.FMU3Model(guid=md.instantiationToken, **kwargs)
            self._logger = f3.fmi3LogMessageCallback(self._log3)
            self._call(lambda: self._fmu.instantiate(logMessage=self._logger), "fmi3InstantiateModelExchange")
        else:
            self._fmu = f2.FMU2Model(guid=md.guid, **kwargs)
            callbacks = _fmi2_callbacks(self)
            self._callbacks = callbacks
            self._call(lambda: self._fmu.instantiate(callbacks=callbacks), "fmi2Instantiate")
        self._x = np.zeros(md.numberOfContinuousStates)
        self._dx = np.zeros_like(self._x)
        self._z = np.zeros(md.numberOfEventIndicators)
        self._pointers = [a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
                          for a in (self._x, self._dx, self._z)]
        self._next_event = None

    def native_functions(self):
        raise LookupError("model exchange runs in the Python loop")

    def native_reference(self, name: str) -> int:
        raise LookupError("model exchange runs in the Python loop")

    def _update_discrete_states(self, t: float) -> None:
        """The event iteration; a terminate request ends it (and the run)."""
        f = self._fmu.updateDiscreteStates if self._v3 else self._fmu.newDiscreteStates
        name = f"fmi{self.fmu.fmi_version}{'UpdateDiscreteStates' if self._v3 else 'NewDiscreteStates'}"
        again = True
        while again:
            again, terminate, _, _, defined, next_time = self._call(f, name)
            if terminate:
                raise TerminateRequested(self.name, f"{name}: terminateSimulation", t)
        self._next_event = next_time if defined else None

    def initialize(self, start_time: float = 0.0, step: float | None = None) -> None:
        super().initialize(start_time, step)
        self._update_discrete_states(start_time)
        self._call(self._fmu.enterContinuousTimeMode, "enterContinuousTimeMode")
        x, dx, z = self._pointers
        if self._z.size:
            self._call(lambda: self._fmu.getEventIndicators(z, self._z.size), "getEventIndicators")

    def _euler(self, t: float, t_next: float) -> bool:
        """One Euler step from t to t_next; whether an event indicator changed sign."""
        import numpy as np
        x, dx, z = self._pointers
        n = self._x.size
        get_dx = self._fmu.getContinuousStateDerivatives if self._v3 else self._fmu.getDerivatives
        if n:
            self._call(lambda: self._fmu.getContinuousStates(x, n), "getContinuousStates")
            self._call(lambda: get_dx(dx, n), "getDerivatives")
            self._x += (t_next - t) * self._dx
            self._call(lambda: self._fmu.setContinuousStates(x, n), "setContinuousStates")
        if not self._z.size:
            return False
        before = self._z.copy()  # as FMPy's Euler: the indicators of the previous step
        self._call(lambda: self._fmu.getEventIndicators(z, self._z.size), "getEventIndicators")
        return bool(np.any(((before < 0) & (self._z >= 0)) | ((before > 0) & (self._z <= 0))))

    def step(self, t: float, h: float) -> None:
        """From t to t + h, as FMPy's loop does between two output points."""
        end = t + h
        time = t
        close = math.isclose  # FMPy's comparison of times
        while time < end and not close(time, end):
            target = end
            time_event = False
            if self._next_event is not None and self._next_event > time:
                time_event = self._next_event < end or close(self._next_event, end)
                if self._next_event < end and not close(self._next_event, end):
                    target = self._next_event
            state_event = self._euler(time, target)
            time = target
            self._call(lambda: self._fmu.setTime(time), "setTime")
            step_event = False
            if self.fmu.interface.needsCompletedIntegratorStep:
                step_event, terminate = self._call(self._fmu.completedIntegratorStep,
                                                   "completedIntegratorStep")
                if terminate:
                    raise TerminateRequested(self.name, "completedIntegratorStep: terminateSimulation", time)
            if time_event or state_event or step_event:
                self._call(self._fmu.enterEventMode, "enterEventMode")
                self._update_discrete_states(time)
                self._call(self._fmu.enterContinuousTimeMode, "enterContinuousTimeMode")
        self.time = end
