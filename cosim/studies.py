"""Sweeps: many independent runs of one system with other parameters (`cosim sweep`, or
`cosim.sweep.sweep` from Python, which returns a pandas DataFrame).

Points come from grids (`pid1.Kp=10:100:10` a range with its step, `0,0.5,1` a list,
`log:1e-3:1:4` log-spaced) and from samples within bounds (random, Latin hypercube or Sobol,
with a seed); a name with wildcards (`pid*.Kp`) sets every matching parameter to the same
value. Each worker loads and instantiates the system once and resets its FMUs between points
(fmiReset, then the point's parameters), so a point costs what its simulation costs; its row
equals a single `cosim run` of that point bit for bit, on any backend and any number of
workers. Rows are appended and flushed as points finish; running the same sweep again skips
the points already in sweep.csv; a failing point is recorded with its message.
"""
from __future__ import annotations

import fnmatch
import itertools
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .component import ConfigurationError

METRICS = ("rms", "max", "iae", "ise", "itae", "overshoot", "settling", "energy")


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
    if isinstance(spec, list):
        return [_number(str(v)) for v in spec]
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
        out = [a + k * step for k in range(n)]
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
    elif method in ("lhs", "sobol"):
        from scipy.stats import qmc
        engine = qmc.LatinHypercube(len(names), seed=seed) if method == "lhs" else \
            qmc.Sobol(len(names), scramble=True, seed=seed)
        unit = engine.random(n)
    else:
        raise SweepError(f"sample method {method!r}: random, lhs or sobol")
    return [dict(zip(names, map(float, lo + u * (hi - lo)))) for u in unit]


@dataclass
class Plan:
    axes: dict[str, list] = field(default_factory=dict)          # grids
    samples: list[dict] = field(default_factory=list)            # sampled points
    metrics: list[str] = field(default_factory=lambda: ["rms"])

    def points(self) -> list[dict]:
        grid = [dict(zip(self.axes, combo)) for combo in itertools.product(*self.axes.values())] \
            if self.axes else [{}]
        return [{**g, **s} for g in grid for s in (self.samples or [{}])]

    @classmethod
    def load(cls, path, grids=(), metrics=()) -> "Plan":
        plan = cls()
        if path:
            try:
                data = tomllib.loads(Path(path).read_text())
            except (OSError, tomllib.TOMLDecodeError) as e:
                raise SweepError(f"{path}: {e}") from None
            for name, spec in data.get("grid", {}).items():
                plan.axes[name] = values(spec)
            s = data.get("sample")
            if s:
                bounds = {k: tuple(map(float, v)) for k, v in s.get("bounds", {}).items()}
                plan.samples = sample(bounds, int(s.get("n", 10)), s.get("method", "lhs"), int(s.get("seed", 0)))
            plan.metrics = list(data.get("metrics", plan.metrics))
        for g in grids:
            name, vals = parse_grid(g)
            plan.axes[name] = vals
        if metrics:
            plan.metrics = list(metrics)
        bad = [m for m in plan.metrics if m not in METRICS]
        if bad:
            raise SweepError(f"unknown metric {bad[0]!r} (one of {', '.join(METRICS)})")
        if not plan.axes and not plan.samples:
            raise SweepError("nothing to sweep: give --grid NAME=VALUES or a sweep file")
        return plan


# ---------------------------------------------------------------------------- the metrics

