"""Scenario files: commands at given times, as the paper's Table 2.

    stop_time = 60.0
    generator = "generator"        # the component that takes moveTo (default "generator")

    [[command]]
    time = 5.0
    moveTo = [1.0, 1.0]            # target per joint, rad
    duration = 10.0                # s

    [[command]]
    time = 20.0
    set = { "pid1.Kp" = 40.0 }     # any input or tunable parameter
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .system import SystemFileError, number, read_toml


@dataclass
class Command:
    time: float
    move_to: list[float] | None = None
    duration: float | None = None
    set: dict[str, object] = field(default_factory=dict)


@dataclass
class Scenario:
    path: Path | None
    stop_time: float | None
    generator: str
    commands: list[Command]


def load(path: str | Path) -> Scenario:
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
            if not isinstance(target, list) or not target:
                raise SystemFileError(f"{path}: {where}: moveTo must be a list of target positions")
            cmd.move_to = [number(path, f"{where}: moveTo", x) for x in target]
            cmd.duration = number(path, f"{where}: duration", c.get("duration"), 0, strict=True)
        if "set" in c:
            if not isinstance(c["set"], dict):
                raise SystemFileError(f"{path}: {where}: set must be a table of signal = value")
            cmd.set = dict(c["set"])
        if cmd.move_to is None and not cmd.set:
            raise SystemFileError(f"{path}: {where} has neither moveTo nor set")
        commands.append(cmd)
    commands.sort(key=lambda c: c.time)
    return Scenario(path, stop, data.get("generator", "generator"), commands)
