"""Nothing lost, nothing crashes: runs stopped by SIGINT, SIGTERM and SIGKILL keep what they
computed, in the compiled cycle and the Python loop, and so do signals at the edges of a run and
a full disk; bad input of every kind (robots that cannot be physical included) is a one-line
message and exit 2; hostile packages are refused."""
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.fmi import build
from cosim.core import master
from cosim.files import system
from cosim.cli import main
from cosim.core.fmu import FMU
from cosim.core.results import Results
from conftest import default_signals, edit

TESTS = Path(__file__).resolve().parent
H = 0.01


# ------------------------------------------------------------------------------ signals

def start(workdir, *extra, stop="3600", **env):
    env = dict(os.environ, PYTHONPATH=str(TESTS), **env)
    return subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", str(workdir / "pid.toml"),
                             "--out", str(workdir / "out"), "--stop-time", stop, *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            cwd=workdir, preexec_fn=default_signals)  # cwd: the installed package


def wait_for_rows(path: Path, rows: int, proc, timeout=60.0):
    """Until results.csv holds this many rows (it is flushed every second of wall time)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if path.exists() and path.read_text().count("\n") > rows:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{path} has no {rows} rows after {timeout} s")


def python_loop(workdir):
    """A Python component in the system: the run goes through the Python loop."""
    with open(workdir / "pid.toml", "a") as f:
        f.write('\n[components.probe]\npython = "pycomponents:Gain"\n')


def unpack_dirs(pid):
    return list(Path(tempfile.gettempdir()).glob(f"cosim-fmu-{pid}-*"))


@pytest.mark.parametrize("loop", ["compiled", "python"])
@pytest.mark.parametrize("sig, status, word", [(signal.SIGINT, 130, "interrupted"),
                                                (signal.SIGTERM, 143, "terminated (SIGTERM)")])
def test_a_signal_stops_the_run_and_keeps_every_sample(workdir, loop, sig, status, word):
    if loop == "python":
        python_loop(workdir)
    proc = start(workdir)  # stderr is a pipe, not a terminal: no progress reports to wait on
    wait_for_rows(workdir / "out" / "results.csv", 10, proc)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == status, err
    m = re.fullmatch(rf"cosim run: {re.escape(word)} at t = ([\d.]+) s \(the (\d+) samples before "
                     r"it are in .*results.csv\)\n", err)
    assert m, err
    t, samples = float(m.group(1)), int(m.group(2))
    assert 0 < t < 3600 and samples == round(t / H)
    res = Results.read_csv(workdir / "out" / "results.csv")
    assert len(res) == samples
    assert np.allclose(res.time, np.arange(samples) * H, atol=1e-9)
    info = json.loads((workdir / "out" / "run.json").read_text())
    assert info["samples"] == samples and info["status"].startswith(f"stopped: {word}")
    assert not unpack_dirs(proc.pid)


def test_a_paced_run_stopped_by_a_signal_keeps_its_summary_and_its_pacing(workdir):
    """--realtime, Ctrl-C after some rows: besides the rows (above), what was measured of the
    samples that ran is kept: summary.txt says the run stopped, then the tracking over the rows
    kept and the pacing's line (lateness, overruns), which stdout shows too."""
    proc = start(workdir, "--realtime", "--scenario", str(workdir / "table2.toml"))
    wait_for_rows(workdir / "out" / "results.csv", 10, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and len(err.splitlines()) == 1, err
    samples = int(re.search(r"the (\d+) samples before it", err).group(1))
    summary = (workdir / "out" / "summary.txt").read_text()
    assert summary.startswith(f"stopped: interrupted at t = {samples * H:g} s\n"), summary
    pacing = f"real time at 10 ms (compiled cycle): {samples} samples in "
    assert "RMS error" in summary and pacing in summary, summary
    assert pacing in out, out


def test_a_second_signal_ends_a_run_that_a_hung_component_holds(workdir):
    """A component's step that never returns (an FMU's doStep) holds the loop, so the first
    SIGTERM can only be noted: the second ends the process at once, with a line that says so
    (it hung for good before), and what results.csv holds is whole rows."""
    marker = workdir / "hanging"
    with open(workdir / "pid.toml", "a") as f:
        f.write(f'\n[components.hang]\npython = "pycomponents:Hang"\nparameters = {{ at = 2.0, marker = "{marker}" }}\n')
    proc = start(workdir)
    end = time.monotonic() + 60
    while not marker.exists():
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()
        time.sleep(0.05)
    while proc.poll() is None:  # the first is noted (whenever the handler runs), a later one ends it
        assert time.monotonic() < end + 60, "a second SIGTERM did not end the run"
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.25)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGTERM and "cosim: a second SIGTERM: stopping at once" in err, err  # killed by it: 143 in a shell
    Results.read_csv(workdir / "out" / "results.csv")  # whole rows only (those flushed before)


