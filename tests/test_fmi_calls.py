"""What our shells say and refuse beyond the standard's rules: the messages of illegal calls,
logging that honours loggingOn and the categories, resources located per standard, the
refusals that once gave status OK. The standard's rules themselves (Error for a call in the
wrong state or an unknown value reference, independent instances, NULL arrays...) are the
conformance suite's, run on every FMU in tests/test_conformance.py."""
import math
import re

import pytest

from rawfmi import Raw

ERROR = 3


@pytest.fixture
def raw(janus, fmi, tmp_path):
    return Raw(janus.path("Joint", fmi), tmp_path)


def test_do_step_before_initialization(raw):
    h = raw.instantiate()
    assert raw.do_step(h, 0.0, 0.01) == ERROR
    assert any("not allowed in state Instantiated" in m for m in raw.errors())
    # a call in the wrong state is an error like any other: the instance is in Error
    assert raw.initialize(h) == ERROR
    assert any("not allowed in state Error" in m for m in raw.errors())
    assert raw.reset(h) == 0 and raw.initialize(h) == 0
    raw.free(h)


def test_fixed_parameter_after_initialization(raw):
    h = raw.instantiate()
    assert raw.set_real(h, raw.vr["GearRatio"], 66.0) == 0  # before: fine
    assert raw.initialize(h) == 0
    assert raw.set_real(h, raw.vr["GearRatio"], 10.0) == ERROR
    assert any('"GearRatio" is a fixed parameter' in m for m in raw.errors())
    raw.free(h)


@pytest.mark.parametrize("port, value, message", [
    ("DisplacementSensor", 1.0, "is an Integer, not a Real"),
    ("Position", 1.0, "is computed by the model"),
    ("Voltage", math.nan, "NaN"),
])
def test_bad_values(raw, port, value, message):
    h = raw.instantiate()
    assert raw.set_real(h, raw.vr[port], value) == ERROR
    assert any(message in m for m in raw.errors()), raw.errors()
    # an error leaves the instance in the Error state: only get, reset and free are allowed
    assert raw.initialize(h) == ERROR
    raw.free(h)


def test_wrong_token(raw):
    assert not raw.instantiate(token=b"{00000000-0000-0000-0000-000000000000}")
    assert any("does not match" in m for m in raw.errors())


def test_free_twice_and_use_after_free(raw):
    h = raw.instantiate(name=b"joint1")
    assert raw.initialize(h) == 0
    raw.free(h)
    raw.free(h)
    assert any('instance "joint1" was already freed' in m for m in raw.errors())
    assert raw.do_step(h, 0.0, 0.01) == ERROR
    assert raw.set_real(h, raw.vr["Voltage"], 1.0) == ERROR


def test_logging_honours_logging_on_and_categories(raw):
    h = raw.instantiate(logging_on=False)
    raw.initialize(h)
    assert not [m for s, c, m in raw.messages if c == "logCalls"]
    raw.do_step(h, 5.0, 0.01)  # an error is reported even with logging off
    assert raw.errors()
    raw.messages.clear()
    assert raw.set_logging(h, True, ["logCalls"]) == 0
    raw.get_real(h, raw.vr["Position"])
    calls = [m for s, c, m in raw.messages if c == "logCalls"]
    assert calls and ("GetReal" in calls[0] or "GetFloat64" in calls[0])
    assert raw.set_logging(h, True, ["logNoSuchThing"]) == ERROR
    assert any('unknown log category "logNoSuchThing"' in m for m in raw.errors())
    raw.free(h)


def test_resources_are_located(raw, tmp_path):
    folder = tmp_path / "a b%" / "resources"
    folder.mkdir(parents=True)
    if raw.version == 2:
        encoded = str(folder).replace("%", "%25").replace(" ", "%20")
        locations = [f"file://{encoded}", f"file:{encoded}"]  # file:/// and file:/ forms
    else:
        locations = [str(folder) + "/"]
    for location in locations:
        raw.messages.clear()
        h = raw.instantiate(resources=location.encode(), logging_on=True)
        assert h
        shown = [m for s, c, m in raw.messages if c == "logEvents" and "resources at" in m]
        assert shown and str(folder) in shown[0], (location, raw.messages)
        raw.free(h)


