"""`cosim validate --conformance` and `cosim timing`: our FMUs pass every check; FMUs written
for the test with planted defects are each found with the right verdict while the other checks
still run; the seed replays; JUnit XML and JSON for CI; the timing figures agree with
`cosim run --profile` and the budget verdict flips with the period."""
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import testfmus
from cosim.fmi import conformance as cf
from cosim.cli import main

ROOT = Path(__file__).resolve().parent.parent


def test_every_robocosim_fmu_passes_every_check(janus):
    results = [r for p in janus.paths for r in cf.conformance(p)]
    assert {r.interface for r in results} == {"CS", "ME"}  # the Plant has both
    assert len(results) == len(cf.CHECKS) * (len(janus.paths) + 2)
    failed = [f"{Path(r.fmu).name} ({r.interface}) {r.check}: {r.verdict} {r.findings[:2]} {r.advice[:2]}"
              for r in results if r.verdict != cf.PASS or r.advice]  # our FMUs keep our rule too
    assert not failed, "\n".join(failed)


@pytest.fixture(scope="module")
def probes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("probes")
    defects = ["SEGV_IN_WRONG_STATE", "HANG_IN_DO_STEP", "SLOW_IN_DO_STEP", "OK_ON_UNKNOWN_VR", "LEAK",
               "CRASH_ON_FREE_NULL", "ACCEPT_WRONG_GUID"]
    return {None: testfmus.build(tmp, "probe"),
            **{d: testfmus.build(tmp, "probe", [f"-D{d}"]) for d in defects}}


@pytest.mark.parametrize("defect, check, verdict", [
    (None, None, None),
    ("SEGV_IN_WRONG_STATE", "calls in the wrong state", cf.CRASH),
    ("HANG_IN_DO_STEP", "a whole run", cf.HANG),
    ("SLOW_IN_DO_STEP", "a whole run", cf.SLOW),
    ("OK_ON_UNKNOWN_VR", "unknown value references", cf.WRONG),
    ("LEAK", "repeated instantiation (leaks)", cf.LEAK),
    ("CRASH_ON_FREE_NULL", "instantiate and free", cf.CRASH),
    ("ACCEPT_WRONG_GUID", "a wrong GUID or instantiationToken", cf.WRONG),
])
def test_a_planted_defect_is_found_and_the_run_goes_on(probes, defect, check, verdict):
    # the timeout is the subject of a hang or a slow call only; elsewhere a guard, or a check the
    # busy host slowed past 2 s would be SLOW
    results = cf.conformance(probes[defect], timeout=2.0 if verdict in (cf.HANG, cf.SLOW) else 30.0)
    assert [r.check for r in results] == [name for name, _ in cf.CHECKS]  # every check has a verdict
    verdicts = {r.check: r for r in results}
    if defect is None:  # a hand-written FMU that follows the standard: nothing to find
        assert all(r.verdict == cf.PASS for r in results), [(r.check, r.findings) for r in results]
        return
    assert verdicts[check].verdict == verdict, verdicts[check]
    if verdict == cf.CRASH:
        assert "SIGSEGV" in verdicts[check].findings[0]
    if verdict in (cf.HANG, cf.SLOW):  # which call, and whether it was computing or waiting
        assert verdicts[check].findings[0].startswith("no answer within 2 s from do_step(0.05, 0.01)")
        assert ("blocked, using no CPU" if verdict == cf.HANG else "computing") in verdicts[check].findings[0]
    if verdict == cf.LEAK:
        assert "bytes per instance are not freed by fmi2FreeInstance" in verdicts[check].findings[0]
    if verdict == cf.WRONG:  # each finding names the clause of the standard it rests on
        assert all("FMI 2.0.5 §2.1" in f for f in verdicts[check].findings), verdicts[check].findings
    # the checks that do not touch the defect still pass
    untouched = {"instantiate and free", "NULL arrays and wrong counts"} - {check}
    assert all(verdicts[c].verdict == cf.PASS for c in untouched), [verdicts[c] for c in untouched]


def test_the_seed_replays_the_random_sequences(tmp_path):
    fmu = testfmus.build(tmp_path, "decay")  # no state machine: random sequences find something

    def random_findings(seed):
        return next(r for r in cf.conformance(fmu, seed=seed) if r.check == "random call sequences")
    first, again = random_findings(7), random_findings(7)
    assert first.verdict == cf.WRONG and first.findings == again.findings and first.calls == again.calls
    assert "of seed 7)" in first.findings[0] and first.calls


