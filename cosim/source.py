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

import math
from pathlib import Path

import numpy as np

from .component import ComponentError, Port, PythonComponent
from .system import SystemFileError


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
    for n in names[1:]:
        column = np.asarray(table[n])
        if column.dtype.kind not in "biuf":
            raise SystemFileError(f"{path}: column {n!r} is not numeric")
        if column.dtype.kind == "f" and not np.all(np.isfinite(column)):
            raise SystemFileError(f"{path}: column {n!r} has a value that is not finite")
        columns[n] = column
    return t, columns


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


class InputFile(PythonComponent):
    """The columns of a CSV file as outputs. kinds: column -> (port type, held), from the
    inputs they feed; a column not in kinds is a continuous Real."""

    path_parameters = ("source",)

    def __init__(self, name: str, source: str, kinds: dict | None = None):
        self.source = Path(source)
        self.t, self.columns = read_table(source)
        kinds = kinds or {}
        unknown = sorted(set(kinds) - set(self.columns))
        if unknown:
            raise ComponentError(f"{name}: {self.source.name} has no column {unknown[0]!r} "
                                 f"(its columns: {', '.join(self.columns)})")
        self.kinds = {n: kinds.get(n, ("Real", False)) for n in self.columns}
        super().__init__(name, [Port(n, self.kinds[n][0], "output", description=f"column of {self.source.name}")
                                for n in self.columns])
        self.time = 0.0

    def outputs_changed(self) -> None:
        for n, (type_, hold) in self.kinds.items():
            v = value_at(self.time, self.t, self.columns[n], hold or type_ != "Real")
            self.values[n] = float(v) if type_ == "Real" else bool(v) if type_ == "Boolean" else int(v)

    def initialize(self, start_time: float, step: float) -> None:
        super().initialize(start_time, step)
        self._stale = True
