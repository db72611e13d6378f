"""The compiled cycle's real time (schedule.c's Pacer) with the times fed in: no wall clock.
The clock, the sleep and the page-fault count are test functions; the expected starts come from
the rule the issue states (sample k starts at origin + k period; a wait that begins after its
deadline is an overrun and starts at once; the schedule never slips), worked out by hand here."""
from __future__ import annotations

import ctypes as C
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cosim.core import master
from cosim.core.native import Pacing, library
from cosim.files import scenario, system

pytestmark = pytest.mark.skipif(library() is None, reason="the compiled cycle does not build here")

JANUS = Path(__file__).resolve().parent.parent / "examples" / "janus"
CLOCK = C.CFUNCTYPE(C.c_int64)
SLEEP = C.CFUNCTYPE(None, C.c_int64)


class FakeHost:
    """A clock that moves by a sleep to its target plus the next wake-up latency, by the work
    the test says a sample took, and by `tick` ns per read (so that a spin ends)."""

    def __init__(self, wake=(), tick=0, faults_at=(), switches_at=(), stolen_at=()):
        self.t, self.tick, self.wake, self.k = 1_000_000_000, tick, list(wake), 0
        self.faults_at, self.fault_count = set(faults_at), 0
        self.switches_at, self.switch_count = dict(switches_at), 0
        self.stolen_at, self.cpu = dict(stolen_at), 0  # ns of a sample's work the thread did not run
        self.clock, self.sleep = CLOCK(self._clock), SLEEP(self._sleep)
        self.faults, self.switches = CLOCK(lambda: self.fault_count), CLOCK(lambda: self.switch_count)
        self.cpu_clock = CLOCK(lambda: self.cpu)

    def _clock(self):
        t, self.t = self.t, self.t + self.tick
        return t

    def _sleep(self, until):
        self.t = max(self.t, until) + (self.wake[self.k] if self.k < len(self.wake) else 0)

    def pacing(self, period, spin):
        return Pacing(period, spin=spin, clock=self.clock, sleep_until=self.sleep, faults=self.faults,
                      switches=self.switches, cpu_clock=self.cpu_clock)

    def run(self, pacing, work):
        """Sample k: its wait, then work[k] ns of work (its page faults, context switches and
        the part of it stolen from the thread, if any)."""
        for k, w in enumerate(work):
            self.k = k
            pacing.wait(k)
            self.t += int(w)
            self.cpu += int(w) - self.stolen_at.get(k, 0)
            self.fault_count += k in self.faults_at
            self.switch_count += self.switches_at.get(k, 0)
            pacing.worked()


def by_hand(work, wake, period, spin=0):
    """Each sample's lateness and overrun from the rule."""
    late, overruns, end = [], 0, 0
    for k, (w, z) in enumerate(zip(work, wake)):
        deadline = k * period
        if k and end > deadline:
            overruns += 1
            start = end
        elif deadline - end > spin:
            start = max(deadline, deadline - spin + z)  # a wake-up later than the spin is late
        else:
            start = deadline
        late.append(start - deadline)
        end = start + w
    return np.array(late, dtype=float), overruns


def test_overruns_and_lateness_are_counted_as_the_rule_says():
    rng = np.random.default_rng(7)
    n, period = 3000, 1_000_000  # ns: 1 ms, no spin
    work = rng.exponential(150_000, n).astype(np.int64)
    work[[400, 1700]] = [3_400_000, 1_200_000]  # two samples of more than a period: the next ones catch up
    wake = rng.exponential(20_000, n).astype(np.int64)
    host = FakeHost(wake)
    pacing = host.pacing(period / 1e9, 0.0)
    host.run(pacing, work)
    late, overruns = by_hand(work, wake, period)
    assert pacing.samples == n and pacing.overruns == overruns >= 4 and pacing.python_overruns == 0
    d = pacing.lateness
    assert d.n == n and d.max == late.max() / 1e3
    for q in (50, 90, 99, 99.9, 100):
        want = np.percentile(late / 1e3, q, method="nearest")  # us
        assert want - 0.1 < d.percentile(q) <= want, q
    worst = pacing.worst()
    assert worst["sample"] == 401 == int(np.argmax(late))
    assert worst["causes"] == [f"the previous sample's work took {work[400] / 1e3:.1f} us, past the deadline"]
    assert worst["late"] == late.max() / 1e9
    assert f"{overruns} overruns" in pacing.summary()


def test_the_spin_takes_up_a_wake_up_earlier_than_it():
    """A sleep to `spin` before the deadline, then reads of the clock up to it: a wake-up 30 us
    late is on time with a 50 us spin, 30 us late without one."""
    for spin, late in ((50e-6, 0.0), (0.0, 30.0)):
        host = FakeHost(wake=[0] + [30_000] * 9, tick=100)  # a read takes 0.1 us
        pacing = host.pacing(1e-3, spin)
        host.run(pacing, [10_000] * 10)
        assert pacing.overruns == 0 and pacing.samples == 10
        assert pacing.lateness.max == pytest.approx(late, abs=0.25)  # us: within two reads


