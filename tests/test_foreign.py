"""Anyone's FMU in our master, against fmpy.simulate_fmu on the same grid: FMUs that ask to
terminate, ports of every FMI 3 type and arrays, String and Enumeration start values, start
values of states and outputs, model exchange with events, inputs from a CSV file, lenient
loading, `cosim validate` on all of them. The FMUs are tests/testfmus.py's."""
import textwrap

import fmpy
import numpy as np
import pytest
from fmpy.util import read_csv

import testfmus
from cosim.core import master
from cosim.cli import main
from cosim.core.component import ComponentError, ConfigurationError
from cosim.core.fmu import FMU
from cosim.core.results import Results
from cosim.files.scenario import Command, Scenario
from cosim.fmi.validate import validate


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("foreign")
    return {n: testfmus.build(tmp, n) for n in testfmus.FMUS}


def same(a, b, tol=1e-12):
    """Equal to round-off: FMPy's step is the difference of two communication points (k h and
    (k+1) h), ours is h itself."""
    return np.max(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))) <= tol


def run(fmu, starts, h, stop, record, native=True):
    comp = FMU(fmu).instantiate("m", starts)
    try:
        return master.Sampler({"m": comp}, [], h, native=native).run(stop, [("m", r) for r in record])
    except master.RunError as e:
        return e


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
@pytest.mark.parametrize("name, t_end, how", [
    ("decay", 0.5, "fmi2DoStep: fmi2Discard, fmi2Terminated"),
    ("kinds", 0.55, "fmi3DoStep: terminateSimulation")])
def test_a_terminate_request_ends_the_run_cleanly_as_in_fmpy(fmus, name, t_end, how, native):
    out = "x" if name == "decay" else "total"
    e = run(fmus[name], {"t_end": t_end}, 0.1, 1.0, [out], native)
    assert isinstance(e, master.RunError) and e.exit_status == 0
    assert str(e).startswith(f"m asked to terminate the simulation ({how}) at t = ")
    theirs = fmpy.simulate_fmu(str(fmus[name]), stop_time=1.0, step_size=0.1, output_interval=0.1,
                               start_values={"t_end": t_end}, output=[out])
    assert len(e.results) == len(theirs) < 11
    assert np.array_equal(e.results.time, theirs["time"])
    assert same(e.results[f"m.{out}"], theirs[out])


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_a_terminate_request_at_a_sample_is_stamped_with_its_time_as_in_fmpy(fmus, native):
    """Decay with t_end = 0.55 s and h = 0.05 s: its clock, a sum of eleven steps, is
    0.5499999999999999 when the next step asks to terminate. The row at the stop is at the
    sample's time, 0.55 s, as FMPy records both (never a time before the row above it)."""
    e = run(fmus["decay"], {"t_end": 0.55}, 0.05, 1.0, ["x"], native)
    assert isinstance(e, master.RunError) and e.exit_status == 0 and str(e).endswith(" at t = 0.55 s")
    theirs = fmpy.simulate_fmu(str(fmus["decay"]), stop_time=1.0, step_size=0.05, output_interval=0.05,
                               start_values={"t_end": 0.55}, output=["x"])
    assert np.array_equal(e.results.time, theirs["time"]) and list(theirs["time"][-2:]) == [0.55, 0.55]
    assert same(e.results["m.x"], theirs["x"])


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_an_fmi3_early_return_ends_the_run_at_the_fmus_time_as_in_fmpy(fmus, tmp_path, native):
    """Kinds built to end a step across t_end = 0.55 s there, with earlyReturn (and
    terminateSimulation): the last row is at its lastSuccessfulTime, 0.55 s, as FMPy records
    it (which takes an early return only where allowed), not at the step's end, 0.6 s."""
    early = testfmus.build(tmp_path, "kinds", ["-DEARLY_RETURN"])
    e = run(early, {"t_end": 0.55}, 0.1, 1.0, ["total"], native)
    assert isinstance(e, master.RunError) and e.exit_status == 0
    assert str(e) == "m asked to terminate the simulation (fmi3DoStep: terminateSimulation) at t = 0.55 s"
    theirs = fmpy.simulate_fmu(str(early), stop_time=1.0, step_size=0.1, output_interval=0.1,
                               start_values={"t_end": 0.55}, output=["total"], early_return_allowed=True)
    assert theirs["time"][-1] == 0.55 and len(e.results) == len(theirs)
    assert same(e.results.time, theirs["time"]) and same(e.results["m.total"], theirs["total"])


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_commands_due_at_one_sample_run_in_time_order_in_either_loop(fmus, janus, native):
    """Due at sample 41 (h = 10 ms): at 0.405 s a set of Joint's GearRatio (a Real, which the
    compiled cycle makes itself), at 0.41 s one of Kinds' Binary blob_in (a type it leaves to
    Python). Both are refused (a fixed parameter; 65 bytes where Kinds holds 64): the first in
    time is the one that ends the run, in the compiled cycle as in the Python loop."""
    sc = Scenario(None, None, "generator", [Command(0.405, set={"j.GearRatio": 50.0}),
                                            Command(0.41, set={"k.blob_in": "00" * 65})])
    comps = {"j": FMU(janus.path("Joint", 2)).instantiate("j"), "k": FMU(fmus["kinds"]).instantiate("k")}
    with pytest.raises(master.RunError) as e:
        master.Sampler(comps, [], 0.01, native=native).run(1.0, [("j", "Position"), ("k", "total")], sc)
    assert str(e.value).startswith("at t = 0.41 s: j: fmi2SetReal returned fmi2Error")
    assert len(e.value.results) == 41


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_a_failed_get_is_named_alike_in_either_loop(tmp_path, native):
    """Decay built so that fmi2GetReal fails once its input u is above 5; a.x -> b.u, and a.u
    set to 9 at 0.3 s: the run ends there with the FMI function's name alone in both loops
    (the compiled cycle's per-op labels, which count the values for --profile, are not names)."""
    fmu = FMU(testfmus.build(tmp_path, "decay", ["-DGET_FAILS_ABOVE=5"]))
    sc = Scenario(None, None, "generator", [Command(0.3, set={"a.u": 9.0})])
    comps = {"a": fmu.instantiate("a"), "b": fmu.instantiate("b")}
    with pytest.raises(master.RunError) as e:
        master.Sampler(comps, [("a", "x", "b", "u")], 0.05, native=native).run(1.0, [("b", "x")], sc)
    assert str(e.value).startswith("at t = 0.3 s: a: fmi2GetReal returned fmi2Error")
    assert len(e.value.results) == 6


