"""The master algorithm: port order, Jacobi, the python-control LTI check, Table 2, and bad
input through the `cosim` command."""
import textwrap
from pathlib import Path

import numpy as np
import pytest

from cosim.core import master
from cosim.files import scenario, system
from cosim.cli import main
from cosim.core.component import ConfigurationError, Port, PythonComponent
from cosim.core.fmu import FMU
from conftest import edit

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"
H = 0.01


class Counter(PythonComponent):
    """Outputs k at sample k; no feedthrough."""

    def __init__(self, name):
        super().__init__(name, [Port("y", "Real", "output", start=0.0)])

    def step(self, t, h):
        super().step(t, h)
        self.values["y"] = round((t + h) / h)


class Sink(PythonComponent):
    def __init__(self, name):
        super().__init__(name, [Port("u", "Real", "input", start=-1.0)])
        self.seen = []

    def step(self, t, h):
        self.seen.append(self.values["u"])
        super().step(t, h)


@pytest.mark.parametrize("blocks", [0, 1, 3])
def test_port_order_has_no_lag_and_jacobi_one_sample_per_block(janus, fmi, blocks):
    """A value through a chain of feedthrough FMUs (ActuatorDemux: act -> Voltage)."""
    demux = FMU(janus.path("ActuatorDemux", fmi))
    results = {}
    for algorithm in (master.PORT_ORDER, master.JACOBI):
        comps = {"source": Counter("source"), "sink": Sink("sink")}
        chain = ["source.y"]
        for b in range(blocks):
            comps[f"d{b}"] = demux.instantiate(f"d{b}")
            chain += [f"d{b}.act[1]", f"d{b}.Voltage[1]"]
        chain.append("sink.u")
        connections = [tuple(chain[i].split(".")) + tuple(chain[i + 1].split("."))
                       for i in range(0, len(chain), 2)]
        sampler = master.Sampler(comps, connections, H, algorithm)
        sampler.run(0.2)
        results[algorithm] = np.array(comps["sink"].seen)
    k = np.arange(20)
    assert np.array_equal(results[master.PORT_ORDER], k)
    late = results[master.JACOBI]
    assert np.array_equal(late[blocks:], k[: 20 - blocks])  # k samples late through k blocks


def test_janus_cycle_order(janus, tmp_path):
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    comps = system.instantiate(spec)
    sampler = master.Sampler(comps, spec.connections, spec.period)
    order = [f"{c}.{p}" for c, p in sampler.order]
    # the card's readings first, then Joint -> SensorMux -> Controller -> PID -> ... -> Joint
    chain = ["plant.encoder[1]", "joint1.Position", "sensor.sensor[1]", "controller.Sen[1]",
             "pid1.Out", "controller.act[1]", "actuator.Voltage[1]", "joint1.VoltageActuator"]
    positions = [order.index(s) for s in chain]
    assert positions == sorted(positions)
    for c in comps.values():
        c.terminate()


def test_lti_closed_loop_matches_python_control(one_joint):
    """One joint, linear plant (no gravity, no Coulomb friction), PID of eq. (6), against the
    discrete closed loop of python-control: plant by c2d with zero-order hold, PID as a
    discrete transfer function, the controller's output applied in the sample it is computed."""
    import control
    import pinocchio as pin
    r = one_joint.robot
    kp, ki, kd = 20.0, 0.4, 5.0
    comps = {"plant": FMU(one_joint.plant).instantiate("plant"),
             "pid": FMU(one_joint.pid).instantiate("pid", {"Kp": kp, "Ki": ki, "Kd": kd, "u_min": -1e3,
                                                          "u_max": 1e3, "Ref": 1.0})}
    sampler = master.Sampler(comps, [("plant", "q[1]", "pid", "Sen"), ("pid", "Out", "plant", "voltage[1]")], H)
    res = sampler.run(5.0, [("plant", "q[1]")])
    d = r.drives[0]
    model = r.pinocchio_model()
    J = pin.crba(model, model.createData(), np.zeros(1))[0, 0]  # rotor included (armature)
    G, R, L, Kt, Kb, Fv = d["GearRatio"], d["R"], d["L"], d["Kt"], d["Kb"], d["Fv"]
    A = [[0, 1, 0], [0, -Fv / J, G * Kt / J], [0, -Kb * G / L, -R / L]]
    P = control.ss(A, [[0], [0], [1 / L]], [[1, 0, 0]], [[0]])
    Pd = control.c2d(P, H, "zoh")
    C = control.tf([kp + ki + kd, -kp - 2 * kd, kd], [1, -1, 0], H)
    loop = control.feedback(control.series(C, Pd), 1)
    t = np.arange(0, 5.0 + H / 2, H)
    _, y = control.forced_response(loop, t, np.ones_like(t))
    assert np.max(np.abs(res["plant.q[1]"] - y)) <= 1e-6
    assert res["plant.q[1]"][-1] == pytest.approx(1.0, abs=1e-3)  # and it did track the step