def test_sigterm_leaves_a_parquet_run_readable_with_every_sample(workdir):
    """results.parquet has its footer written at the end: after SIGTERM pyarrow reads every
    sample the message counts, on the sampling grid."""
    import pyarrow.parquet as pq
    marker = workdir / "at-2s"
    with open(workdir / "pid.toml", "a") as f:  # says when the run has reached t = 2 s
        f.write(f'\n[components.mark]\npython = "pycomponents:Hang"\n'
                f'parameters = {{ at = 2.0, marker = "{marker}", hang = false }}\n')
    proc = start(workdir, "--format", "parquet")
    path = workdir / "out" / "results.parquet"
    end = time.monotonic() + 60
    while not marker.exists():
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    samples = int(re.search(r"the (\d+) samples before it are in .*results.parquet\)$", err).group(1))
    table = pq.read_table(path)
    assert table.num_rows == samples >= 200
    assert np.allclose(table.column("time").to_numpy(), np.arange(samples) * H, atol=1e-9)
    assert json.loads((workdir / "out" / "run.json").read_text())["samples"] == samples


def test_sigkill_loses_at_most_the_last_second(workdir, monkeypatch):
    """Each row's computation is stamped on the monotonic clock by a component in the loop
    (tests/pycomponents.py: Stamps); after SIGKILL every row computed more than a second
    before the last row the run handed on is in results.csv, whole. Judged on the run's own
    stamps, not on the test's clock: a run the host held up before the kill computed nothing
    meanwhile, and loses no more."""
    stamps = workdir / "stamps.bin"
    np.zeros(360_001).tofile(stamps)
    with open(workdir / "pid.toml", "a") as f:
        f.write(f'\n[components.stamps]\npython = "pycomponents:Stamps"\nparameters = {{ path = "{stamps}" }}\n')
    private = workdir / "tmp"  # unpacked FMUs where no other cosim process sweeps them
    private.mkdir()
    proc = start(workdir, TMPDIR=str(private))
    csv = workdir / "out" / "results.csv"
    wait_for_rows(csv, 10, proc)
    s = np.memmap(stamps, dtype=np.float64, mode="r")
    end = time.monotonic() + 60  # a guard against a hang, no deadline
    while not s[s > 0].max() - s[0] >= 2.5:  # 2.5 s of the run's own computing
        assert proc.poll() is None and time.monotonic() < end, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    proc.communicate()
    res = Results.read_csv(csv)  # whole rows only: each flush is one write
    s = np.fromfile(stamps)
    # row k went to the sink after its step (stamp k), before step k + 1; a later row handed on
    # (its successor stamped) a second after that finds the rows due, row k with them
    last = np.flatnonzero(s > 0)[-1] - 1
    old = np.flatnonzero((s[1:last + 1] > 0) & (s[1:last + 1] <= s[last] - 1.0))
    assert len(old) and len(res) >= old[-1] + 1, (len(res), old[-1:], last)
    assert np.allclose(res.time, np.arange(len(res)) * H, atol=1e-9)
    assert json.loads((workdir / "out" / "run.json").read_text())["status"] == "running"
    # the killed process's unpacked FMUs are removed by the next one that unpacks any
    monkeypatch.setattr(tempfile, "tempdir", str(private))
    assert unpack_dirs(proc.pid)
    FMU(next((workdir / "fmus").glob("PID_fmi2.fmu")))
    assert not unpack_dirs(proc.pid)


@pytest.fixture
def signals_delivered():
    """SIGINT raises KeyboardInterrupt in this process, as in an interactive one (a background
    job of a shell has it ignored)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def signal_in(monkeypatch, method: str, sig):
    """The signal arrives when cosim.core.results.ResultsFile.<method> is called: __init__ is between
    writing run.json and the first sample, close after the last sample, before its rows are out."""
    from cosim.core import results
    real = getattr(results.ResultsFile, method)

    def with_signal(self, *args):
        os.kill(os.getpid(), sig)
        return real(self, *args)
    monkeypatch.setattr(results.ResultsFile, method, with_signal)


@pytest.mark.parametrize("sig, word", [(signal.SIGINT, "interrupted"), (signal.SIGTERM, "terminated (SIGTERM)")])
@pytest.mark.parametrize("method", ["__init__", "close"])
def test_a_signal_at_the_edges_of_the_run_keeps_every_row_and_says_so(workdir, capsys, monkeypatch,
                                                                      signals_delivered, method, sig, word):
    signal_in(monkeypatch, method, sig)
    code = main(["run", str(workdir / "pid.toml"), "--out", str(workdir / "out"), "--stop-time", "1"])
    err = capsys.readouterr().err
    assert code == 128 + sig and len(err.splitlines()) == 1 and word in err, err
    info = json.loads((workdir / "out" / "run.json").read_text())
    res = Results.read_csv(workdir / "out" / "results.csv")
    assert len(res) == info["samples"]
    if method == "close":  # every sample was computed: every row is kept, and the run was complete
        assert len(res) == 101 and info["status"] == "completed"
        assert "after the last sample" in err and "101 samples" in err
    else:
        assert info["status"].startswith(f"stopped: {word}")


@pytest.mark.parametrize("sig, word", [(signal.SIGINT, "interrupted"), (signal.SIGTERM, "terminated (SIGTERM)")])
def test_a_signal_at_the_plots_says_every_row_is_kept(workdir, capsys, monkeypatch, signals_delivered, sig, word):
    """The signal comes while the plots are drawn, after the last sample: one line that says
    all the rows are there, the exit status of the signal, run.json's "completed" true."""
    from cosim.core import plots
    real = plots.plot_positions

    def with_signal(*args, **kwargs):
        os.kill(os.getpid(), sig)
        return real(*args, **kwargs)
    monkeypatch.setattr(plots, "plot_positions", with_signal)
    code = main(["run", str(workdir / "pid.toml"), "--out", str(workdir / "out"), "--stop-time", "1"])
    err = capsys.readouterr().err
    assert code == 128 + sig and len(err.splitlines()) == 1, err
    assert f"{word} while writing the summary and the plots (all 101 samples are in " in err, err
    assert json.loads((workdir / "out" / "run.json").read_text())["status"] == "completed"
    assert len(Results.read_csv(workdir / "out" / "results.csv")) == 101