def test_cosim_run_says_who_asked_to_terminate_and_exits_0(fmus, tmp_path, capsys):
    code = main(["run", str(fmus["decay"]), "--start-values", "t_end=0.25", "--stop-time", "1",
                 "--step", "0.05", "--out", str(tmp_path / "o")])
    out = capsys.readouterr().out
    assert code == 0
    assert "Decay asked to terminate the simulation (fmi2DoStep: fmi2Discard, fmi2Terminated) at t = 0.25 s" in out
    assert Results.read_csv(tmp_path / "o" / "results.csv").time[-1] == 0.25


def test_every_fmi3_type_and_arrays(fmus):
    starts = {"mode": "down", "label": "L", "g32": 0.25, "n_in": 2 ** 40, "b_in": 200,
              "text_in": "xyz", "blob_in": "0a0b0c", "u": [1.0, 0.5, 0.25], "s[2]": 10.0}
    record = ["y32", "n_out", "b_out", "s[1]", "s[2]", "s[3]", "total"]
    ours = run(fmus["kinds"], starts, 0.1, 1.0, record)
    theirs = fmpy.simulate_fmu(str(fmus["kinds"]), stop_time=1.0, step_size=0.1, output_interval=0.1,
                               start_values={**{k: v for k, v in starts.items() if k != "s[2]"},
                                             "mode": 2, "s": [0.0, 10.0, 0.0]},
                               output=["y32", "n_out", "b_out", "s", "total"])
    assert np.array_equal(ours["m.y32"], theirs["y32"]) and ours["m.y32"][0] == 0.5
    assert np.array_equal(ours["m.b_out"], theirs["b_out"]) and ours["m.b_out"][0] == 55
    assert np.array_equal(ours["m.n_out"], theirs["n_out"].astype(float))
    for k in (1, 2, 3):
        assert same(ours[f"m.s[{k}]"], theirs["s"][:, k - 1])
    assert same(ours["m.total"], theirs["total"])
    comp = FMU(fmus["kinds"]).instantiate("k", starts)  # what the results cannot hold
    comp.initialize(0.0, 0.1)
    comp.step(0.0, 0.1)
    assert comp.get("n_out") == 2 ** 40 + 1  # exactly: an Int64, not a float
    assert comp.get("text_out", "blob_out", "mode") == ["L:xyz", bytes.fromhex("0c0b0a"), 2]
    comp.set(text_in="é", blob_in=b"\x00\x01")
    assert comp.get("text_out", "blob_out") == ["L:é", b"\x01\x00"]
    comp.terminate()


