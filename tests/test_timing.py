"""--profile and --realtime: consistency of the timings, not speed thresholds."""
from pathlib import Path

import numpy as np
import pytest

from cosim import master, scenario, system

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"


def janus_sampler(janus, name="pid.toml"):
    spec = system.load(JANUS / name, fmu_dir=janus.paths[0].parent)
    return spec, master.Sampler(system.instantiate(spec), spec.connections, spec.period)


def test_profile_adds_up(janus, tmp_path):
    spec, sampler = janus_sampler(janus, "pidff.toml")
    res = sampler.run(1.0, spec.measured, scenario.load(JANUS / "table2.toml"), profile=True)
    timing = res.timing
    assert timing.samples == len(res) == 101
    shares = timing.component_cycle_us()
    assert set(shares) == set(spec.components)
    total = sum(shares.values())
    # the clock is read once between consecutive calls: the shares partition the cycle
    assert np.max(np.abs(total - timing.cycle_us)) <= 1e-6
    assert np.all(timing.cycle_us > 0) and np.all(timing.step_ns[:-1].sum(axis=1) > 0)
    timing.write_csv(tmp_path / "timing.csv", res.time)
    timing.plot_timeline(tmp_path / "timeline.png")
    from fmpy.util import read_csv
    data = read_csv(str(tmp_path / "timing.csv"))
    assert len(data) == 101 and "plant_us" in data.dtype.names and "step.plant_us" in data.dtype.names
    assert (tmp_path / "timeline.png").stat().st_size > 0
    assert "p99" in timing.summary()


def test_realtime_paces_to_the_wall_clock(janus):
    spec, sampler = janus_sampler(janus)
    res = sampler.run(2.0, spec.measured, realtime=True)
    pacing = res.pacing
    assert pacing.wall_time == pytest.approx(2.0, rel=0.05)
    assert len(pacing.jitter_us) == 200
    assert "overruns" in pacing.summary()


def test_cli_profile_writes_timing(janus, tmp_path, capsys):
    from cosim.cli import main
    code = main(["run", str(JANUS / "pid.toml"), "--fmus", str(janus.paths[0].parent), "--stop-time", "0.5",
                 "--out", str(tmp_path), "--profile"])
    assert code == 0
    assert "cycle (sensors read -> voltages out)" in capsys.readouterr().out
    assert (tmp_path / "timing.csv").exists() and (tmp_path / "timeline.png").exists()
