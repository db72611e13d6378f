"""Recorded runs: the Sampler's Recorder (rows to a file through a bounded buffer), the
tracking summary, and the paper's figures (19: desired and measured positions, 21: errors),
drawn from files of any length. The files themselves: resultfiles."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from .component import ComponentError
from .resultfiles import (FORMATS, ParquetFile, Results, ResultsError, ResultsFile, StoredResults,  # noqa: F401
                          _as_float, open_results, results_file)

#: the bytes of rows a run holds in memory while its rows go to a file (the rest is on disk)
CHUNK_BYTES = 4 * 2 ** 20
#: the seconds of wall time between two hand-overs of rows to the sink
INTERVAL = 1.0


class Recorder:
    """The rows of a run as the Sampler records them. With a sink (a ResultsFile) a ring of at
    most CHUNK_BYTES: row i in buffer[i % capacity], handed to the sink every `interval`
    seconds of wall time (`due`) and whenever the ring is full; a row is written over only once
    the sink has it. Memory does not grow with the run, and a kill loses at most the last
    interval. Without one, every row is kept in memory for the Results.
    `count` rows recorded, `handed` of them given to the sink. A paced compiled run writes
    the ring from its own thread (schedule.c's Ring over this buffer): it says `count` and
    is told `handed` (see _CompiledLoop). exact: the columns (indices into names) whose
    values a float64 does not hold."""

    def __init__(self, names: list[str], samples: int, exact=(), sink=None, interval: float | None = None):
        width = len(names) + 1
        capacity = samples if sink is None else max(1, min(samples, CHUNK_BYTES // (8 * width)))
        self.names, self.sink, self.interval = names, sink, INTERVAL if interval is None else interval
        self.buffer = np.zeros((capacity, width))
        self.exact = {c: np.empty(capacity, dtype=object) for c in exact}
        self.count = self.handed = 0
        self.last = time.monotonic()

    @property
    def capacity(self) -> int:
        return len(self.buffer)

    def space(self) -> np.ndarray:
        """The rows where the next samples go, at least one (contiguous: up to the ring's end
        or its first row not handed over)."""
        if self.count - self.handed == self.capacity:
            if self.sink is None:
                raise ComponentError(f"more than the {self.capacity} samples of the run recorded")
            self.flush()
        start = self.count % self.capacity
        return self.buffer[start:start + self.capacity - (self.count - self.handed)]

    def commit(self, n: int) -> None:
        """n more rows of space() are complete."""
        self.count += n

    def record(self, t: float, readers) -> None:
        """One row: time t and what the readers read, each (read, its columns)."""
        row, i = self.space()[0], self.count % self.capacity
        row[0] = t
        for read, columns in readers:
            for col, v in zip(columns, read()):
                if col in self.exact:
                    self.exact[col][i] = v
                    v = _as_float(v)
                row[col + 1] = v
        self.commit(1)

    def due(self) -> bool:
        """The sink is to have the new rows: `interval` has passed since it last had some."""
        return self.sink is not None and time.monotonic() - self.last >= self.interval

    def offer(self) -> None:
        """Hands the new rows to the sink if they are due."""
        if self.due():
            self.flush()

    def flush(self) -> None:
        """The rows not handed over yet to the sink, in one or two blocks (the ring's end, then
        its start)."""
        while self.sink is not None and self.count > self.handed:
            a = self.handed % self.capacity
            b = a + min(self.count - self.handed, self.capacity - a)
            self.handed += b - a  # also if the sink fails: it keeps what fit and says why
            self.sink.write(self.buffer[a:b], {c: v[a:b] for c, v in self.exact.items()})
        self.last = time.monotonic()

    def results(self):
        """Every row recorded: in memory (no sink), or what the sink holds after the last rows
        went to it (a sink that failed says so in its `error`)."""
        if self.sink is None:
            return Results(self.names, self.buffer[:self.count],
                           {self.names[c]: v[:self.count] for c, v in self.exact.items()})
        try:
            self.flush()
        except ResultsError:
            pass
        return self.sink.results()


def write_json(path: Path, data: dict) -> None:
    """data as JSON in path, whole: the new file replaces the old at once; where a full disk
    has no room for a second file, the old one is overwritten in place (run.json fits in the
    block it has). Refused both ways: ResultsError."""
    text = (json.dumps(data, indent=2) + "\n").encode()
    tmp = path.with_name(path.name + ".new")
    try:
        tmp.write_bytes(text)
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        try:
            with open(path, "r+b" if path.exists() else "wb") as f:
                f.write(text)
                f.truncate()
        except OSError as e:
            raise ResultsError(f"cannot write {path} ({e.strerror})") from None


def tracking(results, desired: list[str], measured: list[str]) -> list[dict]:
    """RMS and maximum of desired - measured per joint, a block of rows at a time."""
    squares, worst, n = np.zeros(len(desired)), np.zeros(len(desired)), 0
    for block in results.blocks(desired + measured):
        e = block[:, 1:1 + len(desired)] - block[:, 1 + len(desired):]
        squares += np.sum(e ** 2, axis=0)
        worst = np.maximum(worst, np.max(np.abs(e), axis=0, initial=0.0))
        n += len(block)
    return [{"desired": d, "measured": m, "rms": float(np.sqrt(squares[j] / n)) if n else math.nan,
             "max": float(worst[j])} for j, (d, m) in enumerate(zip(desired, measured))]


def summary_text(stats: list[dict], joints: list[str] = ()) -> str:
    """A line per joint, named as the URDF names it where the system says (else numbered)."""
    names = [joints[j] if j < len(joints) else str(j + 1) for j in range(len(stats))]
    width = max([6] + [len(n) + 2 for n in names])
    lines = [f"{'joint':<{width}}{'measured':<24}{'RMS error (rad)':>18}{'max error (rad)':>18}"]
    for name, s in zip(names, stats):
        lines.append(f"{name:<{width}}{s['measured']:<24}{s['rms']:>18.3e}{s['max']:>18.3e}")
    return "\n".join(lines)


#: points per curve a figure draws at most (min and max of each of ~2000 bins: a 990-pixel-wide
#: axis shows no difference from every sample)
BINS = 2000


def decimated(results, names: list[str], transform=None, bins: int = BINS):
    """(time, values) of the named columns (or of transform(columns)), every sample of a short
    run, and of a long one the first, last, smallest and largest sample of each of `bins` stretches
    in time order, read a block at a time: what a plot of the whole run draws."""
    n = len(results)
    per = max(1, math.ceil(n / bins))
    times, values = [], []
    for block in results.blocks(names, size=per * max(1, StoredResults.BLOCK // per)):
        t, y = block[:, 0], block[:, 1:]
        if transform is not None:
            y = transform(y)
        if per < 4:
            times.append(t)
            values.append(y)
            continue
        for start in range(0, len(t), per):
            seg = slice(start, start + per)
            ys = y[seg]
            picks = np.unique(np.concatenate([[0, len(ys) - 1], np.argmin(ys, axis=0), np.argmax(ys, axis=0)]))
            times.append(t[seg][picks])  # the same samples for every column: a shared time axis
            values.append(ys[picks])
    if not times:
        return np.empty(0), np.empty((0, len(names)))
    return np.concatenate(times), np.concatenate(values)


class Progress:
    """A one-line progress bar on stderr, for runs long enough to want one."""

    def __init__(self, stop: float, stream, width: int = 30):
        self.stop, self.stream, self.width = stop, stream, width
        self.shown = -1

    def __call__(self, t: float) -> None:
        pct = int(100 * t / self.stop) if self.stop else 100
        if pct != self.shown:
            self.shown = pct
            filled = self.width * pct // 100
            self.stream.write(f"\r[{'#' * filled}{'.' * (self.width - filled)}] {pct:3d}%  t = {t:7.2f} s")
            self.stream.flush()

    def close(self):
        if self.shown >= 0:
            self.stream.write("\n")
            self.stream.flush()

