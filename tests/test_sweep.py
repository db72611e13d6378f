"""Sweeps: every row equals a single `cosim run` of its point bit for bit, on one worker, two
and a Dask LocalCluster alike; a killed sweep resumes losing only the points in flight; a
failing point is recorded and the rest run; the metrics against hand computations; bad input
is a one-line error."""
import contextlib
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim.studies import sweep as sw
from cosim.cli import main
from conftest import default_signals, edit

GRID = ["pid1.Kp=20:40:10", "pid*.Ki=0,0.6"]


def run_sweep(workdir, out, *extra):
    return main(["sweep", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                 "--stop-time", "8", "--out", str(out), *[a for g in GRID for a in ("--grid", g)], *extra])


def table(out):
    return exact(out / "sweep.csv").drop(columns=["wall_s"]).sort_values("point").reset_index(drop=True)


def exact(path):
    """sweep.csv read with Python's csv module and float(), which reads a repr back exactly
    (pandas' default parser did not before pandas 3)."""
    import csv
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert all(None not in r and None not in r.values() for r in rows), "a row of the wrong length"
    return pd.DataFrame([{k: v if k in ("status", "message") else float(v) if v else np.nan for k, v in r.items()}
                         for r in rows])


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
    from cosim.core.results import Results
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


def test_a_point_cosim_run_refuses_is_a_failed_row_that_says_why(workdir, capsys):
    """Each point goes through the checks `cosim run --start-values` makes of its start (the
    reference of a row is that single run, and it refuses these, exit 2): a joint started in its
    end stop, a reference that does not start where the joint does, a Joint that converts the
    encoder otherwise than the Plant counts. Each row says what `cosim run` says; the good point
    runs."""
    code = short_sweep(workdir, "--points", str(edit_points(workdir)))
    assert code == 0
    t = table(workdir / "sw")
    assert list(t["status"]) == ["failed", "failed", "failed", "ok"]
    capsys.readouterr()
    for k, start in enumerate(["plant.InitialPos[1]=10", "generator.InitialPos[1]=0.5", "joint1.CountsPerRev=1000"]):
        assert main(["run", str(workdir / "pid.toml"), "--stop-time", "0.5", "--out", str(workdir / "one"),
                     "--start-values", start]) == 2
        assert capsys.readouterr().err == f"cosim run: {t.loc[k, 'message']}\n"
    assert "but plant.InitialPos[1] = 10.0" in t.loc[0, "message"]
    assert "the reference starts where the joint does" in t.loc[1, "message"]
    assert "joint1.CountsPerRev = 1000 but plant.CountsPerRev[1] = 2000" in t.loc[2, "message"]


def test_best_txt_of_a_boolean_point_is_what_cosim_run_takes(workdir, capsys):
    """best.txt's --start-values of a Boolean sweep (pandas' numpy.bool_ in the table) is
    `true`/`false`, as cosim run reads them, not Python's True."""
    assert short_sweep(workdir, "--grid", "joint2.BrakeApply=false,true") == 0
    line = next(t for t in (workdir / "sw" / "best.txt").read_text().splitlines() if "--start-values" in t)
    values = line.split("--start-values", 1)[1].split()
    assert values in (["joint2.BrakeApply=false"], ["joint2.BrakeApply=true"]), line
    assert main(["run", str(workdir / "pid.toml"), "--stop-time", "0.5", "--out", str(workdir / "one"),
                 "--start-values", *values]) == 0


@pytest.mark.parametrize("command", [["sweep", "--grid", "pid1.Kp=10,20"], ["tune", "--bound", "pid1.Kp=10:20"]])
def test_a_stop_time_cosim_run_refuses_is_refused_before_any_point(workdir, capsys, command):
    """0.015 s is no whole number of 10 ms periods: bad input, as for cosim run (exit 2, its
    sentence), before any point runs; not a table of failed rows that a corrected stop time
    could then not resume."""
    name, *rest = command
    code = main([name, str(workdir / "pid.toml"), "--stop-time", "0.015", "--out", str(workdir / "sw"), *rest])
    err = capsys.readouterr().err
    assert code == 2 and err == f"cosim {name}: the stop time 0.015 s is not a positive multiple of the period " \
                                "0.01 s\n", err
    assert not (workdir / "sw" / "sweep.csv").exists()


def edit_points(workdir):
    """Four points, one per line of a points file: three that `cosim run` refuses, one it runs."""
    path = workdir / "points.csv"
    path.write_text("plant.InitialPos[1],generator.InitialPos[1],joint1.CountsPerRev\n"
                    "10,0,2000\n0,0.5,2000\n0,0,1000\n0,0,2000\n")
    return path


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
    assert (out / "best.txt").read_text().startswith(f"best rms: point {best} (")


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
    # the numbers the range writes, as `--start-values pid1.Kd=0.3` reads them: not a float sum's
    # 0.30000000000000004 (0.1 + 2 * 0.1), nor 0.6000000000000001 (6 * 0.1)
    assert sw.values("0.1:0.3:0.1") == [0.1, 0.2, 0.3]
    assert sw.values("0:1:0.1") == [float(f"0.{k}") for k in range(10)] + [1.0]
    assert sw.values("1e-3:3e-3:1e-3") == [0.001, 0.002, 0.003]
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


@pytest.mark.parametrize("args, message", [
    (["--grid", "pid1.Kp=10,20", "--grid", "pid1.Kp=30,40"], "pid1.Kp is given twice"),
    (["--grid", "pid1.Kp=10,20", "--points", "points.csv"], "pid1.Kp is given twice"),
    (["--file", "sample.toml", "--grid", "pid1.Kp=20,30"], "pid1.Kp is given twice"),
    (["--points", "twice.csv"], "pid1.Kp is given twice"),
    (["--grid", "pid*.Kp=10,20", "--grid", "pid1.Kp=30,40"], "pid*.Kp and pid1.Kp both set pid1.Kp"),
    (["--file", "nobounds.toml"], "[sample] has no bounds: nothing to sample"),
])
def test_a_parameter_given_twice_is_refused_not_dropped(workdir, capsys, args, message):
    """Two sources for one parameter: one would silently win (a grid dropped, rows that repeat
    each other, a column that says 10 where 30 ran); refused in one sentence before any point."""
    (workdir / "points.csv").write_text("pid1.Kp,pid1.Ki\n10,0\n20,0.5\n")
    (workdir / "twice.csv").write_text("pid1.Kp,pid1.Kp\n10,20\n")
    (workdir / "sample.toml").write_text('[sample]\nn = 4\n[sample.bounds]\n"pid1.Kp" = [10.0, 100.0]\n')
    (workdir / "nobounds.toml").write_text("[sample]\nn = 4\n")
    code = short_sweep(workdir, *[str(workdir / a) if a.endswith((".csv", ".toml")) else a for a in args])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert not (workdir / "sw" / "sweep.csv").exists()


@pytest.mark.parametrize("toml, message", [
    ('[sample]\nn = "x"\n[sample.bounds]\n"pid1.Kp" = [10.0, 100.0]\n', "[sample] n = 'x': a whole number of points, 1 or more"),
    ('[sample]\nn = -2\n[sample.bounds]\n"pid1.Kp" = [10.0, 100.0]\n', "[sample] n = -2: a whole number of points, 1 or more"),
    ('[sample]\nn = 2.7\n[sample.bounds]\n"pid1.Kp" = [10.0, 100.0]\n', "[sample] n = 2.7: a whole number of points, 1 or more"),
    ('[sample]\nseed = "abc"\n[sample.bounds]\n"pid1.Kp" = [10.0, 100.0]\n', "[sample] seed = 'abc': a whole number"),
    ('[sample]\n[sample.bounds]\n"pid1.Kp" = 5\n', "[sample.bounds] pid1.Kp = 5: [LOW, HIGH], two numbers, LOW < HIGH"),
    ('[sample]\n[sample.bounds]\n"pid1.Kp" = ["a", "b"]\n', "[sample.bounds] pid1.Kp = ['a', 'b']: [LOW, HIGH]"),
    ('[sample]\n[sample.bounds]\n"pid1.Kp" = [100.0, 10.0]\n', "[sample.bounds] pid1.Kp = [100.0, 10.0]: [LOW, HIGH]"),
    ('[grid]\n"pid1.Kp" = []\n', "[grid] pid1.Kp = []: no values"),
    ("grid = 5\n", "grid = 5: a table"),
    ("sample = 5\n", "sample = 5: a table"),
])
def test_a_sweep_files_bad_values_are_one_sentence(workdir, capsys, toml, message):
    (workdir / "sweep.toml").write_text(toml)
    code = short_sweep(workdir, "--file", str(workdir / "sweep.toml"))
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err and "internal error" not in err, err