@pytest.mark.parametrize("starts, message", [
    ({"mode": "sideways"}, "mode is an Enumeration of up, down, not 'sideways'"),
    ({"mode": 3}, "mode = 3 is no item of its Enumeration (up=1, down=2)"),
    ({"b_in": 256}, "b_in = 256 is outside the range [0, 255] of an FMI UInt8"),
    ({"g32": 1e39}, "g32 = 1e+39 is beyond the range of a Float32"),
    ({"label": 3}, "label is a String, not 3"),
    ({"y32": 1.0}, "'y32' is an output with initial=\"calculated\""),
    ({"u": [1.0, 2.0]}, "has no variable 'u'"),
])
def test_start_values_are_checked_against_the_fmu(fmus, starts, message):
    with pytest.raises(ConfigurationError, match="^k: ") as e:
        FMU(fmus["kinds"]).instantiate("k", starts)
    assert message in str(e.value)


def test_string_and_enumeration_parameters_fmi2(fmus):
    for mode in ("growth", 2):
        comp = FMU(fmus["decay"]).instantiate("d", {"mode": mode, "label": "FMI is awesome!"})
        comp.initialize(0.0, 0.01)
        assert comp.get("mode", "label") == [2, "FMI is awesome!"]
        assert comp.get("note") == "FMI is awesome! x=1.000"
        comp.terminate()


@pytest.mark.parametrize("name, starts, record, kind", [
    ("decay", {"x": 3.0, "k": 0.5}, ["x"], "CoSimulation"),      # an output with initial exact
    ("bounce", {"h": 2.0, "v": 1.0}, ["h", "v"], "ModelExchange"),  # two states
])
def test_start_values_of_states_and_outputs_change_the_run_as_in_fmpy(fmus, name, starts, record, kind):
    ours = run(fmus[name], starts, 0.01, 1.0, record)
    default = run(fmus[name], {}, 0.01, 1.0, record)
    theirs = fmpy.simulate_fmu(str(fmus[name]), fmi_type=kind, solver="Euler", stop_time=1.0,
                               step_size=0.01, output_interval=0.01, record_events=False,
                               start_values=starts)
    for r in record:
        assert ours[f"m.{r}"][0] == starts[r] != default[f"m.{r}"][0]
        assert same(ours[f"m.{r}"], theirs[r])


def test_model_exchange_with_state_and_time_events_as_in_fmpy(fmus):
    ours = run(fmus["bounce"], {"e": 0.8}, 0.01, 3.0, ["h", "v", "bounces"])
    theirs = fmpy.simulate_fmu(str(fmus["bounce"]), fmi_type="ModelExchange", solver="Euler",
                               stop_time=3.0, step_size=0.01, output_interval=0.01,
                               record_events=False, start_values={"e": 0.8})
    assert len(ours) == len(theirs) == 301
    for v in ("h", "v", "bounces"):
        assert same(ours[f"m.{v}"], theirs[v])
    assert ours["m.bounces"][-1] >= 3                     # state events
    k = int(round(0.35 / 0.01))                           # the kick at t = 0.35 s: a time event
    assert ours["m.v"][k] - ours["m.v"][k - 1] == pytest.approx(2.0 - 9.81 * 0.01, abs=1e-9)


def test_model_exchange_fmi2_and_fmi3_on_our_plant_as_in_fmpy(janus, fmi):
    path = next(p for p in janus.paths if p.name == f"Plant_fmi{fmi}.fmu")
    starts = {"voltage[1]": 5.0, "voltage[2]": -3.0}
    comp = FMU(path, interface="ModelExchange").instantiate("p", starts)
    ours = master.Sampler({"p": comp}, [], 1e-4).run(0.05, [("p", "q[1]"), ("p", "qd[2]")])
    theirs = fmpy.simulate_fmu(str(path), fmi_type="ModelExchange", solver="Euler", stop_time=0.05,
                               step_size=1e-4, output_interval=1e-4, record_events=False,
                               start_values=starts)
    assert same(ours["p.q[1]"], theirs["q[1]"]) and same(ours["p.qd[2]"], theirs["qd[2]"])
    assert abs(ours["p.q[1]"][-1]) > 0.05  # it moved


