"""Which Plant joint each Generator target drives, and that joint's limits: the paper's wiring
target[i] -> reference[i] -> (the controller compares it with) sensor.Position[i] <- a Joint's
Position, whose DisplacementSensor <- the Plant's encoder[m]. With it, a system's start pose
and every moveTo target are checked against the limits of the joint they move (HasStops,
PosMin, PosMax of the Plant, or of a gateway with the Plant's ports), at load, in a scenario
and at a console; so is every position of a trajectory file (cosim.robot.trajectory) in the
Generator's place, whose column i is target i.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from .component import Component, ConfigurationError


@dataclass
class Wiring:
    """Generator target i moves Joint `joint`, which reads the Plant `plant`'s joint m."""
    target: int        # 1-based, as the ports count
    joint: str
    plant: str
    m: int


def value(comp: Component, name: str):
    """The value comp was instantiated with (its start value where none was given)."""
    given = getattr(comp, "parameters", None) or {}
    return given.get(name, comp.ports[name].start)


def _pairs(connections):
    """(source, output, target, input) of 4-tuples or of the Sampler's connections."""
    return [(c.source, c.output, c.target, c.input) if hasattr(c, "source") else tuple(c) for c in connections]


def wiring(components: dict[str, Component], connections, generator: str = "generator") -> list[Wiring]:
    """The targets of `generator` that can be traced to a Plant joint with limits; connections
    (4-tuples or the Sampler's) of single elements."""
    feeds = {(dst, inp): (src, out) for src, out, dst, inp in _pairs(connections)}
    gen = components.get(generator)
    if gen is None:
        return []
    found = []
    for i in _targets(gen):
        joint = next((src for (dst, inp), (src, out) in feeds.items()
                      if inp == f"Position[{i}]" and out == "Position"), None)
        src, out = feeds.get((joint, "DisplacementSensor"), (None, ""))
        e = re.fullmatch(r"encoder\[(\d+)\]", out)
        if e and (f"PosMin[{e.group(1)}]" in components[src].ports or hasattr(components[src], "joint_limits")):
            found.append(Wiring(i, joint, src, int(e.group(1))))
    return found


def _targets(gen: Component) -> list[int]:
    """The joints a reference source moves (1-based): the Generator's target[i], or the joints of
    a trajectory file (cosim.robot.trajectory)."""
    if hasattr(gen, "positions"):
        return list(range(1, gen.positions.shape[1] + 1))
    return [int(m.group(1)) for m in (re.fullmatch(r"target\[(\d+)\]", p) for p in gen.ports) if m]


def limits(components: dict[str, Component], d: Wiring) -> tuple[float, float] | None:
    """(lower, upper) of the Plant joint a target drives, None without end stops (a component
    in the Plant's place without its parameters, the HIL gateway, says them: joint_limits)."""
    plant = components[d.plant]
    if hasattr(plant, "joint_limits"):
        return plant.joint_limits(d.m)
    if not value(plant, f"HasStops[{d.m}]"):
        return None
    return float(value(plant, f"PosMin[{d.m}]")), float(value(plant, f"PosMax[{d.m}]"))


def _what(d: Wiring) -> str:
    return f"{d.joint} ({d.plant} joint {d.m})"


def check_move(components: dict[str, Component], connections, targets, generator: str = "generator",
               where: str = "moveTo") -> None:
    """Refuse a moveTo whose target (one per generator joint, in order; None: a joint it does
    not move) lies outside the limits of the joint it moves, naming the joint and its limits."""
    for d in wiring(components, connections, generator):
        bounds = limits(components, d)
        if bounds is None or d.target > len(targets) or targets[d.target - 1] is None:
            continue
        x = float(targets[d.target - 1])
        if not bounds[0] <= x <= bounds[1]:
            raise ConfigurationError(f"{where}: target {d.target} = {x!r} moves {_what(d)} outside its limits "
                                     f"[{bounds[0]!r}, {bounds[1]!r}]")


def check_start(components: dict[str, Component], connections, generator: str = "generator") -> None:
    """The start pose: every Plant joint with end stops starts inside them, and the Generator's
    reference starts where its Joint does (else the first sample is a step, or the joint starts
    in its stop and is thrown out); a trajectory in its place also stays within the limits."""
    for name, comp in components.items():
        for port in comp.ports:
            m = re.fullmatch(r"InitialPos\[(\d+)\]", port)
            if not m or f"HasStops[{m.group(1)}]" not in comp.ports:
                continue
            d = Wiring(0, name, name, int(m.group(1)))
            bounds, q0 = limits(components, d), float(value(comp, port))
            if bounds is not None and not bounds[0] <= q0 <= bounds[1]:
                raise ConfigurationError(f"{name}.{port} = {q0!r} starts joint {d.m} outside its limits "
                                         f"[{bounds[0]!r}, {bounds[1]!r}] (inside its end stop)")
    gen = components.get(generator)
    if hasattr(gen, "positions"):
        _check_trajectory(components, connections, generator)
        return
    for d in wiring(components, connections, generator):
        key = f"InitialPos[{d.target}]"
        if gen is None or key not in gen.ports or "InitialPos" not in components[d.joint].ports:
            continue
        a, b = float(value(gen, key)), float(value(components[d.joint], "InitialPos"))
        if a != b:
            raise ConfigurationError(f"{generator}.{key} = {a!r} but {d.joint}.InitialPos = {b!r}: the "
                                     f"reference starts where the joint does (set both to the start pose)")


def _check_trajectory(components: dict[str, Component], connections, generator: str) -> None:
    """A trajectory file's positions within the limits of the joints they move, from where
    those joints start."""
    gen = components[generator]
    bounds = {}
    for d in wiring(components, connections, generator):
        b = limits(components, d)
        if b is not None:
            bounds[d.target - 1] = b
        if "InitialPos" in components[d.joint].ports:
            q0, first = float(value(components[d.joint], "InitialPos")), float(gen.positions[0, d.target - 1])
            if abs(first - q0) > 1e-9 * max(1.0, abs(q0)):
                raise ConfigurationError(f"trajectory {gen.file}: joint {gen.joints[d.target - 1]!r} starts at "
                                         f"{first!r}, but {d.joint}.InitialPos = {q0!r}: the reference starts "
                                         "where the joint does (cosim system --trajectory sets the start pose)")
    check_trajectory_limits(gen.file, gen.joints, gen.positions, gen.times, bounds)


def check_trajectory_limits(path, joints: list[str], q, t, bounds: dict[int, tuple]) -> None:
    """Every position of a trajectory (rows q at times t) within the limits of its joint;
    bounds: 0-based column -> (lower, upper)."""
    for j, (lo, hi) in bounds.items():
        out = [k for k, x in enumerate(q[:, j]) if not lo <= x <= hi]
        if out:
            k = out[0]
            raise ConfigurationError(f"trajectory {path}: joint {joints[j]!r} at {float(q[k, j])!r} at "
                                     f"t = {float(t[k]):g} s is outside its limits [{lo!r}, {hi!r}]")