def test_ci_output_junit_and_json(probes, janus, tmp_path, capsys):
    bad, good = probes["OK_ON_UNKNOWN_VR"], janus.path("PID", 3)
    junit, report = tmp_path / "conformance.xml", tmp_path / "conformance.json"
    code = main(["validate", "--conformance", str(good), str(bad), "--junit", str(junit), "--json", str(report)])
    out = capsys.readouterr()
    assert code == 1 and "1 of 2 FMUs have problems" in out.err
    assert f"{bad} (CS): unknown value references: wrong status: get('Real', [99999" in out.out
    assert f"{good}: ok" in out.out
    root = ET.parse(junit).getroot()
    assert root.tag == "testsuites"
    suites = {s.get("name"): s for s in root.findall("testsuite")}
    assert set(suites) == {str(good), f"{good} (CS)", str(bad), f"{bad} (CS)"}
    for name, suite in suites.items():
        cases = suite.findall("testcase")
        assert int(suite.get("tests")) == len(cases) == (1 if "(" not in name else len(cf.CHECKS))
        assert int(suite.get("failures")) == sum(c.find("failure") is not None for c in cases)
        assert all(c.get("name") and c.get("classname") == name and float(c.get("time")) >= 0 for c in cases)
    failing = [c.get("name") for c in suites[f"{bad} (CS)"].findall("testcase") if c.find("failure") is not None]
    assert "unknown value references" in failing
    verdicts = json.loads(report.read_text())
    assert {(v["fmu"], v["interface"]) for v in verdicts} == {(str(good), ""), (str(good), "CS"),
                                                              (str(bad), ""), (str(bad), "CS")}
    assert all(v["verdict"] == "pass" for v in verdicts if v["fmu"] == str(good))


def _timing(args, tmp_path, capsys, name):
    report = tmp_path / f"{name}.json"
    code = main(["timing", *args, "--json", str(report), "--junit", str(tmp_path / f"{name}.xml")])
    capsys.readouterr()
    return code, json.loads(report.read_text())


def test_timing_agrees_with_the_profile_and_the_verdict_flips(janus, workdir, tmp_path, capsys):
    """What is measured depends on the host (a CPU hog beside the suite doubles a tail): the
    test holds the mechanism, not the host's speed: the verdict and the exit status follow the
    reported percentile against the budget, the same calls timed by `--profile` are of the same
    order of magnitude, and a budget a tenth of the measured median does not fit."""
    plant = janus.path("Plant", 2)
    code, alone = _timing([str(plant), "--period", "0.01", "--samples", "2000"], tmp_path, capsys, "plant")
    assert alone["loop"] == "compiled cycle"
    assert alone["fits"] == (alone["sample"]["p99.9"] <= 0.01 * 1e6) and code == (0 if alone["fits"] else 1)
    assert {"Plant: doStep", "Plant: fmi2GetInteger (2)", "Plant: fmi2SetReal (2)"} <= set(alone["calls"])
    code, system = _timing([str(workdir / "pid.toml"), "--samples", "2000"], tmp_path, capsys, "system")
    assert code == (0 if system["fits"] else 1) and set(system["components"]) >= {"plant", "pid1", "controller"}
    assert main(["run", str(workdir / "pid.toml"), "--profile", "--stop-time", "20", "--out", str(tmp_path / "run")]) == 0
    capsys.readouterr()
    import numpy as np
    profile = np.genfromtxt(tmp_path / "run" / "timing.csv", delimiter=",", names=True)
    step = float(np.median(profile["stepplant_us"][:-1]))
    cycle = float(np.median(profile["cycle_us"]))
    # the same calls timed by the same clock in other runs: the same order of magnitude
    for ours, theirs in ((alone["calls"]["Plant: doStep"]["p50"], step),
                         (system["calls"]["plant: doStep"]["p50"], step), (system["cycle"]["p50"], cycle)):
        assert theirs / 10 <= ours <= theirs * 10, (ours, theirs)
    tight = alone["sample"]["p50"] / 10e6  # s: no run's p99.9 falls below a tenth of a median
    code, blown = _timing([str(plant), "--period", f"{tight!r}", "--step", "0.01", "--samples", "2000"],
                          tmp_path, capsys, "tight")
    assert code == 1 and not blown["fits"] and blown["verdict"].startswith(f"does not fit {tight * 1e3:g} ms")
    suite = ET.parse(tmp_path / "tight.xml").getroot().find("testsuite")
    assert suite.get("failures") == "1" and suite.find("testcase/failure") is not None