def test_clocked_co_simulation_is_refused_clearly(tmp_path):
    md = (testfmus.DATA / "kinds.xml").read_text().replace(
        "  </ModelVariables>",
        '    <Clock name="tick" valueReference="20" causality="input" variability="discrete" intervalVariability="triggered"/>\n  </ModelVariables>')
    fmu = testfmus.build(tmp_path, "kinds", description=md)
    with pytest.raises(ComponentError, match="has clocks \\(tick\\): clocked co-simulation"):
        FMU(fmu)


def test_a_csv_drives_the_inputs_as_fmpy_input_does(fmus, tmp_path, capsys):
    csv = tmp_path / "in.csv"
    csv.write_text("time,u\n0,0\n0.3,1\n0.3,2\n0.7,-1\n1,0.5\n")
    code = main(["run", str(fmus["decay"]), "--input", str(csv), "--start-values", "k=3", "--stop-time", "1",
                 "--step", "0.05", "--out", str(tmp_path / "o")])
    assert code == 0, capsys.readouterr().err
    ours = Results.read_csv(tmp_path / "o" / "results.csv")
    theirs = fmpy.simulate_fmu(str(fmus["decay"]), stop_time=1, step_size=0.05, output_interval=0.05,
                               input=read_csv(str(csv)), start_values={"k": 3})
    assert np.array_equal(ours.time, theirs["time"])
    assert same(ours["x"], theirs["x"])
    # the compiled cycle ran it (schedule.c's table); the Python loop gives the same, to the bit
    import cosim
    from cosim.files import system
    spec = cosim.load(fmus["decay"], input=str(csv)).spec
    spec.components["Decay"].parameters["k"] = 3
    for native in (True, False):
        sampler = master.Sampler(system.instantiate(spec), spec.connections, 0.05, native=native)
        assert (sampler.native_cycle(spec.signals) is not None) == native
        assert np.array_equal(sampler.run(1.0, spec.signals).rows, ours.rows)


def test_cosim_run_of_a_reference_fmu_is_fmpys_run(reference_fmus, tmp_path, capsys):
    """Every Reference FMU with co-simulation, run as `cosim run X.fmu` with nothing else given:
    the start, stop and step (the DefaultExperiment's, else 0, start + 1 s and FMPy's step
    for the length), the columns named as FMPy names them, FMPy's values."""
    from fmpy.util import auto_interval
    for path in reference_fmus:
        md = fmpy.read_model_description(str(path))
        if md.coSimulation is None:
            continue
        label = f"{path.parent.name}/{path.name}"
        out = tmp_path / label.replace("/", "-")
        de = md.defaultExperiment
        start, stop = float(de.startTime or 0), float(de.stopTime)
        # Roberts's experiment is 1e8 s of a stiff model on a 1 ms internal step: no tool runs
        # that in a test; 0.1 s of it after its start time instead
        extra = ["--stop-time", f"{start + 0.1!r}", "--step", "1e-3"] if path.stem == "Roberts" else []
        stop = start + 0.1 if extra else stop
        code = main(["run", str(path), "--out", str(out), *extra])
        assert code == 0, (label, capsys.readouterr().err)
        ours = read_csv(str(out / "results.csv"))
        h = 1e-3 if extra else float(de.stepSize) if de.stepSize else auto_interval(stop - start)
        theirs = fmpy.simulate_fmu(str(path), output_interval=h, stop_time=stop)  # FMPy's defaults otherwise
        assert ours["time"][0] == theirs["time"][0] == start, label
        assert same(ours["time"], theirs["time"], 1e-9 * stop), label
        outputs = [v.name for v in md.modelVariables
                   if v.causality == "output" and v.type not in ("String", "Binary", "Clock")]
        assert {n.split("[")[0] for n in ours.dtype.names[1:]} == set(outputs), label
        for n in ours.dtype.names[1:]:
            base, _, index = n.partition("[")
            want = theirs[base] if not index else theirs[base][:, int(index.rstrip("]")) - 1]
            # FMPy's step is (k+1) h - k h: where an FMU divides it into fixed internal steps
            # (Roberts: 1 ms), the round-off can make one more or one fewer (4e-8 on Roberts)
            scale = max(1.0, float(np.max(np.abs(want.astype(float)))))
            assert same(ours[n], want, (1e-7 if extra else 1e-9) * scale), (label, n)
    capsys.readouterr()