def run_janus(janus, name, tmp_path):
    spec = system.load(JANUS / name, fmu_dir=janus.paths[0].parent)
    sc = scenario.load(JANUS / "table2.toml")
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period)
    res = sampler.run(sc.stop_time, spec.desired + spec.measured, sc)
    return spec, sc, res


def test_table2_pidff_beats_pid_on_both_joints(janus, tmp_path):
    from cosim.core.results import tracking
    rms = {}
    for name in ("pid.toml", "pidff.toml"):
        spec, sc, res = run_janus(janus, name, tmp_path)
        desired = [f"{c}.{p}" for c, p in spec.desired]
        measured = [f"{c}.{p}" for c, p in spec.measured]
        # every target reached: 1 s after each move ends, within 5 mrad
        for cmd in sc.commands:
            k = int(round((cmd.time + cmd.duration + 1.0) / H))
            k = min(k, len(res) - 1)
            for j, target in enumerate(cmd.move_to):
                assert abs(res[measured[j]][k] - target) < 5e-3, (name, cmd)
        rms[name] = [s["rms"] for s in tracking(res, desired, measured)]
    assert all(ff < p for ff, p in zip(rms["pidff.toml"], rms["pid.toml"])), rms


# ------------------------------------------------------------------------ bad input


def run_cli(workdir, capsys, *extra):
    code = main(["run", str(workdir / "pid.toml"), "--out", str(workdir / "out"), "--stop-time", "1", *extra])
    err = capsys.readouterr().err.strip()
    return code, err


@pytest.mark.parametrize("old, new, message", [
    ('fmu = "PID_fmi2.fmu"', 'fmu = "NoSuch.fmu"', "FMU file not found"),
    ('"pid1.Out -> controller.Out[1]"', '"pid1.Output -> controller.Out[1]"', "pid1 has no port 'Output'"),
    ('"controller.Sen[1] -> pid1.Sen"', '"plant.encoder[1] -> pid1.Sen"', "type mismatch"),
    ('"joint2.Position -> sensor.Position[2]"', '"joint1.Position -> sensor.Position[2]", "joint2.Position -> sensor.Position[2]"',
     "sensor.Position[2] has two connections"),
    ('"controller.Ref[1] -> pid1.Ref"', '"controller.act[1] -> pid1.Ref"', "algebraic loop: "),
    ('period = 0.01', 'period = [', "malformed TOML"),
    ('Brake = false', 'Brake = 1.5', "Brake is a Boolean, not 1.5"),
    ('period = 0.01', 'period = -1', "period (s) must be a number > 0, not -1"),
])
def test_bad_system_files(workdir, capsys, old, new, message):
    edit(workdir / "pid.toml", old, new)
    code, err = run_cli(workdir, capsys)
    assert code == 2, err  # bad input, as the README says: exit 2, never 1 (a failure while running)
    assert message in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_algebraic_loop_names_the_cycle(workdir, capsys):
    edit(workdir / "pid.toml", '"controller.Ref[1] -> pid1.Ref"', '"controller.act[1] -> pid1.Ref"')
    code, err = run_cli(workdir, capsys)
    assert "pid1.Out -> controller.act[1] -> pid1.Out" in err or \
           "controller.act[1] -> pid1.Out -> controller.act[1]" in err


def test_fmu_failing_mid_run_keeps_the_results(workdir, capsys):
    from cosim.core.results import Results
    sc = workdir / "fail.toml"
    sc.write_text(textwrap.dedent("""
        [[command]]
        time = 0.5
        set = { "generator.duration" = 0.0, "generator.command" = 7 }
    """))
    code, err = run_cli(workdir, capsys, "--scenario", str(sc))
    assert code == 1
    assert "at t = 0.5 s" in err and "duration must be positive" in err and "51 samples" in err
    assert len(err.splitlines()) == 1
    res = Results.read_csv(workdir / "out" / "results.csv")
    assert len(res) == 51 and res.time[-1] == pytest.approx(0.5)