def metrics(t: np.ndarray, desired: np.ndarray, measured: np.ndarray, which, power=None) -> dict:
    """One joint's metrics from its sampled desired and measured positions (rectangle rule
    at the Sampler's period). overshoot: past the final reference, in % of the move from the
    first sample; settling: the last time the position is out of 2 % of the move around the
    final reference (s); energy: the integral of |voltage * current| (power, J)."""
    h = t[1] - t[0] if len(t) > 1 else 0.0
    e = desired - measured
    move = desired[-1] - measured[0]
    out = {}
    for m in which:
        if m == "rms":
            out[m] = float(np.sqrt(np.mean(e ** 2)))
        elif m == "max":
            out[m] = float(np.max(np.abs(e)))
        elif m == "iae":
            out[m] = float(np.sum(np.abs(e)) * h)
        elif m == "ise":
            out[m] = float(np.sum(e ** 2) * h)
        elif m == "itae":
            out[m] = float(np.sum((t - t[0]) * np.abs(e)) * h)
        elif m == "overshoot":
            past = (measured - desired[-1]) * np.sign(move)
            out[m] = float(max(0.0, past.max()) / abs(move) * 100) if move else 0.0
        elif m == "settling":
            outside = np.flatnonzero(np.abs(measured - desired[-1]) > 0.02 * abs(move)) if move else []
            out[m] = float(t[min(outside[-1] + 1, len(t) - 1)] - t[0]) if len(outside) else 0.0
        elif m == "energy":
            out[m] = float(np.sum(np.abs(power)) * h) if power is not None else math.nan
    return out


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
    keep_runs: str | None = None
    package: dict | None = None  # for Dask: the files themselves, {name: bytes}, see shipped()
    digest: str = ""             # of the package

    def key(self) -> tuple:
        return (self.system, self.scenario, self.fmus, self.stop_time, self.algorithm,
                tuple(self.metrics), self.keep_runs, self.digest)

    def shipped(self) -> "Job":
        """The same job with its system file, scenario and FMUs inside, so that a worker on
        another machine needs robocosim, not the files."""
        from . import system
        spec = system.load(self.system, self.fmus)
        files = {"system.toml": Path(self.system).read_bytes()}
        for c in spec.components.values():
            if c.fmu is not None:
                files[f"fmus/{c.fmu.name}"] = c.fmu.read_bytes()
        if self.scenario:
            files["scenario.toml"] = Path(self.scenario).read_bytes()
        import hashlib
        digest = hashlib.sha256(b"".join(k.encode() + v for k, v in sorted(files.items()))).hexdigest()[:16]
        return Job("system.toml", "scenario.toml" if self.scenario else None, "fmus", self.stop_time,
                   self.algorithm, self.metrics, self.keep_runs, files, digest)

    def unpacked(self) -> "Job":
        """Where a worker finds a shipped job's files (written once per worker and job)."""
        if not self.package:
            return self
        import tempfile
        folder = Path(tempfile.gettempdir()) / f"cosim-sweep-{self.digest}"
        for name, data in self.package.items():
            (folder / name).parent.mkdir(parents=True, exist_ok=True)
            if not (folder / name).exists():
                (folder / name).write_bytes(data)
        return Job(str(folder / self.system), str(folder / self.scenario) if self.scenario else None,
                   str(folder / self.fmus), self.stop_time, self.algorithm, self.metrics, self.keep_runs)


