"""The Python API: what a script or a notebook calls, the same functions the command line
(cosim.cli) is a thin layer over. `import cosim` gives each of these names.

    import cosim
    system = cosim.load("examples/janus/pid.toml", fmus="out/fmus")
    results = system.run(scenario="examples/janus/table2.toml")
    frame = results.to_pandas()
    table = cosim.sweep("examples/janus/pid.toml", "examples/janus/table2.toml",
                        grid={"pid1.Kp": [20, 40, 80]}, fmus="out/fmus")
"""
from __future__ import annotations

import copy
from pathlib import Path

from .core import master
from .core.component import Component, ConfigurationError, Port, PythonComponent, SystemFileError
from .core.master import RunError
from .core.resultfiles import Results, StoredResults, open_results, results_file
from .files import scenario as scenarios
from .files import ssp
from .files import system as systems
from .files.single import fmu_system
from .fmi import build as builder
from .fmi import conformance as conformance_suite
from .fmi.validate import validate as validate_fmu
from .robot import urdf
from .studies.sweep import sweep, tune

__all__ = ["load", "System", "Results", "StoredResults", "open_results", "sweep", "tune", "build_blocks",
           "build_robot", "validate", "Component", "PythonComponent", "Port", "SystemFileError",
           "ConfigurationError", "RunError"]


def load(path: str | Path, fmus: str | Path | None = None, **fmu_options) -> "System":
    """A system to run: a system file (.toml, its FMUs from `fmus` if given), an SSP package
    (.ssp, ours or another tool's) or one FMU (.fmu; fmu_options: input (a CSV file), record,
    start_time, stop_time, step, as `cosim run MODEL.fmu` takes them). Raises SystemFileError
    (bad input) with a sentence that says what is wrong."""
    suffix = Path(path).suffix.lower()
    systems.no_fmu_folder(path, fmus)
    if fmu_options and suffix != ".fmu":
        raise SystemFileError(f"{', '.join(fmu_options)}: options of a run of one FMU, not of {path}")
    if suffix == ".fmu":
        return System(fmu_system(path, **fmu_options))
    if suffix == ".ssp":
        return System(ssp.load(path))
    return System(systems.load(path, fmus))


class System:
    """A loaded system: its components (FMUs, input tables, Python components), the connections
    between their ports, the Sampler's period and what a run records. Each run instantiates
    the components afresh, so a System runs any number of times."""

    def __init__(self, spec: systems.SystemSpec):
        self.spec = spec

    @property
    def name(self) -> str:
        """The system's name: the system file's `name` (else its stem), the SSP system's
        description or name, the FMU's modelName."""
        return self.spec.name

    @property
    def period(self) -> float:
        """The Sampler's period, s."""
        return self.spec.period

    @property
    def components(self) -> list[str]:
        """The components' instance names, in the system file's order."""
        return list(self.spec.components)

    @property
    def joints(self) -> list[str]:
        """The joints' names by the URDF, one per Generator target (empty where the system
        names none)."""
        return list(self.spec.joints or [])

    def export_ssp(self, target: str | Path) -> Path:
        """The system as an SSP 1.0 package at target (its FMUs, SystemStructure.ssd, the
        parameters in resources/parameters.ssv), for FMPy, OMSimulator, libcosim."""
        return ssp.export(self.spec, target)

    def with_start_values(self, values: dict) -> "System":
        """A copy with parameters or start values set: {"pid1.Kp": 40} (COMPONENT.NAME; for a
        single FMU the variable's name alone)."""
        spec = copy.deepcopy(self.spec)
        for key, value in values.items():
            comp, dot, var = key.partition(".")
            if not spec.qualified:
                comp, var = next(iter(spec.components)), key
            elif not dot or comp not in spec.components:
                raise SystemFileError(f"start value {key!r}: give COMPONENT.NAME, one of {', '.join(spec.components)}")
            spec.components[comp].parameters[var] = value
        return System(spec)

    def run(self, stop_time: float | None = None, scenario=None, start_values: dict | None = None,
            out: str | Path | None = None, format: str = "csv", algorithm: str = "port-order",
            realtime: bool = False, profile: bool = False, validate: bool = True):
        """Run the system from its start time to stop_time (else the scenario's, else the system
        file's) and return the Results (the desired and measured signals and every [record]ed
        one; `results["pid1.u"]`, `results.to_pandas()`). scenario: a scenario file or a
        loaded one; start_values as with_start_values takes them; out: a folder for
        results.csv (or .parquet with format="parquet") written as the run goes, whose
        StoredResults are returned. A failure or a signal raises master.RunError, holding
        the samples before it."""
        spec = self.with_start_values(start_values).spec if start_values else self.spec
        sc = scenarios.load(scenario, spec) if isinstance(scenario, (str, Path)) else scenario
        stop = next((s for s in (stop_time, sc.stop_time if sc else None, spec.stop_time) if s is not None), None)
        if stop is None:
            raise SystemFileError("no stop time: give stop_time, or stop_time in the system or scenario file")
        components = systems.instantiate(spec, validate=validate)
        try:
            sampler = master.Sampler(components, spec.connections, spec.period, algorithm)
        except Exception:
            for c in components.values():
                c.terminate()
            raise
        record = list(dict.fromkeys(spec.desired + spec.measured + spec.signals))
        names = [f"{c}.{p}" if spec.qualified else p for c, p in record]  # one FMU's: as FMPy names them
        sink = None
        if out is not None:
            Path(out).mkdir(parents=True, exist_ok=True)
            sink = results_file(Path(out) / f"results.{format}", names, sampler.record_kinds(record))
        try:
            results = sampler.run(stop, record, sc, start_time=spec.start_time, profile=profile, realtime=realtime,
                                  sink=sink)
        finally:
            if sink is not None:
                sink.close()
        if sink is None and not spec.qualified:
            plain = dict(zip([f"{c}.{p}" for c, p in record], names))
            results.names = [plain.get(n, n) for n in results.names]
            results.exact = {plain.get(n, n): v for n, v in results.exact.items()}
        return results


