"""Python components for system files in the tests (importable as `pycomponents:Name` with the
tests folder on the path)."""
import os

from cosim.core.component import Port, PythonComponent


class Gain(PythonComponent):
    """y = k u within the sample."""

    def __init__(self, name, k=1.0):
        super().__init__(name, [Port("u", "Real", "input", start=0.0),
                                Port("y", "Real", "output", start=0.0)], feedthrough={"y": ["u"]})
        self.k = k

    def outputs_changed(self):
        self.values["y"] = self.k * self.values["u"]


def side_effect(name, **parameters):
    """Not a component: what a hostile system file would name. Leaves a marker if called."""
    open(os.environ["ROBOCOSIM_TEST_MARKER"], "w").close()


class Stamps(PythonComponent):
    """Notes, when each sample's row is recorded and it steps, the monotonic clock in a file
    mapped into memory (the kernel keeps what it holds when the process is killed): stamp k is
    the time by which row k had been computed."""

    def __init__(self, name, path=""):
        super().__init__(name, [Port("u", "Real", "input", start=0.0)])
        import numpy as np
        self.stamps = np.memmap(path, dtype=np.float64, mode="r+")

    def step(self, t, h):
        import time
        super().step(t, h)
        self.stamps[int(round(t / h))] = time.monotonic()


class Hang(PythonComponent):
    """A step that never returns from t = at on (an FMU whose doStep hangs, as Roberts's does on
    its default experiment): it leaves the file `marker` when it starts hanging. With hang =
    false it only leaves the marker: the run has got that far."""

    def __init__(self, name, at=0.5, marker="", hang=True):
        super().__init__(name, [Port("u", "Real", "input", start=0.0)])
        self.at, self.marker, self.hang = at, marker, hang

    def step(self, t, h):
        import time
        super().step(t, h)
        if t >= self.at:
            open(self.marker, "w").close()
            while self.hang:
                time.sleep(0.01)