class CClockHost(FakeHost):
    """A FakeHost whose clock is read in C (its time and tick are the C library's): a spin of
    250 us at 0.1 us a read is 2500 reads a sample, and a ctypes callback costs about a
    microsecond a read (the two learning tests below took 70 s of the suite with Python's)."""

    def __init__(self, lib, *args, **kwargs):
        self._t, self._tick = C.c_int64.in_dll(lib, "fake_t"), C.c_int64.in_dll(lib, "fake_tick")
        super().__init__(*args, **kwargs)
        self.clock = C.cast(lib.fake_clock, CLOCK)

    t = property(lambda self: self._t.value, lambda self, value: setattr(self._t, "value", value))
    tick = property(lambda self: self._tick.value, lambda self, value: setattr(self._tick, "value", value))


@pytest.fixture(scope="module")
def c_clock(tmp_path_factory):
    """FakeHost._clock in C, for CClockHost."""
    folder = tmp_path_factory.mktemp("clock")
    (folder / "clock.c").write_text("#include <stdint.h>\nint64_t fake_t, fake_tick;\n"
                                    "int64_t fake_clock(void) { const int64_t t = fake_t; fake_t += fake_tick; "
                                    "return t; }\n")
    subprocess.run(["cc", "-O2", "-Wall", "-Werror", "-shared", "-fPIC", "-o", str(folder / "clock.so"),
                    str(folder / "clock.c")], check=True)
    return C.CDLL(str(folder / "clock.so"))


def learning_host(c_clock, late_every: int, late_ns: int, n: int) -> tuple:
    """Wake-ups 10 us after their target, and every late_every-th one late_ns: (host, wake)."""
    wake = np.full(n, 10_000, dtype=np.int64)
    wake[::late_every] = late_ns
    wake[0] = 0
    return CClockHost(c_clock, wake, tick=100), wake


def test_the_spin_learns_the_hosts_late_wake_ups(c_clock):
    """4 % of the wake-ups 150 us late (a virtual CPU's, cyclictest's tail here): a fixed 50 us
    spin leaves them 100 us late (p99, by the rule); the learnt spin takes them up after the
    first few dozen and settles above them, within a quarter period."""
    n, period = 20_000, 1_000_000
    host, wake = learning_host(c_clock, 25, 150_000, n)
    fixed = host.pacing(period / 1e9, 50e-6)
    host.run(fixed, [20_000] * n)
    late, _ = by_hand([20_000] * n, wake, period, spin=50_000)
    assert fixed.lateness.percentile(99) == pytest.approx(np.percentile(late, 99) / 1e3, abs=0.3) == \
        pytest.approx(100, abs=0.3)
    host, wake = learning_host(c_clock, 25, 150_000, n)
    learnt = host.pacing(period / 1e9, None)
    host.run(learnt, [20_000] * n)
    assert learnt.overruns == 0 and learnt.lateness.percentile(99) <= 0.3
    assert 150e-6 <= learnt.spin <= 250e-6
    late_ones = np.count_nonzero(np.array(learnt.lateness.linear[3:]))  # bins above 0.3 us
    assert late_ones > 0  # it learnt from some


def test_the_learnt_spin_stays_within_a_quarter_period_and_comes_down_again(c_clock):
    """Wake-ups 2 ms late at 1 ms do not make it spin more than 250 us (the CPU stays the
    host's for three quarters of each period: Linux throttles a real-time thread that never
    sleeps); once the host is calm again it spins little more than the wake-ups need."""
    n = 20_000
    host, _ = learning_host(c_clock, 10, 2_000_000, n)
    pacing = host.pacing(1e-3, None)
    host.run(pacing, [20_000] * n)
    assert pacing.spin == pytest.approx(250e-6, abs=1e-9)
    calm = [10_000] * 40_000
    host.wake = calm
    for k in range(len(calm)):
        host.k = k
        pacing.wait(n + k)
        host.t += 20_000
        pacing.worked()
    assert 10e-6 <= pacing.spin <= 20e-6


def test_a_sample_in_time_is_no_overrun_however_late_it_wakes():
    """Late vs on time is the wait's beginning against the deadline, not the wake-up: a wake
    later than the next deadline is late, not an overrun, and said to be the scheduler's."""
    host = FakeHost(wake=[0, 2_500_000, 0])
    pacing = host.pacing(1e-3, 0.0)
    host.run(pacing, [10_000, 10_000, 10_000])
    assert pacing.overruns == 1  # sample 2: its wait began after its deadline (sample 1 woke late)
    worst = pacing.worst()
    assert worst["sample"] == 1 and worst["late"] == pytest.approx(2.5e-3, abs=1e-8)
    assert any("late wake-up" in c for c in worst["causes"])


