"""The Python API at the package root (cosim.api), against independent references: FMPy's
simulate_fmu for runs of one FMU, FMPy's reader for the built FMUs, pandas for the frames, and
the Reference FMUs (conformant by the Modelica Association's own tests) for validation."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest

import cosim
from cosim.core.component import SystemFileError

ROOT = Path(__file__).resolve().parent.parent


def reference(reference_fmus, name: str, version: int = 2) -> Path:
    return next(p for p in reference_fmus if p.name == f"{name}.fmu" and p.parent.name == f"fmi{version}")


def test_the_api_is_at_the_root_and_import_cosim_stays_light():
    """Every documented name is an attribute of `cosim`; importing cosim alone loads neither
    numpy nor FMPy (a command's signal handlers are in place before those load)."""
    for name in cosim.__all__:
        assert getattr(cosim, name) is getattr(cosim.api, name)
    code = "import sys, cosim; print(sorted(m for m in ('numpy', 'fmpy', 'pandas') if m in sys.modules))"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=Path(sys.executable).parent)
    assert r.stdout.strip() == "[]", r.stdout + r.stderr


def close(a, b, tol=1e-9) -> bool:
    """Equal to round-off: FMPy's step is (k+1) h - k h, ours h itself."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and np.max(np.abs(a - b)) <= tol * max(1.0, np.max(np.abs(b)))


def test_a_run_of_one_fmu_is_fmpys(reference_fmus):
    """cosim.load(FMU).run() with a start value: FMPy's simulate_fmu of the same FMU with the
    same start value and step, and to_pandas() holds the same numbers by name."""
    path = reference(reference_fmus, "VanDerPol")
    ours = cosim.load(path, step=0.01).run(start_values={"mu": 1.5})
    theirs = fmpy.simulate_fmu(str(path), start_values={"mu": 1.5}, output_interval=0.01)
    assert close(ours.time, theirs["time"])
    frame = ours.to_pandas()
    for name in ("x0", "x1"):
        assert close(ours[name], theirs[name])
        assert np.array_equal(frame[name].to_numpy(), ours[name])
    assert np.array_equal(frame.index.to_numpy(), ours.time)


def test_a_run_written_to_a_folder_reads_back(reference_fmus, tmp_path):
    """out= writes results.parquet as the run goes; what comes back is read from the file and
    equals FMPy's run."""
    path = reference(reference_fmus, "BouncingBall", 3)
    stored = cosim.load(path, stop_time=2.0, step=0.01).run(out=tmp_path, format="parquet")
    theirs = fmpy.simulate_fmu(str(path), stop_time=2.0, output_interval=0.01)
    assert (tmp_path / "results.parquet").is_file()
    frame = cosim.open_results(tmp_path / "results.parquet").to_pandas()
    assert close(frame["h"].to_numpy(), theirs["h"])
    assert len(stored) == len(theirs)


def test_a_system_runs_twice_alike_and_start_values_do_not_stick(workdir):
    """A System instantiates afresh per run: two runs give the same rows; start values given
    to one run leave the System as it was."""
    system = cosim.load(workdir / "pid.toml")
    table2 = workdir / "table2.toml"  # its first move at 5 s
    first = system.run(stop_time=6.0, scenario=table2)
    other = system.run(stop_time=6.0, scenario=table2, start_values={"pid1.Kp": 1.0})
    again = system.run(stop_time=6.0, scenario=table2)
    assert np.array_equal(first.rows, again.rows)
    assert not np.array_equal(first.rows, other.rows)
    assert system.joints == ["pan", "tilt"] and system.period == 0.01


def test_bad_input_is_one_sentence(tmp_path, reference_fmus):
    with pytest.raises(SystemFileError, match="FMU file not found"):
        cosim.load(tmp_path / "nothing.fmu")
    with pytest.raises(SystemFileError, match="options of a run of one FMU"):
        cosim.load(ROOT / "examples" / "janus" / "pid.toml", input="x.csv")
    with pytest.raises(SystemFileError, match="COMPONENT.NAME"):
        cosim.load(ROOT / "examples" / "janus" / "pid.toml").with_start_values({"Kp": 1})


def test_build_blocks_gives_fmus_fmpy_reads(tmp_path):
    paths = cosim.build_blocks(1, tmp_path, fmi_versions=(2,))
    names = sorted(fmpy.read_model_description(str(p)).coSimulation.modelIdentifier for p in paths)
    assert names == sorted(["PID", "Joint", "SensorMux", "ActuatorDemux", "ControllerPID", "Generator"])
    with pytest.raises(SystemFileError, match="between 1 and 64"):
        cosim.build_blocks(0, tmp_path)


def test_validate_passes_a_reference_fmu_and_names_a_broken_one(reference_fmus, tmp_path):
    """The Reference FMUs pass validation and the conformance suite; a file that is no FMU
    gets its problems listed (not raised)."""
    assert cosim.validate(reference(reference_fmus, "Dahlquist"), conformance=True) == []
    broken = tmp_path / "broken.fmu"
    broken.write_bytes(b"not a zip")
    assert cosim.validate(broken)
