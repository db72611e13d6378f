"""SSP export and import, against FMPy's SSP master; FMUs this project did not build."""
import subprocess
import zipfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from cosim import master, ssp, system
from cosim.component import Port, PythonComponent
from cosim.fmu import FMU

ROOT = Path(__file__).resolve().parent.parent
H = 0.01


@pytest.fixture
def janus_ssp(janus, tmp_path):
    """Janus with PID, its reference stepped away from the start pose so that it moves."""
    spec = system.load(ROOT / "examples" / "janus" / "pid.toml", fmu_dir=janus.paths[0].parent)
    spec.components["generator"].parameters.update({"InitialPos[1]": 0.5, "InitialPos[2]": -0.3})
    return spec, ssp.export(spec, tmp_path / "janus.ssp")


def fmpy_jacobi_reference(spec, steps):
    """Our Jacobi mode, started the way FMPy's simulate_ssp starts: FMPy sets every connected
    input to 0 (False) for the first step instead of the outputs' values, and records each
    row after the step. That difference is by design; everything after it must agree."""
    comps = system.instantiate(spec)
    sampler = master.Sampler(comps, spec.connections, spec.period, master.JACOBI)
    for c in comps.values():
        c.initialize(0.0, spec.period)
    zero = {"Real": 0.0, "Integer": 0, "Boolean": False}
    inputs = defaultdict(list)
    for c in sampler.connections:
        inputs[c.target].append(c.input)
    for target, names in inputs.items():
        comps[target].writer(names)([zero[comps[target].ports[n].type] for n in names])
    outputs = sorted({(c.source, c.output) for c in sampler.connections})
    readers = [comps[c].reader([p]) for c, p in outputs]
    rows = []
    for k in range(steps):
        if k:
            sampler.exchange()
        for c in comps.values():
            c.step(k * spec.period, spec.period)
        rows.append([r()[0] for r in readers])
    for c in comps.values():
        c.terminate()
    return [f"{c}.{p}" for c, p in outputs], np.array(rows, dtype=float)


def test_fmpy_runs_the_export_as_our_jacobi_mode(janus_ssp):
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import read_ssv
    spec, path = janus_ssp
    steps = 200
    theirs = simulate_ssp(str(path), stop_time=steps * H, step_size=H,
                          parameter_set=read_ssv(str(path), "resources/parameters.ssv"))
    names, ours = fmpy_jacobi_reference(spec, steps)
    assert len(theirs) >= steps
    worst = 0.0
    for j, name in enumerate(names):
        diff = np.abs(theirs[name][:steps].astype(float) - ours[:, j])
        worst = max(worst, float(np.max(diff)))
    assert worst <= 1e-12
    assert np.max(np.abs(theirs["plant.q[1]"])) > 0.1  # the system did move


def test_cosim_runs_the_ssp_like_the_system_file(janus_ssp):
    spec, path = janus_ssp
    from_ssp = ssp.load(path)
    assert from_ssp.period == spec.period
    assert from_ssp.measured == spec.measured
    assert from_ssp.components["generator"].parameters["InitialPos[1]"] == 0.5
    assert from_ssp.components["joint2"].parameters["Brake"] is True
    record = spec.desired + spec.measured
    runs = []
    for s in (spec, from_ssp):
        sampler = master.Sampler(system.instantiate(s), s.connections, s.period)
        runs.append(sampler.run(1.0, record).rows)
    assert np.array_equal(runs[0], runs[1])


def test_ssp_command_line(janus_ssp, tmp_path, capsys):
    from cosim.cli import main
    spec, _ = janus_ssp
    out = tmp_path / "exported.ssp"
    system_file = tmp_path / "pid.toml"
    text = (ROOT / "examples" / "janus" / "pid.toml").read_text()
    system_file.write_text(text.replace('fmu_dir = "../../out/fmus"', f'fmu_dir = "{spec.components["plant"].fmu.parent}"'))
    assert main(["export-ssp", str(system_file), "-o", str(out)]) == 0
    with zipfile.ZipFile(out) as z:
        names = set(z.namelist())
    assert {"SystemStructure.ssd", "resources/parameters.ssv", "resources/Plant_fmi2.fmu"} <= names
    assert main(["run", str(out), "--stop-time", "0.5", "--out", str(tmp_path / "run")]) == 0
    assert (tmp_path / "run" / "results.csv").exists()
    bad = tmp_path / "bad.ssp"
    bad.write_text("no")
    assert main(["run", str(bad), "--out", str(tmp_path / "run2")]) == 2
    assert "not an SSP package" in capsys.readouterr().err