def test_the_python_side_and_page_faults_are_named_as_causes():
    host = FakeHost(faults_at={0})
    pacing = host.pacing(1e-3, 20e-6)
    host.run(pacing, [10_000])
    pacing.c.entered = 1  # as rc_run notes it on entry: the Python side ran
    host.t += 2_000_000  # the sink took 2 ms
    pacing.wait(1)
    worst = pacing.worst()
    assert pacing.overruns == pacing.python_overruns == 1 and worst["sample"] == 1
    assert worst["causes"][0].startswith("the Python side ran before it")
    assert "1 page faults in the period before it" in worst["causes"]


def test_the_lateness_histogram_gives_numpys_percentiles():
    """Lateness fed as wake-ups with no spin: the C counts, read as a Distribution, against
    numpy over every value (a bin below the limit, 1 % above it)."""
    rng = np.random.default_rng(3)
    wake = np.concatenate([rng.exponential(40_000, 20_000), rng.uniform(2e7, 9e7, 30)]).astype(np.int64)
    rng.shuffle(wake)
    host = FakeHost(np.concatenate([[0], wake]))
    pacing = host.pacing(0.2, 0.0)  # 200 ms: no wake-up reaches the next deadline
    host.run(pacing, np.zeros(len(wake) + 1))
    values = np.concatenate([[0.0], wake / 1e3])  # us; the first sample sets the origin
    d = pacing.lateness
    assert pacing.overruns == 0 and d.n == len(values) and d.max == values.max()
    for q in (0, 50, 90, 99, 99.9, 100):
        want = np.percentile(values, q, method="nearest")
        got = d.percentile(q)
        assert (want - 0.1 < got <= want) if want < 10_000 else abs(got / want - 1) <= 0.01, (q, got, want)


def janus_run(janus, realtime, seconds=0.5):
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    sampler = master.Sampler(system.instantiate(spec), spec.connections, spec.period)
    record = spec.desired + spec.measured + spec.signals
    return sampler.run(seconds, record, scenario.load(JANUS / "table2.toml"), realtime=realtime)


def test_a_paced_run_gives_the_unpaced_results_bit_for_bit(janus):
    """Paced in C (Python entered between runs of samples, the collector off): the same rows.
    Only counts are checked of the pacing, never its times."""
    import gc
    paced, free = janus_run(janus, True), janus_run(janus, False)
    assert isinstance(paced.pacing, Pacing) and free.pacing is None
    assert paced.pacing.samples == len(paced) == 51 and gc.isenabled()
    assert np.array_equal(paced.rows, free.rows) and paced.names == free.names


def janus_cli(janus, tmp_path, *options):
    from cosim.cli import main
    return main(["run", str(JANUS / "pid.toml"), "--fmus", str(janus.paths[0].parent), "--stop-time", "0.1",
                 "--out", str(tmp_path), *options])


@pytest.mark.parametrize("options, said", [
    (["--cpu", "0"], "--rt-priority and --cpu apply to a --realtime run"),
    (["--realtime", "--rt-priority", "0"], "--rt-priority 0: SCHED_FIFO priorities are 1 to 99"),
    (["--realtime", "--cpu", "4096"], "--cpu 4096: this process may run on CPU "),
])
def test_cosim_run_refuses_bad_real_time_options_in_a_sentence(janus, tmp_path, capsys, options, said):
    assert janus_cli(janus, tmp_path, *options) == 2
    err = capsys.readouterr().err
    assert said in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_cosim_run_says_what_the_system_refuses_as_hil_run_does(janus, tmp_path, capsys, monkeypatch):
    """Refused priority and affinity (as without the privilege): one line each, with hil run's
    words, and the run goes on paced."""
    import os

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    cpu = min(os.sched_getaffinity(0))
    assert janus_cli(janus, tmp_path, "--realtime", "--rt-priority", "10", "--cpu", str(cpu)) == 0
    out = capsys.readouterr()
    assert "cosim run: SCHED_FIFO 10 refused ([Errno 1] Operation not permitted): running at normal priority" in out.err
    assert f"cosim run: CPU {cpu} refused ([Errno 1] Operation not permitted): running on any CPU" in out.err
    assert "real time at 10 ms (compiled cycle): 11 samples" in out.out


def test_a_system_the_compiled_cycle_cannot_run_keeps_the_python_pacer():
    """A Python component (as hil run's gateway): the Python loop, paced one sample at a time
    by measures.Pacer, the collector off while it runs (counts only, never times)."""
    import gc

    from cosim.core.component import Port, PythonComponent
    from cosim.core.measures import Pacer

    seen = []

    class Probe(PythonComponent):
        def step(self, t, h):
            seen.append(gc.isenabled())
            super().step(t, h)

    probe = Probe("probe", [Port("u", "Real", "input", start=0.0)])
    res = master.Sampler({"probe": probe}, [], 1e-3).run(0.005, [("probe", "u")], realtime=True)
    assert isinstance(res.pacing, Pacer) and res.pacing.samples == len(res) == 6
    assert seen == [False] * 5 and gc.isenabled()


def test_the_samples_own_work_is_kept_beside_the_lateness():
    """What bounds the period: each sample's work from its start to its step's end, fed."""
    host = FakeHost()
    pacing = host.pacing(1e-3, 0.0)
    host.run(pacing, [100_000, 300_000, 200_000])
    mean, most = pacing.work()
    assert mean == pytest.approx(200e-6, abs=1e-12) and most == pytest.approx(300e-6, abs=1e-12)


