"""Sweeps and tuning: many independent runs of one system with other parameters (`cosim sweep`,
`cosim tune`, or `cosim.sweep` from Python, which returns a pandas DataFrame).

Points come from grids (`pid1.Kp=10:100:10` a range with its step, `0,0.5,1` a list,
`log:1e-3:1:4` log-spaced), from samples within bounds (random, Latin hypercube or Sobol,
with a seed) and from point lists (a CSV file, one column per parameter; an SSP parameter
set); a name with wildcards (`pid*.Kp`) sets every matching parameter to the same value.
Each worker loads and instantiates the system once and resets its FMUs between points
(fmiReset, then the point's parameters), so a point costs what its simulation costs; its row
equals a single `cosim run` of that point bit for bit, on any backend and any number of
workers.

Rows are appended and flushed as points finish, beside them sweep.json says what defines the
sweep (digests of the files, the stop time, the metrics, the points): running the same sweep
again runs only the points not yet in sweep.csv, a different one is refused. A failing point
is a row with its message; a signal stops the sweep, and the points it cut are run by the
resume, not recorded as failed.
"""
from __future__ import annotations

import contextlib
import csv
import fcntl
import fnmatch
import hashlib
import itertools
import json
import logging
import math
import os
import re
import shutil
import signal
import threading
import time
import tomllib
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path

import numpy as np

METRICS = ("rms", "max", "iae", "ise", "itae", "overshoot", "settling", "energy")
PER_MOVE = ("overshoot", "settling")  # computed per move of the scenario
SCHEDULER_TIMEOUT = "10s"  # how long a sweep tries to reach a --scheduler before it gives up
CLOSE_TIMEOUT = 15  # s: the longest a sweep waits for its Dask client, then its LocalCluster, to close
log = logging.getLogger(__name__)  # what a sweep has to say before its rows (the CLI's lines)


class SweepError(ValueError):
    """A sweep that cannot run as given: a bad grid, an unknown parameter, no scheduler."""


# ---------------------------------------------------------------------------- the points

def _number(text: str):
    t = text.strip()
    if t.lower() in ("true", "false"):
        return t.lower() == "true"
    try:
        return int(t)
    except ValueError:
        pass
    try:
        value = float(t)
    except ValueError:
        raise SweepError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise SweepError(f"{text!r} is not a finite number")
    return value


def values(spec) -> list:
    """A grid axis: a list, `a:b:step` (b included), `log:a:b:n`, `a,b,c` or one value."""
    if isinstance(spec, (list, tuple, np.ndarray)):
        return [v if isinstance(v, (bool, int, float)) and not isinstance(v, np.generic) else _number(str(v))
                for v in (x.item() if isinstance(x, np.generic) else x for x in spec)]
    text = str(spec).strip()
    if text.startswith("log:"):
        parts = text[4:].split(":")
        if len(parts) != 3:
            raise SweepError(f"{text!r}: a log range is log:FIRST:LAST:COUNT")
        a, b, n = (_number(p) for p in parts)
        if not (isinstance(n, int) and n >= 2 and a > 0 and b > 0):
            raise SweepError(f"{text!r}: FIRST and LAST positive, COUNT a whole number >= 2")
        return [float(v) for v in np.geomspace(a, b, n)]
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise SweepError(f"{text!r}: a range is FIRST:LAST:STEP")
        a, b, step = (_number(p) for p in parts)
        if not step or (b - a) / step < 0:
            raise SweepError(f"{text!r}: the step must go from FIRST towards LAST")
        n = int(math.floor((b - a) / step + 1e-9)) + 1
        if n > 100_000:
            raise SweepError(f"{text!r}: {n} values")
        first, by = Decimal(parts[0].strip()), Decimal(parts[2].strip())  # the decimals written: 0.1:0.3:0.1
        out = [first + k * by for k in range(n)]                              # ends at 0.3, not 0.30000000000000004
        return [int(v) if all(isinstance(x, int) for x in (a, b, step)) else float(v) for v in out]
    return [_number(v) for v in text.split(",")]


def parse_grid(text: str) -> tuple[str, list]:
    name, sep, spec = text.partition("=")
    if not sep or "." not in name or not spec:
        raise SweepError(f"--grid {text!r}: give component.parameter=VALUES (pid1.Kp=10:100:10)")
    return name.strip(), values(spec)


def sample(bounds: dict[str, tuple[float, float]], n: int, method: str, seed: int) -> list[dict]:
    """n points within bounds: random, lhs (Latin hypercube) or sobol, from a seed."""
    names = list(bounds)
    lo = np.array([bounds[k][0] for k in names], float)
    hi = np.array([bounds[k][1] for k in names], float)
    if method == "random":
        unit = np.random.default_rng(seed).random((n, len(names)))
    elif method == "lhs":
        from scipy.stats import qmc
        unit = qmc.LatinHypercube(len(names), seed=seed).random(n)
    elif method == "sobol":
        from scipy.stats import qmc
        if n & (n - 1):  # scipy only warns; the balance of a Sobol sequence needs 2^m points
            raise SweepError(f"a Sobol sample needs a power of two points: n = {n} is not "
                             f"(take {1 << (n - 1).bit_length()} or {1 << (n.bit_length() - 1)}, or lhs)")
        unit = qmc.Sobol(len(names), scramble=True, seed=seed).random(n)
    else:
        raise SweepError(f"sample method {method!r}: random, lhs or sobol")
    return [dict(zip(names, map(float, lo + u * (hi - lo)))) for u in unit]


def point_list(path) -> list[dict]:
    """Points from a file: a CSV table with one column per parameter (a row a point), or an
    SSP parameter set (.ssv: one point, its parameters named COMPONENT.PARAMETER)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # Excel's CSV export starts with a BOM
    except OSError as e:
        raise SweepError(f"{path}: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise SweepError(f"{path}: not UTF-8 text (byte {e.start})") from None
    if path.suffix.lower() == ".ssv":
        return [_parameter_set(path, text)]
    rows = list(csv.reader(text.splitlines()))
    if len(rows) < 2 or not all(rows[0]):
        raise SweepError(f"{path}: a header of parameter names and a row per point")
    names = [n.strip() for n in rows[0]]
    twice = next((n for n in names if names.count(n) > 1), None)
    if twice:
        raise SweepError(f"{path}: {twice} is given twice, as two columns: give it once")
    points = []
    for k, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(names):
            raise SweepError(f"{path}:{k}: {len(row)} values for {len(names)} parameters")
        point = {}
        for n, v in zip(names, row):
            try:
                point[n] = _number(v)
            except SweepError as e:  # "'abc' is not a number"
                raise SweepError(f"{path}:{k}: {n} = {e}") from None
        points.append(point)
    return points


def _parameter_set(path: Path, text: str) -> dict:
    """An .ssv's parameters (SSP 1.0, ssv:Real, Integer, Boolean) as one point."""
    import xml.etree.ElementTree as ET
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise SweepError(f"{path}: not XML ({e})") from None
    point = {}
    for p in root.iter():
        if p.tag.rsplit("}", 1)[-1] != "Parameter":
            continue
        value = next((c for c in p if c.tag.rsplit("}", 1)[-1] in ("Real", "Integer", "Boolean")), None)
        if value is None or "value" not in value.attrib:
            raise SweepError(f"{path}: parameter {p.get('name')!r} is no Real, Integer or Boolean")
        point[p.get("name", "")] = _number(value.get("value"))
    if not point:
        raise SweepError(f"{path}: no ssv:Parameter")
    return point


