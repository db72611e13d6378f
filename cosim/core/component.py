"""The component interface: what the master (the Sampler) sees of a block.

An FMU instance (cosim.core.fmu.FMUComponent) and a Python component (the CAN gateway of hil/,
or any user class) look the same: named ports with a type, the direct feedthrough of outputs
from inputs, and per cycle reads, writes and a step. The master asks a component once for a
`reader`/`writer` bound to a list of ports, then calls those every sample: that is where an
FMU preallocates its value-reference arrays.
"""
from __future__ import annotations

import abc
import signal as _signal
import math
import re
from dataclasses import dataclass
from typing import Callable, Sequence

TYPES = ("Real", "Integer", "Boolean")  # what the compiled cycle and the results carry
KINDS = TYPES + ("String", "Binary")     # what ports may carry


class ComponentError(RuntimeError):
    """A component refused a call or failed; the message names the component."""


class TerminateRequested(Exception):
    """A component asked to end the run (FMI's terminateSimulation / fmi2Terminated): not a
    failure. `time` is when it stopped (its last successful time)."""

    def __init__(self, component: str, how: str, time: float | None = None):
        super().__init__(f"{component} asked to terminate the simulation ({how})")
        self.component = component
        self.time = time


class Stopped(KeyboardInterrupt):
    """A request to stop a run: a signal (exit status 128 + it) or a console's `stop`."""

    def __init__(self, why: str, exit_status: int):
        super().__init__(why)
        self.exit_status = exit_status

    @classmethod
    def by_signal(cls, signum: int) -> "Stopped":
        return cls("interrupted" if signum == _signal.SIGINT else
                   f"terminated ({_signal.Signals(signum).name})", 128 + signum)


class ConfigurationError(ComponentError):
    """What the user asked for cannot be set up (an unknown parameter, a value of the wrong type
    or out of range, a run too long to record): bad input, not a failure while running."""


class SystemFileError(ValueError):
    """A system, scenario, input or trajectory file that cannot be run; the message says where
    and why. (Here, not with the system files, because input tables raise it too.)"""


@dataclass(frozen=True)
class Port:
    name: str
    type: str             # Real | Integer | Boolean | String | Binary
    causality: str        # input | output | parameter | local | ...
    unit: str | None = None
    start: object = None
    description: str = ""
    fmi_type: str | None = None   # the FMU's own type (Float32, UInt8, Enumeration...)
    items: tuple = ()             # an Enumeration's (name, value) pairs


INT32 = (-2 ** 31, 2 ** 31 - 1)


def integer_range(fmi_type: str | None) -> tuple[int, int]:
    """The values an FMI integer type holds (Integer, FMI 2's Enumeration: 32 bits; an
    Enumeration is checked against its items)."""
    m = re.fullmatch(r"(U?)Int(8|16|32|64)", fmi_type or "")
    if not m:
        return INT32
    bits = int(m.group(2))
    return (0, 2 ** bits - 1) if m.group(1) else (-2 ** (bits - 1), 2 ** (bits - 1) - 1)


def _article(word: str) -> str:
    return "an" if word[0] in "AEIOU" else "a"