def test_a_signal_stops_a_paced_run_in_its_wait_and_keeps_every_sample(workdir):
    """SIGINT while the C pacer sleeps: the run stops after that sample, every row written."""
    import os
    import re
    import signal
    import subprocess
    import sys
    import time

    from conftest import default_signals
    from cosim.core.results import Results

    out = workdir / "out"
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", str(workdir / "pid.toml"), "--out", str(out),
                             "--stop-time", "3600", "--realtime"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=workdir, preexec_fn=default_signals, env=dict(os.environ))
    for _ in range(1200):  # the rows reach results.csv every second of wall time
        if (out / "results.csv").exists() and (out / "results.csv").read_text().count("\n") > 10:
            break
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    m = re.fullmatch(r"cosim run: interrupted at t = ([\d.]+) s \(the (\d+) samples before it are in .*\)\n", err)
    assert m, err
    res = Results.read_csv(out / "results.csv")
    assert len(res) == int(m.group(2)) == round(float(m.group(1)) / 0.01)


LONG = [20_000] * 50 + [3_000_000] + [20_000] * 5  # 3 ms of work in sample 50


@pytest.mark.parametrize("switches, stolen, cause", [
    ({}, {50: 2_980_000}, "its thread ran for 20.0 us of it, and no other thread did: the (virtual) CPU was taken"),
    ({50: 2}, {50: 2_980_000}, "another thread took the CPU 2 times"),
    ({}, {}, None),  # the thread ran all along: the work's own
])
def test_a_sample_whose_work_ran_past_the_deadline_says_what_took_the_time(switches, stolen, cause):
    """3 ms of wall time for a sample's work of which its thread ran 20 us (its CPU time) and
    no other thread took the CPU (getrusage's involuntary switches): the CPU was taken from
    under it; with switches, another thread took it; with 3 ms of CPU time, the work was long."""
    work = LONG
    host = FakeHost(switches_at=switches, stolen_at=stolen)
    pacing = host.pacing(1e-3, 0.0)
    host.run(pacing, work)
    causes = pacing.worst()["causes"]
    assert causes[0].startswith("the previous sample's work took")
    others = causes[1:]
    assert (others == [] if cause is None else len(others) == 1 and others[0].startswith(cause)), causes


# The paced compiled cycle in a thread of its own, the rows drained to the sink beside it. The
# clock is fed (FakeHost: a sleep moves it to its target), so no sample waits on the wall clock;
# what the tests hold back they hold on Events, each with a bound that only a failure reaches.
GATE = 10.0  # s: the longest a test waits for the other thread before it says it did not come
#: s a sample waits, from the one a console command is put in the inbox at, until the command
#: has run: the drainer (its own thread, on the wall clock) has GATE to take it within 200 samples
SLOWED = GATE / 200


class GatedHost(FakeHost):
    """A FakeHost whose sleeps (one per sample after the first, in the cycle's thread) call
    at(sample) first."""

    def __init__(self, at):
        super().__init__()
        self.at, self.sleeps = at, 0
        self.sleep = SLEEP(self._gated_sleep)

    def _gated_sleep(self, until):
        self.sleeps += 1
        self.at(self.sleeps)
        self._sleep(until)


def console_host(inbox, command, came):
    """A GatedHost that puts `command` in the inbox at sample 100 and from there slows the cycle
    until `came` is set: SLOWED a sample, so that the drainer (its own thread, on the wall
    clock) has GATE to take it before sample 300."""
    def at(sample):
        if sample == 100:
            inbox.put(command)
        elif sample > 100 and not came.is_set():
            came.wait(SLOWED)
    return GatedHost(at)


def fed_clock(monkeypatch, host):
    """The runs' Pacing on the host's clock (the Pacing made is kept in host.made)."""
    from cosim.core import native

    def make(period, start_time=0.0):
        host.made = host.pacing(period, 0.0)
        return host.made
    monkeypatch.setattr(native, "Pacing", make)


class HookedSink:
    """A results.csv whose write calls hook(rows) first (in the thread that drains the rows)."""

    def __init__(self, path, names, hook):
        from cosim.core.resultfiles import ResultsFile
        self.file, self.hook = ResultsFile(path, names), hook

    def write(self, rows, exact=None):
        self.hook(rows)
        self.file.write(rows, exact)

    def __getattr__(self, name):
        return getattr(self.file, name)


def janus_sampler(janus):
    spec = system.load(JANUS / "pid.toml", fmu_dir=janus.paths[0].parent)
    return master.Sampler(system.instantiate(spec), spec.connections, spec.period), \
        spec.desired + spec.measured + spec.signals


def sunk_run(janus, path, seconds, scenario_=None, hook=lambda rows: None, **options):
    sampler, record = janus_sampler(janus)
    sink = HookedSink(path, [f"{c}.{p}" for c, p in record], hook)
    try:
        return sampler.run(seconds, record, scenario_, sink=sink, **options)
    finally:
        sink.close()