def build_blocks(joints: int, out: str | Path, fmi_versions=(2, 3), platforms=None) -> list[Path]:
    """The control blocks' FMUs for `joints` joints (PID, Joint, SensorMux, ActuatorDemux,
    ControllerPID, Generator) into out; platforms: cosim.fmi.platforms.Platform list (default:
    this machine's). Returns the FMUs' paths."""
    if not 1 <= joints <= 64:
        raise SystemFileError(f"the number of joints must be between 1 and 64, not {joints}")
    return builder.build([builder.Request(b, joints) for b in builder.CONTROL_BLOCKS], out, fmi_versions,
                         targets=platforms)


def build_robot(urdf_file: str | Path, out: str | Path, drives: str | Path | None = None, fixed_base: bool = False,
                fmi_versions=(2, 3), platforms=None, joints: int | None = None, said=None) -> list[Path]:
    """Every FMU of a robot's systems into out: the control blocks and, from the URDF and its
    drives file (default: <robot>.motors.toml, else generic drives), Plant, RobotModel,
    ControllerPIDFF and ControllerModel. joints, if given, must be the robot's count;
    said(line) hears what loading the robot decided (its base) and assumed (generic drives).
    Returns the FMUs' paths."""
    data = urdf.load(urdf_file, drives, fixed_base)
    for line in (data.base, data.note):
        if line and said is not None:
            said(line)
    if joints is not None and joints != data.n:
        raise SystemFileError(f"--joints {joints} contradicts the {data.n} actuated joints of {urdf_file}")
    requests = [builder.Request(b, data.n) for b in builder.CONTROL_BLOCKS]
    requests += [builder.Request(b, data.n, data.starts(b)) for b in builder.ROBOT_BLOCKS]
    resources = {b: {Path(urdf_file).name: Path(urdf_file)} for b in ("Plant", "RobotModel")}
    return builder.build(requests, out, fmi_versions, resources=resources, targets=platforms)


def validate(fmu: str | Path, conformance: bool = False, simulate: bool = True, seed: int = 0,
             timeout: float = 10.0) -> list[str]:
    """Everything wrong with the FMU (an empty list: it passed): its model description and
    binaries (FMPy's validation, the platforms' binaries, a run), and with conformance the
    call-sequence suite (every finding of a check that did not pass, as "check: finding")."""
    problems = validate_fmu(fmu, simulate=simulate)
    if conformance and not problems:
        for r in conformance_suite.conformance(fmu, seed, timeout):
            if r.verdict != conformance_suite.PASS:
                problems += [f"{r.check} ({r.interface}): {r.verdict}: {f}" for f in (r.findings or [""])]
    return problems