def test_fmi3_null_log_message(janus, tmp_path):
    raw = Raw(janus.path("Joint", 3), tmp_path)
    h = raw.instantiate(null_logger=True)
    assert h
    assert raw.do_step(h, 0.0, 0.01) == ERROR  # no logger to tell, still no crash
    assert raw.initialize(h) == ERROR  # after an error, only get, reset and free
    assert raw.reset(h) == 0
    assert raw.initialize(h) == 0
    assert raw.get_real(h, 99999)[0] == ERROR
    raw.free(h)
    raw.free(h)
    assert raw.messages == []


# ------------------------------------------------------------- edges that once gave status OK

def _raw(janus, block, fmi, tmp_path):
    return Raw(janus.path(block, fmi), tmp_path)


@pytest.mark.parametrize("t, h", [(math.nan, 0.01), (math.inf, 0.01), (-math.inf, 0.01),
                                  (0.0, math.nan), (0.0, math.inf), (0.0, 0.0)])
def test_do_step_refuses_non_finite_times(raw, t, h):
    h_ = raw.instantiate()
    assert raw.initialize(h_) == 0
    assert raw.do_step(h_, t, h) == ERROR
    assert any("not finite" in m or "must be positive" in m for m in raw.errors())
    raw.free(h_)


@pytest.mark.parametrize("start", [math.nan, math.inf])
def test_start_time_must_be_finite(raw, start):
    h = raw.instantiate()
    if raw.version == 2:
        status = raw.lib.fmi2SetupExperiment(h, 0, 0.0, start, 0, 0.0)
    else:
        status = raw.lib.fmi3EnterInitializationMode(h, False, 0.0, start, False, 0.0)
    assert status == ERROR and any("startTime" in m and "not finite" in m for m in raw.errors())
    raw.free(h)


def test_set_time_must_be_finite(janus, fmi, tmp_path):
    import ctypes as C
    raw = _raw(janus, "Plant", fmi, tmp_path)
    f = getattr(raw.lib, f"fmi{fmi}SetTime")
    f.argtypes = [C.c_void_p, C.c_double]
    inst = raw.instantiate_me()
    assert raw.initialize(inst) == 0
    assert f(inst, math.nan) == ERROR and any("setTime: time nan is not finite" in m for m in raw.errors())
    raw.free(inst)


@pytest.mark.parametrize("value", [math.inf, -math.inf])
def test_infinite_inputs_are_refused(raw, value):
    h = raw.instantiate()
    assert raw.set_real(h, raw.vr["Voltage"], value) == ERROR
    assert any('"Voltage" set to' in m and "Inf (not a finite number)" in m for m in raw.errors())
    raw.free(h)


def test_overflow_is_an_error_naming_the_variable(janus, fmi, tmp_path):
    """PID with Ref = 1e308, Sen = -1e308: the error e overflows; once it gave NaN with OK."""
    raw = _raw(janus, "PID", fmi, tmp_path)
    h = raw.instantiate()
    assert raw.initialize(h) == 0
    assert raw.set_real(h, raw.vr["Ref"], 1e308) == 0 and raw.set_real(h, raw.vr["Sen"], -1e308) == 0
    status, _ = raw.get_real(h, raw.vr["Out"])
    assert status == ERROR
    assert any(re.match(r'PID: "(Out|e)" became (NaN|\+Inf) computing the outputs', m)
               for m in raw.errors()), raw.errors()
    raw.free(h)