def test_timing_with_inputs_from_a_file(tmp_path, capsys):
    fmu = testfmus.build(tmp_path, "decay")
    csv = tmp_path / "in.csv"
    csv.write_text("time,u\n0,0\n0.5,1\n1,-1\n")
    code, report = _timing([str(fmu), "--inputs", str(csv), "--samples", "500"], tmp_path, capsys, "decay")
    assert code == 0 and report["loop"] == "compiled cycle" and report["period"] == 0.01  # its default step
    assert {"Decay: fmi2SetReal (1)", "Decay: fmi2GetReal (1)", "Decay: doStep"} <= set(report["calls"])
    csv.write_text("time,nothing\n0,0\n")
    assert main(["timing", str(fmu), "--inputs", str(csv)]) == 2
    assert "'nothing' is no input of Decay.fmu" in capsys.readouterr().err


#: what the Reference FMUs (v0.0.41) really do against FMI 3.0.2, and nothing else: in Model
#: Exchange fmi3UpdateDiscreteStates answers OK outside Event Mode (§3.2); in Co-Simulation
#: fmi3EnterEventMode answers OK in Step Mode although eventModeUsed is false (§4.2.1); fmi3Set*
#: answers OK in Terminated, which an fmi3Error leads to (§2.3)
AFTER_AN_ERROR = r"set\(.*\) in state (Terminated|Error) returned 0"
TRUE_NON_CONFORMANCES = {
    "ME": rf"^(update_discrete\(\) in state (Instantiated|Initialization|ContinuousTime|Terminated|Error) "
          rf"returned 0|{AFTER_AN_ERROR})",
    "CS": rf"^(enter_event\(\) in state StepComplete returned 0|{AFTER_AN_ERROR})",
}


@pytest.fixture(scope="module")
def reference_verdicts(reference_fmus) -> dict:
    """The conformance suite's results on each Reference FMU, run once for the tests below."""
    return {path: cf.conformance(path) for path in reference_fmus}


def test_the_reference_fmus_verdicts_are_their_true_non_conformances(reference_fmus, reference_verdicts):
    """The conformance suite on the Modelica Association's Reference FMUs: the FMI 2 ones pass
    every check; the FMI 3 ones fail only for what they really do against the standard, and
    every interface fails the wrong-state check for it. Values they compute as NaN from a NaN
    input are advice (this project's rule), not a failure."""
    import re
    failures, wrong_state = [], set()
    for path in reference_fmus:
        for r in reference_verdicts[path]:
            if r.verdict == cf.PASS:
                continue
            version = path.parent.name
            if version == "fmi2" or r.verdict != cf.WRONG:
                failures.append(f"{version}/{path.name} ({r.interface}) {r.check}: {r.verdict} {r.findings[:2]}")
                continue
            failures += [f"{version}/{path.name} ({r.interface}) {r.check}: {f}" for f in r.findings
                         if not re.match(TRUE_NON_CONFORMANCES[r.interface], f)]
            if r.check == "calls in the wrong state":
                wrong_state.add((path.name, r.interface))
    assert not failures, "\n".join(failures)
    fmi3 = [p for p in reference_fmus if p.parent.name == "fmi3" and p.stem != "Clocks"]  # Clocks: SE only
    assert wrong_state == {(p.name, i) for p in fmi3 for i in ("CS", "ME")}


def test_advice_is_not_a_failure(reference_fmus, reference_verdicts):
    """Feedthrough passes a NaN input through to its output with OK: no FMI clause forbids it,
    so it is advice in a category of its own."""
    fmu = next(p for p in reference_fmus if p.parent.name == "fmi2" and p.stem == "Feedthrough")
    results = {(r.interface, r.check): r for r in reference_verdicts[fmu]}
    r = results[("CS", "inputs at bounds, NaN and Inf")]
    assert r.verdict == cf.PASS and r.advice and "= nan with status 0" in r.advice[0]
    assert "robocosim's rule" in r.advice[0]


def _wrong_machine(fmu: Path, target: Path) -> Path:
    """The FMU with its binary's ELF header saying AArch64 (EM_AARCH64 = 183)."""
    import zipfile
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename.endswith(".so"):
                data = data[:18] + (183).to_bytes(2, "little") + data[20:]
            dst.writestr(item, data)
    return target