def convert(owner: str, port: Port, value):
    """value as the port's type, or a ConfigurationError: no silent truncation of an integer
    beyond its type's range, no infinite or NaN Real; Enumerations by item name or value,
    Binary from bytes or hex text."""
    name, type_ = port.name, port.type
    ok = not isinstance(value, bool) and isinstance(value, (int, float))
    if type_ == "Integer" and port.items and isinstance(value, str):
        found = dict(port.items).get(value)
        if found is None:
            raise ConfigurationError(f"{owner}: {name} is an Enumeration of "
                                     f"{', '.join(n for n, _ in port.items)}, not {value!r}")
        return int(found)
    if type_ == "Real" and ok and math.isfinite(value):
        if port.fmi_type == "Float32" and abs(value) > 3.4028234663852886e38:
            raise ConfigurationError(f"{owner}: {name} = {value!r} is beyond the range of a Float32")
        return float(value)
    if type_ == "Integer" and ok and (isinstance(value, int) or value.is_integer()):
        low, high = integer_range(port.fmi_type)
        if port.items and int(value) not in {int(v) for _, v in port.items}:
            raise ConfigurationError(f"{owner}: {name} = {value!r} is no item of its Enumeration "
                                     f"({', '.join(f'{n}={v}' for n, v in port.items)})")
        if low <= value <= high:
            return int(value)
        raise ConfigurationError(f"{owner}: {name} = {value!r} is outside the range "
                                 f"[{low}, {high}] of an FMI {port.fmi_type or 'Integer'}")
    if type_ == "Boolean" and isinstance(value, bool):
        return value
    if type_ == "String" and isinstance(value, str):
        return value
    if type_ == "Binary" and isinstance(value, (bytes, bytearray)):
        return bytes(value)
    if type_ == "Binary" and isinstance(value, str):
        try:
            return bytes.fromhex(value)
        except ValueError:
            pass
    what = port.fmi_type if port.fmi_type in ("Enumeration", "Float32") else type_
    hint = {"Real": ", finite", "Binary": " (bytes or hex digits)"}.get(type_, "")
    raise ConfigurationError(f"{owner}: {name} is {_article(what)} {what}{hint}, not {value!r}")


class Component(abc.ABC):
    """One block of the control loop."""

    name: str
    ports: dict[str, Port]

    @abc.abstractmethod
    def dependencies(self) -> dict[str, tuple[str, ...]]:
        """For each output, the inputs it depends on directly (within the same sample)."""

    @abc.abstractmethod
    def initialize(self, start_time: float, step: float) -> None:
        """Parameters are applied; after this the component is ready for its first sample."""

    @abc.abstractmethod
    def writer(self, names: Sequence[str]) -> Callable[[Sequence], None]:
        """A function that sets these inputs (or tunable parameters) to a sequence of values."""

    @abc.abstractmethod
    def reader(self, names: Sequence[str]) -> Callable[[], list]:
        """A function that returns the current values of these ports."""

    @abc.abstractmethod
    def step(self, t: float, h: float) -> None:
        """Advance from t to t + h: the inputs set at t are held over the step."""

    def terminate(self) -> None:
        """End of the run: release what the component holds."""

    # conveniences for tests and scripts, not for the per-sample loop
    def set(self, **values) -> None:
        self.writer(list(values))(list(values.values()))

    def get(self, *names):
        values = self.reader(list(names))()
        return values[0] if len(names) == 1 else values

    def inputs(self) -> list[str]:
        return [p.name for p in self.ports.values() if p.causality == "input"]

    def outputs(self) -> list[str]:
        return [p.name for p in self.ports.values() if p.causality == "output"]

    def port(self, name: str) -> Port:
        try:
            return self.ports[name]
        except KeyError:
            raise ConfigurationError(f"{self.name} has no port {name!r}") from None


class PythonComponent(Component):
    """A base for components written in Python: ports declared as Port objects, values kept
    in a dict. Subclasses compute their outputs in `outputs_changed` (called before outputs
    are read, after inputs changed) and advance in `step`."""

    def __init__(self, name: str, ports: Sequence[Port], feedthrough: dict | None = None):
        self.name = name
        self.ports = {p.name: p for p in ports}
        self.values = {p.name: p.start for p in ports}
        self._feedthrough = {k: tuple(v) for k, v in (feedthrough or {}).items()}
        self._stale = True

    def dependencies(self):
        return {o: self._feedthrough.get(o, ()) for o in self.outputs()}

    def initialize(self, start_time: float, step: float) -> None:
        self.time = start_time

    def writer(self, names):
        for n in names:
            self.port(n)
        values = self.values

        def write(vals):
            for n, v in zip(names, vals):
                values[n] = v
            self._stale = True
        return write

    def reader(self, names):
        for n in names:
            self.port(n)
        values = self.values

        def read():
            if self._stale:
                self.outputs_changed()
                self._stale = False
            return [values[n] for n in names]
        return read

    def outputs_changed(self) -> None:
        """Compute the outputs that depend directly on inputs."""

    def step(self, t: float, h: float) -> None:
        self.time = t + h
        self._stale = True
