"""Measurements of the control cycle: its timing (`cosim run --profile`, the paper's Fig. 20),
pacing to the wall clock (`cosim run --realtime`), bounded distributions and per-cycle series,
and the host's CPU steal. Free of the Sampler, which uses them.

The profile reads the clock once between consecutive calls, so each call's time includes the
master's work of preparing it and the calls' times add up exactly to the cycle: the cycle is
the exchange, from reading the cards' sensors to writing the voltages out (what Fig. 20
measures), and the steps follow it.
"""
from __future__ import annotations

import functools
import math
import time
from pathlib import Path

import numpy as np


def percentiles(values_us: np.ndarray) -> dict:
    """p50, p99, p99.9 and the maximum of a series of microseconds."""
    out = {f"p{q:g}": float(np.percentile(values_us, q)) for q in (50, 99, 99.9)}
    out["max"] = float(np.max(values_us))
    return out


class Distribution:
    """Percentiles of a series of any length in bounded memory (a real-time run of hours):
    counts in bins `resolution` wide up to `limit`, above it in bins 1 % wide; the count and
    the maximum exact. A percentile is its bin's lower edge: exact to the resolution below the
    limit (choose the resolution of what is printed), to 1 % above it. Values are magnitudes
    (a negative one counts as 0)."""

    GROWTH = 1.01

    def __init__(self, resolution: float, limit: float):
        self.resolution, self.limit = resolution, limit
        self.linear = np.zeros(int(round(limit / resolution)), dtype=np.int64)
        self.log = np.zeros(int(math.log(1e12) / math.log(self.GROWTH)) + 1, dtype=np.int64)
        self.n, self.max = 0, -math.inf

    def add(self, x: float) -> None:
        if x < self.limit:
            self.linear[max(0, int(x / self.resolution))] += 1
        else:
            self.log[min(len(self.log) - 1, int(math.log(x / self.limit) / math.log(self.GROWTH)))] += 1
        self.n += 1
        self.max = max(self.max, x)

    def extend(self, values: np.ndarray) -> None:
        """add() of each value (NaN left out), at numpy's speed."""
        values = values[~np.isnan(values)]
        if not len(values):
            return
        low = values < self.limit
        bins = np.clip((values[low] / self.resolution).astype(np.int64), 0, len(self.linear) - 1)
        self.linear += np.bincount(bins, minlength=len(self.linear))
        high = values[~low]
        if len(high):
            bins = (np.log(high / self.limit) / math.log(self.GROWTH)).astype(np.int64)
            self.log += np.bincount(np.minimum(bins, len(self.log) - 1), minlength=len(self.log))
        self.n += len(values)
        self.max = max(self.max, float(values.max()))

    def percentile(self, q: float) -> float:
        """The value below which q % of the series lies (the nearest rank's bin)."""
        if not self.n:
            return math.nan
        k = int(round(q / 100 * (self.n - 1)))  # 0-based rank
        below = np.cumsum(self.linear)
        if k < below[-1]:
            value = int(np.searchsorted(below, k, side="right")) * self.resolution
        else:
            i = int(np.searchsorted(np.cumsum(self.log), k - below[-1], side="right"))
            value = self.limit * self.GROWTH ** i
        return min(value, self.max)

    def summary(self) -> dict:
        """p50, p99, p99.9 and the maximum, as `percentiles` gives them."""
        out = {f"p{q:g}": self.percentile(q) for q in (50, 99, 99.9)}
        out["max"] = self.max if self.n else math.nan
        return out


