"""Shared fixtures: the FMUs are built once per test session, as a user builds them."""
from __future__ import annotations

from pathlib import Path

import os
import shutil
import signal

import pytest

from cosim.fmi import build
from cosim.robot import urdf as robot

ROOT = Path(__file__).resolve().parent.parent
JANUS_URDF = ROOT / "examples" / "janus" / "janus.urdf"
ARM7_URDF = ROOT / "examples" / "arm7" / "arm7.urdf"
JANUS = ROOT / "examples" / "janus"


#: the third-party tools of the interop tests (../shared/tools from the repository root; CI has
#: it, a user's clone does not: the tests that need it skip, saying where they looked)
TOOLS = Path(os.environ.get("ROBOCOSIM_TOOLS", ROOT.parent / "shared" / "tools"))


def _tool(folder: str, marker: str) -> Path:
    home = TOOLS / folder
    if not (home / marker).exists():
        pytest.skip(f"{folder} is not at {home} (set ROBOCOSIM_TOOLS to the folder that has {folder}/)")
    return home


@pytest.fixture(scope="session")
def omsimulator() -> Path:
    """OpenModelica's OMSimulator (../shared/tools/omsimulator)."""
    return _tool("omsimulator", "bin/OMSimulator")


@pytest.fixture(scope="session")
def reference_fmus() -> list[Path]:
    """The Modelica Association's Reference FMUs, FMI 2 and FMI 3."""
    home = _tool("reference-fmus", "fmi3")
    return sorted(home.glob("fmi*/*.fmu"))


class Built:
    """The FMUs of one `cosim build --robot URDF`."""

    def __init__(self, urdf: Path, out: Path):
        self.robot = robot.load(urdf)
        requests = [build.Request(b, self.robot.n) for b in build.CONTROL_BLOCKS]
        requests += [build.Request(b, self.robot.n, self.robot.starts(b)) for b in build.ROBOT_BLOCKS]
        self.paths = build.build(requests, out, (2, 3))

    def path(self, block: str, version: int) -> Path:
        p = next(p for p in self.paths if p.name == f"{block}_fmi{version}.fmu")
        return p


@pytest.fixture(scope="session")
def janus(tmp_path_factory) -> Built:
    return Built(JANUS_URDF, tmp_path_factory.mktemp("janus"))


@pytest.fixture(scope="session")
def arm7(tmp_path_factory) -> Built:
    return Built(ARM7_URDF, tmp_path_factory.mktemp("arm7"))


class OneJoint:
    """tests/data/one_joint.urdf's Plant (the URDF in its resources, where `cosim analyze` reads
    it) and a PID, FMI 2: the linear one-joint loop of the master's and the analysis' tests."""

    def __init__(self, out: Path):
        self.urdf = ROOT / "tests" / "data" / "one_joint.urdf"
        self.robot = robot.load(self.urdf)
        self.plant, self.pid = build.build(
            [build.Request("Plant", 1, self.robot.starts("Plant")), build.Request("PID", 1)], out, (2,),
            resources={"Plant": {self.urdf.name: self.urdf}})


@pytest.fixture(scope="session")
def one_joint(tmp_path_factory) -> OneJoint:
    return OneJoint(tmp_path_factory.mktemp("one_joint"))


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def fmi(request) -> int:
    return request.param


def janus_files(janus: Built, folder: Path) -> Path:
    """The Janus system files and a copy of its FMUs in folder (the system's fmu_dir = "fmus")."""
    for f in ("pid.toml", "table2.toml"):
        shutil.copy(JANUS / f, folder / f)
    fmus = folder / "fmus"
    fmus.mkdir()
    for p in janus.paths:
        shutil.copy(p, fmus / p.name)
    text = (folder / "pid.toml").read_text().replace('fmu_dir = "../../out/fmus"', 'fmu_dir = "fmus"')
    (folder / "pid.toml").write_text(text)
    return folder


@pytest.fixture
def workdir(janus, tmp_path):
    """The Janus system files and FMUs in a scratch folder, to be broken by each test."""
    return janus_files(janus, tmp_path)


def edit(path: Path, old: str, new: str):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def default_signals():
    """In a child (preexec_fn): SIGINT and SIGTERM as a terminal would deliver them. A shell starts
    a background job with SIGINT ignored, and an ignored signal stays ignored across exec."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


def slow_heartbeat(folder) -> str:
    """hil/cia402.toml with a heartbeat of 10 s (the drives' consumer time 30 s): for emulated
    drives outside lockstep, whose consumer counts the wall clock, where the heartbeat is not
    the subject (a gateway that beats on the sample's time beats once if no sample goes by;
    across processes on a busy host a beat comes late)."""
    here = ROOT / "hil"
    path = Path(folder) / "cia402-slow-heartbeat.toml"
    path.write_text((here / "cia402.toml").read_text().replace('eds = "cia402.eds"', f'eds = "{here / "cia402.eds"}"')
                    .replace("heartbeat = 100 ", "heartbeat = 10000 "))
    return str(path)
