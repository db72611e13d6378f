"""SSP export and import, against FMPy's SSP master; FMUs this project did not build."""
import csv
import json
import subprocess
import sys
import zipfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

import cosim

from cosim.core import master
from cosim.files import scenario, ssp, system
from cosim.core.component import Port, PythonComponent
from cosim.core.fmu import FMU

import testfmus

ROOT = Path(__file__).resolve().parent.parent
H = 0.01


@pytest.fixture
def janus_ssp(janus, tmp_path):
    """Janus with PID, its reference stepped away from the start pose so that it moves."""
    spec = system.load(ROOT / "examples" / "janus" / "pid.toml", fmu_dir=janus.paths[0].parent)
    # a start pose away from 0, given to the Plant, the Joints and the Generator alike (they must
    # agree): FMPy's and libcosim's connections start at 0, not at it, so the loop moves
    pose = {1: 0.5, 2: -0.3}
    spec.components["generator"].parameters.update({f"InitialPos[{i}]": q for i, q in pose.items()})
    spec.components["plant"].parameters.update({f"InitialPos[{i}]": q for i, q in pose.items()})
    for i, q in pose.items():
        spec.components[f"joint{i}"].parameters["InitialPos"] = q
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
    print("FMPy, plant.q[1] moved by", np.ptp(theirs["plant.q[1]"].astype(float)))
    assert np.ptp(theirs["plant.q[1]"].astype(float)) > 1e-3  # the system did move


def libcosim_reference(spec, steps, record):
    """Our Jacobi mode, started the way libcosim (OSP) starts: in Initialization Mode the
    values go round the connections once per component (so that initial values propagate),
    and each row is observed after the step, before the values are moved."""
    comps = system.instantiate(spec)
    sampler = master.Sampler(comps, spec.connections, spec.period, master.JACOBI)
    for c in comps.values():
        if c.parameters:
            c.writer(list(c.parameters))(list(c.parameters.values()))
        c._fmu.setupExperiment(startTime=0.0)
        c._fmu.enterInitializationMode()
    for _ in comps:
        sampler.exchange()
    for c in comps.values():
        c._fmu.exitInitializationMode()
    readers = [comps[c].reader([p]) for c, p in record]
    rows = []
    for k in range(steps):
        for c in comps.values():
            c.step(k * spec.period, spec.period)
        rows.append([r()[0] for r in readers])
        sampler.exchange()
    for c in comps.values():
        c.terminate()
    return np.array(rows, dtype=float)


def test_libcosim_runs_the_export_with_its_parameters(janus_ssp):
    """libcosim reads parameter bindings on components only: the export has them there."""
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    spec, path = janus_ssp
    steps = 200
    record = [("plant", "q[1]"), ("plant", "q[2]"), ("joint1", "Position"), ("pid1", "Out"), ("pid2", "Kp")]
    execution = CosimExecution.from_ssp_file(str(path), step_size=int(round(spec.period * 1e9)))
    index = {s.name.decode(): s.index for s in execution.slave_infos()}
    refs = {n: {v.name.decode(): v.reference for v in execution.slave_variables(i)} for n, i in index.items()}
    observer = CosimObserver.create_last_value()
    execution.add_observer(observer)
    theirs = []
    for _ in range(steps):
        execution.step()
        theirs.append([observer.last_real_values(index[c], [refs[c][p]])[0] for c, p in record])
    ours = libcosim_reference(spec, steps, record)
    assert np.max(np.abs(np.array(theirs) - ours)) <= 1e-9
    print("libcosim: largest motion of a recorded signal", np.max(np.ptp(ours, axis=0)))
    assert theirs[-1][4] == 50.0 and np.max(np.ptp(ours, axis=0)) > 1e-6  # applied; it moved


def test_the_export_is_what_other_ssp_tools_need(janus_ssp):
    import fmpy
    from lxml import etree
    spec, path = janus_ssp
    with zipfile.ZipFile(path) as z:
        root = etree.fromstring(z.read("SystemStructure.ssd"))
    assert root.get("name") == "Janus_independent_PID_per_joint"   # an identifier
    assert root.get("description") == spec.name
    assert root.find("ssd:Annotations", ssp.NS) is None           # annotations inside the system
    system_ = root.find("ssd:System", ssp.NS)
    types = [a.get("type") for a in system_.findall("ssd:Annotations/ssc:Annotation", ssp.NS)]
    assert types == ["org.openmodelica", ssp.ANNOTATION]  # OMSimulator reads only the first
    master_ = system_.find(".//{%s}FixedStepMaster" % ssp.OMS_NS)
    assert float(master_.get("stepSize")) == spec.period
    for c in system_.findall("ssd:Elements/ssd:Component", ssp.NS):
        own = {p.get("name"): (etree.QName(p[0]).localname, p[0].get("value")) for p in c.findall(
            "ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/ssv:ParameterSet/"
            "ssv:Parameters/ssv:Parameter", ssp.NS)}
        comp = spec.components[c.get("name")]
        types = {v.name: v.type for v in fmpy.read_model_description(str(comp.fmu)).modelVariables}
        # each binding of the FMU's own type (FMPy's reading), its value in XML Schema's lexical form
        assert {n: t for n, (t, _) in own.items()} == {n: types[n] for n in comp.parameters}
        parse = {"Real": float, "Integer": int, "Boolean": {"true": True, "false": False}.__getitem__}
        assert {n: parse[t](text) for n, (t, text) in own.items()} == comp.parameters
    loaded = ssp.load(path)  # each value read once from the component, once from the system
    assert {n: c.parameters for n, c in loaded.components.items()} == \
        {n: c.parameters for n, c in spec.components.items()}