class Runner:
    """One system loaded and instantiated once, run again and again."""

    def __init__(self, job: Job):
        from . import master, scenario, system
        self.job = job = job.unpacked()
        self.spec = system.load(job.system, job.fmus)
        self.scenario = scenario.load(job.scenario) if job.scenario else None
        self.stop = job.stop_time or (self.scenario.stop_time if self.scenario else None) or self.spec.stop_time
        if self.stop is None:
            raise SweepError("no stop time: give --stop-time, or stop_time in the system or scenario file")
        self.components = system.instantiate(self.spec)
        self.base = {name: dict(c.parameters) for name, c in self.spec.components.items()}
        for c in self.components.values():
            if not hasattr(c, "reset"):
                raise SweepError(f"{c.name} is a Python component: sweeps reset FMUs between points")
            c.reusable = True
        self.sampler = master.Sampler(self.components, self.spec.connections, self.spec.period, job.algorithm)
        self.record = list(dict.fromkeys(self.spec.desired + self.spec.measured + self.spec.signals))
        self.pairs = list(zip(self.spec.desired, self.spec.measured))
        self.power = []
        if "energy" in job.metrics:
            plant = next((n for n, c in self.components.items() if "current[1]" in c.ports and "voltage[1]" in c.ports), None)
            if plant is None:
                raise SweepError("the energy metric needs a plant with voltage[i] and current[i]")
            self.power = [((plant, f"voltage[{j}]"), (plant, f"current[{j}]")) for j in range(1, len(self.pairs) + 1)]
            self.record += [s for pair in self.power for s in pair if s not in self.record]

    def targets(self, name: str) -> list[tuple[str, str]]:
        """The (component, parameter) pairs a swept name stands for; refused if none."""
        comp, _, port = name.partition(".")
        found = [(c, port) for c in self.components if fnmatch.fnmatchcase(c, comp)]
        if not found:
            raise SweepError(f"{name}: no component matches {comp!r}")
        for c, p in found:
            ports = self.components[c].ports
            if p not in ports:
                raise SweepError(f"{name}: {c} has no parameter {p!r}")
            if ports[p].causality not in ("parameter", "input"):
                raise SweepError(f"{name}: {c}.{p} is an {ports[p].causality}, not a parameter")
        return found

    def run(self, point: dict, index: int) -> dict:
        from .master import RunError
        start = time.perf_counter()
        row = {"point": index, **point}
        try:
            parameters = {name: dict(p) for name, p in self.base.items()}
            for name, value in point.items():
                for c, p in self.targets(name):
                    parameters[c][p] = value
            for name, c in self.components.items():
                c.reset(parameters[name])
            res = self.sampler.run(self.stop, self.record, self.scenario)
            if self.job.keep_runs:
                res.write_csv(Path(self.job.keep_runs) / f"point-{index:05d}.csv")
            for j, ((dc, dp), (mc, mp)) in enumerate(self.pairs, start=1):
                power = res[f"{self.power[j - 1][0][0]}.{self.power[j - 1][0][1]}"] * \
                    res[f"{self.power[j - 1][1][0]}.{self.power[j - 1][1][1]}"] if self.power else None
                for m, v in metrics(res.time, res[f"{dc}.{dp}"], res[f"{mc}.{mp}"], self.job.metrics, power).items():
                    row[f"{m}[{j}]"] = v
            row["status"], row["message"] = "ok", ""
        except (RunError, ConfigurationError, SweepError) as e:
            row["status"], row["message"] = "failed", str(e).replace("\n", " ")
        row["wall_s"] = time.perf_counter() - start
        return row


_runners: dict = {}


def _run_point(job: Job, point: dict, index: int) -> dict:
    """A point in a worker process (local pool or Dask): its Runner is made once."""
    key = job.key()
    if key not in _runners:
        _runners[key] = Runner(job)
    return _runners[key].run(point, index)


# ---------------------------------------------------------------------------- the sweep

def _key(row: dict, names) -> tuple:
    return (int(row["point"]),) + tuple(repr(float(row[n])) if not isinstance(row[n], bool) else repr(row[n])
                                        for n in names)