def test_a_system_file_source_holds_discrete_inputs_and_interpolates_continuous_ones(fmus, tmp_path):
    (tmp_path / "in.csv").write_text("time,g,n\n0,0,5\n0.3,1,5\n0.3,1,9\n1,-1,12\n")
    system = tmp_path / "s.toml"
    system.write_text(textwrap.dedent(f"""
        period = 0.1
        stop_time = 1.0
        connections = ["inputs.g -> kinds.g32", "inputs.n -> kinds.n_in"]
        [components.kinds]
        fmu = "{fmus['kinds']}"
        [components.inputs]
        source = "in.csv"
        [record]
        signals = ["kinds.y32", "kinds.n_out"]
    """))
    assert main(["run", str(system), "--out", str(tmp_path / "o")]) == 0
    ours = Results.read_csv(tmp_path / "o" / "results.csv")
    signals = np.array([(0, 0, 5), (0.3, 1, 5), (0.3, 1, 9), (1, -1, 12)],
                       dtype=[("time", float), ("g32", float), ("n_in", np.int64)])
    theirs = fmpy.simulate_fmu(str(fmus["kinds"]), stop_time=1, step_size=0.1, output_interval=0.1,
                               input=signals, output=["y32", "n_out"])
    assert np.array_equal(ours.time, theirs["time"])
    # y32 = 2 g32 and n_out = n_in + steps feed through: our row at t_k has them after the
    # inputs of t_k are set, FMPy's after the step from t_(k-1), before the inputs of t_k
    assert np.array_equal(ours["kinds.y32"][:-1], theirs["y32"][1:])   # g linear, as Float32
    assert ours["kinds.y32"][1] == np.float32(2 * np.float32(1 / 3))
    assert np.array_equal(ours["kinds.n_out"][:-1] + 1, theirs["n_out"][1:])
    assert [ours["kinds.n_out"][k] - k for k in (2, 3, 4)] == [5, 9, 9]  # held from 0.3 s on


def test_a_malformed_but_runnable_fmu_runs_with_no_validate(tmp_path, capsys):
    bad = (testfmus.DATA / "decay.xml").read_text().replace('<Real start="2"/>', '<Real start="2" unit="N.m"/>')
    fmu = testfmus.build(tmp_path, "decay", description=bad)
    args = ["run", str(fmu), "--stop-time", "0.1", "--out", str(tmp_path / "o")]
    assert main(args) == 2  # refused before anything runs: bad input (docs/getting-started.md)
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and 'The unit "N.m" of variable "k"' in err and "--no-validate" in err
    assert main(args + ["--no-validate"]) == 0
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("cosim run: warning: Decay.fmu: modelDescription.xml fails")


def test_validate_passes_every_test_fmu(fmus, tmp_path):
    for name, fmu in fmus.items():
        assert validate(fmu) == [], name
    md = (testfmus.DATA / "kinds.xml").read_text().replace("<CoSimulation", "<ScheduledExecution")
    scheduled = testfmus.build(tmp_path, "kinds", description=md)
    notes = []
    assert validate(scheduled, notes=notes) == []
    assert notes == ["not simulated: Scheduled Execution only, which fmpy.simulate_fmu does not run"]
    assert main(["run", str(scheduled), "--stop-time", "1", "--out", str(tmp_path / "o")]) == 2  # refused: bad input


def test_a_failed_call_says_which_call_its_status_when_and_the_fmus_message(workdir, capsys):
    (workdir / "s.toml").write_text(textwrap.dedent("""
        [[command]]
        time = 0.5
        set = { "joint1.GearRatio" = 10.0 }
    """))
    code = main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "s.toml"),
                 "--out", str(workdir / "out"), "--stop-time", "1"])
    err = capsys.readouterr().err
    assert code == 1
    assert "at t = 0.5 s: joint1: fmi2SetReal returned fmi2Error; its last message: " in err