@dataclass
class Plan:
    axes: dict[str, list] = field(default_factory=dict)          # grids
    samples: list[dict] = field(default_factory=list)            # sampled and listed points
    metrics: list = field(default_factory=lambda: ["rms"])       # names in METRICS, or callables

    def points(self) -> list[dict]:
        grid = [dict(zip(self.axes, combo)) for combo in itertools.product(*self.axes.values())] \
            if self.axes else [{}]
        return [{**g, **s} for g in grid for s in (self.samples or [{}])]

    @classmethod
    def load(cls, path=None, grids=(), metrics=(), points=()) -> "Plan":
        plan = cls()
        if path:
            plan._read(path)
        for g in grids.items() if isinstance(grids, dict) else grids:
            plan._axis(*((g[0], values(g[1])) if isinstance(g, tuple) else parse_grid(g)))
        for p in [points] if isinstance(points, (str, Path)) else points:
            plan._add(point_list(p) if isinstance(p, (str, Path)) else [dict(p)], p)
        for name in plan.samples[0] if plan.samples else ():
            if name in plan.axes:
                raise SweepError(f"{name} is given twice, as a grid and in the points: give it once")
        if metrics:
            plan.metrics = list(metrics)
        bad = [m for m in plan.metrics if not callable(m) and m not in METRICS]
        if bad:
            raise SweepError(f"unknown metric {bad[0]!r} (one of {', '.join(METRICS)})")
        if not plan.axes and not plan.samples:
            raise SweepError("nothing to sweep: give --grid NAME=VALUES, --points FILE or a sweep file")
        return plan

    def _add(self, points: list[dict], source) -> None:
        """Listed points after the sampled and listed ones so far: the same parameters, in any
        order (put in the first points' order, which the rows' columns follow)."""
        first = list(self.samples[0]) if self.samples else list(points[0])
        for p in points:
            if set(p) != set(first):
                where = source if isinstance(source, (str, Path)) else f"the point {p}"
                raise SweepError(f"{where} names {', '.join(sorted(p))}, the points before it "
                                 f"{', '.join(sorted(first))}: give every point the same parameters")
            self.samples.append({n: p[n] for n in first})

    def _axis(self, name: str, vals: list) -> None:
        if name in self.axes:  # one grid would be dropped
            raise SweepError(f"{name} is given twice, as two grids: give it once")
        self.axes[name] = vals

    def _read(self, path) -> None:
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as e:  # its text names the path again
            raise SweepError(f"{path}: {e.strerror}") from None
        except UnicodeDecodeError as e:
            raise SweepError(f"{path}: not UTF-8 text (byte {e.start})") from None
        except tomllib.TOMLDecodeError as e:
            raise SweepError(f"{path}: {e}") from None
        for key in ("grid", "sample"):
            if not isinstance(data.get(key, {}), dict):
                raise SweepError(f"{path}: {key} = {data[key]!r}: a table ([{key}])")
        for name, spec in data.get("grid", {}).items():
            if isinstance(spec, list) and not spec:
                raise SweepError(f"{path}: [grid] {name} = []: no values")
            self.axes[name] = values(spec)
        s = data.get("sample")
        if s:
            self.samples = sample(_sample_bounds(path, s.get("bounds", {})), _whole(path, s, "n", 10, 1),
                                  s.get("method", "lhs"), _whole(path, s, "seed", 0, None))
        self.metrics = list(data.get("metrics", self.metrics))


def _whole(path, table: dict, key: str, default: int, least: int | None) -> int:
    """[sample]'s n or seed: a whole number (n at least 1)."""
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or (least is not None and value < least):
        raise SweepError(f"{path}: [sample] {key} = {value!r}: a whole number"
                         + (" of points, 1 or more" if least is not None else ""))
    return value


def _sample_bounds(path, bounds) -> dict[str, tuple[float, float]]:
    """[sample.bounds]: NAME = [LOW, HIGH] each, at least one."""
    if not isinstance(bounds, dict) or not bounds:
        raise SweepError(f"{path}: [sample] has no bounds: nothing to sample")
    out = {}
    for name, b in bounds.items():
        ok = isinstance(b, list) and len(b) == 2 and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in b)
        if not ok or not b[0] < b[1]:
            raise SweepError(f"{path}: [sample.bounds] {name} = {b!r}: [LOW, HIGH], two numbers, LOW < HIGH")
        out[name] = (float(b[0]), float(b[1]))
    return out


def metric_name(m) -> str:
    return m if isinstance(m, str) else m.__name__


# ---------------------------------------------------------------------------- the metrics

def moves(scenario) -> list[float]:
    """The start times of the scenario's moveTo commands (none: the run is one move)."""
    if scenario is None:
        return []
    return [c.time for c in scenario.commands if c.move_to is not None]


def metrics(t: np.ndarray, desired: np.ndarray, measured: np.ndarray, which, power=None,
            starts=()) -> dict:
    """One joint's metrics from its sampled desired and measured positions (rectangle rule
    at the Sampler's period). overshoot and settling are per move: a move runs from its start
    time (in `starts`, the scenario's moveTo commands; none: the whole run, from the first
    measured position) to the next one, from the reference before its start to the reference
    at its end; overshoot is past that target in % of the move, settling the last time out of 2 %
    of the move around the target, from the move's start (s); the worst move counts, and
    `overshoot_move` / `settling_move` say which (1-based). energy: the integral of
    |voltage * current| (power, J). A custom metric is a callable (t, desired, measured)."""
    h = t[1] - t[0] if len(t) > 1 else 0.0
    e = desired - measured
    out = {}
    for m in which:
        name = metric_name(m)
        if callable(m):
            out[name] = float(m(t, desired, measured))
        elif m == "rms":
            out[m] = float(np.sqrt(np.mean(e ** 2)))
        elif m == "max":
            out[m] = float(np.max(np.abs(e)))
        elif m == "iae":
            out[m] = float(np.sum(np.abs(e)) * h)
        elif m == "ise":
            out[m] = float(np.sum(e ** 2) * h)
        elif m == "itae":
            out[m] = float(np.sum((t - t[0]) * np.abs(e)) * h)
        elif m in PER_MOVE:
            per = [_move_metric(m, t, desired, measured, w) for w in _windows(t, starts)]
            worst = max(range(len(per)), key=lambda k: per[k]) if per else 0
            out[m] = per[worst] if per else 0.0
            if len(starts) > 1:
                out[f"{m}_move"] = worst + 1
        elif m == "energy":
            out[m] = float(np.sum(np.abs(power)) * h) if power is not None else math.nan
    return out


