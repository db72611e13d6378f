"""Sweeps: every row equals a single `cosim run` of its point bit for bit, on one worker, two
and a Dask LocalCluster alike; a killed sweep resumes losing only the points in flight; a
failing point is recorded and the rest run; the metrics against hand computations; bad input
is a one-line error."""
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from cosim import sweep as sw
from cosim.cli import main
from conftest import edit

GRID = ["pid1.Kp=20:40:10", "pid*.Ki=0,0.6"]


def run_sweep(workdir, out, *extra):
    return main(["sweep", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                 "--stop-time", "8", "--out", str(out), *[a for g in GRID for a in ("--grid", g)], *extra])


def table(out):
    return pd.read_csv(out / "sweep.csv").drop(columns=["wall_s"]).sort_values("point").reset_index(drop=True)


def test_a_row_is_a_cosim_run_bit_for_bit(workdir, capsys):
    assert run_sweep(workdir, workdir / "sw", "--workers", "1", "--keep-runs") == 0
    t = table(workdir / "sw")
    assert len(t) == 6 and set(t["status"]) == {"ok"}
    row = t.iloc[5]  # pid1.Kp = 40, every PID's Ki = 0.6
    assert (row["pid1.Kp"], row["pid*.Ki"]) == (40, 0.6)
    edit(workdir / "pid.toml", "Kp = 30.0, Ki = 0.6", "Kp = 40.0, Ki = 0.6")
    edit(workdir / "pid.toml", "Kp = 50.0, Ki = 1.0", "Kp = 50.0, Ki = 0.6")
    assert main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                 "--stop-time", "8", "--out", str(workdir / "single")]) == 0
    assert (workdir / "sw" / "runs" / "point-00005.csv").read_text() == (workdir / "single" / "results.csv").read_text()
    from cosim.results import Results
    res = Results.read_csv(workdir / "single" / "results.csv")
    e = res["generator.reference[1]"] - res["joint1.Position"]
    assert row["rms[1]"] == float(np.sqrt(np.mean(e ** 2)))


def test_one_worker_two_workers_and_dask_give_the_same_table(workdir):
    pytest.importorskip("distributed")
    assert run_sweep(workdir, workdir / "one", "--workers", "1") == 0
    assert run_sweep(workdir, workdir / "two", "--workers", "2") == 0
    assert run_sweep(workdir, workdir / "dask", "--workers", "2", "--dask-local") == 0
    one = table(workdir / "one")
    pd.testing.assert_frame_equal(one, table(workdir / "two"), check_exact=True)
    pd.testing.assert_frame_equal(one, table(workdir / "dask"), check_exact=True)


def test_a_failing_point_is_recorded_and_the_rest_run(workdir, capsys):
    code = main(["sweep", str(workdir / "pid.toml"), "--stop-time", "1", "--out", str(workdir / "sw"),
                 "--grid", "pid1.u_min=-24,30", "--workers", "1"])
    assert code == 0
    t = table(workdir / "sw")
    assert list(t["status"]) == ["ok", "failed"]
    assert "u_min is greater than u_max" in t.loc[1, "message"]
    assert "2 points, 1 ok, 1 failed" in capsys.readouterr().out