@pytest.mark.parametrize("max_substep, h, message", [
    (1e-300, 0.01, "1e+298 substeps of max_substep = 1e-300 s"),
    (5e-3, 1e7, "2e+09 substeps of max_substep = 0.005 s"),
])
def test_plant_refuses_steps_it_cannot_honour(janus, fmi, tmp_path, max_substep, h, message):
    import time
    raw = _raw(janus, "Plant", fmi, tmp_path)
    inst = raw.instantiate()
    assert raw.set_real(inst, raw.vr["max_substep"], max_substep) == 0
    assert raw.initialize(inst) == 0
    start = time.monotonic()
    assert raw.do_step(inst, 0.0, h) == ERROR
    assert time.monotonic() - start < 5  # refused, not run for hours
    assert any(message in m for m in raw.errors()), raw.errors()
    raw.free(inst)


def test_parent_out_of_range_is_refused(janus, fmi, tmp_path):
    raw = _raw(janus, "RobotModel", fmi, tmp_path)
    h = raw.instantiate()
    assert raw.set_integer(h, raw.vr["parent[2]"], -2 ** 31) == 0
    assert raw.initialize(h) == ERROR
    assert any("parent[2] = -2147483648 must be 0 (the base) or a joint before it" in m
               for m in raw.errors()), raw.errors()
    raw.free(h)


def test_null_out_pointers_are_errors(janus, fmi, tmp_path):
    import ctypes as C
    raw = _raw(janus, "Plant", fmi, tmp_path)
    L = raw.lib
    inst = raw.instantiate_me()
    assert raw.initialize(inst) == 0
    calls = []
    if fmi == 2:
        calls = [("fmi2GetRealStatus", [C.c_void_p, C.c_int, C.c_void_p], (inst, 2, None)),
                 ("fmi2GetBooleanStatus", [C.c_void_p, C.c_int, C.c_void_p], (inst, 4, None)),
                 ("fmi2SetDebugLogging", [C.c_void_p, C.c_int, C.c_size_t, C.c_void_p], (inst, 1, 2, None)),
                 ("fmi2NewDiscreteStates", [C.c_void_p, C.c_void_p], (inst, None)),
                 ("fmi2GetContinuousStates", [C.c_void_p, C.c_void_p, C.c_size_t], (inst, None, 6)),
                 ("fmi2GetDerivatives", [C.c_void_p, C.c_void_p, C.c_size_t], (inst, None, 6))]
    else:
        calls = [("fmi3GetNumberOfContinuousStates", [C.c_void_p, C.c_void_p], (inst, None)),
                 ("fmi3GetNumberOfEventIndicators", [C.c_void_p, C.c_void_p], (inst, None)),
                 ("fmi3SetDebugLogging", [C.c_void_p, C.c_bool, C.c_size_t, C.c_void_p], (inst, True, 2, None)),
                 ("fmi3GetContinuousStates", [C.c_void_p, C.c_void_p, C.c_size_t], (inst, None, 6))]
    for name, argtypes, args in calls:
        f = getattr(L, name)
        f.argtypes = argtypes
        assert f(*args) == ERROR, name
        assert raw.errors() and "NULL" in raw.errors()[-1], (name, raw.errors())
        assert raw.reset(inst) == 0 and raw.initialize(inst) == 0
    raw.free(inst)


# ------------------------------------------- what the shell's per-call checks still guarantee

def test_a_local_gone_infinite_in_do_step_is_named(janus, fmi, tmp_path):
    """A local variable a step computes is looked at after doStep: a moveTo of the Generator
    to 1e308 in 1 s makes the quintic's cubic coefficient (20 d - ...) / (2 T^3) = +Inf (20 d
    overflows), coefficients[4], the fourth of joint 1's six; no output has changed yet."""
    raw = _raw(janus, "Generator", fmi, tmp_path)
    h = raw.instantiate()
    assert raw.initialize(h) == 0
    assert raw.set_real(h, raw.vr["target[1]"], 1e308) == 0
    assert raw.set_real(h, raw.vr["duration"], 1.0) == 0
    assert raw.set_integer(h, raw.vr["command"], 1) == 0
    assert raw.do_step(h, 0.0, 0.01) == ERROR
    assert any(m == 'Generator: "coefficients[4]" became +Inf in doStep (an input or parameter out '
               'of range?)' for m in raw.errors()), raw.errors()
    raw.free(h)