def _windows(t: np.ndarray, starts) -> list[slice]:
    """The samples of each move: from its start time up to the next move's."""
    if not starts:
        return [slice(0, len(t))]
    first = [int(np.searchsorted(t, s - 1e-9)) for s in starts]
    return [slice(a, b) for a, b in zip(first, first[1:] + [len(t)]) if a < len(t)]


def _move_metric(m: str, t, desired, measured, w: slice) -> float:
    tw, dw, mw = t[w], desired[w], measured[w]
    if w.start == 0 and w.stop == len(t):  # the whole run: from where the joint was
        start = mw[0]
    else:  # from the reference before the move began
        start = desired[max(0, w.start - 1)]
    target = dw[-1]
    move = target - start
    if not move:
        return 0.0
    if m == "overshoot":
        return float(max(0.0, ((mw - target) * np.sign(move)).max()) / abs(move) * 100)
    outside = np.flatnonzero(np.abs(mw - target) > 0.02 * abs(move))
    return float(tw[min(outside[-1] + 1, len(tw) - 1)] - tw[0]) if len(outside) else 0.0


# ---------------------------------------------------------------------------- the workers

@dataclass
class Job:
    """What every worker needs: the system, the scenario, the run's options."""
    system: str
    scenario: str | None
    fmus: str | None
    stop_time: float | None
    algorithm: str
    metrics: list
    keep_runs: bool = False
    package: dict | None = None  # for Dask: the files themselves, {name: bytes}, see shipped()
    digest: str = ""             # of the package

    def key(self) -> tuple:
        return (self.system, self.scenario, self.fmus, self.stop_time, self.algorithm,
                tuple(self.metrics), self.keep_runs, self.digest)

    def files(self) -> dict[str, bytes]:
        """The files that define the runs: the system file, its FMUs, the scenario."""
        from ..files import system
        spec = system.load(self.system, self.fmus)
        files = {"system.toml": Path(self.system).read_bytes()}
        for c in spec.components.values():
            if c.fmu is not None:
                files[f"fmus/{c.fmu.name}"] = c.fmu.read_bytes()
        if self.scenario:
            files["scenario.toml"] = Path(self.scenario).read_bytes()
        return files

    def shipped(self) -> "Job":
        """The same job with its system file, scenario and FMUs inside, so that a worker on
        another machine needs robocosim, not the files."""
        files = self.files()
        digest = hashlib.sha256(b"".join(k.encode() + v for k, v in sorted(files.items()))).hexdigest()[:16]
        return Job("system.toml", "scenario.toml" if self.scenario else None, "fmus", self.stop_time,
                   self.algorithm, self.metrics, self.keep_runs, files, digest)

    def folder(self) -> Path | None:
        """Where a worker unpacks a shipped job."""
        import tempfile
        return Path(tempfile.gettempdir()) / f"cosim-sweep-{self.digest}" if self.package else None

    def unpacked(self) -> "Job":
        """Where a worker finds a shipped job's files (written once per worker and job)."""
        if not self.package:
            return self
        folder = self.folder()
        for name, data in self.package.items():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            if not (folder / name).exists():  # written whole or not at all: threads share it
                part = folder / f"{name}.{os.getpid()}-{threading.get_ident()}"
                part.write_bytes(data)
                os.replace(part, folder / name)
        return Job(str(folder / self.system), str(folder / self.scenario) if self.scenario else None,
                   str(folder / self.fmus), self.stop_time, self.algorithm, self.metrics, self.keep_runs)


class Runner:
    """One system loaded and instantiated once, run again and again."""

    def __init__(self, job: Job):
        from ..core import master
        from ..core.component import ConfigurationError
        from ..files import scenario, system
        self.job = job = job.unpacked()
        self.spec = system.load(job.system, job.fmus)
        self.scenario = scenario.load(job.scenario, self.spec) if job.scenario else None
        self.stop = job.stop_time or (self.scenario.stop_time if self.scenario else None) or self.spec.stop_time
        if self.stop is None:
            raise SweepError("no stop time: give --stop-time, or stop_time in the system or scenario file")
        self.components = system.instantiate(self.spec)
        self.base = {name: dict(c.parameters) for name, c in self.spec.components.items()}
        for c in self.components.values():
            if not hasattr(c, "reset"):
                self.close()
                raise SweepError(f"{c.name} is a Python component: sweeps reset FMUs between points")
            c.reusable = True
        self.sampler = master.Sampler(self.components, self.spec.connections, self.spec.period, job.algorithm)
        self.record = list(dict.fromkeys(self.spec.desired + self.spec.measured + self.spec.signals))
        try:  # refused as cosim run refuses it, before any point
            self.sampler.steps(self.spec.start_time, self.stop, len(self.record))
        except ConfigurationError as e:
            self.close()
            raise SweepError(str(e)) from None
        self.pairs = list(zip(self.spec.desired, self.spec.measured))
        self.starts = moves(self.scenario)
        self.power = []
        if "energy" in job.metrics:
            plant = next((n for n, c in self.components.items() if "current[1]" in c.ports and "voltage[1]" in c.ports), None)
            if plant is None:
                self.close()
                raise SweepError("the energy metric needs a plant with voltage[i] and current[i]")
            self.power = [((plant, f"voltage[{j}]"), (plant, f"current[{j}]")) for j in range(1, len(self.pairs) + 1)]
            self.record += [s for pair in self.power for s in pair if s not in self.record]

    def columns(self) -> list[str]:
        """The metric columns of a row: each metric per joint, and per-move metrics' move."""
        joints = range(1, len(self.pairs) + 1)
        cols = [f"{metric_name(m)}[{j}]" for m in self.job.metrics for j in joints]
        if len(self.starts) > 1:
            cols += [f"{m}_move[{j}]" for m in PER_MOVE if m in self.job.metrics for j in joints]
        return cols

    def targets(self, name: str) -> list[tuple[str, str]]:
        """The (component, parameter) pairs a swept name stands for; refused if none, or if
        the connections overwrite it every sample."""
        comp, _, port = name.partition(".")
        found = [(c, port) for c in self.components if fnmatch.fnmatchcase(c, comp)]
        if not found:
            raise SweepError(f"{name}: no component matches {comp!r}")
        fed = {(c, p): (sc, sp) for sc, sp, c, p in self.spec.connections}
        for c, p in found:
            ports = self.components[c].ports
            if p not in ports:
                raise SweepError(f"{name}: {c} has no parameter {p!r}")
            if ports[p].causality not in ("parameter", "input"):
                raise SweepError(f"{name}: {c}.{p} is an {ports[p].causality}, not a parameter")
            if (c, p) in fed:
                raise SweepError(f"{name}: {c}.{p} is connected from {'.'.join(fed[c, p])}, which "
                                 "sets it every sample; sweep a parameter instead")
        return found

    def run(self, point: dict, index: int) -> dict:
        """The point's row; any failure of the point is a failed row with its message, a
        signal (KeyboardInterrupt, or a run stopped by one) abandons the point."""
        from ..core.component import ConfigurationError
        from ..core.master import RunError, Stopped
        from ..files import system
        start = time.perf_counter()
        row = {"point": index, **point}
        try:
            parameters = {name: dict(p) for name, p in self.base.items()}
            for name, value in point.items():
                for c, p in self.targets(name):
                    parameters[c][p] = value
            for name, c in self.components.items():
                c.reset(parameters[name])
            system.check_parameters(self.spec, self.components)  # as `cosim run --start-values` does
            res = self.sampler.run(self.stop, self.record, self.scenario, start_time=self.spec.start_time)
            if self.job.keep_runs:
                row["_results"] = res  # written by the client, into its --out
            row.update(self._metrics(res))
            row["status"], row["message"] = "ok", ""
        except RunError as e:
            if e.exit_status >= 128:
                raise Stopped(str(e), e.exit_status) from None
            row["status"], row["message"] = "failed", str(e).replace("\n", " ")
        except Exception as e:
            text = str(e) if isinstance(e, (SweepError, ValueError, ConfigurationError)) else f"{type(e).__name__}: {e}"
            row["status"], row["message"] = "failed", text.replace("\n", " ")
        row["wall_s"] = time.perf_counter() - start
        return row

    def _metrics(self, res) -> dict:
        row = {}
        for j, ((dc, dp), (mc, mp)) in enumerate(self.pairs, start=1):
            power = None
            if self.power:
                (vc, vp), (ic, ip) = self.power[j - 1]
                power = res[f"{vc}.{vp}"] * res[f"{ic}.{ip}"]
            found = metrics(res.time, res[f"{dc}.{dp}"], res[f"{mc}.{mp}"], self.job.metrics, power, self.starts)
            row.update({f"{m}[{j}]": v for m, v in found.items()})
        return row

    def close(self) -> None:
        """The instances freed and their unpacked FMUs removed (a long-lived worker runs
        many sweeps)."""
        for c in getattr(self, "components", {}).values():
            c.reusable = False
            c.terminate()
            if hasattr(c, "free"):
                c.free()
        for d in {getattr(getattr(c, "fmu", None), "unzipdir", None) for c in getattr(self, "components", {}).values()}:
            if d:
                shutil.rmtree(d, ignore_errors=True)