def test_resume_after_sigkill_loses_only_points_in_flight(workdir):
    args = [sys.executable, "-m", "cosim.cli", "sweep", str(workdir / "pid.toml"), "--stop-time", "30",
            "--out", str(workdir / "sw"), "--grid", "pid1.Kp=10:100:5", "--workers", "1"]
    proc = subprocess.Popen(args, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    csv = workdir / "sw" / "sweep.csv"
    end = time.monotonic() + 60
    while not (csv.exists() and csv.read_text().count("\n") >= 4) and time.monotonic() < end:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = pd.read_csv(csv)
    assert 3 <= len(before) < 19
    r = subprocess.run(args, cwd=workdir, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    after = pd.read_csv(csv)
    assert sorted(after["point"]) == list(range(19))  # every point once
    kept = after.set_index("point").loc[before["point"]]
    assert np.array_equal(kept["wall_s"].values, before["wall_s"].values)  # not run again


def test_a_resumed_sweep_reports_and_ranks_every_point(workdir, capsys):
    """A sweep resumed from a sweep.csv that holds 4 of its 6 points: the table, the count and
    best.txt are of all 6, the best point the one pandas finds lowest in the whole file."""
    out = workdir / "sw"
    assert run_sweep(workdir, out, "--workers", "1") == 0
    full = pd.read_csv(out / "sweep.csv")
    lines = (out / "sweep.csv").read_text().splitlines(keepends=True)
    (out / "sweep.csv").write_text("".join(lines[:5]))  # the header and 4 points: killed there
    capsys.readouterr()
    assert run_sweep(workdir, out, "--workers", "1") == 0
    said = capsys.readouterr().out
    assert "6 points, 6 ok" in said, said
    assert sorted(pd.read_csv(out / "sweep.csv")["point"]) == list(range(6))
    best = int(full.loc[full[["rms[1]", "rms[2]"]].mean(axis=1).idxmin(), "point"])
    assert (out / "best.txt").read_text().startswith(f"best rms: point {best}, ")


def test_metrics_against_hand_computations():
    h = 0.01
    t = np.arange(0, 2 + h / 2, h)
    desired = np.where(t >= 0.5, 1.0, 0.0)
    measured = np.clip((t - 0.5) / 0.5, 0, None)
    measured = np.where(measured > 1, 1 + 0.2 * np.exp(-(t - 1.0) * 5) * (t < 1.5), measured)
    e = desired - measured
    m = sw.metrics(t, desired, measured, sw.METRICS, power=np.full_like(t, -2.0))
    assert m["rms"] == pytest.approx(np.sqrt(np.mean(e ** 2)))
    assert m["max"] == pytest.approx(1.0)           # the step at 0.5 s before the joint moves
    assert m["iae"] == pytest.approx(np.abs(e).sum() * h)
    assert m["ise"] == pytest.approx((e ** 2).sum() * h)
    assert m["itae"] == pytest.approx((t * np.abs(e)).sum() * h)
    assert m["overshoot"] == pytest.approx(100 * measured.max() - 100)
    last_out = t[np.flatnonzero(np.abs(measured - 1) > 0.02)[-1]]
    assert m["settling"] == pytest.approx(last_out + h)
    assert m["energy"] == pytest.approx(2.0 * len(t) * h)   # |v i| = 2 W over the run


def test_grids():
    assert sw.values("10:30:10") == [10, 20, 30]
    assert sw.values("0:1:0.25") == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert sw.values("0,0.5,1") == [0, 0.5, 1]
    assert sw.values("log:1e-3:1:4") == pytest.approx([1e-3, 1e-2, 1e-1, 1])
    points = sw.sample({"a": (0, 1), "b": (10, 20)}, 8, "lhs", seed=3)
    assert len(points) == 8 and all(0 <= p["a"] <= 1 and 10 <= p["b"] <= 20 for p in points)
    assert points == sw.sample({"a": (0, 1), "b": (10, 20)}, 8, "lhs", seed=3)  # the seed replays


@pytest.mark.parametrize("grid, message", [
    ("pid1.Kp=10:1:1", "the step must go from FIRST towards LAST"),
    ("pid1.Kp=fast", "'fast' is not a number"),
    ("Kp=10", "give component.parameter=VALUES"),
    ("pid9.Kp=1,2", "no component matches 'pid9'"),
    ("pid1.Kq=1,2", "pid1 has no parameter 'Kq'"),
    ("pid1.Out=1,2", "pid1.Out is an output, not a parameter"),
])
def test_bad_grids_are_one_line_errors(workdir, capsys, grid, message):
    code = main(["sweep", str(workdir / "pid.toml"), "--stop-time", "1", "--out", str(workdir / "sw"), "--grid", grid])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_unreachable_scheduler(workdir, capsys):
    pytest.importorskip("distributed")
    code = main(["sweep", str(workdir / "pid.toml"), "--stop-time", "1", "--out", str(workdir / "sw"),
                 "--grid", "pid1.Kp=1,2", "--scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and "cannot reach the Dask scheduler tcp://127.0.0.1:9" in err, err
    assert len(err.strip().splitlines()) == 1


def test_tune_searches_within_the_budget(workdir, capsys):
    import tomllib
    code = main(["tune", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"), "--stop-time", "8",
                 "--bound", "pid1.Kp=5:60", "--budget", "15", "--workers", "1", "--out", str(workdir / "tu")])
    out = capsys.readouterr().out
    assert code == 0, out
    trace = pd.read_csv(workdir / "tu" / "sweep.csv")
    assert 3 <= len(trace) <= 15 and list(trace.columns)[:2] == ["point", "pid1.Kp"]
    assert trace["pid1.Kp"].between(5, 60).all()
    snippet = tomllib.loads(out.split("system file:\n", 1)[1])
    best = snippet["components"]["pid1"]["parameters"]["Kp"]
    score = trace[["rms[1]", "rms[2]"]].mean(axis=1)
    assert best == pytest.approx(trace.loc[score.idxmin(), "pid1.Kp"], rel=1e-5)
    # no better point on a grid over the same bounds than what the search found (within 5 %)
    assert main(["sweep", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"), "--stop-time", "8",
                 "--grid", "pid1.Kp=5:60:5", "--workers", "1", "--out", str(workdir / "grid")]) == 0
    grid = pd.read_csv(workdir / "grid" / "sweep.csv")
    assert score.min() <= 1.05 * grid[["rms[1]", "rms[2]"]].mean(axis=1).min()


def test_differential_evolution_is_the_same_on_one_worker_and_two(workdir):
    traces = []
    for workers in (1, 2):
        best, score, t = sw.tune(workdir / "pid.toml", workdir / "table2.toml", ["pid*.Kp=5:60", "pid1.Ki=0:1"],
                                 "iae", "differential-evolution", 24, workdir / f"de{workers}", workers, stop_time=4.0)
        traces.append(t.drop(columns=["wall_s"]))
    pd.testing.assert_frame_equal(traces[0], traces[1], check_exact=True)
    assert len(traces[0]) <= 24


def test_analyze_predicts_the_co_simulated_step(tmp_path, capsys):
    """The linear one-joint system (no gravity, no Coulomb friction): python-control's
    discrete closed loop and the co-simulation of the Plant and PID FMUs agree to 1e-6 rad (the
    encoder and the solver's tolerance); the suggested gains give the damping asked for."""
    from cosim import analyze, build, robot, system
    from conftest import ROOT
    urdf = ROOT / "tests" / "data" / "one_joint.urdf"
    r = robot.load(urdf)
    build.build([build.Request("Plant", 1, r.starts("Plant")), build.Request("PID", 1)], tmp_path, (2,),
                resources={"Plant": {urdf.name: urdf}})
    (tmp_path / "one.toml").write_text(
        'period = 0.01\nconnections = ["plant.q[1] -> pid1.Sen", "pid1.Out -> plant.voltage[1]"]\n'
        '[components.plant]\nfmu = "Plant_fmi2.fmu"\n'
        '[components.pid1]\nfmu = "PID_fmi2.fmu"\n'
        'parameters = { Kp = 20.0, Ki = 0.4, Kd = 5.0, u_min = -1000.0, u_max = 1000.0 }\n')
    spec = system.load(tmp_path / "one.toml")
    a = analyze.analyze(spec, 1, step=1.0, duration=5.0, wn=15.0, zeta=0.8, out=tmp_path / "an")
    assert a["stable"] and np.max(np.abs(a["predicted"] - a["simulated"])) <= 1e-6
    assert a["phase_margin"] > 0 and a["bandwidth"] > 0
    assert (tmp_path / "an" / "bode.png").exists() and (tmp_path / "an" / "step.png").exists()
    # the suggested gains: a step with little overshoot (zeta = 0.8) and a rise time of about
    # 1.8 / wn, the second-order rule, within the integral's and the sampling's part
    import control
    g, T = a["suggested"], 0.01
    closed = control.feedback(control.series(analyze.pid_tf(g["Kp"], g["Ki"], g["Kd"], T),
                                             control.c2d(a["model"].plant(), T, "zoh")), 1)
    t = np.arange(0, 3, T)
    _, y = control.forced_response(closed, t, np.ones_like(t))
    assert np.all(np.abs(a["suggested_poles"]) < 1)
    assert y.max() < 1.1
    rise = t[np.argmax(y >= 0.9)] - t[np.argmax(y >= 0.1)]
    assert 0.5 * 1.8 / 15 <= rise <= 2 * 1.8 / 15
    assert main(["analyze", str(tmp_path / "one.toml"), "--joint", "1", "--step", "1", "--out", str(tmp_path / "cli")]) == 0
    assert "phase margin" in capsys.readouterr().out