def test_an_unreadable_fmu_gets_its_verdict_and_the_batch_goes_on(janus, tmp_path, monkeypatch, capsys):
    """Not a zip, a modelDescription.xml with entities, a binary for another machine: each gets
    its verdict, the FMUs after them are still checked, the relative --junit lands where it was
    asked for (FMPy's failed load once left the process in its temporary folder)."""
    import zipfile
    monkeypatch.chdir(tmp_path)
    (tmp_path / "text.fmu").write_text("not a zip")
    with zipfile.ZipFile(tmp_path / "entities.fmu", "w") as z:
        z.writestr("modelDescription.xml", '<?xml version="1.0"?><!DOCTYPE a [<!ENTITY e "x">]>'
                   '<fmiModelDescription fmiVersion="2.0" modelName="&e;" guid="{x}"/>')
    arm = _wrong_machine(janus.path("PID", 2), tmp_path / "arm.fmu")
    good = janus.path("PID", 2)
    code = main(["validate", "--conformance", "text.fmu", "entities.fmu", str(arm), str(good),
                 "--junit", "out.xml", "--json", "out.json"])
    out = capsys.readouterr()
    assert code == 1 and "internal error" not in out.err and "3 of 4 FMUs have problems" in out.err
    assert Path.cwd() == tmp_path
    assert f"{good}: ok" in out.out
    report = json.loads((tmp_path / "out.json").read_text())
    verdicts = {(Path(r["fmu"]).name, r["check"]): r for r in report}
    for name in ("text.fmu", "entities.fmu", "arm.fmu"):
        assert verdicts[(name, "validate")]["verdict"] != cf.PASS, name
        assert verdicts[(name, "validate")]["findings"], name
    assert "not a zip" in verdicts[("text.fmu", "validate")]["findings"][0]
    ET.parse(tmp_path / "out.xml")


def test_the_json_validate_entry_holds_only_its_own_findings(probes, tmp_path, capsys):
    report = tmp_path / "r.json"
    assert main(["validate", "--conformance", str(probes["OK_ON_UNKNOWN_VR"]), "--json", str(report)]) == 1
    entries = json.loads(report.read_text())
    assert next(e for e in entries if e["check"] == "validate")["findings"] == []


def test_timing_of_an_fmu_without_inputs(reference_fmus, tmp_path, capsys):
    """BouncingBall has outputs and no input: each sample reads its outputs (as many as its
    model description lists, read by FMPy) and steps; there is nothing to write."""
    import fmpy
    ball = next(p for p in reference_fmus if p.stem == "BouncingBall" and p.parent.name == "fmi2")
    outputs = [v for v in fmpy.read_model_description(str(ball)).modelVariables if v.causality == "output"]
    code, report = _timing([str(ball), "--period", "0.01", "--samples", "100"], tmp_path, capsys, "ball")
    assert code in (0, 1) and report["samples"] == 100
    assert {"BouncingBall: doStep", f"BouncingBall: fmi2GetReal ({len(outputs)})"} == set(report["calls"])


@pytest.mark.parametrize("args, message", [
    (["--samples", "0"], "argument --samples: must be a positive whole number, not '0'"),
    (["--samples", "-5"], "argument --samples: must be a positive whole number, not '-5'"),
    (["--percentile", "150"], "argument --percentile: must be a percentile in (0, 100], not '150'"),
    (["--percentile", "nan"], "argument --percentile: must be a percentile in (0, 100], not 'nan'"),
])
def test_timing_refuses_bad_arguments_in_one_sentence(reference_fmus, capsys, args, message):
    """The project's rule for bad input: one sentence naming what is wrong, exit 2."""
    dahlquist = next(p for p in reference_fmus if p.stem == "Dahlquist" and p.parent.name == "fmi2")
    try:
        code = main(["timing", str(dahlquist), *args])
    except SystemExit as e:  # argparse's usage error
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and message in err and "internal error" not in err, err


def test_timing_of_a_file_that_is_no_fmu_is_bad_input_as_in_run(tmp_path, capsys):
    junk = tmp_path / "junk.fmu"
    junk.write_text("not a zip\n")
    for command in ("run", "timing"):
        extra = ["--out", str(tmp_path / "out")] if command == "run" else []
        code = main([command, str(junk), *extra])
        err = capsys.readouterr().err
        assert code == 2 and len(err.splitlines()) == 1 and "not a readable FMU" in err, (command, err)