def test_missing_system_file(tmp_path, capsys):
    assert main(["run", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    assert "system file not found" in capsys.readouterr().err


def test_run_writes_results_plots_and_summary(workdir, capsys):
    code = main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "table2.toml"),
                 "--stop-time", "8", "--out", str(workdir / "out")])
    assert code == 0
    out = capsys.readouterr().out
    assert "RMS error" in out
    from fmpy.util import read_csv
    data = read_csv(str(workdir / "out" / "results.csv"))
    assert data.dtype.names[0] == "time" and len(data) == 801
    assert "generator.reference[1]" in data.dtype.names
    for f in ("positions.png", "errors.png", "summary.txt"):
        assert (workdir / "out" / f).stat().st_size > 0


@pytest.mark.parametrize("version", [2, 3])
def test_compiled_cycle_equals_the_python_loop(janus, version):
    """The native cycle makes the same FMI calls as the Python loop: the same numbers."""
    spec = system.load(JANUS / "pidff.toml", fmu_dir=janus.paths[0].parent)
    for c in spec.components.values():
        c.fmu = c.fmu.with_name(c.fmu.name.replace("_fmi2", f"_fmi{version}"))
    sc = scenario.load(JANUS / "table2.toml")
    record = spec.desired + spec.measured + spec.signals
    rows = {}
    for native in (True, False):
        sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=native)
        assert (sampler.native_cycle(record) is not None) == native
        rows[native] = sampler.run(8.0, record, sc).rows
    assert np.array_equal(rows[True], rows[False])


@pytest.mark.parametrize("version", [2, 3])
def test_the_compiled_cycle_runs_the_scenarios_commands_itself(janus, version, monkeypatch):
    """Table 2 to 40 s (moveTo at 5, 17, 28 and 38 s) and sets of gains, one due before the
    first sample, two at one sample, two a few picoseconds off the grid (within a billionth
    of a period of 7 s: at sample 700; beyond it after 7.5 s: at 751): the compiled cycle
    runs them all itself, one rc_run call for the whole run (with no wall-time limit), and
    its rows are the Python loop's, which calls each command as a function at its sample."""
    from cosim.core.native import NativeCycle
    from cosim.files.scenario import Command
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    for c in spec.components.values():
        c.fmu = c.fmu.with_name(c.fmu.name.replace("_fmi2", f"_fmi{version}"))
    sc = scenario.load(JANUS / "table2.toml")
    sc.commands += [Command(-1.0, set={"pid1.Kd": 0.05}), Command(3.005, set={"pid1.Kp": 20.0}),
                    Command(12.0, set={"pid2.Ki": 0.5, "pid2.Kp": 40.0}),
                    Command(7.0 + 5e-12, set={"pid1.Ki": 0.5}), Command(7.5 + 5e-11, set={"pid2.Kd": 0.1})]
    record = spec.desired + spec.measured + [("pid1", "Kp"), ("pid1", "Ki"), ("pid2", "Kd")]
    calls, run = [], NativeCycle.run

    def counted(self, *args, **kwargs):
        calls.append(args[1])
        return run(self, *args, **kwargs)
    monkeypatch.setattr(NativeCycle, "run", counted)
    monkeypatch.setattr(master, "PACED_SECONDS", None)
    rows = {}
    for native in (True, False):
        sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=native)
        rows[native] = sampler.run(40.0, record, sc)
    assert calls == [0]
    assert np.array_equal(rows[True].rows, rows[False].rows)
    ki, kd = rows[True]["pid1.Ki"], rows[True]["pid2.Kd"]
    assert ki[699] != 0.5 and ki[700] == 0.5 and kd[750] != 0.1 and kd[751] == 0.1