def _me_calls(raw, fmi):
    import ctypes as C
    L = raw.lib
    names = {2: ("fmi2EnterContinuousTimeMode", "fmi2GetContinuousStates", "fmi2SetContinuousStates",
                 "fmi2GetDerivatives"),
             3: ("fmi3EnterContinuousTimeMode", "fmi3GetContinuousStates", "fmi3SetContinuousStates",
                 "fmi3GetContinuousStateDerivatives")}[fmi]
    calls = [getattr(L, n) for n in names]
    calls[0].argtypes = [C.c_void_p]
    for f in calls[1:]:
        f.argtypes = [C.c_void_p, C.POINTER(C.c_double), C.c_size_t]
    return calls


def test_a_derivative_gone_infinite_is_discarded_in_model_exchange(janus, fmi, tmp_path):
    """Model Exchange: the states are the importer's, a non-finite derivative at states it
    tried is Discard (FMI 2.0.5 2.1.3: retry with a smaller step) naming the variable, and the
    instance goes on. qd = 1e200 squares to +Inf in the Coriolis terms: der(qd), a local."""
    import ctypes as C
    raw = _raw(janus, "Plant", fmi, tmp_path)
    continuous, get_states, set_states, get_derivatives = _me_calls(raw, fmi)
    h = raw.instantiate_me()
    assert raw.set_logging(h, True, []) == 0  # a Discard's reason is a warning: asked for here
    assert raw.initialize(h) == 0 and continuous(h) == 0
    n = janus.robot.n
    x, dx = (C.c_double * (3 * n))(), (C.c_double * (3 * n))()
    assert get_states(h, x, 3 * n) == 0
    good = list(x)
    x[n] = 1e200  # qd[1]
    assert set_states(h, x, 3 * n) == 0
    assert get_derivatives(h, dx, 3 * n) == 2
    assert any(re.fullmatch(r'Plant: "der\(qd\[\d\]\)" became (NaN|[+-]Inf) computing the derivatives at '
                            r'these states: discarded, try a smaller step', m)
               for s, c, m in raw.messages if s == 2), [m for m in raw.messages if m[1] != "logCalls"]
    x[:] = good
    assert set_states(h, x, 3 * n) == 0 and get_derivatives(h, dx, 3 * n) == 0
    assert all(math.isfinite(v) for v in dx)
    raw.free(h)


def test_log_calls_logs_every_call_and_nothing_else_does(raw):
    """logCalls on: one message per call, naming it; logging on with other categories only, or
    logCalls asked for with logging off: not one (FMI 2.0 2.1.5, FMI 3.0 2.3.1)."""
    prefix = "fmi2" if raw.version == 2 else "fmi3"
    h = raw.instantiate()
    assert raw.initialize(h) == 0
    t = 0.0
    for on, categories, want in ((True, ["logEvents", "logStatusWarning"], 0), (False, ["logCalls"], 0),
                                 (True, ["logCalls"], 4)):
        assert raw.set_logging(h, on, categories) == 0
        raw.messages.clear()
        assert raw.get_real(h, raw.vr["Position"])[0] == 0
        assert raw.set_real(h, raw.vr["Voltage"], 1.0) == 0
        assert raw.do_step(h, t, 0.01) == 0
        t += 0.01
        assert raw.get_real(h, raw.vr["Position"])[0] == 0
        calls = [m for s, c, m in raw.messages if c == "logCalls"]
        assert len(calls) == want, (on, categories, raw.messages)
        assert all(m.startswith(prefix) for m in calls), calls
    raw.free(h)