@pytest.mark.parametrize("command", ["validate", "timing"])
def test_reports_go_to_a_folder_ci_has_not_made_yet(reference_fmus, tmp_path, capsys, command):
    """The CI recipe of docs/conformance.md writes --junit reports/x.xml in a fresh checkout:
    the folder is made, as pytest's --junitxml makes it. A report that cannot be written at all
    is bad input, said before the checks run rather than as an internal error after them."""
    dahlquist = next(p for p in reference_fmus if p.stem == "Dahlquist" and p.parent.name == "fmi2")
    extra = ["--samples", "10"] if command == "timing" else []
    xml, report = tmp_path / "reports" / "x.xml", tmp_path / "reports" / "deeper" / "x.json"
    assert main([command, str(dahlquist), *extra, "--junit", str(xml), "--json", str(report)]) == 0
    assert ET.parse(xml).getroot().find("testsuite") is not None and json.loads(report.read_text())
    capsys.readouterr()
    (tmp_path / "file").write_text("")
    code = main([command, str(dahlquist), *extra, "--junit", str(tmp_path / "file" / "x.xml")])
    out, err = capsys.readouterr()
    assert code == 2 and len(err.splitlines()) == 1 and "--junit" in err and "internal error" not in err, err
    assert out == ""  # refused before any check or measurement


def test_timing_of_an_ssp_package_measures_the_components_its_ssd_lists(workdir, tmp_path, capsys):
    """`cosim run` and `cosim.load` take an SSP package wherever they take a system file; timing
    read one as TOML and said "cannot read it ('utf-8' codec can't decode byte ...)". The
    components are those FMPy's reading of the package's SystemStructure.ssd lists."""
    from fmpy.ssp.ssd import read_ssd
    package = tmp_path / "janus.ssp"
    assert main(["export-ssp", str(workdir / "pid.toml"), "-o", str(package)]) == 0
    listed = {e.name for e in read_ssd(str(package)).system.elements}
    code, report = _timing([str(package), "--samples", "10"], tmp_path, capsys, "ssp")
    assert code in (0, 1) and report["samples"] == 10
    assert set(report["components"]) == listed


@pytest.mark.parametrize("command", ["run", "timing"])
def test_a_zip_or_binary_file_named_as_no_package_is_said_so(reference_fmus, tmp_path, capsys, command):
    """A path that is neither .fmu nor .ssp is read as a system file (TOML): a zip file (an FMU
    saved as .zip) or any binary said "cannot read it ('utf-8' codec can't decode byte 0x8f ...)".
    TOML is UTF-8 text (toml.io, v1.0.0: "A TOML file must be a valid UTF-8 encoded Unicode
    document"): the sentence says what the file is instead."""
    ball = next(p for p in reference_fmus if p.stem == "BouncingBall" and p.parent.name == "fmi2")
    zipped = tmp_path / "BouncingBall.zip"
    zipped.write_bytes(ball.read_bytes())
    binary = tmp_path / "noise.toml"
    binary.write_bytes(bytes(range(128, 256)) * 4)
    for target, message in ((zipped, "a zip file, not a system file (TOML): an FMU is named *.fmu, "
                                     "an SSP package *.ssp"),
                            (binary, "not a system file: TOML is UTF-8 text, and this is not")):
        extra = ["--out", str(tmp_path / "out")] if command == "run" else ["--samples", "10"]
        code = main([command, str(target), *extra])
        err = capsys.readouterr().err
        assert code == 2 and len(err.splitlines()) == 1 and message in err, err
        assert "codec" not in err and "internal error" not in err, err


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_timing_of_an_fmu_that_ends_the_simulation_reports_the_samples_it_made(reference_fmus, tmp_path, capsys,
                                                                               version):
    """Stair asks to terminate at t = 9 s (FMI 2: fmi2Discard with fmi2Terminated, FMI 3:
    terminateSimulation), which `cosim run` and FMPy take as the run's end. `cosim timing
    Stair.fmu --period 0.001` (10 000 samples, 10 s) printed that as an error and exit 1 with no
    figure at all. Its doSteps are FMPy's: one per row of fmpy.simulate_fmu at the same step
    but the first."""
    import fmpy
    stair = next(p for p in reference_fmus if p.stem == "Stair" and p.parent.name == version)
    theirs = fmpy.simulate_fmu(str(stair), output_interval=1e-3, stop_time=10.0)
    assert theirs["time"][-1] < 10.0  # it did end early
    code, report = _timing([str(stair), "--period", "1", "--step", "0.001"], tmp_path, capsys, "stair")
    assert code == 0 and report["fits"]  # a 1 s budget
    assert report["samples"] == len(theirs) - 1
    assert "asked to terminate" in report["ended"] and f"t = {theirs['time'][-1]:g} s" in report["ended"]
    main(["timing", str(stair), "--period", "1", "--step", "0.001"])
    out, err = capsys.readouterr()
    assert err == "" and "asked to terminate the simulation" in out and "verdict: fits 1000 ms" in out, (out, err)
