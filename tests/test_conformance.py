"""`cosim validate --conformance` and `cosim timing`: our FMUs pass every check; FMUs written
for the test with planted defects are each found with the right verdict while the other checks
still run; the seed replays; JUnit XML and JSON for CI; the timing figures agree with
`cosim run --profile` and the budget verdict flips with the period."""
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

import testfmus
from cosim import conformance as cf
from cosim.cli import main

ROOT = Path(__file__).resolve().parent.parent


def test_every_robocosim_fmu_passes_every_check(janus):
    results = [r for p in janus.paths for r in cf.conformance(p)]
    assert {r.interface for r in results} == {"CS", "ME"}  # the Plant has both
    assert len(results) == len(cf.CHECKS) * (len(janus.paths) + 2)
    failed = [f"{Path(r.fmu).name} ({r.interface}) {r.check}: {r.verdict} {r.findings[:2]}"
              for r in results if r.verdict != cf.PASS]
    assert not failed, "\n".join(failed)


@pytest.fixture(scope="module")
def probes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("probes")
    defects = ["SEGV_IN_WRONG_STATE", "HANG_IN_DO_STEP", "OK_ON_UNKNOWN_VR", "LEAK"]
    return {None: testfmus.build(tmp, "probe"),
            **{d: testfmus.build(tmp, "probe", [f"-D{d}"]) for d in defects}}


@pytest.mark.parametrize("defect, check, verdict", [
    (None, None, None),
    ("SEGV_IN_WRONG_STATE", "calls in the wrong state", cf.CRASH),
    ("HANG_IN_DO_STEP", "a whole run", cf.HANG),
    ("OK_ON_UNKNOWN_VR", "unknown value references", cf.WRONG),
    ("LEAK", "repeated instantiation (leaks)", cf.LEAK),
])
def test_a_planted_defect_is_found_and_the_run_goes_on(probes, defect, check, verdict):
    results = cf.conformance(probes[defect], timeout=2.0)
    assert [r.check for r in results] == [name for name, _ in cf.CHECKS]  # every check has a verdict
    verdicts = {r.check: r for r in results}
    if defect is None:  # a hand-written FMU that follows the standard: nothing to find
        assert all(r.verdict == cf.PASS for r in results), [(r.check, r.findings) for r in results]
        return
    assert verdicts[check].verdict == verdict, verdicts[check]
    if verdict == cf.CRASH:
        assert "SIGSEGV" in verdicts[check].findings[0]
    if verdict == cf.HANG:
        assert verdicts[check].findings == ["no answer within 2 s"]
    if verdict == cf.LEAK:
        assert "bytes per instance are not freed by fmi2FreeInstance" in verdicts[check].findings[0]
    # the checks that do not touch the defect still pass
    assert verdicts["instantiate and free"].verdict == cf.PASS
    assert verdicts["NULL arrays and wrong counts"].verdict == cf.PASS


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
    plant = janus.path("Plant", 2)
    code, alone = _timing([str(plant), "--period", "0.01", "--samples", "2000"], tmp_path, capsys, "plant")
    assert code == 0 and alone["fits"] and alone["loop"] == "compiled cycle"
    assert {"Plant: doStep", "Plant: fmi2GetInteger (2)", "Plant: fmi2SetReal (2)"} <= set(alone["calls"])
    code, system = _timing([str(workdir / "pid.toml"), "--samples", "2000"], tmp_path, capsys, "system")
    assert code == 0 and set(system["components"]) >= {"plant", "pid1", "controller"}
    assert main(["run", str(workdir / "pid.toml"), "--profile", "--stop-time", "20", "--out", str(tmp_path / "run")]) == 0
    capsys.readouterr()
    import numpy as np
    profile = np.genfromtxt(tmp_path / "run" / "timing.csv", delimiter=",", names=True)
    step = float(np.median(profile["stepplant_us"][:-1]))
    cycle = float(np.median(profile["cycle_us"]))
    # the same calls timed by the same clock: the same order of magnitude, on a noisy host
    for ours, theirs in ((alone["calls"]["Plant: doStep"]["p50"], step),
                         (system["calls"]["plant: doStep"]["p50"], step), (system["cycle"]["p50"], cycle)):
        assert theirs / 3 <= ours <= theirs * 3, (ours, theirs)
    tight = alone["sample"]["p99.9"] / 2e6  # a budget below the measured p99.9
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