def build_decay_fmu(tmp_path) -> Path:
    """An FMU written without robocosim: tests/data/decay.c and a hand-written description."""
    from cosim.build import fmi_headers, fmi_platform
    so = tmp_path / "Decay.so"
    r = subprocess.run(["cc", "-shared", "-fPIC", "-O2", f"-I{fmi_headers()}", "-o", str(so),
                        str(ROOT / "tests" / "data" / "decay.c"), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    md = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Decay" guid="{8c4e810f-3df3-4a00-8276-176fa3c9f000}">
  <CoSimulation modelIdentifier="Decay" canHandleVariableCommunicationStepSize="true"/>
  <DefaultExperiment startTime="0" stopTime="2" stepSize="0.01"/>
  <ModelVariables>
    <ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous"><Real/></ScalarVariable>
    <ScalarVariable name="k" valueReference="1" causality="parameter" variability="fixed" initial="exact"><Real start="2"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="x" valueReference="3" causality="output" variability="continuous" initial="exact"><Real start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="4" dependencies=""/></Outputs></ModelStructure>
</fmiModelDescription>
"""
    fmu = tmp_path / "Decay.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", md)
        z.write(so, f"binaries/{fmi_platform(2)}/Decay.so")
    return fmu


class Sine(PythonComponent):
    def __init__(self, name):
        super().__init__(name, [Port("y", "Real", "output", start=0.0)])

    def step(self, t, h):
        super().step(t, h)
        self.values["y"] = float(np.sin(3 * (t + h)))


def test_foreign_fmu_under_our_master_matches_simulate_fmu(tmp_path):
    import fmpy
    fmu = build_decay_fmu(tmp_path)
    comps = {"u": Sine("u"), "decay": FMU(fmu).instantiate("decay", {"k": 3.0})}
    res = master.Sampler(comps, [("u", "y", "decay", "u")], H).run(2.0, [("decay", "x")])
    t = np.arange(0, 2.0 + H / 2, H)
    signal = np.array(list(zip(t, np.sin(3 * t))), dtype=[("time", float), ("u", float)])
    theirs = fmpy.simulate_fmu(str(fmu), stop_time=2.0, step_size=H, output_interval=H,
                               start_values={"k": 3.0}, input=signal)
    n = min(len(theirs), len(res))
    assert np.allclose(theirs["time"][:n], res.time[:n], atol=1e-12)
    assert np.max(np.abs(theirs["x"][:n] - res["decay.x"][:n])) <= 1e-12


def test_another_tools_ssp_runs(tmp_path):
    """An SSP written by hand (no robocosim annotation): the period is the FMUs' own step."""
    fmu = build_decay_fmu(tmp_path)
    ssd = """<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"
    xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" version="1.0" name="chain">
  <ssd:System name="chain">
    <ssd:Elements>
      <ssd:Component name="a" source="resources/Decay.fmu">
        <ssd:Connectors><ssd:Connector name="x" kind="output"><ssc:Real/></ssd:Connector></ssd:Connectors>
      </ssd:Component>
      <ssd:Component name="b" source="resources/Decay.fmu">
        <ssd:Connectors><ssd:Connector name="u" kind="input"><ssc:Real/></ssd:Connector></ssd:Connectors>
      </ssd:Component>
    </ssd:Elements>
    <ssd:Connections>
      <ssd:Connection startElement="a" startConnector="x" endElement="b" endConnector="u"/>
    </ssd:Connections>
  </ssd:System>
  <ssd:DefaultExperiment startTime="0" stopTime="1"/>
</ssd:SystemStructureDescription>
"""
    package = tmp_path / "chain.ssp"
    with zipfile.ZipFile(package, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.write(fmu, "resources/Decay.fmu")
    spec = ssp.load(package)
    assert spec.period == 0.01 and spec.stop_time == 1.0 and spec.signals == [("a", "x")]
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period)
    res = sampler.run(1.0, spec.signals + [("b", "x")])
    assert res["a.x"][-1] == pytest.approx(np.exp(-2.0), rel=1e-12)  # x' = -2 x, stepped exactly
    assert 0 < res["b.x"][-1] < 1
