"""Illegal calls return an error status with a logged message and never crash, in both
shells; logging honours loggingOn and the categories; resources are located per standard."""
import math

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


def test_unknown_value_reference(raw):
    h = raw.instantiate()
    assert raw.initialize(h) == 0
    status, _ = raw.get_real(h, 99999)
    assert status == ERROR
    assert any("unknown value reference 99999" in m for m in raw.errors())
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


def test_many_instances_do_not_interfere(raw):
    a, b = raw.instantiate(b"a"), raw.instantiate(b"b")
    raw.set_integer(a, raw.vr["SensorSign"], -1)
    assert raw.initialize(a) == 0 and raw.initialize(b) == 0
    raw.set_integer(a, raw.vr["DisplacementSensor"], 1000)
    raw.set_integer(b, raw.vr["DisplacementSensor"], 1000)
    _, pa = raw.get_real(a, raw.vr["Position"])
    _, pb = raw.get_real(b, raw.vr["Position"])
    assert pa == -pb != 0
    raw.free(a)
    _, pb2 = raw.get_real(b, raw.vr["Position"])
    assert pb2 == pb
    raw.free(b)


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