def test_a_sink_that_blocks_does_not_hold_the_paced_cycle(janus, tmp_path, monkeypatch):
    """The sink's first write waits until the cycle has run 200 samples past the one it was
    called at, and the cycle waits at sample 50 until the sink has been called: with the sink
    fed beside the cycle both go on; with the sink between runs of samples (the cycle stopped
    for it) neither would. No sample waited for room, and the rows are the unpaced run's."""
    from cosim.core import results
    monkeypatch.setattr(results, "INTERVAL", 0.0)  # rows handed over at every wake of the drainer
    called, advanced, seen = __import__("threading").Event(), __import__("threading").Event(), {}

    def at(sample):
        if sample == 50:
            seen["sink called while the cycle waited"] = called.wait(GATE)
        if sample >= 250:
            advanced.set()

    def hook(rows):
        if not called.is_set():
            called.set()
            seen["cycle advanced while the sink waited"] = advanced.wait(GATE)
    host = GatedHost(at)
    fed_clock(monkeypatch, host)
    table2 = scenario.load(JANUS / "table2.toml")
    paced = sunk_run(janus, tmp_path / "paced.csv", 6.0, table2, hook, realtime=True)
    assert seen == {"sink called while the cycle waited": True, "cycle advanced while the sink waited": True}
    assert host.made.samples == len(paced) == 601 and host.made.ring_waits == 0
    assert host.made.python_overruns == host.made.overruns == 0
    free = sunk_run(janus, tmp_path / "free.csv", 6.0, table2)
    assert np.array_equal(paced.load().rows, free.load().rows)


def test_a_full_ring_waits_for_the_sink_and_loses_no_row(janus, tmp_path, monkeypatch):
    """A ring of 16 rows and a sink whose first write does not return before the cycle has
    found it full: the cycle waits for room (counted, and said in the summary), writes over no
    row the sink has not had, and the rows are the unpaced run's."""
    import time

    from cosim.core import results
    sampler, record = janus_sampler(janus)
    monkeypatch.setattr(results, "CHUNK_BYTES", 16 * 8 * (len(record) + 1))
    monkeypatch.setattr(results, "INTERVAL", 0.0)
    host, seen = FakeHost(), []

    def hook(rows):
        if not seen:
            for _ in range(int(GATE / 1e-3)):  # the cycle's count, read while it runs
                if host.made.ring_waits:
                    break
                time.sleep(1e-3)
            seen.append(host.made.ring_waits)
    fed_clock(monkeypatch, host)
    paced = sunk_run(janus, tmp_path / "paced.csv", 2.0, hook=hook, realtime=True)
    assert seen[0] >= 1 and host.made.ring_waits >= 1 and host.made.samples == len(paced) == 201
    assert f"{host.made.ring_waits} samples waited for the results sink" in host.made.summary()
    free = sunk_run(janus, tmp_path / "free.csv", 2.0)
    assert np.array_equal(paced.load().rows, free.load().rows)


def test_a_console_command_reaches_a_paced_run_at_a_sample_boundary(janus, monkeypatch):
    """A command put in the inbox while the cycle runs (at its sample 100) pauses it after a
    sample and runs there: the rows are those of an unpaced run with the same command in the
    scenario at that sample."""
    import queue
    import threading

    from cosim.files.scenario import Command, Scenario
    monkeypatch.setattr(master, "CONSOLE_SECONDS", 1e-3)
    inbox, ran, landed = queue.Queue(), threading.Event(), []
    sampler, record = janus_sampler(janus)
    write = sampler.components["generator"].writer(["target[1]", "target[2]", "duration", "command"])

    def command():  # as the console's moveTo, in the main thread between two samples
        landed.append(host.made.samples)  # the samples done: the next one's index
        write([0.5, 1.5, 1.0, 1])
        ran.set()
    host = console_host(inbox, command, ran)
    fed_clock(monkeypatch, host)
    paced = sampler.run(3.0, record, realtime=True, inbox=inbox)
    assert len(landed) == 1 and 100 <= landed[0] < 300 and len(paced) == 301
    k = landed[0]
    sc = Scenario(None, None, "generator", [Command(k * 0.01, move_to=[0.5, 1.5], duration=1.0)])
    free_sampler, _ = janus_sampler(janus)
    free = free_sampler.run(3.0, record, sc)
    assert np.array_equal(paced.rows, free.rows)
    assert not np.array_equal(paced.rows[k + 1:], janus_sampler(janus)[0].run(3.0, record).rows[k + 1:])


