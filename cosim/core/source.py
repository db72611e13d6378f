"""Inputs from a file: a CSV table of signals over time as a component whose outputs feed any
FMU's inputs (FMPy's `input=`, fmusim's `--input-file`, the FMI cross-check suite's _in.csv).

The first column is the time, each other column one signal (its header names it). Between the
table's times a signal is interpolated as FMPy does: continuous Reals linearly, everything else
(Integers, Booleans, Reals of discrete variability) held at the last value; where a time appears
twice (a step in the signal) the value after it is taken from that time on. Before the first
and after the last time the first and last values are held.

In a system file:

    connections = ["inputs.u -> model.u"]

    [components.inputs]
    source = "in.csv"              # relative to the system file

Each column's type and interpolation follow the input it is connected to."""
from __future__ import annotations

import ctypes as C
import math
from pathlib import Path

import numpy as np

from .component import ComponentError, Port, PythonComponent, SystemFileError


def read_table(path: str | Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The times and the columns of a CSV file, checked: a header, numbers, times that never
    go back."""
    from fmpy.util import read_csv
    path = Path(path)
    if not path.is_file():
        raise SystemFileError(f"input file not found: {path}")
    try:
        table = read_csv(str(path))
    except Exception as e:
        raise SystemFileError(f"{path}: not a CSV table of signals ({e})") from None
    names = table.dtype.names or ()
    if len(names) < 2 or table.ndim != 1 or table.size < 1:
        raise SystemFileError(f"{path}: needs a time column and at least one signal, with a header")
    t = np.asarray(table[names[0]], dtype=float)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        raise SystemFileError(f"{path}: the times (first column, {names[0]!r}) must be finite "
                              "and never decrease")
    columns = {}
    exact = _exact_integers(path, names)
    for n in names[1:]:
        column = exact.get(n, np.asarray(table[n]))
        if column.dtype.kind not in "biufO":  # O: integers beyond 2**53, exact
            raise SystemFileError(f"{path}: column {n!r} is not numeric")
        if column.dtype.kind == "f" and not np.all(np.isfinite(column)):
            raise SystemFileError(f"{path}: column {n!r} has a value that is not finite")
        columns[n] = column
    return t, columns


def _exact_integers(path: Path, names) -> dict[str, np.ndarray]:
    """The columns of integers a float64 would round (beyond 2**53: an Int64 or UInt64 input),
    read again from the text as Python ints; fmpy.util.read_csv reads every cell as a float."""
    import csv
    with open(path, newline="") as f:
        rows = list(csv.reader(f))[1:]
    out = {}
    for j, n in enumerate(names[1:], start=1):
        cells = [r[j].strip() for r in rows if len(r) > j]
        if cells and all(c.lstrip("+-").isdigit() for c in cells) and any(abs(int(c)) > 2 ** 53 for c in cells):
            out[n] = np.array([int(c) for c in cells], dtype=object)
    return out


def value_at(time: float, t: np.ndarray, y: np.ndarray, hold: bool):
    """y at time, FMPy's rule (fmpy.simulation.Input.interpolate with after_event)."""
    if t.size < 2:
        return y[0]
    i0 = int(np.searchsorted(t, time))
    if i0 == 0:
        return y[0]
    if i0 == len(t):
        return y[-1]
    if hold:
        i = i0 - 1
        while i + 1 < t.size and (t[i + 1] < time or math.isclose(time, t[i + 1])):
            i += 1
        return y[i]
    if math.isclose(time, t[i0]):  # on a sample: after a step, the value after it
        while i0 < len(t) - 1 and math.isclose(t[i0], t[i0 + 1]):
            i0 += 1
        return y[i0]
    t0, t1, y0, y1 = t[i0 - 1], t[i0], float(y[i0 - 1]), float(y[i0])
    return y0 + (y1 - y0) * (time - t0) / (t1 - t0)


class _Table(C.Structure):  # schedule.c's Table
    _fields_ = [("n_times", C.c_int), ("n_columns", C.c_int), ("t", C.POINTER(C.c_double)),
                ("y", C.POINTER(C.c_double)), ("hold", C.POINTER(C.c_int)), ("time", C.c_double)]


class InputFile(PythonComponent):
    """The columns of a CSV file (or of a table given as times and columns) as outputs.
    kinds: column -> (port type, held), from the inputs they feed; a column not in kinds is a
    continuous Real. absorb: inputs it takes and ignores (`cosim timing` closes an FMU's loop
    with them). In the compiled cycle, schedule.c's table does what outputs_changed does."""

    path_parameters = ("source",)

    def __init__(self, name: str, source: str | None = None, kinds: dict | None = None,
                 table: tuple | None = None, absorb: tuple = ()):
        if table is not None:
            self.source, (self.t, self.columns) = Path(name), table
        else:
            self.source = Path(source)
            self.t, self.columns = read_table(source)
        kinds = kinds or {}
        unknown = sorted(set(kinds) - set(self.columns))
        if unknown:
            raise ComponentError(f"{name}: {self.source.name} has no column {unknown[0]!r} "
                                 f"(its columns: {', '.join(self.columns)})")
        self.kinds = {n: kinds.get(n, ("Real", False)) for n in self.columns}
        ports = [Port(n, self.kinds[n][0], "output", description=f"column of {self.source.name}")
                 for n in self.columns]
        ports += [Port(n, type_, "input", start=start) for n, type_, start in absorb]
        super().__init__(name, ports)
        self.time = 0.0
        self._table = None

    def outputs_changed(self) -> None:
        for n, (type_, hold) in self.kinds.items():
            v = value_at(self.time, self.t, self.columns[n], hold or type_ != "Real")
            self.values[n] = float(v) if type_ == "Real" else bool(v) if type_ == "Boolean" else int(v)

    def initialize(self, start_time: float, step: float) -> None:
        super().initialize(start_time, step)
        self._stale = True
        if self._table is not None:
            self._table.time = start_time

    # -- the compiled cycle
    def native_functions(self):
        from .native import library
        lib = library()
        if lib is None:
            raise LookupError("the native cycle is not available")
        names = list(self.columns)
        # len(t), not -1: a table of no column (an FMU without inputs) leaves -1 nothing to infer
        self._arrays = (np.ascontiguousarray(self.t, dtype=float),
                        np.ascontiguousarray(np.array([self.columns[n] for n in names], dtype=float).reshape(len(names), len(self.t))),
                        np.ascontiguousarray([int(self.kinds[n][1] or self.kinds[n][0] != "Real") for n in names], dtype=np.int32))
        t, y, hold = self._arrays
        self._table = _Table(len(t), len(names), t.ctypes.data_as(C.POINTER(C.c_double)),
                             y.ctypes.data_as(C.POINTER(C.c_double)), hold.ctypes.data_as(C.POINTER(C.c_int)),
                             self.time)

        def address(f):
            return C.cast(getattr(lib, f), C.c_void_p).value
        get = [address(f"rc_table_get_{k}") for k in ("real", "integer", "boolean")]
        return (2, C.addressof(self._table), get, [address("rc_table_set")] * 3, address("rc_table_do_step"),
                (None, None))

    def native_reference(self, name: str) -> int:
        names = list(self.columns)
        return names.index(name) if name in self.columns else 0  # an absorbed input: ignored