def test_a_points_or_sweep_file_that_is_no_text_or_a_scheduler_that_is_none_is_one_sentence(workdir, capsys):
    (workdir / "points.csv").write_bytes(b"pid1.Kp\n\xff\xfe\n")
    assert short_sweep(workdir, "--points", str(workdir / "points.csv")) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "points.csv: not UTF-8 text" in err, err
    (workdir / "sweep.toml").write_bytes(b"[grid]\n\xff = [1]\n")
    assert short_sweep(workdir, "--file", str(workdir / "sweep.toml")) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "sweep.toml: not UTF-8 text" in err, err
    assert short_sweep(workdir, "--grid", "pid1.Kp=1", "--scheduler", "foo") == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "cannot reach the Dask scheduler foo" in err, err


@pytest.mark.parametrize("command", ["sweep", "tune"])
def test_a_worker_count_below_one_is_refused(workdir, capsys, command):
    """--workers -3 ran in this process as if 1 had been given."""
    with pytest.raises(SystemExit) as e:
        main([command, str(workdir / "pid.toml"), "--out", str(workdir / "sw"), "--workers", "-3"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "argument --workers: must be a positive whole number of processes" in err, err


def test_a_budget_smaller_than_one_generation_is_one_sentence(workdir, capsys):
    """scipy turned the budget's refusal inside its map callable into a RuntimeError: an internal
    error. Two bounds make a generation of 4 points (scipy's popsize 2 per parameter)."""
    code = main(["tune", str(workdir / "pid.toml"), "--stop-time", "0.5", "--out", str(workdir / "tu"),
                 "--bound", "pid1.Kp=5:100", "--bound", "pid1.Ki=0:2", "--method", "differential-evolution",
                 "--budget", "3"])
    err = capsys.readouterr().err
    assert code == 2 and err == "cosim tune: a budget of 3 runs is smaller than one generation (4)\n", err


def test_unreachable_scheduler(workdir, capsys, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(sw, "SCHEDULER_TIMEOUT", "1s")  # nothing listens on port 9: no answer is coming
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


@pytest.mark.parametrize("args, message", [
    (["--pid", "plant"], "plant is no PID component (it has no Kp, Ki, Kd)"),
    (["--pid", "joint1"], "joint1 is no PID component (it has no Kp, Ki, Kd)"),
    (["--at", "a,b"], "argument --at: one position per joint, comma-separated numbers, not 'a,b'"),
    (["--at", "nan,0"], "argument --at: one position per joint, comma-separated numbers, not 'nan,0'"),
    (["--step", "nan"], "argument --step: must be a finite, non-zero number of radians, not 'nan'"),
    (["--wn", "-5"], "argument --wn: must be a positive frequency in rad/s, not '-5'"),
    (["--wn", "nan"], "argument --wn: must be a positive frequency in rad/s, not 'nan'"),
    (["--wn", "20", "--damping", "0"], "argument --damping: must be a positive damping ratio, not '0'"),
    (["--wn", "20", "--damping", "-1"], "argument --damping: must be a positive damping ratio, not '-1'"),
])
def test_analyze_refuses_bad_input_in_one_sentence(workdir, capsys, args, message):
    """They were a KeyError, ValueErrors, a LinAlgError, an IndexError, a ZeroDivisionError."""
    try:
        code = main(["analyze", str(workdir / "pid.toml"), "--joint", "1", "--out", str(workdir / "an"), *args])
    except SystemExit as e:  # argparse's
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err


def test_analyze_predicts_the_co_simulated_step(one_joint, tmp_path, capsys):
    """The linear one-joint system (no gravity, no Coulomb friction): python-control's
    discrete closed loop and the co-simulation of the Plant and PID FMUs agree to 1e-6 rad (the
    encoder and the solver's tolerance); the suggested gains give the damping asked for."""
    import shutil
    from cosim.robot import analyze
    from cosim.files import system
    for fmu in (one_joint.plant, one_joint.pid):  # Plant_fmi2.fmu (the URDF in it), PID_fmi2.fmu
        shutil.copy(fmu, tmp_path / fmu.name)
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


# ---------------------------------------------------------------------------- stopping (issue 20)

LONG = ["--stop-time", "100", "--grid", "pid1.Kp=10:60:10"]  # 6 points of ~0.25 s each


def cosim_sweep(workdir, out, *extra):
    return [sys.executable, "-m", "cosim.cli", "sweep", str(workdir / "pid.toml"), "--out", str(out), *extra]


def wait_rows(csv, n, proc, limit=120):
    """Until sweep.csv holds n rows (the header aside), or the process ended."""
    end = time.monotonic() + limit
    while time.monotonic() < end and proc.poll() is None:
        if csv.exists() and csv.read_text().count("\n") >= n + 1:
            return
        time.sleep(0.02)


class Said:
    """What a process writes on stderr, line by line, read by a thread of its own as it comes."""

    def __init__(self, stream):
        self.lines, self.came = [], threading.Condition()
        self.reader = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self.reader.start()

    def _read(self, stream):
        for line in stream:
            with self.came:
                self.lines.append(line)
                self.came.notify_all()

    def line(self, start: str, guard: float = 30.0) -> bool:
        """Whether a line that starts with `start` came (within the guard: against a hang, no deadline)."""
        with self.came:
            return self.came.wait_for(lambda: any(x.startswith(start) for x in self.lines), guard)

    def text(self, ended: bool = True) -> str:
        """What came; ended: once the process closed its stderr (within a guard)."""
        if ended:
            self.reader.join(30)
        with self.came:
            return "".join(self.lines)


def children(pid):
    """The processes whose parent is pid (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


def running(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_a_one_worker_sweep_and_the_resume_runs_the_point_it_cut(workdir, sig, status):
    args = cosim_sweep(workdir, workdir / "sw", *LONG, "--workers", "1")
    proc = subprocess.Popen(args, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_signals)
    wait_rows(workdir / "sw" / "sweep.csv", 2, proc)
    time.sleep(0.1)  # into the next point's simulation
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == status, err
    before = pd.read_csv(workdir / "sw" / "sweep.csv")
    assert 2 <= len(before) < 6 and set(before["status"]) == {"ok"}  # the cut point is no failed row
    r = subprocess.run(args, cwd=workdir, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    after = pd.read_csv(workdir / "sw" / "sweep.csv")
    assert sorted(after["point"]) == list(range(6)) and set(after["status"]) == {"ok"}


def test_a_signal_stops_a_dask_local_sweep_with_one_line_of_its_own(workdir):
    """A --dask-local sweep stopped by SIGTERM with points in flight printed dask.distributed's
    warnings beside its own line: each worker's "Async instruction ... ended with
    CancelledError" and, a point outlasting the workers' grace time, the nanny's "Worker process
    still alive after 4.0 seconds, killing". Its stderr is its one line now; the finished rows
    stay. Points of several seconds, so that those in flight outlast the grace time."""
    pytest.importorskip("distributed")
    args = cosim_sweep(workdir, workdir / "sw", "--stop-time", "4000", "--grid", "pid1.Kp=10:60:10",
                       "--workers", "2", "--dask-local")
    proc = subprocess.Popen(args, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_signals)
    wait_rows(workdir / "sw" / "sweep.csv", 1, proc, limit=300)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143 and err == "cosim sweep: terminated (SIGTERM)\n", err
    rows = pd.read_csv(workdir / "sw" / "sweep.csv")
    assert 1 <= len(rows) < 6 and set(rows["status"]) == {"ok"}


def test_a_signal_inside_a_dask_lock_stops_the_sweep_in_its_one_line(workdir):
    """A --dask-local sweep whose SIGTERM came while the main thread was inside dask.distributed
    with a threading.Condition's lock just taken (its `with` not entered yet) ended, once in about
    55 runs, with "internal error: TimeoutError: timed out after 60 s" and exit 1: the Stopped
    raised there left the lock held, the event loop's thread waited for it for ever, and the
    Client.close() that followed timed out (twice the connect timeout), its TimeoutError in place
    of the stop. The moment is made, not waited for (tests/sweep_signal_in_lock.py); the sweep
    exits 143 with its one line, its rows kept and its --out free: the resume completes it."""
    pytest.importorskip("distributed")
    args = cosim_sweep(workdir, workdir / "sw", "--stop-time", "2", "--grid", "pid1.Kp=10:100:10",
                       "--workers", "2", "--dask-local")
    proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "sweep_signal_in_lock.py"), *args[3:]],
                            cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_signals)
    try:
        _, err = proc.communicate(timeout=150)
    finally:
        if proc.poll() is None:  # hung: not left behind
            proc.kill()
            proc.wait()
    assert proc.returncode == 143 and err == "cosim sweep: terminated (SIGTERM)\n", (proc.returncode, err)
    rows = pd.read_csv(workdir / "sw" / "sweep.csv")
    assert 1 <= len(rows) < 10 and set(rows["status"]) == {"ok"}
    r = subprocess.run(args, cwd=workdir, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert sorted(pd.read_csv(workdir / "sw" / "sweep.csv")["point"]) == list(range(10))


def test_a_dask_local_sweep_says_nothing_of_a_port_8787_in_use(workdir):
    """The LocalCluster's scheduler listens for HTTP (its health routes) on 8787 with no dashboard
    asked for, and warned "Port 8787 is already in use. Perhaps you already have a cluster
    running?" on stderr where another cluster (another sweep's) had it. 8787 is held here."""
    import socket
    pytest.importorskip("distributed")
    holder = socket.socket()
    try:
        holder.bind(("", 8787))
        holder.listen()
    except OSError:  # someone else's already: the same case
        pass
    try:
        r = subprocess.run(cosim_sweep(workdir, workdir / "sw", "--stop-time", "1", "--grid", "pid1.Kp=20,40",
                                       "--workers", "2", "--dask-local"), cwd=workdir, capture_output=True, text=True)
    finally:
        holder.close()
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert len(pd.read_csv(workdir / "sw" / "sweep.csv")) == 2


def test_a_signal_stops_a_tune_which_resumes_from_its_trace(workdir):
    args = [sys.executable, "-m", "cosim.cli", "tune", str(workdir / "pid.toml"), "--stop-time", "100",
            "--bound", "pid1.Kp=5:60", "--budget", "6", "--workers", "1", "--out", str(workdir / "tu")]
    proc = subprocess.Popen(args, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_signals)
    wait_rows(workdir / "tu" / "sweep.csv", 2, proc)
    time.sleep(0.1)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    before = pd.read_csv(workdir / "tu" / "sweep.csv")
    assert set(before["status"]) == {"ok"} and len(before) < 6
    r = subprocess.run(args, cwd=workdir, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    after = pd.read_csv(workdir / "tu" / "sweep.csv")
    assert len(after) == 6 and not after.duplicated(["pid1.Kp"]).any()
    kept = after.set_index("point").loc[before["point"]]
    assert np.array_equal(kept["wall_s"].values, before["wall_s"].values)  # taken, not run again


def test_a_signal_stops_the_pool_within_a_point(workdir):
    """A signal cancels the points the pool has not handed over: those in flight finish, and
    of the 17 left no more begin after it than the pool had handed over before it, beyond
    cancelling (a point in each worker's hands not begun yet, and its call queue's, CPython's
    holding one more than its workers), not the rest. Counted, not timed: the points log their
    starts (tests/sweep_starts.py), and the workers are stopped (SIGSTOP) from before the
    signal until the sweep has said it stopped (its one line), so that none takes a point
    while the signal is on its way, however slowly the sweep takes it on a busy host; a sweep
    that waited for its points would not say it."""
    log = workdir / "starts.txt"
    args = [sys.executable, str(Path(__file__).parent / "sweep_starts.py"), *cosim_sweep(workdir, workdir / "sw",
            "--stop-time", "200", "--grid", "pid1.Kp=10:100:5", "--workers", "2")[3:]]
    proc = subprocess.Popen(args, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            preexec_fn=default_signals, env={**os.environ, "SWEEP_STARTS": str(log)})
    said, workers = Said(proc.stderr), []
    try:
        wait_rows(workdir / "sw" / "sweep.csv", 2, proc)
        workers = children(proc.pid)  # the pool's (and a forkserver, were there one)
        assert proc.poll() is None and len(workers) >= 2, "the sweep ended too soon"
        for w in workers:
            os.kill(w, signal.SIGSTOP)
        started = log.read_text().split()
        proc.send_signal(signal.SIGINT)
        assert said.line("cosim sweep: interrupted"), \
            f"the sweep did not stop while its workers were stopped (it waited for their points): {said.text(ended=False)}"
        for w in workers:
            os.kill(w, signal.SIGCONT)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:  # failed: neither it nor its workers (stopped) left behind
            for w in workers:
                os.kill(w, signal.SIGKILL)
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, said.text()
    rows = pd.read_csv(workdir / "sw" / "sweep.csv")
    after = log.read_text().split()[len(started):]
    handed = 2 + (2 + 1)  # in the workers' hands, and in the call queue
    assert 2 <= len(rows) < 19 and len(started) < 19 and len(after) <= handed, (len(rows), started, after)


def test_the_pool_workers_die_with_a_killed_sweep(workdir):
    args = cosim_sweep(workdir, workdir / "sw", "--stop-time", "200", "--grid", "pid1.Kp=10:100:5", "--workers", "2")
    proc = subprocess.Popen(args, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_rows(workdir / "sw" / "sweep.csv", 1, proc)
    workers = children(proc.pid)
    assert len(workers) >= 2
    proc.kill()
    proc.wait()
    end = time.monotonic() + 30
    while any(map(running, workers)) and time.monotonic() < end:
        time.sleep(0.05)
    assert not any(map(running, workers))


def test_a_second_sweep_into_a_busy_out_is_refused_and_a_killed_one_frees_it(workdir, capsys):
    """Two sweeps into one --out at once both appended their rows (duplicates): the second is
    refused in one sentence while the first runs; the first killed (SIGKILL, its pool's
    workers too), its resume runs, each point once. The first is stopped (SIGSTOP) at its first
    row, so that it holds its folder however slowly the second starts on a busy host."""
    args = cosim_sweep(workdir, workdir / "sw", *LONG, "--workers", "2")
    proc = subprocess.Popen(args, cwd=workdir, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_rows(workdir / "sw" / "sweep.csv", 1, proc)
    assert proc.poll() is None, "the first sweep ended too soon"
    proc.send_signal(signal.SIGSTOP)  # it writes no row more; its workers wait on it
    code = main(args[3:])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "another sweep is writing into" in err, err
    proc.kill()
    proc.wait()
    before = len(pd.read_csv(workdir / "sw" / "sweep.csv"))
    assert 1 <= before < 6
    assert main(args[3:]) == 0, capsys.readouterr().err
    assert sorted(pd.read_csv(workdir / "sw" / "sweep.csv")["point"]) == list(range(6))


def test_a_sweep_whose_every_point_fails_exits_1(workdir, capsys):
    code = main(["sweep", str(workdir / "pid.toml"), "--stop-time", "1", "--out", str(workdir / "sw"),
                 "--grid", "pid1.u_min=30,40", "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 1 and "every point failed" in err and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------------------- resuming (issue 20)

def short_sweep(workdir, *extra, out="sw"):
    return main(["sweep", str(workdir / "pid.toml"), "--stop-time", "1", "--out", str(workdir / out),
                 "--workers", "1", *extra])


BASE = ["--grid", "pid1.Kp=20,40", "--stop-time", "1"]


@pytest.mark.parametrize("args, part", [
    (["--grid", "pid1.Kp=20,40", "--stop-time", "2"], "stop time differs"),
    (BASE + ["--metric", "iae"], "metrics differ"),
    (["--grid", "pid1.Kp=30", "--stop-time", "1"], "points differ"),
    (BASE + ["--scenario", "table2.toml"], "scenario differs"),
    (BASE + ["--algorithm", "jacobi"], "algorithm differs"),
], ids=["stop-time", "metric", "grid", "scenario", "algorithm"])
def test_a_resume_refuses_another_sweep_in_one_sentence(workdir, capsys, args, part):
    sweep = ["sweep", str(workdir / "pid.toml"), "--out", str(workdir / "sw"), "--workers", "1"]
    assert main(sweep + BASE) == 0
    capsys.readouterr()
    code = main(sweep + [str(workdir / a) if a.endswith(".toml") else a for a in args])
    err = capsys.readouterr().err
    assert code == 2 and "holds another sweep" in err and f"(its {part})" in err and "to start afresh" in err, err
    assert len(err.strip().splitlines()) == 1
    assert len(pd.read_csv(workdir / "sw" / "sweep.csv")) == 2  # nothing lost, nothing merged
    assert main(sweep + BASE) == 0  # the refused one let go of the --out's lock


def test_a_resume_refuses_a_changed_system_file(workdir, capsys):
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,40") == 0
    edit(workdir / "pid.toml", "Kp = 50.0", "Kp = 55.0")
    capsys.readouterr()
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,40") == 2
    assert "its system file differs" in capsys.readouterr().err


def test_a_resume_says_how_many_points_it_took_and_that_they_have_no_kept_run(workdir, capsys):
    """A resumed sweep did not say how many rows it took from sweep.csv, and --keep-runs given
    on the resume silently kept nothing of those: both are said, the runs of the points run
    now are kept."""
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40") == 0
    csv = workdir / "sw" / "sweep.csv"
    csv.write_text("".join(csv.read_text().splitlines(keepends=True)[:3]))  # points 0 and 1: killed there
    capsys.readouterr()
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40", "--keep-runs") == 0
    said = capsys.readouterr()
    assert f"resumed: 2 of 3 points from {csv}" in said.out, said.out
    assert sorted(p.name for p in (workdir / "sw" / "runs").iterdir()) == ["point-00002.csv"]
    assert said.err.strip() == (f"cosim sweep: --keep-runs: {workdir / 'sw' / 'runs'} has no run of the points "
                                f"taken from {csv} (2 of 3; run them again into another --out to keep theirs)")
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40") == 0  # all there, --keep-runs not asked
    said = capsys.readouterr()
    assert "resumed: 3 of 3 points from" in said.out and not said.err


def test_a_missing_sweep_file_is_named_once(workdir, capsys):
    """Its path was said twice, the second time inside Python's OSError."""
    assert short_sweep(workdir, "--file", str(workdir / "none.toml")) == 2
    assert capsys.readouterr().err == f"cosim sweep: {workdir / 'none.toml'}: No such file or directory\n"


def test_a_sweep_runs_from_the_systems_start_time_as_cosim_run_does(workdir, monkeypatch):
    """The points ran from 0 whatever the system's start_time said. A system file has none (0):
    one is given here to the system as loaded, for the sweep and for `cosim run` alike."""
    import dataclasses
    from cosim.files import system
    load = system.load
    monkeypatch.setattr(system, "load", lambda *a, **k: dataclasses.replace(load(*a, **k), start_time=1.0))
    assert short_sweep(workdir, "--grid", "pid1.Kp=30", "--stop-time", "2", "--keep-runs") == 0
    assert main(["run", str(workdir / "pid.toml"), "--stop-time", "2", "--out", str(workdir / "one")]) == 0
    single = (workdir / "one" / "results.csv").read_text()
    assert float(single.splitlines()[1].split(",")[0]) == 1.0
    assert (workdir / "sw" / "runs" / "point-00000.csv").read_text() == single


def test_sampled_points_resume_exactly(workdir, capsys):
    """Floats that a CSV parser may not read back exactly (pandas before 3 by default): the
    resume matches points by their index and the exact text of their values."""
    (workdir / "s.toml").write_text('[sample]\nmethod = "lhs"\nn = 5\nseed = 7\n'
                                    '[sample.bounds]\n"pid1.Kp" = [10.0, 100.0]\n"pid1.Ki" = [0.0, 1.0]\n')
    for _ in range(3):
        assert short_sweep(workdir, "--file", str(workdir / "s.toml")) == 0
        assert "5 points, 5 ok" in capsys.readouterr().out
    t = exact(workdir / "sw" / "sweep.csv")
    assert sorted(t["point"]) == list(range(5))
    planned = sw.sample({"pid1.Kp": (10.0, 100.0), "pid1.Ki": (0.0, 1.0)}, 5, "lhs", 7)
    assert [p["pid1.Kp"] for p in planned] == list(t.sort_values("point")["pid1.Kp"])


def test_a_grid_of_a_number_and_a_boolean_resumes(workdir, capsys):
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,true") == 0  # true is refused by the PID: a failed row
    capsys.readouterr()
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,true") == 0
    assert "2 points, 1 ok, 1 failed" in capsys.readouterr().out


def test_a_torn_last_line_is_run_again(workdir):
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40") == 0
    csv = workdir / "sw" / "sweep.csv"
    whole = exact(csv)
    text = csv.read_bytes()
    last = text.rstrip(b"\n").rfind(b"\n") + 1
    csv.write_bytes(text[:last + (len(text) - last) // 2])  # killed in the middle of the last row
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40") == 0
    again = exact(csv)
    assert sorted(again["point"]) == [0, 1, 2]
    cols = ["pid1.Kp", "rms[1]", "rms[2]"]
    pd.testing.assert_frame_equal(again.sort_values("point")[cols].reset_index(drop=True), whole[cols])


# ---------------------------------------------------------------------------- metrics, robustness (issue 20)

def test_overshoot_and_settling_per_move_by_hand():
    """Two moves, 0 -> 1 at 0 s and 1 -> 0.5 at 2 s (the second's reference ends where the
    first began would make a whole-run 'move' of 0): each judged against its own target."""
    h = 0.01
    t = np.arange(0, 4 + h / 2, h)
    desired = np.where(t < 2, 1.0, 0.5)
    desired[0] = 0.0
    measured = np.where(t < 2, 1 - np.exp(-t / 0.2), 0.5 + 0.5 * np.exp(-(t - 2) / 0.1))
    measured[(t >= 1) & (t < 1.2)] = 1.1        # 10 % past the first target, until 1.2 s
    measured[(t >= 3) & (t < 3.5)] = 0.5 - 0.02  # 4 % of the second move past its target
    m = sw.metrics(t, desired, measured, ["overshoot", "settling"], starts=[0.0, 2.0])
    assert m["overshoot"] == pytest.approx(10.0) and m["overshoot_move"] == 1
    # the first move settles (within 0.02) at 1.2 s; the second leaves 0.01 of 0.5 at 3.0-3.5 s
    assert m["settling"] == pytest.approx(1.5) and m["settling_move"] == 2


def test_overshoot_on_table_2_is_per_move(workdir):
    t = sw.sweep(workdir / "pid.toml", workdir / "table2.toml", grid={"pid1.Kp": [30.0]},
                 metrics=["overshoot", "settling"], workers=1)
    row = t.iloc[0]
    assert row["status"] == "ok", row["message"]
    assert 0 <= row["overshoot[1]"] < 50 and 0 <= row["overshoot[2]"] < 50
    assert 0 < row["settling[1]"] <= 11 and 1 <= row["settling_move[1]"] <= 6  # within one move's window


def test_a_connected_input_is_refused(workdir, capsys):
    assert short_sweep(workdir, "--grid", "pid1.Ref=1,2") == 2
    err = capsys.readouterr().err
    assert "pid1.Ref is connected from controller.Ref[1]" in err and len(err.strip().splitlines()) == 1


def scheduler_address(info: Path) -> str | None:
    """The address in a Dask scheduler file once it is whole, else None."""
    import json
    try:
        return json.loads(info.read_text())["address"]
    except (OSError, ValueError, KeyError):  # not there yet, or half written
        return None


@contextlib.contextmanager
def dask_scheduler(folder: Path):
    """A Dask scheduler started by hand in folder (as `dask scheduler` on a cluster's head), no
    worker yet: its address, and a function that starts a worker in folder; both end after."""
    info = folder / "scheduler.json"
    started = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--port", "0",
                                 "--no-dashboard", "--scheduler-file", str(info)], cwd=folder,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]

    def worker():
        started.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address,
                                         "--nthreads", "1", "--no-dashboard", "--no-nanny"], cwd=folder,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    try:
        end = time.monotonic() + 60  # a guard against a hang, no deadline
        while not (address := scheduler_address(info)):  # the file is opened, then written
            assert started[0].poll() is None and time.monotonic() < end, "the scheduler wrote no address"
            time.sleep(0.05)
        yield address, worker
    finally:
        for p in reversed(started):
            p.terminate()
            p.wait(timeout=30)


def test_kept_runs_come_to_the_clients_out_from_a_relative_path(workdir, monkeypatch):
    """A Dask scheduler and a worker started by hand, the worker in an empty folder: a
    relative --out with --keep-runs is the client's folder, not the worker's."""
    pytest.importorskip("distributed")
    (workdir / "far").mkdir()
    with dask_scheduler(workdir / "far") as (address, start_worker):
        start_worker()
        monkeypatch.chdir(workdir)
        assert main(["sweep", "pid.toml", "--stop-time", "1", "--out", "rel", "--grid", "pid1.Kp=20,40",
                     "--scheduler", address, "--keep-runs"]) == 0
    assert sorted(p.name for p in (workdir / "rel" / "runs").iterdir()) == ["point-00000.csv", "point-00001.csv"]
    assert not (workdir / "far" / "rel").exists()


def test_a_sweep_on_a_scheduler_with_no_worker_yet_says_so_and_waits_for_one(workdir):
    """A cluster's workers come when the batch system starts them (dask-jobqueue), after the
    scheduler and maybe long after the sweep: the sweep says in one line that it waits, and its
    rows are those of a local sweep once a worker has joined. (It gave up after 10 s, an
    "internal error: TimeoutError: No valid workers found".)"""
    pytest.importorskip("distributed")
    (workdir / "far").mkdir()
    grid = ["--stop-time", "1", "--grid", "pid1.Kp=20,40"]
    with dask_scheduler(workdir / "far") as (address, start_worker):
        sweep = subprocess.Popen(cosim_sweep(workdir, workdir / "far-sw", *grid, "--scheduler", address),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            # a guard against a hang, no deadline
            assert select.select([sweep.stderr], [], [], 300)[0], "the sweep said nothing"
            said = sweep.stderr.readline()
            start_worker()
            out, err = sweep.communicate(timeout=300)  # a guard against a hang, no deadline
        finally:
            sweep.kill()
    assert said.strip() == f"cosim sweep: waiting for a worker to join the Dask scheduler {address}", said + err
    assert sweep.returncode == 0 and not err, err
    assert short_sweep(workdir, *grid, out="here") == 0
    pd.testing.assert_frame_equal(table(workdir / "far-sw"), table(workdir / "here"), check_exact=True)


def test_a_worker_holds_one_sweep_at_a_time(workdir):
    """A long-lived worker (Dask) keeps the instances and unpacked files of the sweep it
    runs, not of every sweep it ran."""
    import tempfile
    first = sw.Job(str(workdir / "pid.toml"), None, None, 1.0, "port-order", ["rms"]).shipped()
    second = sw.Job(str(workdir / "pid.toml"), str(workdir / "table2.toml"), None, 1.0, "port-order", ["rms"]).shipped()
    assert sw._run_point(first, {"pid1.Kp": 20}, 0)["status"] == "ok"
    held = sw._runners[next(iter(sw._runners))][1]
    unpacked = [Path(c.fmu.unzipdir) for c in held.components.values()]
    assert first.folder().exists() and all(d.exists() for d in unpacked)
    try:
        assert sw._run_point(second, {"pid1.Kp": 20}, 0)["status"] == "ok"
        assert len(sw._runners) == 1
        assert not first.folder().exists() and not any(d.exists() for d in unpacked)
    finally:
        for thread in list(sw._runners):
            sw._retire(thread)
    assert not any(Path(tempfile.gettempdir()).glob(f"cosim-sweep-{second.digest}"))


# ---------------------------------------------------------------------------- tune (issue 20)

def test_tune_runs_no_point_twice_and_says_when_the_best_is_on_a_bound(workdir, capsys):
    """The optimum of pid1.Kp lies above 20 (the grid of test_tune_searches_within_the_budget):
    Nelder-Mead clipped to 5:20 keeps asking for the corner, which runs once; the note says
    so; the snippet and best.txt re-run to the same metric, bit for bit."""
    import tomllib
    args = ["tune", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"), "--stop-time", "8",
            "--bound", "pid1.Kp=5:20", "--budget", "12", "--workers", "1", "--out", str(workdir / "tu")]
    assert main(args) == 0
    out = capsys.readouterr().out
    trace = exact(workdir / "tu" / "sweep.csv")
    assert not trace.duplicated(["pid1.Kp"]).any()
    assert "the best pid1.Kp = 20 lies on its bound" in out
    best = tomllib.loads(out.split("system file:\n", 1)[1])["components"]["pid1"]["parameters"]["Kp"]
    start_values = (workdir / "tu" / "best.txt").read_text().split()
    assert start_values == ["--start-values", f"pid1.Kp={best!r}"]
    assert main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"), "--stop-time", "8",
                 "--out", str(workdir / "again"), *start_values]) == 0
    from cosim.core.results import Results
    res = Results.read_csv(workdir / "again" / "results.csv")
    e = res["generator.reference[1]"] - res["joint1.Position"]
    row = trace.loc[trace[["rms[1]", "rms[2]"]].mean(axis=1).idxmin()]
    assert float(np.sqrt(np.mean(e ** 2))) == row["rms[1]"]


def test_differential_evolution_resumed_with_a_larger_budget_goes_on_with_its_search(workdir, capsys):
    """The population followed --budget: a larger one was another search, which took none of
    the trace's rows and appended its own. Now the resume keeps the trace's population, takes
    its rows and goes on: the whole trace is the points scipy's differential evolution asks for
    in one search of that population (replayed here on the trace's values), each once."""
    from scipy import optimize
    tune = ["tune", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"), "--stop-time", "8",
            "--out", str(workdir / "tu"), "--workers", "1", "--bound", "pid1.Kp=5:100", "--method",
            "differential-evolution"]
    assert main(tune + ["--budget", "12"]) == 0  # a population of 3 (12 // 4)
    first = exact(workdir / "tu" / "sweep.csv")
    capsys.readouterr()
    assert main(tune + ["--budget", "24"]) == 0  # alone, a population of 6
    said = capsys.readouterr().out
    after = exact(workdir / "tu" / "sweep.csv")
    assert f"resumed: {len(first)} runs taken from " in said, said
    assert 12 < len(after) <= 24 and not after.duplicated(["pid1.Kp"]).any()
    pd.testing.assert_frame_equal(after.iloc[:len(first)], first)  # wall_s too: taken, not run again
    score = dict(zip(after["pid1.Kp"], after[["rms[1]", "rms[2]"]].mean(axis=1)))
    asked = []

    class Past(Exception):
        """A generation beyond the trace."""

    def generation(func, xs):
        xs = [float(x[0]) for x in xs]
        if not all(x in score for x in xs):
            raise Past
        asked.extend(x for x in xs if x not in asked)
        return [score[x] for x in xs]
    with pytest.raises((Past, RuntimeError)):  # scipy may wrap it
        optimize.differential_evolution(lambda x: 0.0, [(5, 100)], popsize=3, seed=0, maxiter=100, polish=False,
                                        updating="deferred", workers=generation, tol=0)
    assert asked == list(after["pid1.Kp"])


def test_a_tune_resumed_with_a_smaller_budget_than_its_trace_holds_is_refused(workdir, capsys):
    """Resumed with a --budget below the runs its sweep.csv holds, tune reported only the first
    --budget of them (its table and "N runs" shorter than the file): refused in one sentence
    (exit 2), as a sweep whose points changed is, the trace untouched and the --out free; a
    budget of at least the trace's runs takes them all."""
    import cosim
    tune = ["tune", str(workdir / "pid.toml"), "--stop-time", "1", "--out", str(workdir / "tu"), "--workers", "1",
            "--bound", "pid1.Kp=5:60"]
    assert main(tune + ["--budget", "8"]) == 0
    capsys.readouterr()
    held = (workdir / "tu" / "sweep.csv").read_bytes()
    runs = len(pd.read_csv(workdir / "tu" / "sweep.csv"))
    assert runs > 4
    code = main(tune + ["--budget", "4"])
    said = capsys.readouterr()
    assert code == 2 and not said.out, said
    assert len(said.err.strip().splitlines()) == 1 and f"holds {runs} runs" in said.err, said.err
    assert (workdir / "tu" / "sweep.csv").read_bytes() == held
    with pytest.raises(sw.SweepError, match=f"holds {runs} runs"):  # from Python too
        cosim.tune(workdir / "pid.toml", bounds=["pid1.Kp=5:60"], budget=4, out=workdir / "tu", workers=1,
                   stop_time=1.0)
    assert main(tune + ["--budget", str(runs)]) == 0  # the --out is free; every run of the trace taken
    out = capsys.readouterr().out
    assert f"resumed: {runs} runs taken from" in out and f"{runs} runs (nelder-mead)" in out, out
    assert (workdir / "tu" / "sweep.csv").read_bytes() == held


def test_tune_refuses_a_bound_given_twice(workdir, capsys):
    code = main(["tune", str(workdir / "pid.toml"), "--stop-time", "1", "--bound", "pid1.Kp=5:20",
                 "--bound", "pid1.Kp=5:300", "--out", str(workdir / "tu")])
    err = capsys.readouterr().err
    assert code == 2 and "pid1.Kp is given twice" in err and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------------------- from Python, from files (issue 20)

def test_the_python_api_takes_a_dict_of_lists_and_a_custom_metric(workdir):
    import cosim
    from cosim.core.results import Results

    def final_error(t, desired, measured):
        return abs(desired[-1] - measured[-1])
    table = cosim.sweep(workdir / "pid.toml", grid={"pid*.Kp": [20, 40]}, metrics=["rms", final_error],
                        stop_time=1.0, out=workdir / "api", keep_runs=True)
    assert list(table["pid*.Kp"]) == [20, 40] and set(table["status"]) == {"ok"}
    res = Results.read_csv(workdir / "api" / "runs" / "point-00001.csv")
    assert table.loc[1, "final_error[2]"] == abs(res["generator.reference[2]"][-1] - res["joint2.Position"][-1])


@pytest.mark.parametrize("way", ["default", "closure"])
def test_a_custom_metric_whose_defaults_or_closure_changed_is_another_metric(workdir, way):
    """The same code with another default argument, or made by a factory from another value, is
    another metric: its table is not resumed with the old values."""
    import cosim
    from cosim.studies.sweep import SweepError

    def metric(scale):
        if way == "default":
            def final_error(t, desired, measured, scale=scale):
                return scale * abs(desired[-1] - measured[-1])
        else:
            def final_error(t, desired, measured):
                return scale * abs(desired[-1] - measured[-1])
        return final_error
    run = dict(grid={"pid1.Kp": [20]}, stop_time=0.5, out=workdir / "api")
    first = cosim.sweep(workdir / "pid.toml", metrics=[metric(1.0)], **run)
    with pytest.raises(SweepError, match="metrics"):
        cosim.sweep(workdir / "pid.toml", metrics=[metric(1000.0)], **run)
    assert cosim.sweep(workdir / "pid.toml", metrics=[metric(1.0)], **run).equals(first)  # the same: resumed


def test_points_from_a_csv_file_and_an_ssp_parameter_set(workdir, capsys):
    """The points of a file are what `cosim run --start-values` gives for them."""
    (workdir / "points.csv").write_text("pid1.Kp,pid2.Ki\n25,0.5\n35.5,1\n")
    (workdir / "one.ssv").write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'version="1.0" name="one"><ssv:Parameters>'
        '<ssv:Parameter name="pid1.Kp"><ssv:Real value="45"/></ssv:Parameter>'
        '<ssv:Parameter name="pid2.Ki"><ssv:Real value="0.25"/></ssv:Parameter>'
        '</ssv:Parameters></ssv:ParameterSet>\n')
    assert short_sweep(workdir, "--points", str(workdir / "points.csv"), "--points", str(workdir / "one.ssv")) == 0
    t = exact(workdir / "sw" / "sweep.csv").sort_values("point")
    assert list(t["pid1.Kp"]) == [25, 35.5, 45] and list(t["pid2.Ki"]) == [0.5, 1, 0.25]
    from cosim.core.results import Results
    assert main(["run", str(workdir / "pid.toml"), "--stop-time", "1", "--out", str(workdir / "one"),
                 "--start-values", "pid1.Kp=45.0", "pid2.Ki=0.25"]) == 0
    res = Results.read_csv(workdir / "one" / "results.csv")
    e = res["generator.reference[2]"] - res["joint2.Position"]
    assert t.iloc[2]["rms[2]"] == float(np.sqrt(np.mean(e ** 2)))


def test_points_files_in_any_column_order_and_bad_values_named_by_file_and_line(workdir, capsys):
    """The same columns in another order were refused ("... name different parameters: pid1.Kp,
    pid1.Ki and pid1.Ki, pid1.Kp"); a bad value said neither its file nor its line."""
    (workdir / "a.csv").write_text("pid1.Kp,pid1.Ki\n20,0.1\n")
    (workdir / "b.csv").write_text("pid1.Ki,pid1.Kp\n0.3,60\n")
    assert short_sweep(workdir, "--points", str(workdir / "a.csv"), "--points", str(workdir / "b.csv")) == 0
    t = exact(workdir / "sw" / "sweep.csv").sort_values("point")
    assert list(t["pid1.Kp"]) == [20, 60] and list(t["pid1.Ki"]) == [0.1, 0.3]
    capsys.readouterr()
    for text, message in [("pid1.Kp\n10\nabc\n", "3: pid1.Kp = 'abc' is not a number"),
                          ("pid1.Kp,pid1.Ki\n10,0.1\n\n20\n", "4: 1 values for 2 parameters")]:
        (workdir / "bad.csv").write_text(text)
        assert short_sweep(workdir, "--points", str(workdir / "bad.csv"), out="bad") == 2
        assert capsys.readouterr().err == f"cosim sweep: {workdir / 'bad.csv'}:{message}\n"
    (workdir / "c.csv").write_text("pid1.Kp,pid2.Ki\n30,0.2\n")
    assert short_sweep(workdir, "--points", str(workdir / "a.csv"), "--points", str(workdir / "c.csv"),
                       out="other") == 2
    assert capsys.readouterr().err == (f"cosim sweep: {workdir / 'c.csv'} names pid1.Kp, pid2.Ki, the points "
                                       "before it pid1.Ki, pid1.Kp: give every point the same parameters\n")


def test_analyze_the_tilt_joint_at_its_gravity_equilibrium(workdir):
    """Janus's tilt joint carries a static gravity torque at q0; the PID's integrator comes to
    hold it. With Coulomb friction off the rest is linear: the prediction (the step, and the
    gravity torque as a constant disturbance from t = 0) follows the co-simulation."""
    import zipfile

    import pinocchio as pin
    from cosim.robot import analyze
    from cosim.files import system
    from conftest import JANUS_URDF
    with zipfile.ZipFile(workdir / "fmus" / "Plant_fmi2.fmu", "a") as z:  # as `cosim build --robot` packs it
        z.write(JANUS_URDF, f"resources/{JANUS_URDF.name}")
    spec = system.load(workdir / "pid.toml")
    spec.components["plant"].parameters.update({"Fc[1]": 0.0, "Fc[2]": 0.0})
    a = analyze.analyze(spec, 2, step=0.1, duration=3.0)
    model = pin.buildModelFromUrdf(str(JANUS_URDF))
    q0 = np.array(a["operating_point"])
    g = pin.rnea(model, model.createData(), q0, np.zeros(2), np.zeros(2))[1]
    assert np.max(np.abs(a["predicted"] - a["simulated"])) <= 2e-4  # 4.4e-3 without the torque
    assert abs(g) > 0.1 and a["model"].tau_g == pytest.approx(g)  # N m


def janus_urdf_in_its_plant(workdir):
    """The URDF in the Plant FMU's resources, as `cosim build --robot` packs it (cosim analyze
    reads it there)."""
    import zipfile
    from conftest import JANUS_URDF
    with zipfile.ZipFile(workdir / "fmus" / "Plant_fmi2.fmu", "a") as z:
        z.write(JANUS_URDF, f"resources/{JANUS_URDF.name}")


@pytest.mark.parametrize("args, message", [
    (["--at", "6,0"], "--at 6,0: joint 1 at 6.0 lies outside its limits [-5.0, 5.0] (in its end stop)"),
    (["--at", "0,-5.5"], "--at 0,-5.5: joint 2 at -5.5 lies outside its limits [-5.0, 5.0] (in its end stop)"),
    (["--damping", "0.5"], "--damping needs --wn: it is the damping ratio of the gains --wn suggests"),
    (["--duration", "0.005"], "--duration 0.005 s is shorter than the system's period (0.01 s)"),
], ids=["at-joint-1", "at-joint-2", "damping-alone", "duration-short"])
def test_analyze_refuses_what_it_ignored_or_raised_on_in_one_sentence(workdir, capsys, args, message):
    """--at outside the limits was analysed, --damping without --wn ignored, a duration shorter
    than a period a ValueError (after a RuntimeWarning)."""
    janus_urdf_in_its_plant(workdir)
    code = main(["analyze", str(workdir / "pid.toml"), "--joint", "1", "--out", str(workdir / "an"), *args])
    assert (code, capsys.readouterr().err) == (2, f"cosim analyze: {message}\n")


def test_analyze_flags_an_unstable_suggestion(workdir, capsys):
    """--wn 200 on Janus's pan joint: the gains found leave closed-loop poles outside the unit
    circle (python-control's, of the plant and eq. (6)'s PID built here); they were printed as
    any others. A reachable wn is not flagged."""
    import control
    janus_urdf_in_its_plant(workdir)
    for wn, unstable in (("200", True), ("20", False)):
        assert main(["analyze", str(workdir / "pid.toml"), "--joint", "1", "--wn", wn, "--out",
                     str(workdir / f"an{wn}")]) == 0
        said = capsys.readouterr().out.splitlines()
        line = next(x for x in said if x.startswith("for the wanted wn and damping"))
        kp, ki, kd = (float(line.split(f"{k} = ")[1].split(",")[0].split(" ")[0]) for k in ("Kp", "Ki", "Kd"))
        from cosim.files import system
        from cosim.robot import analyze
        m = analyze.analyze(system.load(workdir / "pid.toml"), 1, duration=0.1)["model"]
        plant = control.c2d(control.ss([[0, 1, 0], [-m.Kg / m.J, -m.Fv / m.J, m.G * m.Kt / m.J],
                                        [0, -m.Kb * m.G / m.L, -m.R / m.L]], [[0], [0], [1 / m.L]],
                                       [[1, 0, 0]], [[0]]), 0.01, "zoh")
        pid = control.tf([kp + ki + kd, -kp - 2 * kd, kd], [1, -1, 0], 0.01)
        poles = control.poles(control.feedback(pid * plant, 1))
        assert (np.abs(poles).max() >= 1) == unstable
        assert ("UNSTABLE" in line) == unstable, line


def crossings(values):
    """The grid points after which the sign of values changes."""
    return np.flatnonzero((values[:-1] > 0) != (values[1:] > 0))


@pytest.mark.parametrize("joint, gains", [
    (1, None),  # the system file's: numpy 2.5 moved python-control's crossover to 21.3 rad/s
    (2, {"Kp": 30.0, "Ki": 0.0}),  # P and no I: python-control found a crossover at 6e-5 rad/s, where |L| is 201
    (1, {"Kp": 5.0, "Ki": 0.6, "Kd": 5.0}),  # python-control's |L| at its crossover: 1 + 1.1e-7
], ids=["pan", "tilt-P", "pan-PID"])
def test_analyze_gives_the_margins_where_the_loop_crosses(workdir, joint, gains):
    """The phase margin is taken where |L(e^jwT)| = 1 and the gain margin where L crosses the
    negative real axis, the least of each (control theory's definitions, as python-control's
    margin states them), with L = C(z) P(z) evaluated here, eq. (6)'s C(z) from its
    polynomials and the sampled joint P(z) from its state space, on a grid of a million
    frequencies to the Nyquist frequency. The margins python-control took from the roots of
    polynomials were at times at no crossing at all."""
    import control
    from cosim.files import system
    from cosim.robot import analyze
    janus_urdf_in_its_plant(workdir)
    spec = system.load(workdir / "pid.toml")
    spec.components[f"pid{joint}"].parameters.update(gains or {})
    a = analyze.analyze(spec, joint, duration=0.1)
    g, T = a["gains"], spec.period
    P = control.c2d(a["model"].plant(), T, "zoh")
    A, B, C = (np.asarray(m) for m in (P.A, P.B, P.C))

    def loop(w):
        z = np.exp(1j * np.atleast_1d(w) * T)
        x = np.linalg.solve(z[:, None, None] * np.eye(len(A)) - A, np.broadcast_to(B, (len(z), *B.shape)))
        pid = np.polyval([g["Kp"] + g["Ki"] + g["Kd"], -g["Kp"] - 2 * g["Kd"], g["Kd"]], z) / (z * z - z)
        return pid * (C @ x)[:, 0, 0]
    w = np.geomspace(1e-6, 1, 1_000_000) * np.pi / T
    L = loop(w)
    pm = np.remainder(np.angle(L[crossings(np.abs(L) - 1)], deg=True), 360) - 180
    at = loop(a["crossover"])[0]
    assert abs(at) == pytest.approx(1, abs=1e-9)
    assert a["phase_margin"] == pytest.approx(np.remainder(np.angle(at, deg=True), 360) - 180, abs=1e-9)
    assert len(pm) and abs(a["phase_margin"]) == pytest.approx(np.min(np.abs(pm)), abs=1e-3)
    negative = crossings(L.imag)
    gm = 1 / np.abs(L[negative[L[negative].real < 0]])
    at = loop(a["phase_crossover"])[0]
    assert at.real < 0 and abs(at.imag) <= 1e-9 * abs(at) and a["gain_margin"] == pytest.approx(1 / abs(at))
    assert len(gm) and a["gain_margin"] == pytest.approx(gm[np.argmin(np.abs(np.log(gm)))], rel=1e-3)


def test_analyze_gives_the_bandwidth_where_the_closed_loop_is_3_db_down(workdir):
    """The bandwidth is the first frequency at which |T(e^jwT)| of the closed loop falls to its
    DC gain |T(1)| over the square root of 2, with T from python-control's feedback of the loop
    evaluated here on a grid of a million frequencies (it was the first point below of a grid
    of 2000: 0.5 % steps)."""
    import control
    from cosim.files import system
    from cosim.robot import analyze
    janus_urdf_in_its_plant(workdir)
    a = analyze.analyze(system.load(workdir / "pid.toml"), 1, duration=0.1)
    g, T = a["gains"], 0.01
    closed = control.feedback(control.series(analyze.pid_tf(g["Kp"], g["Ki"], g["Kd"], T),
                                             control.c2d(a["model"].plant(), T, "zoh")), 1)
    dc = abs(complex(np.squeeze(closed(1.0))))
    assert abs(complex(np.squeeze(closed(np.exp(1j * a["bandwidth"] * T))))) == pytest.approx(dc / np.sqrt(2), rel=1e-9)
    w = np.linspace(0, a["bandwidth"], 100_000)[1:-1]
    assert np.all(np.abs(np.squeeze(closed(np.exp(1j * w * T)))) > dc / np.sqrt(2))


def test_analyze_a_p_or_pd_controller_has_no_pole_at_one(workdir, capsys):
    """With Ki = 0, eq. (6)'s (Kp + Kd) z^2 - (Kp + 2 Kd) z + Kd over z^2 - z is, by hand,
    ((Kp + Kd) z - Kd) / z: the integrator's pole at 1 cancels against a zero at 1, and a
    P-only loop is Kp P(z) closed. Its poles are python-control's of that loop; the
    uncancelled pole at 1 marked the stable loop -- UNSTABLE."""
    import control
    from cosim.files import system
    from cosim.robot import analyze
    janus_urdf_in_its_plant(workdir)
    edit(workdir / "pid.toml", "Kp = 50.0, Ki = 1.0, Kd = 0.0", "Kp = 30.0, Ki = 0.0, Kd = 0.0")
    a = analyze.analyze(system.load(workdir / "pid.toml"), 2, duration=0.1)
    reference = control.poles(control.feedback(30.0 * control.c2d(a["model"].plant(), 0.01, "zoh"), 1))
    ours = [p for p in a["poles"] if abs(p) > 1e-9]  # eq. (6)'s pole at 0 stays (a sample's delay)
    assert len(ours) == len(reference) and all(np.min(np.abs(reference - p)) < 1e-9 for p in ours)
    assert a["stable"] and np.max(np.abs(reference)) < 1
    assert main(["analyze", str(workdir / "pid.toml"), "--joint", "2", "--out", str(workdir / "an")]) == 0
    assert "UNSTABLE" not in capsys.readouterr().out


def test_every_metric_has_its_heat_map_and_sobol_wants_a_power_of_two(workdir, capsys):
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,40", "--grid", "pid2.Kp=30,50", "--metric", "rms",
                       "--metric", "iae") == 0
    assert (workdir / "sw" / "heatmap.png").exists() and (workdir / "sw" / "heatmap-iae.png").exists()
    with pytest.raises(sw.SweepError, match="power of two points: n = 10 is not .take 16 or 8"):
        sw.sample({"a": (0, 1)}, 10, "sobol", 0)


def test_retry_failed_runs_the_failed_points_again(workdir, capsys):
    """A point that failed for a passing reason (here its row marked so by hand) runs again
    with --retry-failed; each point stays once in sweep.csv."""
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40") == 0
    csv = workdir / "sw" / "sweep.csv"
    lines = csv.read_text().splitlines(keepends=True)
    lines[2] = lines[2].replace(",ok,,", ",failed,a worker was lost,")
    csv.write_text("".join(lines))
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40") == 0
    assert "3 points, 2 ok, 1 failed" in capsys.readouterr().out
    assert short_sweep(workdir, "--grid", "pid1.Kp=20,30,40", "--retry-failed") == 0
    assert "3 points, 3 ok" in capsys.readouterr().out
    t = exact(csv)
    assert sorted(t["point"]) == [0, 1, 2] and set(t["status"]) == {"ok"}


def test_tune_a_weighted_objective(workdir, capsys):
    """Weights 0,1: the objective is joint 2's metric alone; a weight per joint, or refused."""
    best, score, trace = sw.tune(workdir / "pid.toml", workdir / "table2.toml", ["pid2.Kp=10:80"], "iae",
                                 budget=8, workers=1, stop_time=8.0, weights=[0, 1])
    assert score == trace["iae[2]"].min()
    assert best["pid2.Kp"] == trace.loc[trace["iae[2]"].idxmin(), "pid2.Kp"]
    code = main(["tune", str(workdir / "pid.toml"), "--stop-time", "1", "--bound", "pid1.Kp=5:20",
                 "--weights", "1", "--out", str(workdir / "tu")])
    err = capsys.readouterr().err
    assert code == 2 and "2 weights, one per joint" in err and len(err.strip().splitlines()) == 1


def test_the_python_api_runs_from_the_repository_root(workdir):
    """The README's snippet in a notebook opened at the repository's root: `import cosim`
    takes the source folder there, which must find the FMUs' sources (fmus/, components/)
    as the installed package does."""
    root = Path(__file__).resolve().parent.parent
    code = ("import cosim, cosim.fmi.build\n"
            f"assert cosim.__file__.startswith({str(root)!r}), cosim.__file__\n"
            f"t = cosim.sweep({str(workdir / 'pid.toml')!r}, grid={{'pid1.Kp': [20, 40]}}, stop_time=0.2)\n"
            "assert list(t['status']) == ['ok', 'ok'], t\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


def test_a_progress_bar_from_python_and_the_command_line(workdir, capsys):
    """progress=True draws tqdm's bar (a notebook's where there is one), as `cosim sweep` does
    on a terminal; a callable gets (done, total, row) after each row."""
    import cosim
    seen = []
    cosim.sweep(workdir / "pid.toml", grid={"pid1.Kp": [20, 40]}, stop_time=0.2,
                progress=lambda done, total, row: seen.append((done, total, row["status"])))
    assert seen == [(1, 2, "ok"), (2, 2, "ok")]
    capsys.readouterr()
    cosim.sweep(workdir / "pid.toml", grid={"pid1.Kp": [20, 40, 80]}, stop_time=0.2, progress=True)
    err = capsys.readouterr().err
    assert "3/3" in err and "point" in err, err


@pytest.fixture
def no_fault_dump():
    """pytest's faulthandler off while the test's worker crashes on purpose (the forked worker
    would print its stack to make test's output as if the suite had crashed)."""
    import faulthandler
    was = faulthandler.is_enabled()
    faulthandler.disable()
    yield
    if was:
        faulthandler.enable(file=sys.__stderr__)


def test_a_point_that_kills_its_worker_is_a_failed_row(tmp_path, no_fault_dump):
    """An FMU that crashes the process (a segfault at k = 3) takes its pool worker with it:
    that point is a failed row saying so, every other point still has its row."""
    import testfmus
    fmu = testfmus.build(tmp_path, "probe", ["-DSEGV_WHEN_K_IS_3"])
    system = tmp_path / "probe.toml"
    system.write_text(f'name = "probe"\nperiod = 0.01\nstop_time = 0.1\n'
                      f'[components.probe]\nfmu = "{fmu}"\n[record]\nsignals = ["probe.y"]\n')
    table = sw.sweep(system, grid={"probe.k": [1.0, 2.0, 3.0, 4.0, 5.0]}, workers=2, metrics=())
    assert list(table["point"]) == [0, 1, 2, 3, 4]
    assert list(table["status"]) == ["ok", "ok", "failed", "ok", "ok"], table
    assert "the worker process running it died" in table["message"][2]