#: each worker thread's Runner and its job's key: one at a time, so that a long-lived worker
#: (Dask) holds one sweep's instances and unpacked files, not every sweep's it ever ran
_runners: dict[int, tuple[tuple, Runner, Path | None]] = {}
_runners_lock = threading.Lock()


def _run_point(job: Job, point: dict, index: int) -> dict:
    """A point in a worker (a local process, or a Dask worker's thread)."""
    me = threading.get_ident()
    key = job.key()
    held = _runners.get(me)
    if held is None or held[0] != key:
        if held is not None:
            _retire(me)
        _runners[me] = (key, Runner(job), job.folder())
    return _runners[me][1].run(point, index)


def _retire(thread: int) -> None:
    """A thread's Runner closed, and its job's unpacked files removed unless another uses them."""
    with _runners_lock:
        key, runner, folder = _runners.pop(thread)
        shared = any(f == folder for _, _, f in _runners.values())
    runner.close()
    if folder is not None and not shared:
        shutil.rmtree(folder, ignore_errors=True)


# ---------------------------------------------------------------------------- where points run

def local_pool(workers: int):
    """A local pool of processes whose workers are _worker_start's."""
    from concurrent.futures import ProcessPoolExecutor
    return ProcessPoolExecutor(max_workers=workers, initializer=_worker_start)


