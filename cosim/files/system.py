"""System files: which components, which parameters, which connections, which period.

A system file is TOML (examples/janus/pid.toml is the reference):

    name = "Janus, independent PID per joint"
    period = 0.01                  # the Sampler's period, s
    stop_time = 60.0               # optional default for `cosim run`
    fmu_dir = "../../out/fmus"     # optional: where `fmu` names are looked up, relative to
                                   # this file (cosim run --fmus overrides it)
    connections = [
        "plant.encoder[1] -> joint1.DisplacementSensor",
        "generator.reference -> controller.reference",   # whole vectors, element by element
    ]

    [components.plant]
    fmu = "Plant_fmi2.fmu"
    parameters = { "InitialPos[1]" = 0.0 }

    [components.gateway]           # a Python component instead of an FMU
    python = "hil.gateway:Gateway"
    parameters = { channel = "vcan0" }

    [components.inputs]            # signals from a CSV file (cosim.core.source)
    source = "inputs.csv"

    joints = ["pan", "tilt"]       # optional: the URDF's names of the Generator's targets, in
                                   # order (moveTo by names in a scenario)

    [record]
    desired = ["generator.reference[1]", "generator.reference[2]"]   # one per joint
    measured = ["joint1.Position", "joint2.Position"]
    signals = ["plant.q[1]"]       # anything else to keep
"""
from __future__ import annotations

import importlib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path


from ..core.component import Component, SystemFileError, convert
from ..core.joints import check_start, value as joint_value


@dataclass
class ComponentSpec:
    name: str
    fmu: Path | None
    python: str | None
    parameters: dict
    source: Path | None = None     # a CSV file of signals (cosim.source.InputFile)


@dataclass
class SystemSpec:
    path: Path
    name: str
    period: float
    stop_time: float | None
    components: dict[str, ComponentSpec]
    connections: list[tuple[str, str, str, str]]   # source comp, port, destination comp, port
    desired: list[tuple[str, str]]
    measured: list[tuple[str, str]]
    signals: list[tuple[str, str]]
    fmu_dir: Path | None = None                    # where the fmu names were looked up
    start_time: float = 0.0
    qualified: bool = True   # result columns component.port; a run of one FMU names them as FMPy does
    joints: list[str] = field(default_factory=list)   # the URDF's names of the Generator's targets


_CONNECTION = re.compile(r"^\s*([A-Za-z_]\w*)\.(\S+)\s*->\s*([A-Za-z_]\w*)\.(\S+)\s*$")
_SIGNAL = re.compile(r"^([A-Za-z_]\w*)\.(\S+)$")


def _signal(path: Path, text) -> tuple[str, str]:
    m = _SIGNAL.match(text) if isinstance(text, str) else None
    if not m:
        raise SystemFileError(f"{path}: {text!r} is not a signal (component.port)")
    return m.group(1), m.group(2)


def read_toml(path: Path, what: str) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SystemFileError(f"{what} not found: {path}") from None
    except UnicodeDecodeError:
        raise SystemFileError(f"{path}: {_not_text(path)}") from None
    except OSError as e:
        raise SystemFileError(f"{path}: cannot read it ({e.strerror or e})") from None
    except tomllib.TOMLDecodeError as e:
        raise SystemFileError(f"{path}: malformed TOML: {e}") from None
    except RecursionError:
        raise SystemFileError(f"{path}: malformed TOML: nested too deeply") from None


def _not_text(path: Path) -> str:
    """What a file that is no UTF-8 text, given as a system or scenario file, is instead."""
    import zipfile
    if zipfile.is_zipfile(path):
        return "a zip file, not a system file (TOML): an FMU is named *.fmu, an SSP package *.ssp"
    return "not a system file: TOML is UTF-8 text, and this is not"


def number(path, where, x, minimum=None, strict=False) -> float:
    """x as a float, if it is a finite number (above minimum)."""
    ok = not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x)
    if ok and minimum is not None:
        ok = x > minimum if strict else x >= minimum
    if not ok:
        bound = "" if minimum is None else f" {'>' if strict else '>='} {minimum}"
        raise SystemFileError(f"{path}: {where} must be a number{bound}, not {x!r}")
    return float(x)


