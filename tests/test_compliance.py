"""Every FMU the project builds passes the compliance checks of `cosim validate`, in FMI 2 and
FMI 3, co-simulation and model exchange: FMPy's validation of modelDescription.xml, only fmi*
symbols exported, nothing linked beyond libc/libm/libstdc++/libgcc, and a standalone run of
fmpy.simulate_fmu with inputs read from a CSV file."""
import shutil
import subprocess
import zipfile

import fmpy
import pytest

from cosim.fmi import build, validate

BLOCKS = build.CONTROL_BLOCKS + build.ROBOT_BLOCKS


@pytest.mark.parametrize("block", BLOCKS)
def test_janus_fmus_are_compliant(janus, block, fmi):
    path = janus.path(block, fmi)
    assert validate.validate(path) == []
    md = fmpy.read_model_description(str(path))
    assert md.fmiVersion.startswith(str(fmi))
    if block == "Plant":
        assert md.modelExchange is not None and md.coSimulation.canHandleVariableCommunicationStepSize
    else:
        assert md.modelExchange is None and not md.coSimulation.canHandleVariableCommunicationStepSize
    # the Plant's: one explicit Euler survives on its Model Exchange interface (see below)
    assert float(md.defaultExperiment.stepSize) == (1e-4 if block == "Plant" else 0.01)


@pytest.mark.parametrize("block", BLOCKS)
def test_seven_joint_fmus_are_compliant(arm7, block, fmi):
    assert validate.validate(arm7.path(block, fmi)) == []


def test_fmu_carries_its_sources(janus, fmi):
    with zipfile.ZipFile(janus.path("PID", fmi)) as z:
        names = set(z.namelist())
    assert {"sources/pid.c", "sources/instance.c", f"sources/fmi{fmi}.c", "sources/model.h",
            "sources/block.h"} <= names
    assert ("sources/buildDescription.xml" in names) == (fmi == 3)


@pytest.mark.parametrize("block", BLOCKS)
def test_sources_rebuild_the_binary(janus, block, fmi, tmp_path):
    """An importer rebuilds every FMU from its sources/ alone (FMPy's build_platform_binary,
    a C compiler and nothing else) and the rebuilt binary loads and runs as the shipped one."""
    from fmpy.build import build_platform_binary
    unzipped = tmp_path / block
    fmpy.extract(str(janus.path(block, fmi)), str(unzipped))
    shutil.rmtree(unzipped / "binaries")
    (tmp_path / "build").mkdir()
    build_platform_binary(unzipped, build_dir=tmp_path / "build")
    assert list((unzipped / "binaries").glob(f"*/{block}.so"))
    rebuilt = fmpy.simulate_fmu(str(unzipped), stop_time=0.1, output_interval=0.01)
    shipped = fmpy.simulate_fmu(str(janus.path(block, fmi)), stop_time=0.1, output_interval=0.01)
    for name in rebuilt.dtype.names:
        assert rebuilt[name] == pytest.approx(shipped[name], rel=1e-12, abs=1e-12), name
    if block == "PID":
        result = fmpy.simulate_fmu(str(unzipped), stop_time=0.1, start_values={"Kp": 2.0, "Ref": 1.0})
        assert result["Out"][0] == pytest.approx(2.0)


def test_guid_is_compiled_into_the_binary(janus, fmi):
    md = fmpy.read_model_description(str(janus.path("PID", fmi)))
    token = md.guid if fmi == 2 else md.instantiationToken
    with zipfile.ZipFile(janus.path("PID", fmi)) as z:
        binary = next(z.read(n) for n in z.namelist() if n.endswith(".so"))
    assert token.encode() in binary


def test_checker_reports_foreign_symbols_and_libraries(tmp_path):
    """The binary check itself: a library exporting foo and linking libz is refused."""
    src = tmp_path / "bad.c"
    src.write_text("#include <zlib.h>\nint foo(void) { return (int)zlibVersion()[0]; }\n"
                   "int fmi2Bar(void) { return 1; }\n")
    so = tmp_path / "bad.so"
    r = subprocess.run(["cc", "-shared", "-fPIC", "-o", so, src, "-lz"], capture_output=True)
    if r.returncode:
        pytest.skip("zlib headers not installed")
    problems = validate.check_binary(so)
    assert any("foo" in p for p in problems)
    assert any("libz" in p for p in problems)


def test_validate_command_lists_problems_and_fails(tmp_path, capsys):
    from cosim.cli import main
    bad = tmp_path / "bad.fmu"
    bad.write_text("not a zip")
    assert main(["validate", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "not an FMU" in out


def test_build_refuses_bad_input(tmp_path, capsys):
    from cosim.cli import main
    assert main(["build", "--robot", str(tmp_path / "none.urdf"), "--out", str(tmp_path)]) == 2
    assert "URDF not found" in capsys.readouterr().err
    assert main(["build", "--joints", "0", "--out", str(tmp_path)]) == 2
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/></robot>")
    assert main(["build", "--robot", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 2 and "Traceback" not in err


def test_a_fixed_step_model_exchange_importer_survives_the_default_experiment(janus, fmi):
    """An importer that integrates the Plant's Model Exchange interface with explicit Euler at
    the DefaultExperiment's step (FMPy here, as fmuCheck does) gets a finite, moving run; where
    the importer's own step makes Euler diverge, the derivatives are answered with Discard,
    which FMI 2.0.5 §2.1.3 recommends ("perform a smaller step size"), never with Error."""
    import fmpy
    import numpy as np
    path = janus.path("Plant", fmi)
    md = fmpy.read_model_description(str(path))
    step = float(md.defaultExperiment.stepSize)
    inputs = np.array([(0.0, 6.0, -6.0), (2.0, 6.0, -6.0)],
                      dtype=[("time", float), ("voltage[1]", float), ("voltage[2]", float)])
    # FMPy's Euler steps from one output point to the next: the output interval is its step
    result = fmpy.simulate_fmu(str(path), fmi_type="ModelExchange", solver="Euler", step_size=step,
                               output_interval=step, stop_time=1.0, input=inputs, output=["q[1]", "current[1]"])
    assert np.all(np.isfinite(result["current[1]"])) and abs(result["q[1]"][-1]) > 0.1
    # ten times the step, beyond Euler's stability: Discard, not Error
    with pytest.raises(Exception, match=r"status 2 \(discard\)"):
        fmpy.simulate_fmu(str(path), fmi_type="ModelExchange", solver="Euler", step_size=10 * step,
                          output_interval=10 * step, stop_time=1.0, input=inputs, output=["q[1]"])


def test_validate_of_a_folder_does_not_say_it_does_not_exist(tmp_path, capsys):
    """`cosim validate /tmp` said "/tmp: no such file": the folder exists (os.path), it is no FMU file."""
    from cosim.cli import main
    assert tmp_path.is_dir()
    assert main(["validate", str(tmp_path)]) == 1
    out = capsys.readouterr().out
    assert f"{tmp_path}: a folder, not an FMU file" in out and "no such file" not in out, out
    assert main(["validate", str(tmp_path / "missing.fmu")]) == 1
    assert "missing.fmu: no such file" in capsys.readouterr().out