def python_child(code: str, cwd: Path):
    """code run by a Python of its own in cwd, its signals as a terminal's."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd,
                          preexec_fn=default_signals)


def test_a_signal_while_starting_is_one_line(workdir):
    """SIGTERM at the first line of main, before anything is imported or parsed."""
    code = ("import os, signal, sys; sys.argv = ['cosim', 'run', 'x.toml', '--out', 'o']; "
            "import cosim.cli as c; real = c.parser; "
            "c.parser = lambda: (os.kill(os.getpid(), signal.SIGTERM), real())[1]; sys.exit(c.main())")
    r = python_child(code, workdir)
    assert r.returncode == 143 and r.stderr == "cosim: terminated (SIGTERM)\n", r.stderr


def test_a_signal_during_the_commands_imports_is_one_line(workdir):
    """SIGTERM while the command's first module loads (cosim.robot.urdf, some 170 ms, once
    the arguments are parsed): one line and 143, not a traceback and 1."""
    code = ("import os, signal, sys, importlib.abc; sys.argv = ['cosim', 'run', 'pid.toml', '--out', 'o']\n"
            "class Hook(importlib.abc.MetaPathFinder):\n"
            "    def find_spec(self, name, path, target=None):\n"
            "        if name == 'cosim.robot.urdf': os.kill(os.getpid(), signal.SIGTERM)\n"
            "import cosim.cli as c\nassert 'cosim.robot.urdf' not in sys.modules\n"
            "sys.meta_path.insert(0, Hook()); sys.exit(c.main())")
    r = python_child(code, workdir)
    assert r.returncode == 143 and r.stderr == "cosim run: terminated (SIGTERM)\n", r.stderr


def test_a_signal_python_drops_where_it_lands_still_ends_the_command(workdir):
    """A Ctrl-C whose exception lands in code that Python lets no exception out of (a __del__,
    a weakref's callback: "Exception ignored in ..."; it happened in the import lock's
    callbacks and in lxml's import) must not be lost: the run stops before its first sample and
    the command ends as interrupted (130), never "completed" with 0."""
    code = ("import os, signal, sys; sys.argv = ['cosim', 'run', 'pid.toml', '--out', 'o', '--stop-time', '10']\n"
            "import cosim.cli as c, cosim.files.system as s\nload = s.load\n"
            "class Drops:\n"
            "    def __del__(self): os.kill(os.getpid(), signal.SIGINT)\n"
            "def dropping(*a, **k):\n"
            "    Drops()\n"
            "    return load(*a, **k)\n"
            "s.load = dropping; sys.exit(c.main())")
    r = python_child(code, workdir)
    assert "Exception ignored in" in r.stderr  # where Python dropped it
    assert r.returncode == 130 and r.stderr.splitlines()[-1].startswith("cosim run: interrupted at t = 0 s"), r.stderr
    info = json.loads((workdir / "o" / "run.json").read_text())
    assert info["status"].startswith("stopped: interrupted") and info["samples"] == 0


def test_a_full_disk_keeps_whole_rows_and_says_so(workdir):
    """No room for results.csv after 300 kB (RLIMIT_FSIZE in the child: the write fails with
    EFBIG as it would with ENOSPC on a full disk): the rows before are whole, run.json says the
    run failed and how many rows it kept, one line says why, exit 1."""
    import resource
    limit = 300_000

    def small_files():
        default_signals()
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "run", str(workdir / "pid.toml"), "--out",
                        str(workdir / "out"), "--stop-time", "60"], capture_output=True, text=True,
                       cwd=workdir, env=dict(os.environ, PYTHONPATH=str(TESTS)), preexec_fn=small_files)
    assert r.returncode == 1 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "results.csv (File too large)" in r.stderr and "internal error" not in r.stderr, r.stderr
    csv = workdir / "out" / "results.csv"
    assert csv.stat().st_size <= limit and csv.read_text().endswith("\n")  # whole rows only
    res = Results.read_csv(csv)
    info = json.loads((workdir / "out" / "run.json").read_text())
    assert 0 < len(res) == info["samples"] < 6001 and info["status"].startswith("failed: ")
    assert np.allclose(res.time, np.arange(len(res)) * H, atol=1e-9)
    assert f"the {len(res)} rows before are kept" in r.stderr


@pytest.mark.parametrize("exists", [True, False])
def test_an_out_folder_that_cannot_be_written_is_a_usage_error(workdir, capsys, exists):
    parent = workdir / "locked"
    parent.mkdir()
    out = parent / "out"
    if exists:
        out.mkdir()
    locked = out if exists else parent
    if os.geteuid() != 0:
        locked.chmod(0o555)
        undo = lambda: locked.chmod(0o755)  # noqa: E731
    elif subprocess.run(["chattr", "+i", str(locked)], capture_output=True).returncode == 0:
        undo = lambda: subprocess.run(["chattr", "-i", str(locked)])  # noqa: E731 (root ignores modes)
    else:
        pytest.skip("root, and no chattr here: no folder it cannot write")
    try:
        code = main(["run", str(workdir / "pid.toml"), "--out", str(out), "--stop-time", "1"])
    finally:
        undo()
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1, err
    assert f"--out {out}: cannot write there (" in err and "internal error" not in err


# ------------------------------------------------------------------------- master edges

def test_compiled_cycle_has_no_limit_on_values_per_call(tmp_path):
    """Generator for 300 joints: 900 outputs read in one call, in both loops alike."""
    gen = FMU(build.build([build.Request("Generator", 300)], tmp_path, (2,))[0])
    record = [("g", f"reference[{k}]") for k in range(1, 901)]
    results = []
    for native in (True, False):
        comps = {"g": gen.instantiate("g", {f"InitialPos[{j}]": 0.001 * j for j in range(1, 301)})}
        sampler = master.Sampler(comps, [], H, native=native)
        assert (sampler.native_cycle(record) is not None) == native
        results.append(sampler.run(0.05, record).rows)
    assert np.array_equal(results[0], results[1])
    assert results[0][-1, 300] == pytest.approx(0.3)


def test_failing_scenario_set_says_when(workdir, capsys):
    sc = workdir / "late.toml"
    sc.write_text(textwrap.dedent("""
        [[command]]
        time = 0.5
        set = { "joint1.GearRatio" = 10.0 }

        [[command]]
        time = 7.0
        moveTo = [1.0, 1.0]
        duration = 1.0
    """))
    code = main(["run", str(workdir / "pid.toml"), "--scenario", str(sc), "--out", str(workdir / "out"),
                 "--stop-time", "1"])
    err = capsys.readouterr().err
    assert code == 1
    assert "1 scenario command(s) after the stop time 1 s are not run (the first at 7 s)" in err
    assert "at t = 0.5 s" in err and "GearRatio" in err and "50 samples" in err
    assert len(Results.read_csv(workdir / "out" / "results.csv")) == 50


@pytest.mark.parametrize("args, message", [
    (["--stop-time", "0"], "must be a positive number of seconds, not '0'"),
    (["--stop-time", "nan"], "not 'nan'"),
    (["--stop-time", "inf"], "not 'inf'"),
    (["--stop-time", "-1"], "not '-1'"),
    (["--stop-time", "1e12"], "GiB of results"),
    (["--stop-time", "0.015"], "not a positive multiple of the period"),
])
def test_bad_stop_times(workdir, capsys, args, message):
    try:
        code = main(["run", str(workdir / "pid.toml"), "--out", str(workdir / "out"), *args])
    except SystemExit as e:  # argparse's usage error
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and message in err, err
    assert "internal error" not in err and "Traceback" not in err


@pytest.mark.parametrize("file, old, new, message", [
    ("pid.toml", "CountsPerRev = 2000", "CountsPerRev = 4294969296",
     "outside the range [-2147483648, 2147483647] of an FMI Integer"),
    ("pid.toml", "CountsPerRev = 2000", "CountsPerRev = inf", "CountsPerRev is an Integer, not inf"),
    ("pid.toml", "GearRatio = 66.0", "GearRatio = inf", "GearRatio is a Real, finite, not inf"),
    ("pid.toml", "GearRatio = 66.0", "GearRatio = nan", "GearRatio is a Real, finite, not nan"),
    ("pid.toml", 'fmu_dir = "fmus"', "fmu_dir = 5", "fmu_dir must be a folder name"),
    ("pid.toml", 'fmu = "PID_fmi2.fmu"', "python = 5", "must be 'package.module:Class'"),
    ("pid.toml", 'fmu = "PID_fmi2.fmu"', 'python = "os:system"', "os:system is not a cosim Component class"),
    ("pid.toml", "[record]", "connections = 5\n[record]", "unknown keys"),
    ("table2.toml", None, "command = 5", "command must be an array of tables"),
    ("table2.toml", 'generator = "generator"', "generator = 5", "generator must be a component name"),
    ("table2.toml", None, '[[command]]\ntime = 0.5\nset = { "pid1.Kp" = "fast" }', "Kp is a Real, finite, not 'fast'"),
])
def test_bad_files_are_usage_errors(workdir, capsys, file, old, new, message):
    if old is None:
        (workdir / file).write_text(new)
    else:
        edit(workdir / file, old, new)
    code = main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                 "--out", str(workdir / "out"), "--stop-time", "1"])
    err = capsys.readouterr().err
    assert code == 2 and message in err, err
    assert len(err.strip().splitlines()) == 1 and "internal error" not in err


def test_python_target_is_checked_before_it_is_called(workdir, capsys, monkeypatch):
    """Naming a function instead of a Component class must not call it."""
    monkeypatch.syspath_prepend(str(TESTS))
    monkeypatch.setenv("ROBOCOSIM_TEST_MARKER", str(workdir / "called"))
    with open(workdir / "pid.toml", "a") as f:
        f.write('\n[components.probe]\npython = "pycomponents:side_effect"\n')
    code = main(["run", str(workdir / "pid.toml"), "--out", str(workdir / "out"), "--stop-time", "1"])
    assert code == 2 and "not a cosim Component class" in capsys.readouterr().err
    assert not (workdir / "called").exists()


def test_out_naming_a_file(workdir, capsys):
    (workdir / "file").write_text("")
    assert main(["run", str(workdir / "pid.toml"), "--out", str(workdir / "file"), "--stop-time", "1"]) == 2
    assert "a file of that name exists" in capsys.readouterr().err


def test_output_to_a_closed_pipe(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "build", "--joints", "1", "--fmi", "2",
                             "--platforms", "native", "--out", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=tmp_path)
    proc.stdout.close()  # as `| head -0` does
    err = proc.stderr.read().decode()
    proc.wait()
    assert proc.returncode == 141 and err == "", err


# ---------------------------------------------------------------------------- bad robots

ONE_JOINT = TESTS / "data" / "one_joint.urdf"


def robot_copy(tmp_path, urdf_old=None, urdf_new=None, motors_old=None, motors_new=None) -> Path:
    """tests/data/one_joint.urdf and its drive data in tmp_path, each with one edit."""
    urdf = tmp_path / "one_joint.urdf"
    urdf.write_text(ONE_JOINT.read_text())
    (tmp_path / "one_joint.motors.toml").write_text(ONE_JOINT.with_suffix(".motors.toml").read_text())
    if urdf_old:
        edit(urdf, urdf_old, urdf_new)
    if motors_old:
        edit(tmp_path / "one_joint.motors.toml", motors_old, motors_new)
    return urdf


def build_robot(urdf, capsys, tmp_path):
    code = main(["build", "--robot", str(urdf), "--fmi", "2", "--platforms", "native", "--out", str(tmp_path / "fmus")])
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize("old, new, message", [
    ('<mass value="1.0"/>', '<mass value="nan"/>', "link 'disc': mass nan kg is not a finite number of 0 or more"),
    ('<mass value="1.0"/>', '<mass value="inf"/>', "link 'disc': mass inf kg is not a finite number of 0 or more"),
    ('<mass value="1.0"/>', '<mass value="-1.0"/>', "link 'disc': mass -1 kg is not a finite number of 0 or more"),
    ('ixx="0.002"', 'ixx="nan"', "link 'disc': inertia ixx = nan is not a finite number"),
    ('ixx="0.002"', 'ixx="-0.002"', "link 'disc': its inertia is not positive semi-definite"),
    ('izz="0.004"', 'izz="0.005"', "link 'disc': its inertia's principal moments 0.002, 0.002, 0.005 break the "
                                   "triangle inequality"),
    ('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', "joint 'axis': axis (0, 0, 0) is not a direction"),
    ('<axis xyz="0 0 1"/>', '<axis xyz="0 nan 1"/>', "joint 'axis': axis (0, nan, 1) is not a direction"),
])
def test_a_urdf_that_cannot_be_physical_is_refused_at_build(tmp_path, capsys, old, new, message):
    """Rigid-body inertia (mass m >= 0, principal moments I1, I2, I3 >= 0 with I1 + I2 >= I3 for
    every order): what the parser would otherwise take, or make massless without a word."""
    code, err = build_robot(robot_copy(tmp_path, old, new), capsys, tmp_path)
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert not (tmp_path / "fmus").exists() or not any((tmp_path / "fmus").iterdir())


def test_a_massless_link_as_public_robots_have_builds_as_pinocchio_takes_it(tmp_path, capsys):
    """ur5's ee_link, panda's link8, kinova's base: <inertial> with mass 0 on a fixed joint
    (a frame). pinocchio loads it; so does the build, with the same mass matrix."""
    import pinocchio as pin
    urdf = robot_copy(tmp_path, "</robot>", """  <joint name="tool" type="fixed">
    <parent link="disc"/><child link="tool0"/><origin xyz="0.1 0 0"/>
  </joint>
  <link name="tool0">
    <inertial><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial>
  </link>
</robot>""")
    code, err = build_robot(urdf, capsys, tmp_path)
    assert code == 0, err
    model = pin.buildModelFromUrdf(str(urdf))
    assert model.nq == 1 and model.inertias[1].mass == 1.0


@pytest.mark.parametrize("old, new, message", [
    ("R = 2.32", "R = -2.32", "[axis] R = -2.32 must be positive"),
    ("GearRatio = 66.0", "GearRatio = 0.0", "[axis] GearRatio = 0 must be positive"),
    ("Kt = 0.0234", "Kt = 0.0", "[axis] Kt = 0 must be positive"),
    ("L = 0.238e-3", "L = -1e-3", "[axis] L = -0.001 must be positive"),
    ("CountsPerRev = 100000000", "CountsPerRev = 0", "[axis] CountsPerRev = 0 must be positive"),
    ("Jm = 1.08e-6", "Jm = -1e-6", "[axis] Jm = -1e-06 must not be negative"),
])
def test_drive_data_that_cannot_be_physical_is_refused_at_build(tmp_path, capsys, old, new, message):
    code, err = build_robot(robot_copy(tmp_path, motors_old=old, motors_new=new), capsys, tmp_path)
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err


def test_a_chain_deeper_than_the_urdf_parser_takes_is_refused(tmp_path, capsys):
    """pinocchio's recursive URDF parser overflows the stack (SIGSEGV) near 4000 links here."""
    n = 5000
    links = ['<link name="l0"/>'] + [f'<link name="l{i}"/>' for i in range(1, n + 1)]
    joints = [f'<joint name="j{i}" type="fixed"><parent link="l{i - 1}"/><child link="l{i}"/></joint>'
              for i in range(1, n + 1)]
    urdf = tmp_path / "chain.urdf"
    urdf.write_text("<robot name='chain'>" + "".join(links + joints) + "</robot>")
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "build", "--robot", str(urdf), "--platforms", "native",
                        "--out", str(tmp_path / "fmus")], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
    assert "5001 links deep, more than the 1000 that cosim build takes" in r.stderr, r.stderr