@pytest.mark.parametrize("far", [1e22, 2.0 ** 64 * 0.01], ids=["1e22s", "2^64periods"])
@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_a_command_after_the_run_never_runs_however_far_off(janus, native, far):
    """Commands due after the stop time are never made, in either loop: at 1e22 s (where a
    float's spacing is coarser than a period, so no count of periods reaches it exactly: the
    search for its sample ran for ever) and at 2^64 periods (a sample number no C long holds:
    it wrapped round to a negative one, and the compiled cycle made the set at t = 0)."""
    from cosim.files.scenario import Command, Scenario
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    sc = Scenario(None, None, "generator", [Command(0.5, set={"pid1.Kp": 35.0}), Command(far, set={"pid1.Kp": 99.0})])
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=native)
    kp = sampler.run(1.0, [("pid1", "Kp")], sc)["pid1.Kp"]
    assert len(kp) == 101 and kp[0] == spec.components["pid1"].parameters["Kp"]
    assert kp[49] == kp[0] and set(kp[50:]) == {35.0}


def test_the_sample_of_a_command_is_the_first_whose_time_is_due_however_far_off():
    """A command runs at the first sample whose time (start + k h) is due within a billionth
    of a period. Where float times are coarser than a period the search for it ran for ever
    (guarded only by the run's dropping commands after its end)."""
    import signal

    def first(due, t0, h, k=0):  # the definition, by counting
        while not due <= t0 + k * h + 1e-9 * h:
            k += 1
        return k
    for due, t0, h in [(0.3, 0, 0.1), (0.30000000001, 0, 0.1), (0.25, 0.05, 0.1), (0, 0, 0.01),
                       (-1, 0, 0.01), (1.0, 0.0, 0.001), (7.77, 1.23, 0.01), (100.0, 0.0, 1 / 3)]:
        assert master._due_sample(due, t0, h) == first(due, t0, h), (due, t0, h)
    signal.signal(signal.SIGALRM, lambda *_: pytest.fail("the search for a far sample did not end"))
    signal.alarm(10)
    try:
        for due, h in [(1e22, 0.01), (2.0 ** 70, 1e-3)]:
            k = master._due_sample(due, 0.0, h)
            assert due <= k * h + 1e-9 * h and not due <= (k - 1) * h + 1e-9 * h
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, signal.SIG_DFL)


@pytest.mark.parametrize("native", [True, False], ids=["compiled", "python"])
def test_a_second_run_of_a_sampler_whose_fmus_were_freed_is_refused_clearly(janus, native):
    """A run frees its FMUs' instances at its end (unless they are reusable, as a sweep's):
    running the Sampler again is a ConfigurationError that says so, not an AttributeError
    from deep inside."""
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period, native=native)
    assert len(sampler.run(0.1, [("plant", "q[1]")])) == 11
    with pytest.raises(ConfigurationError, match=r"^plant, .*: freed at the end of an earlier run "):
        sampler.run(0.2, [("plant", "q[1]")], start_time=0.1)


def test_system_file_with_a_python_component(janus, tmp_path):
    """A component written in Python sits in a system file beside FMUs, as the CAN gateway will."""
    fmu = janus.path("ActuatorDemux", 2)
    (tmp_path / "s.toml").write_text(textwrap.dedent(f"""
        period = 0.01
        connections = ["source.y -> demux.act[1]", "demux.Voltage[1] -> sink.u"]
        [components.source]
        python = "test_master:Counter"
        [components.demux]
        fmu = "{fmu}"
        [components.sink]
        python = "test_master:Sink"
        [record]
        signals = ["demux.Voltage[1]"]
    """))
    spec = system.load(tmp_path / "s.toml")
    comps = system.instantiate(spec)
    sampler = master.Sampler(comps, spec.connections, spec.period)
    assert sampler.native_cycle(spec.signals) is None  # Python components: the Python loop
    res = sampler.run(0.1, spec.signals)
    assert list(res["demux.Voltage[1]"]) == list(range(11))
    (tmp_path / "s.toml").write_text((tmp_path / "s.toml").read_text().replace("test_master:Sink", "nosuch:Thing"))
    with pytest.raises(system.SystemFileError, match="cannot load 'nosuch:Thing'"):
        system.instantiate(system.load(tmp_path / "s.toml"))


class Broken(Counter):
    def step(self, t, h):
        if t >= 0.05:
            raise ValueError("the card stopped answering")
        super().step(t, h)


def test_a_python_component_failing_keeps_the_results(janus):
    comps = {"source": Broken("source"), "sink": Sink("sink")}
    sampler = master.Sampler(comps, [("source", "y", "sink", "u")], H)
    with pytest.raises(master.RunError, match="ValueError: the card stopped answering") as e:
        sampler.run(1.0, [("sink", "u")])
    assert len(e.value.results) == 6 and e.value.results.time[-1] == pytest.approx(0.05)
