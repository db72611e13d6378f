"""Recorded runs: one row per sample, time first; CSV that fmpy.util.read_csv reads, the
tracking summary, and the paper's figures (19: desired and measured positions, 21: errors)."""
from __future__ import annotations

import io
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .component import ComponentError


@dataclass
class Results:
    names: list[str]      # the recorded signals, without time
    rows: np.ndarray      # samples x (1 + len(names)), time first

    @property
    def time(self) -> np.ndarray:
        return self.rows[:, 0]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows[:, 1 + self.names.index(name)]

    def __len__(self):
        return len(self.rows)

    def write_csv(self, path: str | Path) -> None:
        ResultsFile(path, self.names).close(self.rows, len(self))

    @classmethod
    def read_csv(cls, path: str | Path) -> "Results":
        """A results.csv, also one whose writer was killed in the middle of a line (the cut
        line is left out)."""
        lines = Path(path).read_text().splitlines(keepends=True)
        if not lines:
            raise ValueError(f"{path} is empty")
        if not lines[-1].endswith("\n") and len(lines) > 1:
            lines.pop()
        names = [n.strip().strip('"') for n in lines[0].split(",")]
        rows = np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1 else np.empty((0, len(names)))
        if rows.shape[1] != len(names):
            raise ValueError(f"{path}: {rows.shape[1]} columns under {len(names)} names")
        return cls(names[1:], rows)


class ResultsError(ComponentError):
    """The results cannot be written (the disk is full, the file too large, the folder gone)."""


class ResultsFile:
    """results.csv written while a run goes: the header at once, then the new rows whenever
    `interval` seconds of wall time have passed since the last write, and the rest at close,
    each write straight to the operating system (no buffer), so that a killed process (SIGKILL,
    out of memory) loses at most the last interval (and may leave its last line cut, which
    Results.read_csv leaves out). A write that fails (a full disk) is cut back to the whole rows
    before it and raises ResultsError; `written` counts the rows in the file, `error` says why
    the rest is not."""

    BLOCK = 256  # rows per write

    def __init__(self, path: str | Path, names: list[str], interval: float = 1.0):
        self.path = Path(path)
        try:
            self.file = open(path, "wb", buffering=0)
        except OSError as e:
            raise ResultsError(f"cannot write {self.path} ({e.strerror})") from None
        self.written, self.error = 0, None
        self._out(",".join(['"time"'] + [f'"{n}"' for n in names]) + "\n")
        self.interval, self.last = interval, time.monotonic()

    def update(self, rows: np.ndarray, n: int) -> None:
        """rows[:n] are complete."""
        if n > self.written and time.monotonic() - self.last >= self.interval:
            self._write(rows, n)

    def _write(self, rows, n):
        for start in range(self.written, n, self.BLOCK):  # blocks: a full disk keeps what fits
            end = min(n, start + self.BLOCK)
            text = io.StringIO()
            np.savetxt(text, rows[start:end], delimiter=",", fmt="%.17g")
            self._out(text.getvalue())
            self.written = end
        self.last = time.monotonic()

    def _out(self, text: str) -> None:
        """All of text, or nothing of it: a kill leaves no half row, a full disk neither."""
        if self.error:
            raise ResultsError(self.error)
        data, end = text.encode(), self.file.tell()
        try:
            done = 0
            while done < len(data):
                done += self.file.write(data[done:])
        except OSError as e:
            os.ftruncate(self.file.fileno(), end)
            self.file.seek(end)
            self.error = (f"cannot write {self.path} ({e.strerror}): the {self.written} rows before "
                          "are kept")
            raise ResultsError(self.error) from None

    def close(self, rows: np.ndarray | None, n: int) -> None:
        try:
            if n > self.written and not self.error:
                self._write(rows, n)
        finally:
            self.file.close()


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


def tracking(results: Results, desired: list[str], measured: list[str]) -> list[dict]:
    """RMS and maximum of desired - measured per joint."""
    out = []
    for d, m in zip(desired, measured):
        e = results[d] - results[m]
        out.append({"desired": d, "measured": m, "rms": float(np.sqrt(np.mean(e ** 2))),
                    "max": float(np.max(np.abs(e)))})
    return out


def summary_text(stats: list[dict]) -> str:
    lines = [f"{'joint':<6}{'measured':<24}{'RMS error (rad)':>18}{'max error (rad)':>18}"]
    for j, s in enumerate(stats, start=1):
        lines.append(f"{j:<6}{s['measured']:<24}{s['rms']:>18.3e}{s['max']:>18.3e}")
    return "\n".join(lines)


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")  # files only, no screen needed
    import matplotlib.pyplot as plt
    return plt


def plot_positions(results: Results, desired, measured, path, title=""):
    """Fig. 19: desired and measured position of each joint."""
    plt = _pyplot()
    n = len(desired)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), sharex=True, squeeze=False)
    for j, (d, m, ax) in enumerate(zip(desired, measured, axes[:, 0]), start=1):
        ax.plot(results.time, results[d], "--", label=f"desired ({d})")
        ax.plot(results.time, results[m], label=f"measured ({m})")
        ax.set_ylabel(f"joint {j} (rad)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title or "Position")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors(runs: list[tuple[str, Results, list, list]], path, title="Position error"):
    """Fig. 21: position error desired - measured of each joint, for one or more runs."""
    plt = _pyplot()
    n = max(len(d) for _, _, d, _ in runs)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), sharex=True, squeeze=False)
    for label, results, desired, measured in runs:
        for j, (d, m) in enumerate(zip(desired, measured)):
            axes[j, 0].plot(results.time, results[d] - results[m], label=label, lw=1)
    for j in range(n):
        axes[j, 0].set_ylabel(f"joint {j + 1} (rad)")
        axes[j, 0].grid(True, alpha=0.3)
        axes[j, 0].legend(loc="best", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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

