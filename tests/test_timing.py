"""--profile and --realtime: consistency of the timings, not speed thresholds."""
import os
import time
from pathlib import Path

import numpy as np
import pytest

from cosim.core import master
from cosim.files import scenario, system
from cosim.core.component import Port, PythonComponent

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"


def janus_sampler(janus, name="pid.toml"):
    spec = system.load(JANUS / name, fmu_dir=janus.paths[0].parent)
    return spec, master.Sampler(system.instantiate(spec), spec.connections, spec.period)


class Slow(PythonComponent):
    """A component of known cost: each step takes at least `ms`."""

    def __init__(self, name, ms=2.0):
        super().__init__(name, [Port("u", "Real", "input", start=0.0)])
        self.seconds = ms / 1e3

    def step(self, t, h):
        time.sleep(self.seconds)
        super().step(t, h)


def test_profile_against_an_independent_clock(janus, tmp_path):
    """A component that sleeps 2 ms in its step sits in the Janus loop: the profile must charge
    those 2 ms to it and to nobody else, and the profiled times must fit inside the wall time
    the run took on a clock that the profile does not read."""
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    comps = system.instantiate(spec)
    comps["slow"] = Slow("slow")
    connections = spec.connections + [("generator", "reference[1]", "slow", "u")]
    sampler = master.Sampler(comps, connections, spec.period)
    samples = 50
    start = time.monotonic()
    res = sampler.run(samples * spec.period - spec.period, spec.measured, profile=True)
    wall = time.monotonic() - start
    timing = res.timing
    assert timing.samples == len(res) == samples
    shares = timing.component_cycle_us()
    assert set(shares) == set(comps)
    # the clock is read once between consecutive calls: the shares partition the cycle
    assert np.max(np.abs(sum(shares.values()) - timing.cycle_us)) <= 1e-6
    slow_step = timing.step_ns[:-1, timing.names.index("slow")] / 1e3
    assert np.all(slow_step >= 2000)
    others = [timing.step_ns[:-1, j] / 1e3 for j, n in enumerate(timing.names) if n != "slow"]
    assert np.median(np.sum(others, axis=0)) < np.median(slow_step)
    profiled = (timing.exchange_ns.sum() + timing.step_ns.sum()) / 1e9
    assert 2e-3 * (samples - 1) <= profiled <= wall
    timing.write_csv(tmp_path / "timing.csv", res.time)
    timing.plot_timeline(tmp_path / "timeline.png")
    from fmpy.util import read_csv
    data = read_csv(str(tmp_path / "timing.csv"))
    assert len(data) == samples and "slow_us" in data.dtype.names and "step.plant_us" in data.dtype.names
    assert (tmp_path / "timeline.png").stat().st_size > 0
    assert "p99" in timing.summary()


def test_compiled_cycle_profile(janus):
    """The compiled cycle times its calls in C: every call of every sample is there."""
    spec, sampler = janus_sampler(janus, "pidff.toml")
    res = sampler.run(1.0, spec.measured, scenario.load(JANUS / "table2.toml"), profile=True)
    assert res.timing.samples == len(res) == 101
    assert np.all(res.timing.cycle_us > 0) and np.all(res.timing.step_ns[:-1].sum(axis=1) > 0)


def test_realtime_paces_to_the_wall_clock(janus):
    """Sample k starts at k periods after the first's deadline, never before: the 201 samples
    span 2 s of the wall clock give or take the first's and the last one's lateness, which the
    pacing measures (a busy host makes them late and it says how late), within the time the run
    took on a clock the pacing does not read."""
    spec, sampler = janus_sampler(janus)
    start = time.monotonic()
    res = sampler.run(2.0, spec.measured, realtime=True)
    wall = time.monotonic() - start
    pacing = res.pacing
    assert abs(pacing.wall_time - 2.0) <= pacing.lateness.max * 1e-6 + 1e-9, (pacing.wall_time, pacing.lateness.max)
    assert pacing.wall_time <= wall
    assert pacing.samples == 201 and pacing.lateness.n == 201  # the compiled cycle paces in C
    assert "overruns" in pacing.summary()


def test_cli_profile_writes_timing(janus, tmp_path, capsys):
    from cosim.cli import main
    code = main(["run", str(JANUS / "pid.toml"), "--fmus", str(janus.paths[0].parent), "--stop-time", "0.5",
                 "--out", str(tmp_path), "--profile"])
    assert code == 0
    assert "cycle (sensors read -> voltages out)" in capsys.readouterr().out
    assert (tmp_path / "timing.csv").exists() and (tmp_path / "timeline.png").exists()


def test_a_distribution_gives_numpys_percentiles_to_its_resolution_in_bounded_memory():
    """The pacer's jitter (and any long series) as bins: against numpy over every value, within
    a bin below the limit and 1 % above it; the bins do not grow with the series."""
    from cosim.core.measures import Distribution
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.exponential(40.0, 200_000), rng.uniform(2e4, 9e6, 300)])  # us; rare overruns
    d = Distribution(0.1, 10_000.0)
    size = d.linear.nbytes + d.log.nbytes
    for v in values:
        d.add(float(v))
    assert d.n == len(values) and d.max == values.max() and d.linear.nbytes + d.log.nbytes == size
    for q in (0, 50, 90, 99, 99.9, 99.99, 100):
        want = np.percentile(values, q, method="nearest")
        got = d.percentile(q)
        assert (want - 0.1 < got <= want) if want < 10_000 else abs(got / want - 1) <= 0.01, (q, got, want)


def test_a_series_keeps_every_value_on_disk_and_its_percentiles_in_bounded_memory():
    """What the HIL gateway keeps per cycle: every value back in order (hil_timing.csv is
    written from them), at most a block of them in memory, percentiles as numpy's."""
    from cosim.core.measures import Series
    rng = np.random.default_rng(5)
    values = rng.gamma(2.0, 150e-6, 30_001)  # seconds
    series = Series(1.0, 100_000.0, scale=1e6)  # percentiles in us, to 1 us
    most = 0
    for v in values:
        series.append(float(v))
        most = max(most, len(series.pending))
    assert most < Series.BLOCK and len(series) == len(values)
    assert np.array_equal(np.asarray(series), values)
    assert np.array_equal(np.concatenate(list(series.blocks(7_000))), values)
    for q in (50, 99, 99.9):
        want = np.percentile(values * 1e6, q, method="nearest")
        assert want - 1.0 < series.percentile(q) <= want
    assert series.max == values.max() * 1e6


@pytest.mark.skipif(not Path("/proc/stat").exists(), reason="Linux's /proc/stat")
def test_cpu_times_of_one_cpu_are_that_cpus_line_of_proc_stat():
    """A loop pinned to one CPU meets that CPU's steal: its line of /proc/stat (proc(5): "cpuN"
    lines after the aggregate "cpu" line, user nice system idle iowait irq softirq steal ...)."""
    from cosim.core.measures import cpu_times
    cpus = sorted(os.sched_getaffinity(0))
    lines = {f[0]: f[1:] for f in (line.split() for line in Path("/proc/stat").read_text().splitlines()) if f}
    one = cpu_times(cpus[0])
    assert len(one) == len(lines[f"cpu{cpus[0]}"]) >= 8
    if sum(name.startswith("cpu") for name in lines) > 2:  # the aggregate and two CPUs or more
        assert sum(one) < sum(cpu_times())  # one CPU's time, not all of theirs
    assert cpu_times(10_000) is None
