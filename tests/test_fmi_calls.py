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