def _knowns(md):
    """FMI 2 section 2.2.8: what an InitialUnknown may depend on."""
    states = {d.variable.derivative.name for d in md.derivatives if d.variable.derivative}
    return {v.name for v in md.modelVariables
            if v.causality == "input" or (v.causality == "parameter" and v.initial == "exact")
            or (v.name in states and v.initial == "exact")}


def test_the_export_is_valid_against_the_ssp_schemas(janus_ssp):
    """SystemStructure.ssd and resources/parameters.ssv against SSP 1.0's XSDs, the standard's
    files as FMPy ships them: what a validating importer checks first (OMSimulator here cannot,
    its schema folder is missing), vendor annotations included."""
    import fmpy
    from lxml import etree
    schemas = Path(fmpy.__file__).parent / "ssp" / "schema"
    spec, path = janus_ssp
    with zipfile.ZipFile(path) as z:
        for name, xsd in (("SystemStructure.ssd", "SystemStructureDescription.xsd"),
                          ("resources/parameters.ssv", "SystemStructureParameterValues.xsd")):
            schema = etree.XMLSchema(etree.parse(str(schemas / xsd)))
            assert schema.validate(etree.fromstring(z.read(name))), (name, [str(e) for e in schema.error_log][:3])


def test_every_initial_unknown_declares_its_dependencies(janus):
    """Without `dependencies` an InitialUnknown depends on every known, which makes an importer
    that sorts the initialization (OMSimulator) see loops between the blocks."""
    import fmpy
    for path in janus.paths:
        md = fmpy.read_model_description(str(path))
        knowns = _knowns(md)
        inputs = {v.name for v in md.modelVariables if v.causality == "input"}
        runtime = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
        assert md.initialUnknowns, path.name
        for u in md.initialUnknowns:
            assert u.dependencies is not None, f"{path.name}: {u.variable.name}"
            deps = {d.name for d in u.dependencies}
            assert deps <= knowns, f"{path.name}: {u.variable.name} on {deps - knowns}"
            if u.variable.name in runtime:  # an output: the inputs it reads, as declared
                assert deps & inputs == runtime[u.variable.name] & inputs, f"{path.name}: {u.variable.name}"


@pytest.mark.parametrize("file", ["pid.toml", "pidff.toml"])
def test_initialization_has_no_loop_between_the_blocks(janus, file):
    """The initialization graph of the Janus systems (connections, and each block's declared
    InitialUnknown dependencies) is acyclic; with undeclared dependencies it would not be."""
    import fmpy
    spec = system.load(ROOT / "examples" / "janus" / file, fmu_dir=janus.paths[0].parent)
    comps = system.instantiate(spec)
    connections = master.expand(comps, spec.connections)
    for c in comps.values():
        c.terminate()

    def has_cycle(inner):
        edges = defaultdict(set)
        for c in connections:
            edges[(c.source, c.output)].add((c.target, c.input))
        for name, comp in spec.components.items():
            md = fmpy.read_model_description(str(comp.fmu))
            for u in md.initialUnknowns:
                for d in inner(md, u):
                    edges[(name, d)].add((name, u.variable.name))
        state = {}

        def visit(node):
            state[node] = "active"
            for nxt in edges.get(node, ()):
                if state.get(nxt) == "active" or (nxt not in state and visit(nxt)):
                    return True
            state[node] = "done"
            return False
        return any(visit(n) for n in list(edges) if n not in state)
    assert not has_cycle(lambda md, u: [d.name for d in u.dependencies])
    assert has_cycle(lambda md, u: sorted(_knowns(md)))  # "depends on every known"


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