class Series:
    """A value per sample for a run of any length (a HIL run of hours at 1 kHz): the values
    go to an unnamed temporary file a block at a time, so memory stays bounded; `dist` has
    their percentiles (a Distribution of resolution and limit in the values' unit, times
    `scale`); `blocks` reads them back in order, `np.asarray(series)` all of them."""

    BLOCK = 4096

    def __init__(self, resolution: float, limit: float, scale: float = 1.0):
        self.dist, self.scale = Distribution(resolution, limit), scale
        self.pending: list[float] = []
        self.spooled = 0
        self._file = None

    def append(self, x: float) -> None:
        self.pending.append(x)
        if len(self.pending) >= self.BLOCK:
            self._spill()

    def _spill(self) -> None:
        import tempfile
        values = np.asarray(self.pending, dtype=np.float64)
        self.dist.extend(values * self.scale)
        if self._file is None:
            self._file = tempfile.TemporaryFile(prefix="cosim-series-")
        self._file.seek(0, 2)
        self._file.write(values.tobytes())
        self.spooled += len(values)
        self.pending = []

    def __len__(self) -> int:
        return self.spooled + len(self.pending)

    def __bool__(self) -> bool:
        return len(self) > 0

    def blocks(self, size: int = 65536):
        """The values in order, `size` at a time."""
        for start in range(0, self.spooled, size):
            self._file.seek(start * 8)
            yield np.fromfile(self._file, dtype=np.float64, count=min(size, self.spooled - start))
        if self.pending:
            yield np.asarray(self.pending, dtype=np.float64)

    def __array__(self, dtype=None, copy=None):
        values = np.concatenate(list(self.blocks())) if len(self) else np.empty(0)
        return values.astype(dtype) if dtype is not None else values

    def percentile(self, q: float) -> float:
        """In the values' unit times scale."""
        if self.pending:
            self._spill()
        return self.dist.percentile(q)

    @property
    def max(self) -> float:
        if self.pending:
            self._spill()
        return self.dist.max


