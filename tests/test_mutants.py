"""Faults that were once planted in the product and let through by the suite, each with the test
that now finds it (tools/mutate.py plants them again and runs these): the conformance engine
accepting Warning for a call in the wrong state, the compiled cycle recording Integer and
Boolean signals swapped, the HIL safe state taken as confirmed when one card of several says
so. (A resumed sweep that drops its earlier rows: tests/test_sweep.py.)"""
import math
import threading
from pathlib import Path

import can
import cantools
import fmpy
import numpy as np
import pytest

import hil
import testfmus
from cosim.fmi import conformance as cf
from cosim.core import master
from cosim.files import scenario, system

ROOT = Path(__file__).resolve().parent.parent
JANUS = ROOT / "examples" / "janus"


# --------------------------------------------------------------- calls in the wrong state

def test_a_warning_for_a_call_in_the_wrong_state_is_a_finding(tmp_path):
    """FMI 2.0 section 2.1.3: a call the state machine forbids returns fmi2Error; fmi2Warning
    ("the call succeeded, with a caveat") is no refusal."""
    fmu = testfmus.build(tmp_path, "probe", ["-DWARNING_IN_WRONG_STATE"])
    verdicts = {r.check: r for r in cf.conformance(fmu, timeout=5.0)}
    wrong = verdicts["calls in the wrong state"]
    assert wrong.verdict == cf.WRONG, wrong
    assert any("do_step" in f and "returned 1, not Error" in f for f in wrong.findings), wrong.findings
    assert verdicts["unknown value references"].verdict == cf.PASS  # the rest is the plain probe's


# ------------------------------------------------------ Integer and Boolean signals recorded

def test_the_compiled_cycle_records_integer_and_boolean_signals(janus):
    """The Plant's encoder counts (Integer) and index sensors (Boolean) in the compiled cycle's
    rows against the README's encoder law, round(polarity G (q - q0) CPR / 2 pi), on the Plant's
    own q of the same sample; the index is 0 or 1 and true where q passes IndexPos."""
    spec = system.load(JANUS / "pid.toml", janus.paths[0].parent)
    comps = system.instantiate(spec)
    sampler = master.Sampler(comps, spec.connections, spec.period)
    record = [("plant", p) for p in ("encoder[1]", "encoder[2]", "index[1]", "index[2]", "q[1]", "q[2]")]
    assert sampler.native_cycle(record) is not None  # the subject: the compiled cycle
    params = ["GearRatio", "CountsPerRev", "EncoderPolarity", "InitialPos", "IndexPos"]
    res = sampler.run(8.0, record, scenario.load(JANUS / "table2.toml"))
    md = fmpy.read_model_description(str(spec.components["plant"].fmu))
    start = {v.name: v.start for v in md.modelVariables if v.type in ("Real", "Integer")}
    start.update(spec.components["plant"].parameters)
    for j in (1, 2):
        g, cpr, sign, q0, at = (float(start[f"{p}[{j}]"]) for p in params)
        q = res[f"plant.q[{j}]"]
        law = np.round(sign * g * (q - q0) / (2 * math.pi) * cpr)
        assert np.max(np.abs(law)) > 1000  # the joint moved: a real count, not 0 or 1
        assert np.array_equal(res[f"plant.encoder[{j}]"], law)
        index = res[f"plant.index[{j}]"]
        assert set(np.unique(index)) <= {0.0, 1.0}
        passed = (q[:-1] < at) != (q[1:] < at)
        assert not np.any(passed & (index[1:] == 0.0))  # sampled on both sides: it passed


# ------------------------------------------------------------------- the HIL safe state

class Card:
    """One AIC card written for this test from hil/aic.dbc with cantools alone: answers each
    SensorRequest with a SensorReply of the same sequence; its status follows the Commands it
    gets, unless `obeys` is false (a card whose power stage does not switch off)."""

    def __init__(self, channel: str, node: int, obeys: bool):
        self.db = cantools.database.load_file(str(Path(hil.__file__).parent / "aic.dbc"))
        self.node, self.obeys = node, obeys
        self.on, self.brake = True, False
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while not self.stop.is_set():
            m = self.bus.recv(timeout=0.01)
            if m is not None:
                self._take(m)

    def _take(self, m):
        msg = self.db.get_message_by_name
        request, command, reply = msg("SensorRequest"), msg("Command"), msg("SensorReply")
        if m.arbitration_id == command.frame_id + self.node and self.obeys:
            c = command.decode(m.data)
            self.on, self.brake = bool(c["ActuatorOn"]), bool(c["BrakeApply"])
        elif m.arbitration_id == request.frame_id + self.node:
            seq = request.decode(m.data)["Sequence"]
            data = reply.encode({"Encoder": 0, "Index": 0, "ActuatorOn": int(self.on),
                                 "BrakeOn": int(self.brake), "Fault": 0, "Watchdog": 0, "Sequence": seq})
            self.bus.send(can.Message(arbitration_id=reply.frame_id + self.node, data=data,
                                      is_extended_id=False))

    def close(self):
        """Every frame sent to the card is taken before it closes, however late its thread ran."""
        self.stop.set()
        self.thread.join()
        while (m := self.bus.recv(timeout=0)) is not None:
            self._take(m)
        self.bus.shutdown()


@pytest.mark.parametrize("second_obeys", [True, False])
def test_the_safe_state_is_confirmed_only_when_every_card_confirms_it(second_obeys):
    channel = f"safe-state-{second_obeys}"
    cards = [Card(channel, 1, True), Card(channel, 2, second_obeys)]
    # the cards answer in threads of this process: a confirmation is waited for up to 30 s (a
    # guard, returned from as it comes); one that never comes is waited for 2 s
    gw = hil.Gateway("plant", str(JANUS / "janus.urdf"), interface="virtual", channel=channel,
                     deadline=10.0, safe_timeout=30.0 if second_obeys else 2.0)
    try:
        gw.initialize(0.0, 0.01)
        gw.terminate()
    finally:
        for c in cards:
            c.close()
    assert (cards[0].on, cards[0].brake) == (False, True)
    assert gw.safe is second_obeys