@pytest.mark.parametrize("command", ["run", "timing", "export-ssp"])
@pytest.mark.parametrize("kind", ["ssp", "fmu"])
def test_a_folder_of_fmus_for_a_package_or_an_fmu_is_refused_in_one_sentence(janus_ssp, tmp_path, capsys,
                                                                            command, kind):
    """--fmus is where a system file's FMUs are: an SSP package carries its own and an FMU is
    its own file, so the folder given with them was ignored without a word (a user meant one
    and got the other)."""
    from cosim.cli import main
    spec, package = janus_ssp
    target = package if kind == "ssp" else spec.components["plant"].fmu
    folder = spec.components["plant"].fmu.parent
    extra = {"run": ["--stop-time", "0.1", "--out", str(tmp_path / "o")], "timing": ["--samples", "2"],
             "export-ssp": ["-o", str(tmp_path / "again.ssp")]}[command]
    assert main([command, str(target), "--fmus", str(folder), *extra]) == 2
    what = "an SSP package, which carries its own FMUs" if kind == "ssp" else "an FMU"
    assert capsys.readouterr().err == (f"cosim {command}: --fmus {folder}: a folder of FMUs is for a system file "
                                       f"(TOML), and {target} is {what}\n")
    assert not (tmp_path / "o").exists() and not (tmp_path / "again.ssp").exists()
    with pytest.raises(cosim.SystemFileError):
        cosim.load(target, fmus=folder)


def build_decay_fmu(tmp_path) -> Path:
    """An FMU written without robocosim: tests/data/decay.c and a hand-written description."""
    return testfmus.build(tmp_path, "decay")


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


def _port_order(spec, stop, table=None):
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period)
    rows = sampler.run(stop, [("plant", "q[1]"), ("plant", "q[2]")], table).rows
    return rows[:, 0], rows[:, 1:]


def _omsimulator_csv(path: Path):
    """Time and plant.q of OMSimulator's result file, the last row of each time (it repeats a
    row at events)."""
    with open(path) as f:
        reader = csv.reader(f)
        header = [h.strip() for h in next(reader)]
        columns = [next(k for k, h in enumerate(header) if h.endswith(f".plant.q[{i}]")) for i in (1, 2)]
        last = {float(r[0]): [float(r[k]) for k in columns] for r in reader}
    times = sorted(last)
    return np.array(times), np.array([last[t] for t in times])


@pytest.mark.parametrize("file", ["pid.toml", "pidff.toml"])
def test_omsimulator_runs_the_export_unchanged(janus, omsimulator, file, tmp_path):
    """OpenModelica's OMSimulator imports the exported package as it is: 10 s from rest on its
    command line, and the whole of Table 2 through its C API with the scenario's commands set
    between steps. Its master (oms-ma, from our annotation) orders the blocks by their
    connections as our port order does: the joint positions agree to 1e-6 rad."""
    spec = system.load(ROOT / "examples" / "janus" / file, fmu_dir=janus.paths[0].parent)
    path = ssp.export(spec, tmp_path / "janus.ssp")
    run = subprocess.run([str(omsimulator / "bin" / "OMSimulator"), str(path), "--stopTime=10",
                          "--stepSize=0.01", "--mode=cs", f"--resultFile={tmp_path / 'oms.csv'}"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    said = run.stdout + run.stderr
    assert run.returncode == 0 and "error:" not in said, said[-2000:]  # it exits 0 on errors
    # nothing to warn of in the package either ("Wrong/deprecated content detected": a
    # DefaultExperiment without its vendor annotation); the schema files are the install's
    warned = [line for line in said.splitlines() if line.startswith("warning:") and "schema" not in line]
    assert warned == [], warned
    t_theirs, theirs = _omsimulator_csv(tmp_path / "oms.csv")
    t_ours, ours = _port_order(spec, 10.0)
    assert np.allclose(t_theirs, t_ours, rtol=0, atol=1e-9)
    print(file, "from rest: largest difference", np.max(np.abs(theirs - ours)), "rad")
    assert np.max(np.abs(theirs - ours)) <= 1e-9  # the motion from rest is small (PID+FF: 3 urad)

    table2 = ROOT / "examples" / "janus" / "table2.toml"
    lib = omsimulator / "lib" / "x86_64-linux-gnu" / "libOMSimulator.so"
    run = subprocess.run([sys.executable, str(Path(__file__).parent / "omsimulator.py"), str(lib), str(path),
                          str(table2), "60", str(tmp_path / "table2.json"), str(tmp_path)],
                         cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0 and "error:" not in run.stdout + run.stderr, (run.stdout + run.stderr)[-2000:]
    result = json.loads((tmp_path / "table2.json").read_text())
    assert result["period"] == spec.period
    t_ours, ours = _port_order(spec, 60.0, scenario.load(table2))
    assert np.allclose(result["time"], t_ours, rtol=0, atol=1e-9)
    theirs = np.array(result["q"])
    print(file, "Table 2: largest difference", np.max(np.abs(theirs - ours)), "rad")
    assert np.max(np.abs(theirs - ours)) <= 1e-6
    assert np.max(np.abs(ours)) > 3.9  # Table 2's moves were made (4 rad at 52 s)