def sweep(system, scenario=None, grid=(), file=None, metrics=("rms",), out=None, workers=1,
          scheduler=None, dask_local=False, fmus=None, stop_time=None, algorithm="port-order",
          keep_runs=False, progress=None):
    """Run a sweep and return its table (pandas DataFrame), one row per point; with out, also
    out/sweep.csv (appended as points finish; points already there are skipped)."""
    import pandas as pd
    plan = Plan.load(file, grid, metrics if metrics else ())
    job = Job(str(system), str(scenario) if scenario else None, str(fmus) if fmus else None, stop_time,
              algorithm, plan.metrics)
    out = Path(out) if out else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        if keep_runs:
            (out / "runs").mkdir(exist_ok=True)
            job.keep_runs = str(out / "runs")
    check = Runner(job)  # every name resolves before anything runs
    for name in plan.axes:
        check.targets(name)
    for name in (plan.samples[0] if plan.samples else {}):
        check.targets(name)
    points = plan.points()
    names = list(points[0])
    csv = out / "sweep.csv" if out else None
    done = {}
    if csv and csv.exists() and csv.stat().st_size:
        old = pd.read_csv(csv)
        for row in old.to_dict("records"):
            done[_key(row, names)] = row
    todo = [(k, p) for k, p in enumerate(points) if _key({"point": k, **p}, names) not in done]
    rows = list(done.values())
    columns = ["point"] + names + [f"{m}[{j}]" for m in plan.metrics for j in range(1, len(check.pairs) + 1)] + \
        ["status", "message", "wall_s"]
    writer = _Appender(csv, columns) if csv else None
    try:
        for row in _execute(job, todo, workers, scheduler, dask_local, check):
            rows.append(row)
            if writer:
                writer.write(row)
            if progress:
                progress(len(rows), len(points), row)
    finally:
        if writer:
            writer.close()
        for c in check.components.values():
            c.reusable = False
            c.terminate()
    table = pd.DataFrame(rows, columns=columns).sort_values("point").reset_index(drop=True)
    table.attrs["parameters"] = names
    return table


class _Appender:
    def __init__(self, path: Path, columns):
        import csv
        new = not path.exists() or not path.stat().st_size
        self.file = open(path, "a", newline="")
        self.writer = csv.DictWriter(self.file, columns, extrasaction="ignore")
        if new:
            self.writer.writeheader()
            self.file.flush()

    def write(self, row):
        self.writer.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
        self.file.flush()

    def close(self):
        self.file.close()


def _execute(job, todo, workers, scheduler, dask_local, runner):
    """The rows of the points, as they finish, on the chosen backend."""
    if scheduler or dask_local:
        yield from _dask(job, todo, workers, scheduler)
    elif workers <= 1:
        for k, p in todo:  # this process is the worker
            yield runner.run(p, k)
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_run_point, job, p, k) for k, p in todo]
            for f in as_completed(futures):
                yield f.result()