def _worker_start() -> None:
    """A local pool's worker: signals are its parent's to handle (it stops the sweep and
    cancels what is queued), and it ends when its parent does, even by SIGKILL."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    for fd in _locks:  # forked with the parent's: its --out is free the moment the parent ends
        os.close(fd)
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)
    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


@contextlib.contextmanager
def _held():
    """SIGINT and SIGTERM held while the main thread is inside dask.distributed, their handlers
    run as it comes out. Run where the signal lands, a handler that raises (KeyboardInterrupt, the
    CLI's Stopped) could land between a threading.Condition's lock taken and its `with` entered,
    in distributed's waits (an Event, as_completed): that lock stayed held, the event loop's
    thread, which takes it too, waited for it for ever, and the Client.close() that followed
    timed out after 60 s, an "internal error" in place of the stop. Off the main thread (no
    signal lands there) and for handlers Python does not run (SIG_DFL, SIG_IGN), nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came = []
    taken = {s: h for s in (signal.SIGINT, signal.SIGTERM) if callable(h := signal.getsignal(s))}
    for sig in taken:
        signal.signal(sig, lambda signum, frame: came.append((signum, frame)))
    try:
        yield
    finally:
        for sig, handler in taken.items():
            signal.signal(sig, handler)
        for signum, frame in came[:1]:
            taken[signum](signum, frame)


class Backend:
    """Where points run: this process (one worker), local processes, or Dask (a LocalCluster,
    or a scheduler's workers, the files shipped with the job). `rows(todo)` yields the rows as
    points finish; stopped (a signal, an exception), what is queued is cancelled and the
    points in flight are abandoned. Dask is called with the signals held (_held), and waited for
    in short polls between its calls, where a signal stops the sweep."""

    def __init__(self, job: Job, runner: Runner, workers: int = 1, scheduler=None, dask_local=False):
        self.job, self.runner, self.workers = job, runner, workers
        self.pool = self.client = self.cluster = None
        if scheduler or dask_local:
            try:
                self._dask(scheduler)
            except BaseException:  # a signal while the cluster started: what did start is closed
                self.close()
                raise
        elif workers > 1:
            self.pool = local_pool(workers)

    def _dask(self, scheduler) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise SweepError("Dask is not installed: pip install 'dask[distributed]'") from None
        if scheduler:
            try:
                with _held():
                    self.client = Client(scheduler, timeout=SCHEDULER_TIMEOUT, set_as_default=False)
            except (OSError, TimeoutError, ValueError) as e:  # ValueError: no address (a port missing)
                raise SweepError(f"cannot reach the Dask scheduler {scheduler}: {e}") from None
            self._wait_for_a_worker(scheduler)
        else:
            # no dashboard; its scheduler's HTTP server (health routes) on a free port of its own,
            # not 8787, which it otherwise takes, warning where another cluster holds it
            with _held():
                self.cluster = LocalCluster(n_workers=max(1, self.workers), threads_per_worker=1, processes=True,
                                            dashboard_address="127.0.0.1:0", scheduler_kwargs={"dashboard": False},
                                            preload=[__name__])  # dask_setup below
                self.client = Client(self.cluster, set_as_default=False)
        with _held():
            self.shipped = self.client.scatter(self.job.shipped(), broadcast=True)  # the files, once per worker

    def _wait_for_a_worker(self, scheduler) -> None:
        """A cluster's workers come when its batch system starts them, maybe long after its
        scheduler and the sweep: the sweep waits for the first (a signal stops it), saying so."""
        said = False
        while True:
            with _held():
                if self.client.scheduler_info()["workers"]:
                    return
            if not said:
                log.warning("waiting for a worker to join the Dask scheduler %s", scheduler)
                said = True
            time.sleep(0.2)

    def rows(self, todo):
        if self.client is not None:
            yield from self._dask_rows(todo)
        elif self.pool is not None:
            yield from self._pool_rows(todo)
        else:
            for k, p in todo:
                yield self.runner.run(p, k)

    def _dask_rows(self, todo):
        """Dask's rows, polled for (every 20 ms) outside its calls, where a signal lands."""
        from distributed import as_completed
        with _held():
            futures = [self.client.submit(_run_point, self.shipped, p, k, pure=False, retries=2) for k, p in todo]
            finished = as_completed(futures, loop=self.client.loop)
        try:
            while True:
                with _held():
                    batch = [f.result() for f in finished.next_batch(block=False)]
                    left = batch or not finished.is_empty()
                yield from batch
                if not left:
                    return
                if not batch:
                    time.sleep(0.02)
        finally:
            with _held():
                self.client.cancel(futures)

    def _pool_rows(self, todo):
        """The local pool's rows. A worker that dies (a crash in an FMU, the out-of-memory
        killer) breaks the pool and every point in flight with it: those run again one at a
        time, each in a pool of its own, so that the one that kills its worker is found and
        becomes a failed row, and the others get theirs."""
        from concurrent.futures import as_completed
        from concurrent.futures.process import BrokenProcessPool
        futures = {self.pool.submit(_run_point, self.job, p, k): (k, p) for k, p in todo}
        lost = []
        try:
            for f in as_completed(futures):
                try:
                    row = f.result()
                except BrokenProcessPool:
                    lost.append(futures[f])
                    continue
                yield row
        finally:
            for f in futures:
                f.cancel()
        if not lost:
            return
        # Python 3.12 and later terminate the other workers of a broken pool and wait for them,
        # holding the lock shutdown takes: they ignore SIGTERM, so they are killed here (their
        # points are among the lost, which run again below). The pool's own processes only (its
        # pid -> Process map, there since 3.2), not a calling program's other children
        for worker in list((getattr(self.pool, "_processes", None) or {}).values()):
            worker.kill()
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.pool = local_pool(self.workers)
        for k, p in sorted(lost, key=lambda point: point[0]):
            with local_pool(1) as alone:
                try:
                    yield alone.submit(_run_point, self.job, p, k).result()
                except BrokenProcessPool:
                    yield {"point": k, **p, "status": "failed", "wall_s": math.nan,
                           "message": "the worker process running it died (a crash in an FMU, or the "
                                      "out-of-memory killer)"}

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=False, cancel_futures=True)  # the workers end after their point
        if self.client is None and self.cluster is None:
            return
        try:
            with _held():
                self._close_dask()
        except Exception as e:  # a close that cannot finish: said, and the sweep still ends
            if self.cluster is not None:  # not waited for again at exit
                self.cluster.shutdown_on_close = False
            log.warning("the Dask %s did not close (%s: %s); the sweep ends without it",
                        "LocalCluster" if self.cluster is not None else "client", type(e).__name__, e)

    def _close_dask(self) -> None:
        if self.client is not None:
            self.client.close(timeout=CLOSE_TIMEOUT)
        if self.cluster is not None:
            # a stopped sweep's points in flight are abandoned: the nanny's "still alive, killing"
            # of the workers that run them is the stop doing what it says, not news
            nanny = logging.getLogger("distributed.nanny")
            level = nanny.level
            nanny.setLevel(logging.ERROR)
            try:
                self.cluster.close(timeout=CLOSE_TIMEOUT)
            finally:
                nanny.setLevel(level)


def dask_setup(worker) -> None:
    """Each worker of the --dask-local LocalCluster (a Dask preload of this module), never a
    --scheduler's. A stopped sweep closes its workers with points in flight, which distributed
    logs per point as a warning ("Async instruction ... ended with CancelledError") that, by its
    own comment, comes only from Worker.close: its logger's only warning, hence raised to ERROR."""
    logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)


# ---------------------------------------------------------------------------- the table on disk

def cell(value) -> str:
    """A value as sweep.csv holds it: floats by repr, which float() reads back exactly."""
    return repr(value) if isinstance(value, float) else str(value)


def _typed(text: str):
    """A cell of sweep.csv back to its value (the inverse of cell)."""
    if text in ("True", "False"):
        return text == "True"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def _digest(data) -> str:
    if not isinstance(data, bytes):
        data = json.dumps(data, sort_keys=True, default=cell).encode()
    return hashlib.sha256(data).hexdigest()[:16]


def _metric_id(m) -> str:
    """A metric's identity: its name, and a custom one's code too (a changed function is
    another metric)."""
    if isinstance(m, str):
        return m
    code = getattr(m, "__code__", None)
    if code is None:
        return f"{m.__qualname__}:"
    # the values it was made with count as its code does: defaults, and a factory's closure
    made = [m.__defaults__, m.__kwdefaults__, [c.cell_contents for c in m.__closure__ or ()]]
    return f"{m.__qualname__}:{_digest(code.co_code + repr(code.co_consts).encode() + _value_id(made).encode())}"


def _value_id(v) -> str:
    """A value's identity across processes: its repr without addresses, an array's bytes, a
    function's _metric_id."""
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value_id(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k!r}: {_value_id(x)}" for k, x in v.items()) + "}"
    if isinstance(v, np.ndarray):
        return f"array({v.dtype}, {v.shape}, {_digest(v.tobytes())})"
    if callable(v) and hasattr(v, "__code__"):
        return _metric_id(v)
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(v))


def definition(job: Job, stop: float, points: list[dict], population=None, **more) -> dict:
    """What defines a sweep's rows, part by part (a digest each): the files, the stop time,
    the algorithm, the metrics, the points (and a search's settings; differential evolution's
    population as it is, for its resume to read)."""
    files = job.files()
    parts = {"system file": _digest(files.pop("system.toml")),
             "scenario": _digest(files.pop("scenario.toml", b"")),
             "FMUs": _digest({k: _digest(v) for k, v in files.items()}),
             "stop time": cell(float(stop)), "algorithm": job.algorithm,
             "metrics": [_metric_id(m) for m in job.metrics],
             "points": _digest([[[n, cell(v)] for n, v in p.items()] for p in points])}
    if population is not None:
        parts["population"] = population
    return {**parts, **{k: _digest(v) for k, v in more.items()}}