@pytest.mark.parametrize("column, value, message", [
    ("b_in", 300, "b_in = 300.0 is outside the range [0, 255] of an FMI UInt8"),
    ("b_in", -1, "b_in = -1.0 is outside the range [0, 255] of an FMI UInt8"),
    ("b_in", 2.5, "b_in is an Integer, not 2.5"),
])
def test_integer_inputs_beyond_their_type_are_refused(fmus, tmp_path, capsys, column, value, message):
    """A value of --input that the input's type cannot hold is refused as --start-values
    refuses it (exit 2, one line), never wrapped (UInt8 300 once became 44)."""
    csv = tmp_path / "in.csv"
    csv.write_text(f"time,{column}\n0,1\n0.5,{value}\n")
    code = main(["run", str(fmus["kinds"]), "--input", str(csv), "--stop-time", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err


def test_a_stop_time_off_the_grid_of_a_late_start_names_the_start(reference_fmus, tmp_path, capsys):
    """Roberts starts at 1e-5 s (its DefaultExperiment): 0.1 s is no whole number of 1 ms steps
    after that, and the message says from where it counts."""
    roberts = next(p for p in reference_fmus if p.parent.name == "fmi3" and p.stem == "Roberts")
    code = main(["run", str(roberts), "--stop-time", "0.1", "--step", "1e-3", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "the stop time 0.1 s is not the start time 1e-05 s plus a positive multiple of the period 0.001 s" in err


@pytest.mark.parametrize("label, theirs_h", [("fmi2/VanDerPol", 0.02), ("fmi3/BouncingBall", 0.004),
                                              ("fmi3/Feedthrough", 0.1), ("fmi3/StateSpace", 1.0)])
def test_the_default_step_is_the_default_experiments_not_fmpys(reference_fmus, tmp_path, capsys, label, theirs_h):
    """With no option our step is the DefaultExperiment's stepSize (else auto_interval); FMPy's
    simulate_fmu prefers FMI 3's fixedInternalStepSize and doubles the step until at most 1000
    steps remain. The grids differ; where they share a time, the values are the same."""
    path = next(p for p in reference_fmus if f"{p.parent.name}/{p.stem}" == label)
    assert main(["run", str(path), "--out", str(tmp_path)]) == 0, capsys.readouterr().err
    ours = read_csv(str(tmp_path / "results.csv"))
    theirs = fmpy.simulate_fmu(str(path))
    assert np.allclose(np.diff(theirs["time"]), theirs_h)
    de = fmpy.read_model_description(str(path)).defaultExperiment
    from fmpy.util import auto_interval
    h = float(de.stepSize) if de.stepSize else auto_interval(float(de.stopTime) - float(de.startTime or 0))
    assert np.allclose(np.diff(ours["time"]), h)
    shared = np.abs(theirs["time"] / h - np.round(theirs["time"] / h)) < 1e-6  # their times on our grid
    theirs = theirs[shared]
    k = np.round(theirs["time"] / h).astype(int)
    assert len(theirs) >= 2 and np.allclose(ours["time"][k], theirs["time"], atol=1e-12)
    for n in ours.dtype.names[1:]:
        base, _, index = n.partition("[")
        want = theirs[base] if not index else theirs[base][:, int(index.rstrip("]")) - 1]
        assert same(ours[n][k], want, 1e-9 * max(1.0, float(np.max(np.abs(want.astype(float)))))), (label, n)


@pytest.mark.parametrize("command", [["run"], ["timing", "--period", "0.01", "--samples", "10"]])
def test_an_fmu_of_scheduled_execution_only_is_refused_as_bad_input(reference_fmus, tmp_path, capsys, command):
    """The Reference FMUs' Clocks offers Scheduled Execution alone (FMI 3.0 §6), which no Sampler
    runs: refused before anything runs, one sentence, exit 2 (it was exit 1, a failure's status)."""
    clocks = next(p for p in reference_fmus if p.parent.name == "fmi3" and p.stem == "Clocks")
    out = ["--out", str(tmp_path / "out")] if command == ["run"] else []
    code = main([command[0], str(clocks), *command[1:], *out])
    err = capsys.readouterr().err
    assert code == 2 and len(err.splitlines()) == 1 and "offers only Scheduled Execution" in err, err
