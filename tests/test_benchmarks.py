"""benchmarks/plant.py's timing of the compiled cycle within one run: the stretch it times is
samples n .. 2n - 1, found by counting (a clock that counts the Plant's forward-dynamics
calls), and the run it times in three calls of the cycle is Sampler.run's."""
from __future__ import annotations

import importlib.util

import numpy as np

from conftest import ROOT, janus_files
from cosim.core import master
from cosim.files import system


def _bench():
    spec = importlib.util.spec_from_file_location("bench_plant", ROOT / "benchmarks" / "plant.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sampler(spec):
    s = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=True)
    assert s.native_cycle(()) is not None  # the compiled cycle, the one the benchmark times
    return s


def test_stretch_reads_the_clock_before_samples_n_and_2n(janus, tmp_path):
    bench, n = _bench(), 40
    spec = system.load(janus_files(janus, tmp_path) / "pid.toml")
    sampler = _sampler(spec)
    count, reads = sampler.components["plant"].reader(["solver_accelerations"]), []

    def clock():
        reads.append(count()[0])
        return reads[-1]

    elapsed, res = bench.stretch(sampler, n, clock, [("plant", "solver_accelerations")])
    calls = res["plant.solver_accelerations"]  # row k: the calls of steps 0 .. k - 1
    assert len(calls) == 2 * n + 1
    assert np.all(np.diff(calls) > 0)  # every step calls it: each row's count is its own
    assert reads == [calls[n], calls[2 * n]]  # between the steps of samples n - 1 and n, then 2n - 1 and 2n
    assert elapsed == calls[2 * n] - calls[n]  # the steps of samples n .. 2n - 1, no other


def test_the_stretch_is_a_run_of_the_sampler(janus, tmp_path):
    bench, n = _bench(), 40
    spec = system.load(janus_files(janus, tmp_path) / "pid.toml")
    record = [("plant", "q[1]"), ("plant", "q[2]"), ("plant", "solver_accelerations"), ("pid1", "Out")]
    _, timed = bench.stretch(_sampler(spec), n, lambda: 0.0, record)
    plain = _sampler(spec).run(2 * n * spec.period, record)
    for c, p in record:
        np.testing.assert_array_equal(timed[f"{c}.{p}"], plain[f"{c}.{p}"])


def test_compiled_cycle_work_is_over_the_same_samples(janus, tmp_path):
    bench, n = _bench(), 30
    spec = system.load(janus_files(janus, tmp_path) / "pid.toml")
    _, work = bench.compiled_cycle(spec, n)
    full = _sampler(spec).run(3 * n * spec.period, [("plant", k) for k in bench.WORK])
    for k in bench.WORK[:3]:
        assert work[k] == (full[f"plant.{k}"][2 * n] - full[f"plant.{k}"][n]) / n
    assert work["solver_accelerations"] > 0