def test_many_instances_and_their_freed_handles(raw):
    """100 instances of one binary live at once are each usable; freed, a call on any of them
    is an error naming it (a freed handle is known until its slot is reused), none crashes."""
    handles = [raw.instantiate(name=f"j{k}".encode()) for k in range(100)]
    assert all(handles) and len(set(handles)) == 100
    for h in handles:
        assert raw.initialize(h) == 0 and raw.do_step(h, 0.0, 0.01) == 0
    for h in handles:
        raw.free(h)
    raw.messages.clear()
    for k, h in enumerate(handles):
        assert raw.do_step(h, 0.01, 0.01) == ERROR
        assert raw.errors()[-1].endswith(f'instance "j{k}" was already freed'), raw.errors()[-1:]


def test_a_foreign_handle_is_an_error_not_a_crash(raw):
    import ctypes as C
    junk = C.create_string_buffer(b"\xff" * 4096)
    for handle in (C.addressof(junk), C.addressof(junk) + 8, 8, None):
        assert raw.do_step(handle, 0.0, 0.01) == ERROR
        assert raw.set_real(handle, raw.vr["Voltage"], 1.0) == ERROR
        raw.free(handle)


def test_instances_used_from_threads_while_others_come_and_go(raw):
    """FMI lets an importer call different instances from different threads (FMI 2.0 2.1.1,
    FMI 3.0 2.2.1): instances stepped in two threads never see an error while a third thread
    instantiates and frees others, the registry growing meanwhile."""
    import threading
    steps, failures = 400, []
    workers = [raw.instantiate(name=f"w{k}".encode()) for k in range(2)]
    assert all(raw.initialize(h) == 0 for h in workers)

    def work(h):
        for k in range(steps):
            s = raw.do_step(h, k * 0.01, 0.01)
            r, _ = raw.get_real(h, raw.vr["Position"])
            if s or r:
                failures.append((h, k, s, r))

    def churn():
        kept = []
        for k in range(steps):
            h = raw.instantiate(name=f"c{k}".encode())
            if not h:
                failures.append(("instantiate", k))
                continue
            kept.append(h)
            if k % 3 == 0:  # keep some live: the registry grows while the workers run
                raw.free(kept.pop(0))
        for h in kept:
            raw.free(h)

    threads = [threading.Thread(target=work, args=(h,)) for h in workers] + [threading.Thread(target=churn)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures, failures[:5]
    assert not raw.errors(), raw.errors()[:5]
    for h in workers:
        raw.free(h)


@pytest.mark.parametrize("version", [2, 3])
def test_the_plant_computes_its_derivatives_when_they_are_read(janus, version):
    """Co-simulation, the Janus Plant under a voltage: der(q), der(qd), der(current) are
    locals nobody in the loop reads, so a sample costs only its step's forward-dynamics calls
    (the Plant's solver_accelerations counter) unless they are read. Reading der(qd[1]) after
    every step costs one call a sample more, however often it is read, and moves nothing:
    the same q. (That the values read are the dynamics' is tests/test_dynamics.py's.)"""
    from cosim.core.fmu import FMU

    def run(reads):
        plant = FMU(janus.path("Plant", version)).instantiate("plant", {})
        plant.initialize(0.0, 0.01)
        put = plant.writer(["voltage[1]", "voltage[2]", "enable[1]", "enable[2]"])
        count, der = plant.reader(["solver_accelerations"]), plant.reader(["der(qd[1])", "q[1]", "qd[1]"])
        calls, seen = [], []
        for k in range(30):
            put([6.0 * math.sin(0.3 * k), -4.0, True, True])
            before = count()[0]
            plant.step(0.01 * k, 0.01)
            for _ in range(reads):
                seen.append(der())
            calls.append(count()[0] - before)
        q = plant.get("q[1]", "q[2]")
        plant.terminate()
        return calls, seen, q

    plain, _, q_plain = run(0)
    once, seen, q_once = run(1)
    twice, _, q_twice = run(2)
    assert q_plain == q_once == q_twice
    # the counter is the one at the step's end: a read's call shows in the next step's count
    assert [b - a for a, b in zip(plain, once)] == [0] + [1] * 29 and once == twice
    assert len({x for x, _, _ in seen}) > 1 and all(math.isfinite(x) for x, _, _ in seen)
