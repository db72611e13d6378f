"""Python components for system files in the tests (importable as `pycomponents:Name` with the
tests folder on the path)."""
import os

from cosim.component import Port, PythonComponent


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