class SweepFile:
    """sweep.csv and sweep.json beside it: the rows so far (a torn last line, from a kill in
    the middle of a write, dropped), refused if sweep.json says another sweep wrote them;
    new rows appended and flushed as they come."""

    def __init__(self, folder: Path, columns: list[str], defined: dict):
        self.lock = _lock(folder)
        self.path, self.meta = folder / "sweep.csv", folder / "sweep.json"
        self.columns = columns
        try:
            self._open(defined)
        except BaseException:  # refused: the folder is free again (a notebook's next sweep)
            self._unlock()
            raise

    def _open(self, defined: dict) -> None:
        if self.path.exists() and self.path.stat().st_size:
            self.rows = self._resumed(defined)
        else:
            self.meta.write_text(json.dumps(defined, indent=1) + "\n")
            with open(self.path, "w", newline="") as f:
                csv.writer(f, lineterminator="\n").writerow(self.columns)
            self.rows = []
        self.file = open(self.path, "a", newline="")
        self.writer = csv.DictWriter(self.file, self.columns, extrasaction="ignore", lineterminator="\n")

    def _resumed(self, defined: dict) -> list[dict]:
        try:
            stored = json.loads(self.meta.read_text())
        except (OSError, ValueError):
            stored = {}
        differ = [k for k in defined if stored.get(k) != defined[k]]
        afresh = f"give another --out, or delete {self.path} to start afresh"
        if not stored:
            raise SweepError(f"{self.path} has no readable {self.meta.name} to say which sweep wrote it: {afresh}")
        if differ:
            one = "differ" if differ[0].endswith("s") else "differs"  # its points, metrics, FMUs, bounds
            what = f"{', '.join(differ[:-1])} and {differ[-1]} differ" if len(differ) > 1 else f"{differ[0]} {one}"
            raise SweepError(f"{self.path} holds another sweep (its {what}): {afresh}")
        data = self.path.read_bytes()
        if not data.endswith(b"\n"):  # a torn last line: the point runs again
            data = data[:data.rfind(b"\n") + 1]
            with open(self.path, "r+b") as f:
                f.truncate(len(data))
        lines = list(csv.reader(data.decode().splitlines()))
        if not lines or lines[0] != self.columns:
            raise SweepError(f"{self.path}: its columns are not this sweep's: {afresh}")
        return [dict(zip(self.columns, r)) for r in lines[1:] if len(r) == len(self.columns)]

    def drop_failed(self) -> None:
        """The failed rows out of the file (written whole, then put in its place), to run again."""
        self.rows = [r for r in self.rows if r["status"] != "failed"]
        self.file.close()
        part = self.path.with_suffix(".csv.part")
        with open(part, "w", newline="") as f:
            w = csv.DictWriter(f, self.columns, lineterminator="\n")
            w.writeheader()
            w.writerows(self.rows)
        os.replace(part, self.path)
        self.file = open(self.path, "a", newline="")
        self.writer = csv.DictWriter(self.file, self.columns, extrasaction="ignore", lineterminator="\n")

    def write(self, row: dict) -> None:
        self.writer.writerow({k: cell(v) for k, v in row.items()})
        self.file.flush()

    def close(self) -> None:
        self.file.close()
        self._unlock()

    def _unlock(self) -> None:
        _locks.remove(self.lock)
        os.close(self.lock)


_locks: list[int] = []  # the descriptors of the sweep.lock files this process holds


def _lock(folder: Path) -> int:
    """folder/sweep.lock, locked (flock) for as long as a sweep writes there; the kernel frees
    it when the process ends, a crash too. Another sweep holding it: refused."""
    fd = os.open(folder / "sweep.lock", os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise SweepError(f"another sweep is writing into {folder} (it holds {folder / 'sweep.lock'}): "
                         "wait for it to end, or give another --out") from None
    _locks.append(fd)
    return fd


def _key(index, point: dict) -> tuple:
    """A point's identity in a sweep: its index in the plan and its exact values."""
    return (str(index),) + tuple((n, cell(v)) for n, v in point.items())


def _typed_row(text: dict, names) -> dict:
    return {k: (v if k in ("status", "message") else _typed(v)) for k, v in text.items()}


# ---------------------------------------------------------------------------- the sweep

def sweep(system, scenario=None, grid=(), file=None, metrics=("rms",), out=None, workers=1,
          scheduler=None, dask_local=False, fmus=None, stop_time=None, algorithm="port-order",
          keep_runs=False, progress=None, points=(), retry_failed=False):
    """Run a sweep and return its table (a pandas DataFrame), one row per point.

    grid: {"pid*.Kp": [20, 40, 80]} or ["pid1.Kp=10:100:10", ...]; points: CSV or .ssv files,
    or dicts; metrics: names of METRICS or callables (t, desired, measured) -> float, per
    joint. With out: out/sweep.csv, appended as points finish, and sweep.json; the same sweep
    run again runs only the points not there yet (and, with retry_failed, the failed ones
    again, their rows replaced). progress(done, total, row) after each row, or True for a
    tqdm progress bar (a notebook's where there is one)."""
    plan = Plan.load(file, grid, metrics if metrics else (), points)
    progress, bar = _progress(progress)
    job = Job(str(system), str(scenario) if scenario else None, str(fmus) if fmus else None, stop_time,
              algorithm, plan.metrics, bool(keep_runs and out))
    out = Path(out).resolve() if out else None
    check = Runner(job)  # every name resolves before anything runs
    try:
        all_points = plan.points()
        setting = {}  # (component, parameter) -> the first name that sets it
        for name in all_points[0]:
            for target in check.targets(name):
                if target in setting:
                    raise SweepError(f"{setting[target]} and {name} both set {'.'.join(target)}: give it once")
                setting[target] = name
        columns = ["point", *all_points[0], *check.columns(), "status", "message", "wall_s"]
        return _sweep(job, check, all_points, columns, out, workers, scheduler, dask_local, progress, retry_failed)
    finally:
        check.close()
        if bar is not None:
            bar.close()


def _progress(progress):
    """The progress callback, and the tqdm bar behind it where progress is True."""
    if progress is not True:
        return progress, None
    from tqdm.auto import tqdm
    bar = tqdm(unit="point", desc="sweep", dynamic_ncols=True)
    failed = [0]

    def update(done, total, row):
        bar.total = total
        failed[0] += row["status"] != "ok"
        if failed[0]:
            bar.set_postfix_str(f"{failed[0]} failed", refresh=False)
        bar.update(done - bar.n)
    return update, bar


def _sweep(job, check, points, columns, out, workers, scheduler, dask_local, progress, retry_failed=False):
    import pandas as pd
    names = list(points[0])
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    store = SweepFile(out, columns, definition(job, check.stop, points)) if out is not None else None
    backend = None
    try:  # sweep.csv closed, its --out free again, whatever fails
        done = {}
        if retry_failed and store:
            store.drop_failed()
        for row in store.rows if store else ():
            done.setdefault(_key(row["point"], {n: row[n] for n in names}), _typed_row(row, names))
        planned = {_key(k, p) for k, p in enumerate(points)}
        rows = [r for key, r in done.items() if key in planned]
        todo = [(k, p) for k, p in enumerate(points) if _key(k, p) not in done]
        unkept = [r for r in rows if not (out / "runs" / f"point-{r['point']:05d}.csv").exists()] \
            if job.keep_runs else []
        resumed = len(rows)
        if job.keep_runs and todo:
            (out / "runs").mkdir(exist_ok=True)
        backend = Backend(job, check, workers, scheduler, dask_local) if todo else None
        for row in backend.rows(todo) if backend else ():
            results = row.pop("_results", None)
            if results is not None:
                results.write_csv(out / "runs" / f"point-{row['point']:05d}.csv")
            rows.append(row)
            if store:
                store.write(row)
            if progress:
                progress(len(rows), len(points), row)
    finally:
        if backend:
            backend.close()
        if store:
            store.close()
    table = pd.DataFrame(rows, columns=columns).sort_values("point").reset_index(drop=True)
    table.attrs["parameters"] = names
    table.attrs["resumed"], table.attrs["unkept"] = resumed, len(unkept)  # rows from sweep.csv; without a kept run
    return table


def best_points(table) -> list[tuple[str, object]]:
    """Per metric, the ok row with the lowest mean over the joints."""
    ok = table[table["status"] == "ok"]
    found = []
    for m in metric_names(table):
        cols = [c for c in table.columns if c.startswith(m + "[")]
        mean = ok[cols].astype(float).mean(axis=1)
        if len(ok) and mean.notna().any():
            found.append((m, ok.loc[mean.idxmin()]))
    return found


def start_values(point: dict, components) -> list[str]:
    """A point as `--start-values` takes it: COMPONENT.NAME=VALUE, wildcards expanded, full
    precision."""
    return [f"{c}.{p}={_toml(v)}" for c, params in _by_component(point, components).items()
            for p, v in params.items()]


def _by_component(point: dict, components) -> dict[str, dict]:
    by = {}
    for name, value in point.items():
        comp, _, port = name.partition(".")
        for c in components:
            if fnmatch.fnmatchcase(c, comp):
                by.setdefault(c, {})[port] = value
    return by


def _toml(v) -> str:
    v = v.item() if isinstance(v, np.generic) else v  # a table's numpy.bool_ is no bool
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v)


