"""Mutation testing, by hand or on a schedule: plants one fault at a time in the installed
robocosim (the master, the compiled cycle, the FMI shells, the conformance engine, the HIL safe
state, sweep resume, the results file), runs the tests that claim to catch it, restores the file
and reports which mutants survived. Faults the suite once let through are among them.

    python benchmarks/mutate.py                       # every mutant, with .venv/bin/python
    python benchmarks/mutate.py calls-warning sweep-resume --python /path/to/python
    python benchmarks/mutate.py --list

It edits the installed package in place (restored afterwards, also on Ctrl-C): run it alone, not
beside a test run of the same environment. Exit status 1 if a mutant survived."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from cosim.cli.common import Parser

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Mutant:
    name: str
    file: str      # inside the installed packages (cosim/..., hil/...)
    old: str       # found exactly once
    new: str
    tests: list    # pytest node ids, relative to the repository
    why: str


T_MUT = "tests/test_mutants.py::"
MUTANTS = [
    Mutant("calls-warning", "cosim/calls.py", "if forbidden and status < ERROR:",
           "if forbidden and status < WARNING:",
           [T_MUT + "test_a_warning_for_a_call_in_the_wrong_state_is_a_finding"],
           "the conformance engine accepts Warning for a call in the wrong state"),
    Mutant("safe-state-any", "hil/gateway.py", "if readings and all(not r.actuator_on",
           "if readings and any(not r.actuator_on",
           [T_MUT + "test_the_safe_state_is_confirmed_only_when_every_card_confirms_it"],
           "the HIL safe state is taken as confirmed when one card says so"),
    Mutant("sweep-resume", "cosim/studies.py",
           "return [dict(zip(self.columns, r)) for r in lines[1:] if len(r) == len(self.columns)]",
           "return []",
           ["tests/test_sweep.py::test_a_resumed_sweep_reports_and_ranks_every_point"],
           "a resumed sweep drops the rows of the earlier run"),
    Mutant("record-int-bool", "cosim/native/schedule.c",
           "record_type[r] == T_INTEGER ? (double)ints[slot]\n"
           "                                                       : (double)bools[slot];",
           "record_type[r] == T_INTEGER ? (double)bools[slot]\n"
           "                                                       : (double)ints[slot];",
           [T_MUT + "test_the_compiled_cycle_records_integer_and_boolean_signals"],
           "the compiled cycle records Integer and Boolean signals swapped"),
    Mutant("flush-late", "cosim/results.py", "time.monotonic() - self.last >= self.interval",
           "time.monotonic() - self.last >= 5 * self.interval",
           ["tests/test_robustness.py::test_sigkill_loses_at_most_the_last_second"],
           "results.csv is flushed every 5 s, not every second"),
    Mutant("jacobi-always", "cosim/master.py", "if algorithm == JACOBI:\n            rank =",
           "if True:\n            rank =",
           ["tests/test_master.py::test_port_order_has_no_lag_and_jacobi_one_sample_per_block"],
           "port order exchanges values as Jacobi does (a sample of delay per block)"),
    Mutant("record-before-exchange", "cosim/master.py",
           "            s.exchange()\n        run.rows.record(t, run.readers)",
           "            pass\n        run.rows.record(t, run.readers)\n        s.exchange()",
           ["tests/test_master.py::test_compiled_cycle_equals_the_python_loop"],
           "the Python loop records a sample before its values have moved"),
    Mutant("signal-unchecked", "cosim/master.py", "                    stop.check()\n",
           "                    pass\n",
           ["tests/test_robustness.py::test_a_signal_stops_the_run_and_keeps_every_sample"],
           "a SIGINT or SIGTERM during a run is noted and never acted on"),
    Mutant("terminate-when-instantiated", "cosim/fmus/shell/fmi2.c",
           'ENTER("fmi2Terminate", ST_STEP_COMPLETE',
           'ENTER("fmi2Terminate", ST_INSTANTIATED | ST_STEP_COMPLETE',
           ["tests/test_fuzz.py::test_random_call_sequences"],
           "the FMI 2 shell accepts fmi2Terminate before initialization"),
    Mutant("get-boolean-one-past", "cosim/fmus/shell/fmi2.c",
           "for (size_t k = 0; k < n && s <= S_WARNING; k++) {",
           "for (size_t k = 0; k <= n && s <= S_WARNING; k++) {",
           ["tests/test_fuzz.py::test_fuzzer_under_address_and_undefined_behaviour_sanitizers"],
           "fmi2GetBoolean reads and writes one element past the caller's arrays"),
]


def installed(python: str) -> Path:
    """The site-packages folder that holds the cosim and hil packages python imports."""
    out = subprocess.run([os.path.abspath(python), "-c", "import cosim, hil, os; print(os.path.dirname(os.path.dirname("
                          "cosim.__file__)))"], capture_output=True, text=True, check=True, cwd="/")
    return Path(out.stdout.strip())


def pytest(python: str, tests: list, cache: str) -> int:
    # a mutated schedule.c is compiled afresh; PYTHONSAFEPATH: every Python, the tests' children
    # (`python -m cosim...` from the repository) included, imports the installed package, not the
    # source tree beside it
    env = dict(os.environ, ROBOCOSIM_CACHE=cache, PYTHONSAFEPATH="1")
    return subprocess.run([python, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests],
                          cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode


def try_mutant(m: Mutant, site: Path, python: str) -> tuple[bool, float]:
    """(killed, seconds): the tests fail with the fault planted."""
    path = site / m.file
    text = path.read_text()
    if text.count(m.old) != 1:
        raise SystemExit(f"{m.name}: {m.file} no longer holds its code once; update the mutant")
    begin = time.monotonic()
    try:
        path.write_text(text.replace(m.old, m.new))
        with tempfile.TemporaryDirectory(prefix="mutant-") as cache:
            code = pytest(python, m.tests, cache)
    finally:
        path.write_text(text)
    return code != 0, time.monotonic() - begin


def main(argv=None) -> int:
    p = Parser(description=__doc__.split("\n")[0])
    p.add_argument("names", nargs="*", help="mutants to try (default: all)")
    p.add_argument("--python", default=str(ROOT / ".venv" / "bin" / "python"),
                   help="the Python whose installed robocosim is mutated (default .venv/bin/python)")
    p.add_argument("--list", action="store_true", help="list the mutants and exit")
    args = p.parse_args(argv)
    args.python = os.path.abspath(args.python)  # not resolved: a venv's python is a link
    if args.list:
        for m in MUTANTS:
            print(f"{m.name:28} {m.file:26} {m.why}")
        return 0
    chosen = [m for m in MUTANTS if not args.names or m.name in args.names]
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # restores the file on the way out
    site = installed(args.python)
    tests = sorted({t for m in chosen for t in m.tests})
    with tempfile.TemporaryDirectory(prefix="mutant-") as cache:
        if pytest(args.python, tests, cache) != 0:
            print("the tests fail without any mutant: fix them first", file=sys.stderr)
            return 2
    survived = []
    for m in chosen:
        killed, seconds = try_mutant(m, site, args.python)
        print(f"{'killed  ' if killed else 'SURVIVED'} {m.name:28} {seconds:6.0f} s  {m.why}", flush=True)
        if not killed:
            survived.append(m.name)
    print(f"score: {len(chosen) - len(survived)} of {len(chosen)} mutants killed")
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
