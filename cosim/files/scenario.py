"""Scenario files: commands at given times, as the paper's Table 2.

    stop_time = 60.0
    generator = "generator"        # the component that takes moveTo (default "generator")

    [[command]]
    time = 5.0
    moveTo = [1.0, 1.0]            # target per joint, rad
    duration = 10.0                # s

    [[command]]
    time = 12.0
    moveTo = { tilt = 0.5 }        # by the URDF's joint names (the system file's `joints`):
    duration = 4.0                 # the joints left out keep the target they last had

    [[command]]
    time = 20.0
    set = { "pid1.Kp" = 40.0 }     # any input or tunable parameter

A move by names is turned into the Generator's list of targets when the scenario is loaded
with its system: each joint it leaves out keeps its last target (its start pose, the
Generator's InitialPos, before the first move), so a partial move leaves the other joints
where they were sent.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .system import SystemFileError, number, read_toml


@dataclass
class Command:
    time: float
    move_to: list[float] | None = None    # one target per Generator joint, in order
    named: dict[str, float] | None = None  # targets by joint name, until resolved
    duration: float | None = None
    set: dict[str, object] = field(default_factory=dict)


@dataclass
class Scenario:
    path: Path | None
    stop_time: float | None
    generator: str
    commands: list[Command]


def load(path: str | Path, system=None) -> Scenario:
    """The scenario file, checked; with its system (a SystemSpec), moves by joint names become
    lists of targets (see the module's docstring)."""
    path = Path(path)
    data = read_toml(path, "scenario file")
    unknown = set(data) - {"stop_time", "generator", "command"}
    if unknown:
        raise SystemFileError(f"{path}: unknown keys {sorted(unknown)}")
    stop = data.get("stop_time")
    stop = number(path, "stop_time", stop, 0, strict=True) if stop is not None else None
    if not isinstance(data.get("command", []), list):
        raise SystemFileError(f"{path}: command must be an array of tables ([[command]])")
    if not isinstance(data.get("generator", ""), str):
        raise SystemFileError(f"{path}: generator must be a component name, not {data['generator']!r}")
    commands = []
    for k, c in enumerate(data.get("command", []), start=1):
        where = f"command {k}"
        if not isinstance(c, dict):
            raise SystemFileError(f"{path}: {where} must be a table")
        bad = set(c) - {"time", "moveTo", "duration", "set"}
        if bad:
            raise SystemFileError(f"{path}: {where}: unknown keys {sorted(bad)}")
        t = number(path, f"{where}: time", c.get("time"), 0)
        cmd = Command(t)
        if "moveTo" in c:
            target = c["moveTo"]
            if isinstance(target, dict) and target:
                cmd.named = {k: number(path, f"{where}: moveTo.{k}", x) for k, x in target.items()}
            elif not isinstance(target, list) or not target:
                raise SystemFileError(f"{path}: {where}: moveTo must be a list of target positions, "
                                      "or a table of joint name = target")
            else:
                cmd.move_to = [number(path, f"{where}: moveTo", x) for x in target]
            cmd.duration = number(path, f"{where}: duration", c.get("duration"), 0, strict=True)
        if "set" in c:
            if not isinstance(c["set"], dict):
                raise SystemFileError(f"{path}: {where}: set must be a table of signal = value")
            cmd.set = dict(c["set"])
        if cmd.move_to is None and cmd.named is None and not cmd.set:
            raise SystemFileError(f"{path}: {where} has neither moveTo nor set")
        commands.append(cmd)
    commands.sort(key=lambda c: c.time)
    sc = Scenario(path, stop, data.get("generator", "generator"), commands)
    if any(c.named is not None for c in commands):
        _resolve(sc, system)
    return sc


def _resolve(sc: Scenario, system) -> None:
    """Moves by joint names as full lists of targets, in time order: a joint left out keeps its
    last target (the Generator's InitialPos before the first move)."""
    joints = list(getattr(system, "joints", None) or [])
    if not joints:
        raise SystemFileError(f"{sc.path}: moveTo by joint names needs a system file that names its "
                              "joints (joints = [...], as cosim system writes it)")
    gen = system.components.get(sc.generator)
    given = gen.parameters if gen is not None else {}
    last = [given.get(f"InitialPos[{i}]", 0.0) for i in range(1, len(joints) + 1)]
    for k, cmd in enumerate(sc.commands, start=1):
        if cmd.named is not None:
            for name, x in cmd.named.items():
                if name not in joints:
                    raise SystemFileError(f"{sc.path}: the command at t = {cmd.time:g} s: moveTo names no "
                                          f"joint {name!r} (the system's joints: {', '.join(joints)})")
                last[joints.index(name)] = x
            cmd.move_to = list(last)
        elif cmd.move_to is not None:
            last = list(cmd.move_to)