def test_only_the_cycles_thread_takes_the_priority_and_the_cpu(janus, monkeypatch):
    """--rt-priority and --cpu through a RealTime: the calls come from the cycle's thread, once
    for the run (table 2's command at 5 s runs in that thread), none from the main thread, which
    drains the rows; a refusal is said once, in hil run's words. mlockall, the other half of
    --rt-priority, is tried all the same (a process may be let lock its memory and not be let
    SCHED_FIFO: CAP_IPC_LOCK, a memlock limit)."""
    import os
    import threading

    from cosim.core import realtime
    calls, said = [], []

    class Libc:
        def mlockall(self, flags):
            calls.append(("memory", threading.current_thread().name))
            return 0

    def refuse(*args):
        calls.append(("priority", threading.current_thread().name))
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cpus: calls.append(("cpu", threading.current_thread().name)))
    library()  # loaded before ctypes.CDLL is replaced
    monkeypatch.setattr(realtime.ctypes, "CDLL", lambda *args, **kwargs: Libc())
    host = FakeHost()
    fed_clock(monkeypatch, host)
    sampler, record = janus_sampler(janus)
    res = sampler.run(6.0, record, scenario.load(JANUS / "table2.toml"), realtime=realtime.RealTime(10, 0, said.append))
    assert len(res) == 601
    assert calls == [("cpu", "cosim cycle"), ("priority", "cosim cycle"), ("memory", "cosim cycle")]
    assert said == ["SCHED_FIFO 10 refused ([Errno 1] Operation not permitted): running at normal priority"]


def test_memory_is_locked_once_a_run(janus, monkeypatch):
    """mlockall takes the process's pages now and to come (MCL_FUTURE), once: the run's one
    cycle thread takes its priority once, table 2's command at 5 s run in it. (Locked again
    after a scenario command, the 1 ms row of benchmarks/realtime.py started 18 ms late.)"""
    import os

    from cosim.core import realtime
    locks, priorities = [], []

    class Libc:
        def mlockall(self, flags):
            locks.append(flags)
            return 0
    sampler, record = janus_sampler(janus)
    library()  # loaded before ctypes.CDLL is replaced
    monkeypatch.setattr(os, "sched_setscheduler", lambda *args: priorities.append(args[1]))
    monkeypatch.setattr(realtime.ctypes, "CDLL", lambda *args, **kwargs: Libc())
    fed_clock(monkeypatch, FakeHost())
    sampler.run(6.0, record, scenario.load(JANUS / "table2.toml"), realtime=realtime.RealTime(10))
    assert priorities == [os.SCHED_FIFO]
    assert locks == [realtime.MCL_CURRENT | realtime.MCL_FUTURE]


def test_a_failure_in_the_cycles_thread_ends_the_paced_run_as_an_unpaced_one(workdir, capsys, monkeypatch):
    """The generator refuses a duration of 0 at its step at 0.5 s (a scenario command): the
    paced run, its cycle in a thread of its own, says so in the same sentence, exits 1, and
    keeps the same 51 rows as the unpaced run."""
    import textwrap

    from cosim.cli import main
    from cosim.core.results import Results
    (workdir / "fail.toml").write_text(textwrap.dedent("""
        [[command]]
        time = 0.5
        set = { "generator.duration" = 0.0, "generator.command" = 7 }
    """))
    said, kept = [], []
    for options in ([], ["--realtime"]):
        fed_clock(monkeypatch, FakeHost())
        out = workdir / f"out{len(options)}"
        code = main(["run", str(workdir / "pid.toml"), "--scenario", str(workdir / "fail.toml"), "--stop-time", "2",
                     "--out", str(out), *options])
        said.append((code, capsys.readouterr().err.replace(str(out), "OUT")))
        kept.append(Results.read_csv(out / "results.csv").rows)
    assert said[0] == said[1] and said[0][0] == 1 and "duration must be positive" in said[0][1]
    assert len(kept[0]) == 51 and np.array_equal(kept[0], kept[1])


def test_a_sink_failing_while_the_cycle_runs_stops_it_and_says_so(janus, tmp_path, monkeypatch):
    """A sink write that fails (a full disk) in the main thread while the cycle runs: the cycle
    stops after its sample, the run ends in a RunError that says why (exit status 1), not in a
    completed run."""
    from cosim.core import results
    monkeypatch.setattr(results, "INTERVAL", 0.0)

    def full(rows):
        raise results.ResultsError("cannot write paced.csv (No space left on device)")
    fed_clock(monkeypatch, FakeHost())
    with pytest.raises(master.RunError) as e:
        sunk_run(janus, tmp_path / "paced.csv", 60.0, hook=full, realtime=True)
    assert "No space left on device" in str(e.value) and e.value.exit_status == 1
    assert str(e.value).startswith("at t = ") and not str(e.value).startswith("at t = 0 s")