class Profile:
    """Nanoseconds of every call of every sample: the exchange's calls (each naming its
    component) and each component's step."""

    def __init__(self, call_components: list[str], step_names: list[str], samples: int,
                 labels: list[str] | None = None):
        self.call_components = call_components
        self.labels = labels or ["call"] * len(call_components)  # what each call is: fmi2GetReal (3)
        self.names = step_names
        self.exchange_ns = np.zeros((samples, len(call_components)), dtype=np.int64)
        self.step_ns = np.zeros((samples, len(step_names)), dtype=np.int64)
        self.samples = samples

    @staticmethod
    def _time(row, functions) -> None:
        """Call each function, the clock read once between consecutive calls."""
        clock = time.perf_counter_ns
        before = clock()
        for j, f in enumerate(functions):
            f()
            now = clock()
            row[j] = now - before
            before = now

    def exchange(self, k: int, calls) -> None:
        self._time(self.exchange_ns[k], (call for _, call in calls))

    def step(self, k: int, t: float, h: float, steps) -> None:
        """steps: one function f(t, h) per component, in the order of the names."""
        self._time(self.step_ns[k], (functools.partial(f, t, h) for f in steps))

    def trimmed(self, n: int) -> "Profile":
        p = Profile(self.call_components, self.names, 0, self.labels)
        p.exchange_ns, p.step_ns, p.samples = self.exchange_ns[:n], self.step_ns[:n], n
        return p

    # -- what the profile says
    @property
    def cycle_us(self) -> np.ndarray:
        return self.exchange_ns.sum(axis=1) / 1e3

    def component_cycle_us(self) -> dict[str, np.ndarray]:
        """Each component's share of the cycle (its reads and writes), per sample."""
        out = {}
        for j, comp in enumerate(self.call_components):
            out.setdefault(comp, np.zeros(self.samples))
            out[comp] = out[comp] + self.exchange_ns[:, j] / 1e3
        return out

    def write_csv(self, path: str | Path, times: np.ndarray) -> None:
        shares = self.component_cycle_us()
        names = ["time", "cycle_us"] + [f"{c}_us" for c in shares] + [f"step.{c}_us" for c in self.names]
        columns = [times, self.cycle_us] + list(shares.values()) + [self.step_ns[:, j] / 1e3
                                                                  for j in range(len(self.names))]
        data = np.column_stack(columns)
        np.savetxt(path, data, delimiter=",", header=",".join(f'"{n}"' for n in names), comments="",
                   fmt="%.6g")

    def summary(self) -> str:
        s = percentiles(self.cycle_us)
        step = percentiles(self.step_ns.sum(axis=1) / 1e3)
        return (f"cycle (sensors read -> voltages out): p50 {s['p50']:.1f} us, p99 {s['p99']:.1f} us, "
                f"max {s['max']:.1f} us; steps of all components: p50 {step['p50']:.1f} us")

    def plot_timeline(self, path: str | Path, title: str = "") -> None:
        """One cycle, the one with the median cycle time, laid out by component (Fig. 20)."""
        from .plots import pyplot
        plt = pyplot()
        k = int(np.argsort(self.cycle_us[:-1] if self.samples > 1 else self.cycle_us)[
            (self.samples - 1) // 2 if self.samples > 1 else 0])
        rows = list(dict.fromkeys(self.call_components + self.names))
        fig, ax = plt.subplots(figsize=(10, 0.45 * len(rows) + 1.5))
        t = 0.0
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for j, comp in enumerate(self.call_components):
            d = self.exchange_ns[k, j] / 1e3
            ax.broken_barh([(t, d)], (rows.index(comp) - 0.4, 0.8), color=colors[0])
            t += d
        cycle = t
        for j, comp in enumerate(self.names):
            d = self.step_ns[k, j] / 1e3
            ax.broken_barh([(t, d)], (rows.index(comp) - 0.4, 0.8), color=colors[1])
            t += d
        ax.axvline(cycle, color="k", lw=0.8, ls="--")
        ax.text(cycle, len(rows) - 0.5, f"  voltages out: {cycle:.0f} us", va="top", fontsize=8)
        ax.set_yticks(range(len(rows)), rows)
        ax.invert_yaxis()
        ax.set_xlabel("time since the sample (us): blue, the exchange in port order; orange, doStep")
        ax.set_title(title or f"One control cycle (sample {k}, the median)")
        ax.grid(True, axis="x", alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


class Pacer:
    """Starts sample k at k periods after the first on the wall clock: sleeps, then spins for
    the last part (sleep alone wakes up late by tens of microseconds). A sample whose time has
    already passed when it is due is an overrun; the schedule does not slip, later samples
    catch up. What it keeps does not grow with the run: the period jitter (each start's
    distance from the previous one, minus the period) as a Distribution in 0.1 us bins."""

    def __init__(self, period: float):
        self.period = period
        self.spin = min(1e-3, period / 2)
        self.jitter = Distribution(0.1, 10_000.0)  # us
        self.samples, self.overruns = 0, 0
        self.origin = self.first = self.last = None

    def wait(self, k: int) -> None:
        clock = time.perf_counter
        if self.origin is None:
            self.origin = clock()
        deadline = self.origin + k * self.period
        now = clock()
        if now > deadline + 1e-6 and k:
            self.overruns += 1
        else:
            if deadline - now > self.spin:
                time.sleep(deadline - now - self.spin)
            while clock() < deadline:
                pass
        start = clock()
        if self.last is not None:
            self.jitter.add(abs(start - self.last - self.period) * 1e6)
        self.first = start if self.first is None else self.first
        self.last = start
        self.samples += 1

    @property
    def wall_time(self) -> float:
        return self.last - self.first if self.samples > 1 else 0.0

    def summary(self) -> str:
        j = self.jitter.summary() if self.jitter.n else {"p50": 0, "p99": 0, "max": 0}
        return (f"real time at {self.period * 1e3:g} ms: {self.samples} samples in {self.wall_time:.3f} s "
                f"of wall time, {self.overruns} overruns; period jitter |p50| {j['p50']:.1f} us, "
                f"p99 {j['p99']:.1f} us, max {j['max']:.1f} us")


# --------------------------------------------------- `cosim timing`: a real-time budget check

def cpu_times(cpu: int | None = None) -> list[int] | None:
    """The host's CPU times from /proc/stat (user nice system idle iowait irq softirq steal
    ...): all CPUs together, or CPU `cpu`'s alone (a loop pinned there meets its steal, not
    the average's); None where there are none."""
    name = "cpu" if cpu is None else f"cpu{cpu}"
    try:
        with open("/proc/stat") as f:
            for line in f:
                fields = line.split()
                if fields and fields[0] == name:
                    return [int(x) for x in fields[1:]]
    except OSError:
        pass
    return None


def steal_fraction(before: list[int] | None, after: list[int] | None) -> float | None:
    """The share of CPU time the hypervisor gave to others between two cpu_times()."""
    if not before or not after or len(before) < 8:
        return None
    delta = [b - a for a, b in zip(before, after)]
    total = sum(delta[:8])
    return delta[7] / total if total > 0 else 0.0
