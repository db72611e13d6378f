"""Property-based FMI call sequences (hypothesis) on every block, FMI 2 and 3, co-simulation
and model exchange, through cosim.fmi.calls: no crash, only the statuses the standard allows, an
Error for every call in the wrong state, no non-finite output with status OK. Then the same
fuzzer on binaries built with AddressSanitizer and UBSan, in a child process that preloads
the sanitizer runtime, when the compiler has it."""
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from cosim.fmi import build  # noqa: E402
from cosim.fmi.calls import Binary, run_sequence  # noqa: E402

BLOCKS = build.CONTROL_BLOCKS + build.ROBOT_BLOCKS
SANITIZED = os.environ.get("ROBOCOSIM_FUZZ_FMUS")  # set by the sanitizer run for its child
#: call sequences per target; ROBOCOSIM_FUZZ_EXAMPLES=2000 fuzzes longer (the sanitized run too,
#: whose own default is SANITIZED_EXAMPLES: a sanitized call costs several plain ones)
EXAMPLES = int(os.environ.get("ROBOCOSIM_FUZZ_EXAMPLES", "20"))
SANITIZED_EXAMPLES = "10"
_binaries = {}


class DataChooser:
    """cosim.fmi.calls' choices drawn from hypothesis, so that a failure shrinks."""

    def __init__(self, data):
        self.data = data

    def pick(self, options):
        return self.data.draw(st.sampled_from(list(options)))

    def integer(self, low, high):
        return self.data.draw(st.integers(low, high))

    def real(self):
        return self.data.draw(st.one_of(
            st.sampled_from([0.0, 1.0, -1.0, 1e-300, 1e300, 1e308, -1e308]),
            st.floats(allow_nan=True, allow_infinity=True)))


def binary(path: Path, tmp: Path) -> Binary:
    if path not in _binaries:
        folder = tmp / path.stem
        with zipfile.ZipFile(path) as z:
            z.extractall(folder)
        _binaries[path] = Binary(folder)
    return _binaries[path]


TARGETS = [(b, v, i) for b in BLOCKS for v in (2, 3) for i in (("CS", "ME") if b == "Plant" else ("CS",))]


@pytest.mark.parametrize("block, version, interface", TARGETS, ids=[f"{b}-fmi{v}-{i}" for b, v, i in TARGETS])
@settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_random_call_sequences(request, tmp_path_factory, block, version, interface, data):
    path = Path(SANITIZED) / f"{block}_fmi{version}.fmu" if SANITIZED else \
        request.getfixturevalue("janus").path(block, version)
    b = binary(path, tmp_path_factory.getbasetemp())
    outcome = run_sequence(b, interface, DataChooser(data), data.draw(st.integers(1, 30)))
    # our FMUs keep the standard and this project's own rule (finite values with status OK)
    problems = outcome.findings + outcome.advice
    assert not problems, "\n".join(problems + ["calls:"] + outcome.calls)


def _asan_runtime():
    """The runtime to preload into a Python that is not itself instrumented, or None."""
    try:
        path = subprocess.run(["gcc", "-print-file-name=libasan.so"], capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return path if os.path.isabs(path) and os.path.exists(path) else None


@pytest.mark.skipif(SANITIZED is not None, reason="this is the sanitizer run's child")
def test_fuzzer_under_address_and_undefined_behaviour_sanitizers(tmp_path):
    runtime = _asan_runtime()
    if runtime is None:
        pytest.skip("gcc has no AddressSanitizer runtime here")
    from cosim.robot import urdf as robot
    from conftest import JANUS_URDF
    janus = robot.load(JANUS_URDF)
    requests = [build.Request(b, janus.n, janus.starts(b) if b in build.ROBOT_BLOCKS else {}) for b in BLOCKS]
    build.build(requests, tmp_path, (2, 3), sanitize=True)  # the compiler has the runtime: it must build
    # PYTHONMALLOC=malloc: Python's own allocator carves ctypes arrays out of its arenas, where a
    # write one past the end lands in a neighbour that ASan does not guard
    env = dict(os.environ, ROBOCOSIM_FUZZ_FMUS=str(tmp_path), PYTHONMALLOC="malloc",
               ROBOCOSIM_FUZZ_EXAMPLES=os.environ.get("ROBOCOSIM_FUZZ_EXAMPLES", SANITIZED_EXAMPLES),
               LD_PRELOAD=runtime, ASAN_OPTIONS="detect_leaks=0:abort_on_error=1",
               UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1")
    env.pop("PYTEST_ADDOPTS", None)  # the parent's options (a --basetemp) are not the child's
    # -s: a sanitizer's report goes to the real stderr, not to a capture that dies with the child
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-s", "-p", "no:cacheprovider",
                             str(Path(__file__)), "-k", "random_call_sequences"],
                            capture_output=True, text=True, env=env, cwd=tmp_path)
    tail = (result.stdout + result.stderr)[-6000:]
    assert result.returncode == 0, tail
    assert "passed" in result.stdout and "AddressSanitizer" not in tail and "runtime error" not in tail, tail