def test_a_paced_run_has_one_cycle_thread_for_all_its_commands(janus, monkeypatch):
    """Table 2 to 30 s (commands at 5, 17 and 28 s) and a console command at sample 100: one
    thread named "cosim cycle" is started for the whole run, the RealTime is applied once, in
    it, and the commands of both kinds run in it: the console's between its runs of samples,
    the scenario's inside them (the cycle's own writes: no Python runs for them), as in the
    unpaced run."""
    import queue
    import threading

    from cosim.core import realtime
    from cosim.core.native import NativeCycle
    monkeypatch.setattr(master, "CONSOLE_SECONDS", 1e-3)
    started, applied, ran, cycled = [], [], [], []
    start, run = threading.Thread.start, NativeCycle.run

    def counted(self):
        started.append(self.name)
        start(self)
    monkeypatch.setattr(threading.Thread, "start", counted)

    def noted(self, *args, **kwargs):  # which thread runs the samples
        cycled.append(threading.current_thread().name)
        return run(self, *args, **kwargs)
    monkeypatch.setattr(NativeCycle, "run", noted)

    class Host(realtime.RealTime):
        def apply(self):
            applied.append(threading.current_thread().name)
            return []
    sampler, record = janus_sampler(janus)
    table2 = scenario.load(JANUS / "table2.toml")
    inbox = queue.Queue()
    came = threading.Event()

    def console():
        ran.append("console " + threading.current_thread().name)
        came.set()
    host = console_host(inbox, console, came)
    fed_clock(monkeypatch, host)
    res = sampler.run(30.0, record, table2, realtime=Host(), inbox=inbox)
    assert len(res) == host.made.samples == 3001
    assert started.count("cosim cycle") == 1 and applied == ["cosim cycle"]
    assert ran == ["console cosim cycle"] and set(cycled) == {"cosim cycle"}
    assert np.array_equal(res.rows, janus_sampler(janus)[0].run(30.0, record, table2).rows)


def test_a_sink_that_blocks_sits_beside_the_scenarios_commands_not_between_them(janus, tmp_path, monkeypatch):
    """Table 2 to 20 s (commands at 5 and 17 s) with a sink whose every write takes three
    periods of the fed clock: a write returns once the cycle's clock has gone three periods on
    beside it; where the cycle does not go on (its thread ended, as when the rows were handed
    over between its runs of samples) the write moves the clock itself. Beside the cycle no
    write is in its schedule, and a scenario command costs only its writes (no time on the fed
    clock): no overrun at all, none right after the Python side ran. Between runs of samples
    each command's sample would be an overrun right after the Python side ran. Whether the
    cycle goes on is its thread's being alive, not how long the write waited: a busy host's
    slow cycle is still beside it (a cycle alive that never goes on fails the write after GATE)."""
    import threading
    import time

    from cosim.core import results
    monkeypatch.setattr(results, "INTERVAL", 0.0)  # rows handed over at every wake of the drainer
    host, took, total, beside = FakeHost(), 3 * 10_000_000, 2001, []

    def cycling():
        return any(t.name == "cosim cycle" and t.is_alive() for t in threading.enumerate())

    def hook(rows):
        start, end = host.t, time.monotonic() + GATE
        while host.t < start + took and host.made.samples < total:
            if not cycling():
                host.t += took  # no sample goes on while it writes: the write took the cycle's time
                return
            assert time.monotonic() < end, "the cycle's thread neither went on nor ended while the sink wrote"
            time.sleep(1e-3)
        beside.append(host.t >= start + took)
    fed_clock(monkeypatch, host)
    table2 = scenario.load(JANUS / "table2.toml")
    paced = sunk_run(janus, tmp_path / "paced.csv", 20.0, table2, hook, realtime=True)
    assert host.made.samples == len(paced) == total and any(beside)
    assert host.made.python_overruns == host.made.overruns == 0
    free = sunk_run(janus, tmp_path / "free.csv", 20.0, table2)
    assert np.array_equal(paced.load().rows, free.load().rows)


@pytest.fixture(scope="module")
def decay(tmp_path_factory):
    import testfmus
    return testfmus.build(tmp_path_factory.mktemp("decay"), "decay")


def decay_run(decay, realtime, actions=None):
    """tests/data/decay.c (it asks to terminate past t_end = 0.55 s) with its input set at 0.2
    and 0.4 s (the compiled cycle's own writes) and its String label at 0.4 s (a Python
    command: no String in the cycle): the RunError that ended the run."""
    from cosim.core.fmu import FMU
    from cosim.files.scenario import Command, Scenario
    sc = Scenario(None, None, "generator", [Command(0.2, set={"m.u": 1.0}),
                                            Command(0.4, set={"m.u": -2.0, "m.label": "late"})])
    sampler = master.Sampler({"m": FMU(decay).instantiate("m", {"t_end": 0.55})}, [], 0.05)
    with pytest.raises(master.RunError) as e:
        sampler.run(1.0, [("m", "x"), ("m", "u")], sc, realtime=realtime)
    return e.value


def test_a_terminate_request_after_commands_ends_a_paced_run_as_an_unpaced_one(decay, monkeypatch):
    """The request comes in the cycle's one thread after two scenario commands ran in it: the
    same sentence, exit status 0, the same rows (the last at the time it stopped)."""
    fed_clock(monkeypatch, FakeHost())
    paced, free = decay_run(decay, True), decay_run(decay, False)
    assert str(paced) == str(free) and paced.exit_status == free.exit_status == 0
    assert "asked to terminate the simulation" in str(paced)
    assert np.array_equal(paced.results.rows, free.results.rows) and len(paced.results) < 21