def metric_names(table) -> list[str]:
    """The metrics of a sweep's table, in its columns' order."""
    params = set(table.attrs.get("parameters", ()))
    return list(dict.fromkeys(c.split("[")[0] for c in table.columns
                              if c.endswith("]") and "_move[" not in c and c not in params))


def plot(table, params, path, name: str) -> None:
    """A metric over two swept parameters as a heat map, or over each parameter."""
    from ..core.plots import pyplot
    plt = pyplot()
    cols = [c for c in table.columns if c.startswith(name + "[")]
    ok = table[table["status"] == "ok"]
    value = ok[cols].astype(float).mean(axis=1)
    if len(params) == 2:
        grid = ok.assign(v=value).pivot_table(index=params[1], columns=params[0], values="v")
        fig, ax = plt.subplots(figsize=(7, 5))
        from matplotlib.colors import LogNorm
        v = grid.values[np.isfinite(grid.values)]
        wide = len(v) and v.min() > 0 and v.max() > 10 * v.min()  # then a log scale shows the valley
        im = ax.imshow(grid.values, origin="lower", aspect="auto", cmap="viridis",
                       norm=LogNorm() if wide else None)
        ax.set_xticks(range(len(grid.columns)), [f"{x:g}" for x in grid.columns], rotation=45)
        ax.set_yticks(range(len(grid.index)), [f"{y:g}" for y in grid.index])
        ax.set_xlabel(params[0])
        ax.set_ylabel(params[1])
        fig.colorbar(im, ax=ax, label=f"{name}, mean over joints")
        ax.set_title(f"{name} over {params[0]} and {params[1]}")
    else:
        fig, axes = plt.subplots(1, len(params), figsize=(4 * len(params), 3.5), squeeze=False)
        for ax, p in zip(axes[0], params):
            ax.plot(ok[p], value, "o")
            ax.set_xlabel(p)
            ax.set_ylabel(f"{name}, mean over joints")
            ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------- tuning

def parse_bound(text: str) -> tuple[str, tuple[float, float]]:
    name, sep, spec = text.partition("=")
    lo, _, hi = spec.partition(":")
    try:
        bounds = (float(lo), float(hi))
    except ValueError:
        bounds = None
    if not sep or "." not in name or bounds is None or not all(map(math.isfinite, bounds)) or bounds[0] >= bounds[1]:
        raise SweepError(f"--bound {text!r}: give component.parameter=LOW:HIGH with LOW < HIGH")
    return name.strip(), bounds


def _bounds(given) -> dict[str, tuple[float, float]]:
    pairs = [parse_bound(b) if isinstance(b, str) else b for b in (given.items() if isinstance(given, dict) else given)]
    bounds = {}
    for name, b in pairs:
        if name in bounds:
            raise SweepError(f"--bound {name} is given twice ({bounds[name][0]:g}:{bounds[name][1]:g} and "
                             f"{b[0]:g}:{b[1]:g}): give each parameter once")
        bounds[name] = (float(b[0]), float(b[1]))
    if not bounds:
        raise SweepError("nothing to tune: give --bound NAME=LOW:HIGH")
    return bounds


def tune(system, scenario=None, bounds=(), metric="rms", method="nelder-mead", budget=40, out=None,
         workers=1, fmus=None, stop_time=None, algorithm="port-order", seed=0, scheduler=None, weights=None):
    """Search the bounds for the lowest `metric` (the mean over the joints, or weighted by
    `weights`, one per joint: 0 leaves a joint out) with scipy.optimize,
    in at most `budget` runs: Nelder-Mead from the middle of the bounds, or differential
    evolution, whose generations run on `workers` processes (or a Dask `scheduler`'s
    workers). A point the search asks for again is not run again. With out, the trace is
    out/sweep.csv: the same search run again takes the points it holds instead of running
    them (and goes on, with a larger budget). Returns (best point, its value, the table of
    every point evaluated, as `sweep` gives it); table.attrs["on_bound"] names the best
    point's parameters that lie on a bound."""
    import pandas as pd
    if metric not in METRICS:
        raise SweepError(f"unknown metric {metric!r} (one of {', '.join(METRICS)})")
    bounds = _bounds(bounds)
    job = Job(str(system), str(scenario) if scenario else None, str(fmus) if fmus else None, stop_time,
              algorithm, [metric])
    runner = Runner(job)
    try:
        for name in bounds:
            runner.targets(name)
        names = list(bounds)
        columns = ["point", *names, *runner.columns(), "status", "message", "wall_s"]
        search = _Search(job, runner, names, columns, metric, _weights(weights, len(runner.pairs)))
        out = Path(out).resolve() if out else None
        population = _population(out, budget, len(names)) if method == "differential-evolution" else None
        search.open(out, budget, population, method=method, bounds=bounds, seed=seed, weights=search.weights)
        backend = None
        try:  # the trace closed (its --out free again) whatever fails
            backend = Backend(job, runner, workers, scheduler)
            _search(search.evaluate(backend), lambda: len(search.rows), names, bounds, method, budget, seed,
                    population)
        finally:
            if backend:
                backend.close()
            search.close()
    finally:
        runner.close()
    if not search.rows:
        raise SweepError("no point was evaluated")
    table = pd.DataFrame(search.rows, columns=columns)
    table.attrs["parameters"] = names
    scores = [search.value(r) for r in search.rows]
    best = int(np.argmin(scores))
    point = {n: search.rows[best][n] for n in names}
    table.attrs["on_bound"] = [n for n in names if point[n] in bounds[n]]
    table.attrs["resumed"], table.attrs["population"] = search.taken, population
    return point, scores[best], table