def _dask(job, todo, workers, scheduler):
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SweepError("Dask is not installed: pip install 'dask[distributed]'") from None
    cluster = None
    try:
        if scheduler:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, TimeoutError) as e:
                raise SweepError(f"cannot reach the Dask scheduler {scheduler}: {e}") from None
        else:
            cluster = LocalCluster(n_workers=max(1, workers), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        with client:
            shipped = client.scatter(job.shipped(), broadcast=True)  # the files, once per worker
            futures = [client.submit(_run_point, shipped, p, k, pure=False, retries=2) for k, p in todo]
            for f in as_completed(futures):
                yield f.result()
    finally:
        if cluster is not None:
            cluster.close()


def plot(table, params, path) -> None:
    """The first metric over two swept parameters as a heat map, or over each parameter."""
    from .results import _pyplot
    plt = _pyplot()
    metric = next(c for c in table.columns if c.split("[")[0] in METRICS)
    name = metric.split("[")[0]
    cols = [c for c in table.columns if c.startswith(name + "[")]
    ok = table[table["status"] == "ok"]
    value = ok[cols].mean(axis=1)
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


def tune(system, scenario=None, bounds=(), metric="rms", method="nelder-mead", budget=40, out=None,
         workers=1, fmus=None, stop_time=None, algorithm="port-order", seed=0):
    """Search the bounds for the lowest `metric` (mean over the joints) with scipy.optimize,
    in at most `budget` runs: Nelder-Mead from the middle of the bounds, or differential
    evolution, whose generations run on `workers` processes. Returns (best point, its value,
    the table of every point evaluated, as `sweep` gives it)."""
    import pandas as pd
    if metric not in METRICS:
        raise SweepError(f"unknown metric {metric!r} (one of {', '.join(METRICS)})")
    bounds = dict(parse_bound(b) if isinstance(b, str) else b for b in bounds)
    if not bounds:
        raise SweepError("nothing to tune: give --bound NAME=LOW:HIGH")
    job = Job(str(system), str(scenario) if scenario else None, str(fmus) if fmus else None, stop_time,
              algorithm, [metric])
    runner = Runner(job)
    for name in bounds:
        runner.targets(name)
    names = list(bounds)
    columns = ["point"] + names + [f"{metric}[{j}]" for j in range(1, len(runner.pairs) + 1)] + \
        ["status", "message", "wall_s"]
    out = Path(out) if out else None
    writer = None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.csv").unlink(missing_ok=True)  # a search's trace is its own, not resumed
        writer = _Appender(out / "sweep.csv", columns)
    rows = []

    def value(row):
        cols = [c for c in row if c.startswith(metric + "[")]
        v = float(np.mean([row[c] for c in cols])) if row["status"] == "ok" else math.inf
        return v if math.isfinite(v) else math.inf

    def record(row):
        rows.append(row)
        if writer:
            writer.write(row)

    from concurrent.futures import ProcessPoolExecutor
    pool = ProcessPoolExecutor(max_workers=workers) if workers > 1 else None

    def evaluate(points):
        """The points' rows (in this process, or on the pool), recorded in order."""
        first = len(rows)
        if pool is None or len(points) == 1:
            results = [runner.run(p, first + k) for k, p in enumerate(points)]
        else:
            results = list(pool.map(_run_point, [job] * len(points), points,
                                    range(first, first + len(points))))
        for row in results:
            record(row)
        return [value(row) for row in results]

    try:
        _search(evaluate, lambda: len(rows), names, bounds, method, budget, seed)
    finally:
        if pool is not None:
            pool.shutdown()
        if writer:
            writer.close()
        for c in runner.components.values():
            c.reusable = False
            c.terminate()
    table = pd.DataFrame(rows, columns=columns)
    table.attrs["parameters"] = names
    if not rows:
        raise SweepError("no point was evaluated")
    scores = [value(r) for r in rows]
    best = int(np.argmin(scores))
    return {n: rows[best][n] for n in names}, scores[best], table


class _Budget(Exception):
    """The search has used its runs."""


def _search(evaluate, runs, names, bounds, method, budget, seed) -> None:
    """scipy.optimize's search over evaluate(points) -> values, until the budget of runs."""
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
            if not runs():
                raise SweepError(f"a budget of {budget} runs is smaller than one generation ({len(xs)})")
            raise _Budget
        return evaluate([dict(zip(names, map(float, x))) for x in xs])
    try:
        if method == "nelder-mead":
            optimize.minimize(objective, (lo + hi) / 2, method="Nelder-Mead", bounds=list(zip(lo, hi)),
                              options={"maxfev": budget, "xatol": 1e-6, "fatol": 1e-12})
        elif method == "differential-evolution":
            popsize = max(2, min(15, budget // (4 * len(names)) or 1))
            optimize.differential_evolution(objective, list(zip(lo, hi)), popsize=popsize, seed=seed,
                                            maxiter=max(1, budget // (popsize * len(names))), polish=False,
                                            updating="deferred", workers=generation)
        else:
            raise SweepError(f"method {method!r}: nelder-mead or differential-evolution")
    except _Budget:
        pass


def snippet(point: dict, components) -> str:
    """A point as the system file's [components.NAME] parameters (wildcards expanded)."""
    by = {}
    for name, value in point.items():
        comp, _, port = name.partition(".")
        for c in components:
            if fnmatch.fnmatchcase(c, comp):
                by.setdefault(c, {})[port] = value
    return "\n\n".join(f"[components.{c}]\nparameters = {{ " +
                       ", ".join(f"{k} = {v:.6g}" for k, v in params.items()) + " }"
                       for c, params in by.items())