# ---------------------------------------------------------------------- hostile packages

def ssp_copy(source: Path, target: Path, change=None, extra=()):
    """A copy of an SSP package with its SSD edited by change(text) and extra entries."""
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "SystemStructure.ssd" and change:
                data = change(data.decode()).encode()
            zout.writestr(item, data)
        for name, data in extra:
            zout.writestr(name, data)
    return target


@pytest.fixture
def janus_ssp(workdir):
    from cosim.files import ssp
    return ssp.export(system.load(workdir / "pid.toml"), workdir / "janus.ssp")


def test_ssp_unpacks_only_what_it_references(janus_ssp, tmp_path):
    from cosim.files import ssp
    bomb = ssp_copy(janus_ssp, tmp_path / "b.ssp", extra=[("resources/junk.bin", b"\0" * (64 * 2 ** 20))])
    assert bomb.stat().st_size < 2 ** 20
    spec = ssp.load(bomb)
    folder = next(iter(spec.components.values())).fmu.parent.parent
    assert not (folder / "resources" / "junk.bin").exists()
    assert {p.name for p in (folder / "resources").iterdir()} == \
        {"parameters.ssv"} | {c.fmu.name for c in spec.components.values()}


@pytest.mark.parametrize("change, message", [
    (lambda t: t.replace('source="resources/PID_fmi2.fmu"', 'source="../PID_fmi2.fmu"'), "points outside the package"),
    (lambda t: t.replace('source="resources/PID_fmi2.fmu"', 'source="/etc/PID_fmi2.fmu"'), "points outside the package"),
    (lambda t: t.replace('source="resources/PID_fmi2.fmu"', 'source="file:///tmp/PID_fmi2.fmu"'), "points outside the package"),
    (lambda t: t.replace('source="resources/parameters.ssv"', 'source="../../etc/passwd"'), "points outside the package"),
    (lambda t: t.replace('source="resources/parameters.ssv"', 'source="resources/missing.ssv"'), "is not in the package"),
])
def test_ssp_references_stay_inside(janus_ssp, tmp_path, capsys, change, message):
    bad = ssp_copy(janus_ssp, tmp_path / "bad.ssp", change)
    assert main(["run", str(bad), "--out", str(tmp_path / "out"), "--stop-time", "0.1"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


def test_ssp_bomb_in_a_referenced_entry_is_refused(janus_ssp, tmp_path, capsys):
    bad = ssp_copy(janus_ssp, tmp_path / "bad.ssp",
                   lambda t: t.replace('source="resources/parameters.ssv"', 'source="resources/big.ssv"'),
                   extra=[("resources/big.ssv", b" " * (64 * 2 ** 20))])
    assert main(["run", str(bad), "--out", str(tmp_path / "out"), "--stop-time", "0.1"]) == 2
    assert "a ratio above" in capsys.readouterr().err


def test_many_entries_below_the_ratio_size_are_bounded_in_all(janus, tmp_path, capsys):
    """20 entries of 15 MiB of zeros each (under the 16 MiB from which one entry is held to the
    ratio): 300 MiB from under 1 MiB; the package as a whole is held to it."""
    bomb = tmp_path / "PID.fmu"
    with zipfile.ZipFile(janus.path("PID", 2)) as zin, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item.filename))
        zeros = b"\0" * (15 * 2 ** 20)
        for k in range(20):
            zout.writestr(f"resources/zeros{k}.bin", zeros)
    assert bomb.stat().st_size < 2 ** 20
    assert main(["validate", "--no-simulate", str(bomb)]) == 1
    assert "in all (a ratio above 200)" in capsys.readouterr().out
    with pytest.raises(Exception, match="in all"):
        FMU(bomb)


