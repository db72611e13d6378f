"""What a joint must do under a voltage: the stuck-encoder check of the gateway.

A free joint (enabled, brake off, not pushed into its end stop) whose motor gets a voltage v
produces the torque G Kt (v - Kb G qd) / R. Gravity and Coulomb friction hold at most
hold = 1.2 (g_max + Fc) (the 1.2 for friction above the catalogue's); the joint's inertia is
at least the rotor's G^2 Jm and at most M_max, that and the most the links beyond the joint can
have about its axis. From rest at the last count, with the voltage of each period, the least
the joint can have turned is integrated (the most inertia to speed up, the least to slow down,
gravity and friction always against it); once that is STUCK_COUNTS counts and the encoder has
not counted, the encoder is stuck, or the joint blocked where no stop is. A voltage that
changes sign starts from rest again. A voltage under what holds the joint never trips: the
check is as fast as the voltage is above that (Janus's pan at 6 s of Table 2: within 0.1 s;
its tilt, 0.5 V against 0.44 V that gravity and friction hold: 0.3 s).

The bounds come from the robot's rigid-body data, once: a distance from a point on the joint's
axis is the same in every configuration, so the reach of each link's centre of mass from the
joint is bounded by the sum of the link offsets along the chain; a joint whose axis is fixed in
the world (no actuated joint above it) sees gravity only across its axis.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: counts the model must have turned the joint by before an encoder that did not count is stuck
STUCK_COUNTS = 3
SUBSTEPS = 10
MARGIN = 1.2


@dataclass
class Bound:
    hold: float      # N.m: the most torque that gravity and friction can hold the joint with
    inertia: float   # kg.m^2: the most inertia about the joint's axis, the rotor's included
    torque_per_volt: float  # N.m/V at standstill: G Kt / R
    count: float     # rad per encoder count
    back_emf: float  # V per rad/s of the joint: Kb G
    rotor: float     # kg.m^2: the least inertia, the rotor's G^2 Jm


def _rotation(rpy):
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return [[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr]]


def _subtree(parent: list[int], body: int) -> list[int]:
    """body and every body beyond it (parent[i] is body i's parent, 1-based, 0 the base)."""
    out = [body]
    for i in range(len(parent)):
        if parent[i] - 1 in out and i not in out:
            out.append(i)
    return out


def _reach(rb, top: int, body: int) -> float:
    """An upper bound of the distance of body's centre of mass from top's joint origin."""
    norm = lambda v: math.sqrt(sum(x * x for x in v))  # noqa: E731
    d, i = norm(rb["com"][3 * body:3 * body + 3]), body
    while i != top:
        d += norm(rb["origin"][6 * i:6 * i + 3])
        i = rb["parent"][i] - 1
    return d


def bounds(robot) -> list[Bound]:
    """Per actuated joint, the bounds of the module's docstring."""
    rb = robot.rigid_body
    g = math.sqrt(sum(x * x for x in rb["gravity"]))
    out = []
    for j, (body, d) in enumerate(zip(robot.bodies, robot.drives)):
        below = _subtree(rb["parent"], body)
        across = 1.0
        if rb["parent"][body] == 0:  # the axis is fixed in the world: gravity across it only
            rot = _rotation(rb["origin"][6 * body + 3:6 * body + 6])
            axis = [sum(rot[r][c] * rb["axis"][3 * body + c] for c in range(3)) for r in range(3)]
            along = sum(a * x for a, x in zip(axis, rb["gravity"])) / (g or 1.0)
            across = math.sqrt(max(0.0, 1.0 - along * along))
        gravity = g * across * sum(rb["mass"][b] * _reach(rb, body, b) for b in below)
        inertia = d["Jm"] * d["GearRatio"] ** 2 + sum(
            rb["mass"][b] * _reach(rb, body, b) ** 2 + sum(rb["inertia"][6 * b + k] for k in (0, 3, 5))
            for b in below)
        out.append(Bound(MARGIN * (gravity + d["Fc"]), MARGIN * inertia, abs(d["GearRatio"]) * d["Kt"] / d["R"],
                         2 * math.pi / (abs(d["GearRatio"]) * d["CountsPerRev"]), d["Kb"] * abs(d["GearRatio"]),
                         d["Jm"] * d["GearRatio"] ** 2))
    return out


class StuckEncoder:
    """One joint's check: `sample` once a period with the encoder's change, the voltage the
    motor had during the period and whether the joint was free to move."""

    def __init__(self, bound: Bound):
        self.bound = bound
        self.reset(0.0)

    def reset(self, sign: float) -> None:
        self.sign, self.speed = sign, 0.0  # rad/s in the voltage's direction
        self.turned = self.time = 0.0

    def _advance(self, volts: float, dt: float) -> None:
        """The least progress in dt: the most inertia to speed up, the least to slow down;
        gravity and friction against the motion (against the motor at rest)."""
        b, s = self.bound, self.speed
        torque = b.torque_per_volt * (volts - b.back_emf * s) - b.hold * (1.0 if s >= 0 else -1.0)
        if s == 0 and torque <= 0:
            return  # held: gravity and friction hold the joint against the motor
        speeding_up = torque * s > 0 or s == 0
        a = torque / (b.inertia if speeding_up else max(b.rotor, 1e-12))
        after = s + a * dt
        if s > 0 > after and b.torque_per_volt * volts <= b.hold:
            self.turned += s * s / (-2 * a)  # it stops within dt, and stays
            self.speed = 0.0
            return
        self.turned += 0.5 * (s + after) * dt
        self.speed = after

    def sample(self, delta: int, volts: float, free: bool, h: float) -> str | None:
        """None, or why the encoder must be stuck."""
        b = self.bound
        sign = math.copysign(1.0, volts) if volts else 0.0
        if delta or not free or sign != self.sign or not sign:
            self.reset(sign)  # from rest: a period's mean speed says nothing of its end
            return None
        for _ in range(SUBSTEPS):  # the back-EMF's time constant is about a period
            self._advance(abs(volts), h / SUBSTEPS)
        self.time += h
        if abs(self.turned) >= STUCK_COUNTS * b.count:
            return (f"has not counted for {self.time * 1e3:.0f} ms at {volts:+.1f} V, under which the free "
                    f"joint turns by {abs(self.turned) / b.count:.0f} counts or more: stuck encoder or blocked joint")
        return None