def no_fmu_folder(path: str | Path, fmus) -> None:
    """A folder of FMUs (--fmus) is where a system file's FMUs are: an SSP package carries its
    own and an FMU is its own file, so with them it is refused rather than ignored."""
    kind = {".ssp": "an SSP package, which carries its own FMUs", ".fmu": "an FMU"}.get(Path(path).suffix.lower())
    if fmus is not None and kind:
        raise SystemFileError(f"--fmus {fmus}: a folder of FMUs is for a system file (TOML), and {path} is {kind}")


def load(path: str | Path, fmu_dir: str | Path | None = None) -> SystemSpec:
    """The system file at path; fmu_dir (cosim run --fmus) overrides the file's own fmu_dir."""
    path = Path(path)
    data = read_toml(path, "system file")
    known = {"name", "period", "stop_time", "fmu_dir", "connections", "components", "record", "joints"}
    unknown = set(data) - known
    if unknown:
        raise SystemFileError(f"{path}: unknown keys {sorted(unknown)} (known: {sorted(known)})")
    period = number(path, "period (s)", data.get("period"), 0, strict=True)
    stop = data.get("stop_time")
    stop = number(path, "stop_time", stop, 0, strict=True) if stop is not None else None
    if not isinstance(data.get("fmu_dir", "."), str):
        raise SystemFileError(f"{path}: fmu_dir must be a folder name, not {data['fmu_dir']!r}")
    if not isinstance(data.get("name", ""), str):
        raise SystemFileError(f"{path}: name must be a string, not {data['name']!r}")
    base = Path(fmu_dir) if fmu_dir is not None else path.parent / data.get("fmu_dir", ".")
    raw = data.get("components")
    if not isinstance(raw, dict) or not raw:
        raise SystemFileError(f"{path}: no [components.<name>] tables")
    comps = {name: _component(path, name, c, base) for name, c in raw.items()}
    connections = _connections(path, data.get("connections", []), comps)
    lists = _record(path, data.get("record", {}), comps)
    return SystemSpec(path, data.get("name", path.stem), period, stop, comps, connections,
                      lists["desired"], lists["measured"], lists["signals"], base, joints=_joints(path, data))