def test_a_zip_whose_entry_lies_about_its_content_is_one_line(janus, workdir, capsys):
    """The binary stored uncompressed with one byte changed after its CRC-32 was recorded:
    zipfile's BadZipFile ("Bad CRC-32") while unpacking."""
    fmu = workdir / "fmus" / "PID_fmi2.fmu"
    with zipfile.ZipFile(janus.path("PID", 2)) as zin, zipfile.ZipFile(fmu, "w") as zout:
        for name in zin.namelist():
            zout.writestr(name, zin.read(name), compress_type=zipfile.ZIP_STORED)
    data = bytearray(fmu.read_bytes())
    with zipfile.ZipFile(fmu) as z:
        info = z.getinfo("binaries/linux64/PID.so")
    start = info.header_offset + 30 + int.from_bytes(data[info.header_offset + 26:info.header_offset + 28], "little") \
        + int.from_bytes(data[info.header_offset + 28:info.header_offset + 30], "little")  # APPNOTE 4.3.7
    data[start + info.file_size // 2] ^= 0xFF
    fmu.write_bytes(bytes(data))
    code, err = run_cli_err(workdir, capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "internal error" not in err, err
    assert "PID_fmi2.fmu: a damaged zip file (Bad CRC-32" in err, err


def test_an_fmu_without_a_binary_for_this_platform_is_one_line(janus, workdir, capsys):
    fmu = workdir / "fmus" / "PID_fmi2.fmu"
    with zipfile.ZipFile(janus.path("PID", 2)) as zin, zipfile.ZipFile(fmu, "w") as zout:
        for item in zin.infolist():
            if not item.filename.startswith("binaries/"):
                zout.writestr(item, zin.read(item.filename))
    code, err = run_cli_err(workdir, capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "internal error" not in err, err
    assert "PID_fmi2.fmu has no binary for linux64 (binaries/linux64/PID.so)" in err, err


@pytest.mark.parametrize("source, message", [
    ("import sys\nsys.exit(0)\n", "importing it called sys.exit(0)"),
    ("def broken(:\n", "SyntaxError: invalid syntax (line 1)"),
    ("raise RuntimeError('no bus')\n", "importing it raised RuntimeError: no bus"),
])
def test_a_python_component_module_that_fails_on_import_is_one_line(workdir, capsys, monkeypatch, source, message):
    (workdir / "hostile.py").write_text(source)
    monkeypatch.syspath_prepend(str(workdir))
    with open(workdir / "pid.toml", "a") as f:
        f.write('\n[components.probe]\npython = "hostile:Probe"\n')
    code, err = run_cli_err(workdir, capsys)
    assert code == 2 and len(err.splitlines()) == 1 and message in err, err
    assert "components.probe: cannot load 'hostile:Probe'" in err


@pytest.mark.parametrize("file", ["pid.toml", "table2.toml"])
def test_a_deeply_nested_toml_is_one_line(workdir, capsys, file):
    (workdir / file).write_text("x = " + "[" * 100_000 + "]" * 100_000 + "\n")
    code, err = run_cli_err(workdir, capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "internal error" not in err, err
    assert f"{file}: malformed TOML: nested too deeply" in err, err


def run_cli_err(workdir, capsys):
    code = main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                 "--out", str(workdir / "out"), "--stop-time", "0.1"])
    return code, capsys.readouterr().err


def test_validate_refuses_unsafe_zip_entries(janus, tmp_path, capsys):
    bad = tmp_path / "PID.fmu"
    with zipfile.ZipFile(janus.path("PID", 2)) as zin, zipfile.ZipFile(bad, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, zin.read(item.filename))
        zout.writestr("../../evil.txt", "x")
    assert main(["validate", "--no-simulate", str(bad)]) == 1
    assert "unsafe zip entry: ../../evil.txt: a path outside the package" in capsys.readouterr().out
    with pytest.raises(Exception, match="a path outside the package"):
        FMU(bad)


def test_an_unreadable_urdf_is_one_line(tmp_path):
    """urdfdom prints its complaints on stderr itself: they become part of the one line."""
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'><parent link='a'/>"
                   "<child link='nope'/></joint></robot>")
    r = subprocess.run([sys.executable, "-m", "cosim.cli", "build", "--robot", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "does not specify limits" in r.stderr, r.stderr


@pytest.mark.parametrize("argv, prog, message", [
    (["run"], "cosim run", "the following arguments are required: system, --out"),
    (["run", "pid.toml", "--rt-priority", "abc"], "cosim run", "argument --rt-priority: invalid int value: 'abc'"),
    (["run", "pid.toml", "--out", "o", "--no-such-option"], "cosim", "unrecognized arguments: --no-such-option"),
    (["simulate"], "cosim", "argument command: invalid choice: 'simulate'"),
    (["hil", "run", "--rt-priority", "abc"], "hil run", "argument --rt-priority: invalid int value: 'abc'"),
])
def test_a_command_line_argparse_refuses_is_one_line_that_points_to_help(capsys, argv, prog, message):
    """As every other bad input: one line, exit 2. argparse's usage block (a dozen lines for `cosim
    run`) is what --help prints, so the line says where it is instead."""
    from hil.cli import main as hil_main

    with pytest.raises(SystemExit) as e:
        hil_main(argv[1:]) if argv[0] == "hil" else main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith(f"{prog}: {message}") and err.endswith(f" (see {prog} --help)\n"), err


def fmu_with_description(source: Path, target: Path, change) -> Path:
    """A copy of the FMU at source whose modelDescription.xml is change(text)."""
    with zipfile.ZipFile(source) as zin, zipfile.ZipFile(target, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = change(data.decode()).encode()
            zout.writestr(item, data)
    return target


def fmu_commands(fmu: Path, out: Path) -> list[list[str]]:
    return [["run", str(fmu), "--out", str(out / "run")], ["timing", str(fmu), "--samples", "10"],
            ["export-ssp", str(fmu), "-o", str(out / "x.ssp")]]


@pytest.mark.parametrize("change, message", [
    # FMI 2.0.5 §2.2 (and FMI 3.0.2 §2.4.1): the root element of modelDescription.xml is
    # fmiModelDescription, and its attribute fmiVersion is required
    (lambda t: t.replace("fmiModelDescription", "modelDescription"),
     "root element is <modelDescription>, not <fmiModelDescription>"),
    (lambda t: re.sub(r'fmiVersion="[^"]*"', "", t), "fmiModelDescription has no fmiVersion"),
], ids=["root", "fmiVersion"])
def test_a_model_description_that_is_no_fmis_is_one_sentence(reference_fmus, tmp_path, capsys, change, message):
    """FMPy's reading of these raises Python's own AttributeError ('NoneType' object has no
    attribute 'startswith'), which every command printed as the reason."""
    ball = next(p for p in reference_fmus if p.stem == "BouncingBall" and p.parent.name == "fmi2")
    fmu = fmu_with_description(ball, tmp_path / "Ball.fmu", change)
    for argv in fmu_commands(fmu, tmp_path):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and len(err.splitlines()) == 1 and message in err, (argv, err)
        assert "NoneType" not in err and "internal error" not in err, (argv, err)
    assert main(["validate", str(fmu)]) == 1  # validate's verdict on a file that is no FMU
    out = capsys.readouterr().out
    assert message in out and "NoneType" not in out, out


def test_a_malformed_attribute_is_said_as_fmpys_schema_validation_says_it(reference_fmus, tmp_path, capsys):
    """A valueReference that is no unsigned integer: FMPy's reading without validation raises
    int()'s ValueError ("invalid literal for int() with base 10: 'abc'"), which names neither the
    element nor the attribute; FMPy's own validation against FMI's schema names both."""
    from fmpy.validation import validate_fmu
    ball = next(p for p in reference_fmus if p.stem == "BouncingBall" and p.parent.name == "fmi2")
    fmu = fmu_with_description(ball, tmp_path / "Ball.fmu",
                               lambda t: t.replace('valueReference="1"', 'valueReference="abc"', 1))
    expected = validate_fmu(str(fmu))[0]
    assert "valueReference" in expected and "'abc'" in expected  # what the schema says
    for argv in fmu_commands(fmu, tmp_path):
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2 and len(err.splitlines()) == 1 and expected in err, (argv, err)
        assert "invalid literal" not in err, (argv, err)