def test_a_scenario_command_that_raises_in_the_cycles_thread_ends_the_run_as_unpaced(decay, monkeypatch):
    """The Python command at 0.4 s (the label) raises (in the cycle's thread, paced): the run
    ends in the same RunError as unpaced, at that sample, with the rows before it."""
    action = master._ScenarioWrite.action

    def refused():
        raise RuntimeError("refused")

    def failing(self, components):
        return refused if self.ports == ["label"] else action(self, components)
    monkeypatch.setattr(master._ScenarioWrite, "action", failing)
    fed_clock(monkeypatch, FakeHost())
    paced, free = decay_run(decay, True), decay_run(decay, False)
    assert str(paced) == str(free) == "at t = 0.4 s: RuntimeError: refused"
    assert paced.exit_status == free.exit_status == 1
    assert np.array_equal(paced.results.rows, free.results.rows) and len(paced.results) == 8


def test_a_scenario_command_the_fmu_refuses_ends_every_loop_alike(janus, monkeypatch):
    """Joint 1's gear ratio (a fixed parameter) set at 0.5 s: the FMU refuses it. In the
    compiled cycle, paced and not, and in the Python loop the run ends in the same sentence at
    that sample, exit status 1, with the same 50 rows before it."""
    from cosim.files.scenario import Command, Scenario
    sc = Scenario(None, None, "generator", [Command(0.5, set={"joint1.GearRatio": 50.0})])
    ended = []
    for native, realtime in ((True, False), (True, True), (False, False)):
        fed_clock(monkeypatch, FakeHost())
        sampler, record = janus_sampler(janus)
        sampler.native = native
        with pytest.raises(master.RunError) as e:
            sampler.run(2.0, record, sc, realtime=realtime)
        ended.append(e.value)
    assert len({str(e) for e in ended}) == 1 and {e.exit_status for e in ended} == {1}
    assert str(ended[0]).startswith("at t = 0.5 s: joint1: fmi2SetReal returned fmi2Error")
    assert "fixed parameter" in str(ended[0])
    assert all(len(e.results) == 50 and np.array_equal(e.results.rows, ended[0].results.rows) for e in ended)


def test_the_drainer_holds_due_rows_back_while_a_scenario_command_is_near(monkeypatch):
    """At 1 ms, with a 10 s interval and the inbox looked at every second, the drainer wakes
    every second: due rows go to the sink unless a scenario command comes within two wakes
    (2 s: it runs in the cycle's thread, which would wait for the GIL the sink's write holds),
    and then after three wakes (3 s) at most; a half-full ring is emptied whatever comes.
    (Seconds apart, so that no stall of the test's process changes an answer.)"""
    import time
    from types import SimpleNamespace

    from cosim.core.results import Recorder
    monkeypatch.setattr(master, "CONSOLE_SECONDS", 1.0)
    rows = Recorder(["x"], 100_000, sink=object(), interval=10.0)
    run = SimpleNamespace(rows=rows, h=1e-3, time=lambda k: k * 1e-3, next_command=lambda: None)
    drain = master._Drain(run, SimpleNamespace(lib=library()))
    assert drain.wait == 1.0
    rows.handed = 1000  # at t = 1 s

    def hands(due_in, since_handed, count=1000):
        run.next_command = lambda: None if due_in is None else 1.0 + due_in
        rows.count, rows.last = count, time.monotonic() - since_handed
        return drain.hand_now(rows)
    assert not hands(None, 0.0)  # not due
    assert hands(None, 10.5) and hands(3.0, 10.5)
    assert not hands(1.5, 10.5) and not hands(0.0, 10.5)  # a command near: held back
    assert hands(1.5, 14.0)  # three wakes held back
    assert hands(1.5, 0.0, count=1000 + rows.capacity // 2)  # the ring half full


def test_a_console_stop_in_the_cycles_thread_ends_the_paced_run_with_its_rows(janus, monkeypatch):
    """The console's `stop` (a Stopped raised by the command) runs in the cycle's thread at a
    sample boundary: the run ends in the RunError an unpaced run gives (exit status 0), the
    time it says that of the first sample not run, every sample before it kept."""
    import queue
    import re
    import threading

    from cosim.core.component import Stopped
    monkeypatch.setattr(master, "CONSOLE_SECONDS", 1e-3)
    inbox, came = queue.Queue(), threading.Event()

    def stop():
        came.set()
        raise Stopped("stopped from the console", 0)
    host = console_host(inbox, stop, came)
    fed_clock(monkeypatch, host)
    sampler, record = janus_sampler(janus)
    with pytest.raises(master.RunError) as e:
        sampler.run(3.0, record, realtime=True, inbox=inbox)
    m = re.fullmatch(r"stopped from the console at t = ([\d.]+) s", str(e.value))
    assert m and e.value.exit_status == 0
    k = round(float(m.group(1)) / 0.01)
    assert 100 <= k < 300 and len(e.value.results) == k == host.made.samples
    free = janus_sampler(janus)[0].run(3.0, record)
    assert np.array_equal(e.value.results.rows, free.rows[:k])