def _component(path: Path, name: str, c, base: Path) -> ComponentSpec:
    """The table components.<name>: exactly one of an FMU (looked up in base), a Python class
    or a CSV file of signals (next to the system file), and its parameters."""
    if not re.fullmatch(r"[A-Za-z_]\w*", name):
        raise SystemFileError(f"{path}: component name {name!r} is not an identifier")
    if not isinstance(c, dict):
        raise SystemFileError(f"{path}: components.{name} must be a table")
    bad = set(c) - {"fmu", "python", "source", "parameters"}
    if bad:
        raise SystemFileError(f"{path}: components.{name}: unknown keys {sorted(bad)}")
    if sum(k in c for k in ("fmu", "python", "source")) != 1:
        raise SystemFileError(f"{path}: components.{name} needs exactly one of fmu, python or source")
    if "source" in c and (not isinstance(c["source"], str) or c.get("parameters")):
        raise SystemFileError(f"{path}: components.{name}.source must be a CSV file name "
                              "(and takes no parameters)")
    params = c.get("parameters", {})
    if not isinstance(params, dict):
        raise SystemFileError(f"{path}: components.{name}.parameters must be a table")
    fmu = None
    if "python" in c and not (isinstance(c["python"], str) and
                              re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*", c["python"])):
        raise SystemFileError(f"{path}: components.{name}.python must be 'package.module:Class', "
                              f"not {c['python']!r}")
    if "fmu" in c:
        if not isinstance(c["fmu"], str):
            raise SystemFileError(f"{path}: components.{name}.fmu must be a file name")
        fmu = base / c["fmu"]
    source = path.parent / c["source"] if "source" in c else None
    return ComponentSpec(name, fmu, c.get("python"), params, source)


def _connections(path: Path, texts, comps: dict) -> list[tuple[str, str, str, str]]:
    """The connections 'a.port -> b.port', between components of the system."""
    if not isinstance(texts, list):
        raise SystemFileError(f"{path}: connections must be a list of 'a.port -> b.port'")
    connections = []
    for text in texts:
        m = _CONNECTION.match(text) if isinstance(text, str) else None
        if not m:
            raise SystemFileError(f"{path}: connection {text!r} is not 'a.port -> b.port'")
        for comp in (m.group(1), m.group(3)):
            if comp not in comps:
                raise SystemFileError(f"{path}: connection {text!r}: no component {comp!r}")
        connections.append(m.groups())
    return connections


def _record(path: Path, record, comps: dict) -> dict[str, list[tuple[str, str]]]:
    """The [record] table: desired, measured (paired up, one per joint) and other signals."""
    if not isinstance(record, dict):
        raise SystemFileError(f"{path}: record must be a table")
    lists = {}
    for key in ("desired", "measured", "signals"):
        items = record.get(key, [])
        if not isinstance(items, list):
            raise SystemFileError(f"{path}: record.{key} must be a list of signals")
        lists[key] = [_signal(path, s) for s in items]
        for comp, _ in lists[key]:
            if comp not in comps:
                raise SystemFileError(f"{path}: record.{key}: no component {comp!r}")
    if len(lists["desired"]) != len(lists["measured"]):
        raise SystemFileError(f"{path}: record.desired and record.measured must pair up, one per joint")
    return lists


def _joints(path: Path, data: dict) -> list[str]:
    """The system's joint names: distinct, non-empty strings."""
    names = data.get("joints", [])
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise SystemFileError(f"{path}: joints must be a list of joint names, not {names!r}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise SystemFileError(f"{path}: joints names {twice[0]!r} twice")
    return names


def instantiate(spec: SystemSpec, validate: bool = True) -> dict[str, Component]:
    """The components of the system, each FMU file loaded once (with validate=False also one
    whose model description fails validation: its FMU's `problems` say what is wrong). Input
    files come last: their columns take the types of the inputs they feed."""
    from ..core.fmu import FMU
    fmus: dict[Path, FMU] = {}
    components: dict[str, Component] = {}
    try:
        for name, c in spec.components.items():
            if c.fmu is not None:
                key = c.fmu.resolve()
                if key not in fmus:
                    fmus[key] = FMU(c.fmu, validate=validate)
                components[name] = fmus[key].instantiate(name, c.parameters)
            elif c.python is not None:
                components[name] = _python_component(spec.path, name, c)
        for name, c in spec.components.items():
            if c.source is not None:
                from ..core.source import InputFile
                components[name] = InputFile(name, str(c.source), _source_kinds(spec, name, c, components))
        check_parameters(spec, components)
        _check_joint_count(spec, components)
    except Exception:
        for comp in components.values():
            comp.terminate()
        raise
    return dict(sorted(components.items(), key=lambda kv: list(spec.components).index(kv[0])))


def _check_joint_count(spec: SystemSpec, components: dict[str, Component]) -> None:
    """The joint names, if given, are one per Generator target."""
    gen = components.get("generator")
    targets = [p for p in gen.ports if re.fullmatch(r"target\[\d+\]", p)] if gen is not None else []
    if spec.joints and targets and len(targets) != len(spec.joints):
        raise SystemFileError(f"{spec.path}: joints names {len(spec.joints)} joints, the generator has "
                              f"{len(targets)} targets")


#: what a Joint converts with, and the Plant's parameter of its joint that must agree
_CONVERSIONS = (("GearRatio", "GearRatio"), ("CountsPerRev", "CountsPerRev"), ("InitialPos", "InitialPos"),
                ("SensorSign", "EncoderPolarity"), ("ActuatorSign", "MotorPolarity"))


def check_parameters(spec: SystemSpec, components: dict[str, Component]) -> None:
    """The checks of the components' parameters as they are now (instantiated, or reset to a
    sweep's point): the Joints convert as the Plant counts, the start pose is within the limits
    and the reference starts there."""
    check_conversions(spec, components)
    check_start(components, spec.connections)


def check_conversions(spec: SystemSpec, components: dict[str, Component]) -> None:
    """A Joint fed by the Plant's encoder[i] must convert as the Plant counts: the same gear
    ratio, counts per revolution, initial position and wiring. A Joint left at its defaults
    (a gear ratio of 1, 2000 counts) would run and report nonsense."""
    from ..core.component import ConfigurationError

    for src, out, dst, inp in spec.connections:
        m = re.fullmatch(r"encoder\[(\d+)\]", out)
        if not m or inp != "DisplacementSensor":
            continue
        for joint_name, plant_name in _CONVERSIONS:
            counted = _counted_with(src, components[src], plant_name, int(m.group(1)))
            if joint_name not in components[dst].ports or counted is None:
                continue
            a, (b, which) = joint_value(components[dst], joint_name), counted  # as set: a sweep resets them
            if a is not None and b is not None and float(a) != float(b):
                raise ConfigurationError(
                    f"{spec.path}: {dst}.{joint_name} = {a!r} but {which}: the Joint "
                    f"converts {src}.{out} as the Plant counts it (set {dst}'s {joint_name} to {b!r})")


def _counted_with(name: str, plant: Component, parameter: str, m: int) -> tuple[object, str] | None:
    """(what the Plant counts joint m with, those words for a message); None if it does not say.
    A component in the Plant's place without its parameters (the HIL gateway) says counted_with."""
    port = f"{parameter}[{m}]"
    if port in plant.ports:
        value = joint_value(plant, port)
        return value, f"{name}.{port} = {value!r}"
    if hasattr(plant, "counted_with"):
        return plant.counted_with(parameter, m)
    return None


def _source_kinds(spec: SystemSpec, name: str, c: ComponentSpec, components) -> dict:
    """For each column of an input file that is connected: (the type of the input it feeds,
    whether it is held rather than interpolated: not a continuous Real)."""
    from ..core.names import vector_elements
    from ..core.source import read_table
    columns = read_table(c.source)[1]
    kinds = {}
    for src, out, dst, inp in spec.connections:
        if src != name or dst not in components:
            continue
        target = components[dst]
        outs, ins = vector_elements(columns, out), vector_elements(target.ports, inp)
        if not outs:
            raise SystemFileError(f"{spec.path}: connection {src}.{out} -> {dst}.{inp}: "
                                  f"{c.source.name} has no column {out!r}")
        for o, i in zip(outs, ins):
            port = target.ports[i]
            variable = getattr(target, "fmu", None) and target.fmu.elements.get(i, (None,))[0]
            discrete = getattr(variable, "variability", "continuous") != "continuous"
            kinds[o] = (port.type, discrete or port.type != "Real")
            if port.type == "Integer":  # every value must fit the input's type: never wrapped
                for value in sorted(set(columns[o].tolist())):  # Python numbers: an Int64's exactly
                    convert(f"{c.source.name}, column {o} -> {dst}", port, value)
    return kinds


def _python_component(path: Path, name: str, c: ComponentSpec) -> Component:
    """The class named by `python = "module:Class"`. Importing the module runs its code (a
    system file is code, as a Makefile is); the class must be a Component before it is called."""
    module, _, attr = c.python.partition(":")
    where = f"{path}: components.{name}: cannot load {c.python!r}"
    try:
        cls = getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError, ValueError) as e:
        raise SystemFileError(f"{where} ({e})") from None
    except SyntaxError as e:
        raise SystemFileError(f"{where}: SyntaxError: {e.msg} (line {e.lineno})") from None
    except SystemExit as e:  # the module ended the process on import: it must not end the run
        raise SystemFileError(f"{where}: importing it called sys.exit({e.code!r})") from None
    except Exception as e:
        raise SystemFileError(f"{where}: importing it raised {type(e).__name__}: {e}") from None
    if not (isinstance(cls, type) and issubclass(cls, Component)):
        raise SystemFileError(f"{path}: components.{name}: {c.python} is not a cosim Component "
                              "class (cosim.core.component.Component)")
    parameters = dict(c.parameters)
    for key in getattr(cls, "path_parameters", ()):  # files, named relative to the system file
        if isinstance(parameters.get(key), str):
            parameters[key] = str(path.parent / parameters[key])
    try:
        return cls(name, **parameters)
    except TypeError as e:  # parameters its constructor does not take
        raise SystemFileError(f"{path}: components.{name}: {e}") from None