def _population(out: Path | None, budget: int, n: int) -> int:
    """Differential evolution's population, per parameter (scipy's popsize): from the budget,
    about four generations of 2 to 15 each; on a resume, its trace's (sweep.json), since
    another population is another search, which would take none of the trace's points."""
    try:
        stored = json.loads((out / "sweep.json").read_text()).get("population") if out else None
    except (OSError, ValueError, AttributeError):
        stored = None
    if isinstance(stored, int) and (out / "sweep.csv").exists():
        return stored
    return max(2, min(15, budget // (4 * n) or 1))


def _weights(given, joints: int) -> list[float]:
    """The objective's weight of each joint (default: all alike, the mean)."""
    if given is None:
        return [1.0] * joints
    try:
        w = [float(x) for x in (given.split(",") if isinstance(given, str) else given)]
    except ValueError:
        w = []
    if len(w) != joints or not all(math.isfinite(x) and x >= 0 for x in w) or not sum(w):
        raise SweepError(f"--weights {given}: {joints} weights, one per joint, not negative, not all 0")
    return w


class _Search:
    """A search's evaluations: each distinct point run once (in the order asked for), the
    trace's rows taken instead of runs on a resume."""

    def __init__(self, job, runner, names, columns, metric, weights):
        self.job, self.runner, self.names, self.columns, self.metric = job, runner, names, columns, metric
        self.weights = weights
        self.rows, self.seen, self.trace, self.store = [], {}, {}, None
        self.taken = 0  # rows of the trace used instead of runs

    def open(self, out: Path | None, budget: int, population=None, **settings) -> None:
        """The trace in out, if any. One of more runs than the budget is refused, as a sweep whose
        points changed is: the search would take only the first `budget` of them, and its table
        would hold fewer rows than the file."""
        if out is None:
            return
        out.mkdir(parents=True, exist_ok=True)
        self.store = SweepFile(out, self.columns, definition(self.job, self.runner.stop, [], population, **settings))
        if len(self.store.rows) > budget:
            held = len(self.store.rows)
            self.close()
            raise SweepError(f"{self.store.path} holds {held} runs of this search, more than --budget {budget}: "
                             f"give --budget {held} or more to take them (a larger one goes on), or another --out")
        for r in self.store.rows:
            self.trace.setdefault(self._key({n: _typed(r[n]) for n in self.names}), _typed_row(r, self.names))

    def _key(self, point: dict) -> tuple:
        return tuple(cell(float(point[n])) for n in self.names)

    def value(self, row) -> float:
        if row["status"] != "ok":
            return math.inf
        w = self.weights
        v = sum(w[j] * float(row[f"{self.metric}[{j + 1}]"]) for j in range(len(w)) if w[j]) / sum(w)
        return v if math.isfinite(v) else math.inf

    def evaluate(self, backend):
        def evaluate(points: list[dict]) -> list[float]:
            """The points' values; those not evaluated yet taken from the trace, or run (on the
            backend), recorded in the order asked for."""
            new = {}
            for p in points:
                key = self._key(p)
                if key not in self.seen and key not in new:
                    new[key] = (len(self.rows) + len(new), p)
            self.taken += sum(key in self.trace for key in new)
            for row in backend.rows([kp for key, kp in new.items() if key not in self.trace]):
                row.pop("_results", None)
                self.trace[self._key(row)] = row
                if self.store:
                    self.store.write(row)
            for key in sorted(new, key=lambda k: new[k][0]):
                self.seen[key] = self.trace[key]
                self.rows.append(self.trace[key])
            return [self.value(self.seen[self._key(p)]) for p in points]
        return evaluate

    def close(self) -> None:
        if self.store:
            self.store.close()


class _Budget(Exception):
    """The search has used its runs."""


def _search(evaluate, runs, names, bounds, method, budget, seed, popsize=None) -> None:
    """scipy.optimize's search over evaluate(points) -> values, until the budget of runs (a
    point evaluated before costs none, hence scipy's own count is set well above it);
    differential evolution's population of popsize per parameter."""
    from scipy import optimize
    lo = np.array([bounds[n][0] for n in names])
    hi = np.array([bounds[n][1] for n in names])

    def objective(x):
        if runs() >= budget:
            raise _Budget
        return evaluate([dict(zip(names, map(float, x)))])[0]

    def generation(func, xs):  # differential evolution's population at once, on the workers
        xs = list(xs)
        if runs() + len(xs) > budget:  # a generation runs whole, or not at all
            raise _Budget
        return evaluate([dict(zip(names, map(float, x))) for x in xs])
    try:
        if method == "nelder-mead":
            optimize.minimize(objective, (lo + hi) / 2, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                              options={"maxfev": 10 * budget, "xatol": 1e-6, "fatol": 1e-12})
        elif method == "differential-evolution":
            if budget < popsize * len(names):  # refused here: scipy makes it a RuntimeError in generation
                raise SweepError(f"a budget of {budget} runs is smaller than one generation ({popsize * len(names)})")
            optimize.differential_evolution(objective, list(zip(lo, hi)), popsize=popsize, seed=seed,
                                            maxiter=max(1, budget // (popsize * len(names))), polish=False,
                                            updating="deferred", workers=generation)
        else:
            raise SweepError(f"method {method!r}: nelder-mead or differential-evolution")
    except _Budget:
        pass


def snippet(point: dict, components) -> str:
    """A point as the system file's [components.NAME] parameters (wildcards expanded, full
    precision: the snippet re-runs bit for bit)."""
    return "\n\n".join(f"[components.{c}]\nparameters = {{ " +
                       ", ".join(f"{k} = {_toml(v)}" for k, v in params.items()) + " }"
                       for c, params in _by_component(point, components).items())
