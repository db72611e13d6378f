"""What a joint must do under a voltage: the stuck-encoder check of the gateway.

A free joint (enabled, brake off, not pushed into its end stop) whose motor gets a voltage v
produces the torque G Kt (v - Kb G qd) / R. Against it: gravity, g(q) at the pose the encoders
give (pinocchio, the URDF's bodies), known to within GRAVITY_MARGIN of itself plus GRAVITY_FLOOR
of the most gravity the joint can see (masses and centres of mass off the URDF's); Coulomb and
viscous friction up to MARGIN times the catalogue's Fc and Fv. The joint must break away from
rest in the direction sigma once sigma G Kt v / R beats sigma g(q), the gravity band and the
friction; its inertia is at least the rotor's G^2 Jm and at most M_max, that and the most the
links beyond the joint can have about its axis. From rest at the last count, with the voltage of
each period, the least the joint can have turned is integrated (the most inertia to speed up,
the least to slow down, gravity at its least helpful and friction always against it); once that
is STUCK_COUNTS counts and the encoder has not counted, the encoder is stuck, or the joint
blocked where no stop is. A direction that changes (or a joint held at rest) starts from rest
again. Gravity is signed: a joint that gravity pulls down against too small a voltage must fall,
and a voltage that works with gravity needs only beat friction. On Janus's Table 2 a stuck
encoder trips within 0.1 s of the voltage that would move the joint (tests/test_hil_stuck.py);
holding at rest, by friction or by a gravity compensation up to GRAVITY_MARGIN off, never trips.

The inertia bounds come from the robot's rigid-body data, once: a distance from a point on the
joint's axis is the same in every configuration, so the reach of each link's centre of mass from
the joint is bounded by the sum of the link offsets along the chain; a joint whose axis is fixed
in the world (no actuated joint above it) sees gravity only across its axis. The coupling of the
other joints' motion (their accelerations through M(q), Coriolis and centrifugal torques) is
left to the margins.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

#: counts the model must have turned the joint by before an encoder that did not count is stuck
STUCK_COUNTS = 3
SUBSTEPS = 10
#: friction (Coulomb and viscous) up to this times the catalogue's, and the most inertia this
#: times the bound's (the gateway's friction_margin and gravity_margin override the first two)
MARGIN = 1.1
#: gravity at the pose off the URDF's by this fraction of itself, plus GRAVITY_FLOOR of the most
#: the joint can see (a centre of mass off the URDF's where g(q) is near 0)
GRAVITY_MARGIN = 0.08
GRAVITY_FLOOR = 0.01


@dataclass
class Bound:
    friction: float  # N.m: the most Coulomb friction, friction_margin Fc
    viscous: float   # N.m.s/rad: the most viscous friction, friction_margin Fv
    gravity: float   # N.m: the most gravity torque the joint can see, in any configuration
    gravity_margin: float  # g(q)'s fraction off the URDF's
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


def bounds(robot, friction_margin: float = MARGIN, gravity_margin: float = GRAVITY_MARGIN) -> list[Bound]:
    """Per actuated joint, the bounds of the module's docstring (friction_margin: the most
    friction, static included, in catalogue Fc; gravity_margin: g(q)'s fraction off the URDF's)."""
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
        out.append(Bound(friction_margin * d["Fc"], friction_margin * d["Fv"], gravity, gravity_margin, MARGIN * inertia, abs(d["GearRatio"]) * d["Kt"] / d["R"],
                         2 * math.pi / (abs(d["GearRatio"]) * d["CountsPerRev"]), d["Kb"] * abs(d["GearRatio"]),
                         d["Jm"] * d["GearRatio"] ** 2))
    return out


class Gravity:
    """g(q): the torques that hold the actuated joints still at the pose q against gravity, as
    cosim.robot.urdf.gravity gives them, with pinocchio's model made once (a call per sample)."""

    def __init__(self, robot):
        self.model = robot.pinocchio_model(with_armature=False)
        self.data = self.model.createData()
        self.T, self.offset = robot.coupling()

    def __call__(self, q) -> list[float]:
        import numpy as np
        import pinocchio as pin
        bodies = self.T @ np.asarray(q, dtype=float) + self.offset
        config = []
        for j, value in zip(range(1, self.model.njoints), bodies):  # a continuous joint's: cos, sin
            config += [math.cos(value), math.sin(value)] if self.model.joints[j].nq == 2 else [value]
        return list(self.T.T @ pin.computeGeneralizedGravity(self.model, self.data, np.array(config)))


class StuckEncoder:
    """One joint's check: `sample` once a period with the encoder's change, the voltage the
    motor had during the period, the gravity torque at the pose the encoders give, whether the
    joint was free to move and whether it is in its upper or lower stop."""

    def __init__(self, bound: Bound):
        self.bound = bound
        self.reset(0.0)

    def reset(self, sign: float) -> None:
        self.sign, self.speed = sign, 0.0  # rad/s in the direction the joint must move
        self.turned = self.time = 0.0

    def _against(self, sign: float, load: float) -> float:
        """The most torque gravity and friction oppose a breakaway in direction sign with."""
        b = self.bound
        return sign * load + b.gravity_margin * abs(load) + GRAVITY_FLOOR * b.gravity + b.friction

    def direction(self, volts: float, load: float) -> float:
        """+1 or -1: where the joint at rest must move under volts; 0: it may be held."""
        for sign in (1.0, -1.0):
            if sign * self.bound.torque_per_volt * volts > self._against(sign, load):
                return sign
        return 0.0

    def _advance(self, drive: float, against: float, dt: float) -> None:
        """The least progress in dt under the motor's drive (its torque at rest, in the
        direction of motion): the most inertia to speed up, the least to slow down."""
        b, s = self.bound, self.speed
        torque = drive - b.torque_per_volt * b.back_emf * s - against - b.viscous * s
        speeding_up = torque > 0
        a = torque / (b.inertia if speeding_up else max(b.rotor, 1e-12))
        after = s + a * dt
        if after < 0:  # it stops within dt: at rest the drive beats the hold (direction != 0)
            self.turned += s * s / (-2 * a)
            self.speed = 0.0
            return
        self.turned += 0.5 * (s + after) * dt
        self.speed = after

    def sample(self, delta: int, volts: float, load: float, free: bool, h: float,
               stops: tuple[bool, bool] = (False, False)) -> str | None:
        """None, or why the encoder must be stuck. stops: in the upper stop, in the lower."""
        b = self.bound
        sign = self.direction(volts, load)
        blocked = (sign > 0 and stops[0]) or (sign < 0 and stops[1])
        if delta or not free or blocked or sign != self.sign or not sign:
            self.reset(sign)  # from rest: a period's mean speed says nothing of its end
            return None
        drive, against = sign * b.torque_per_volt * volts, self._against(sign, load)
        for _ in range(SUBSTEPS):  # the back-EMF's time constant is about a period
            self._advance(drive, against, h / SUBSTEPS)
        self.time += h
        if self.turned >= STUCK_COUNTS * b.count:
            return (f"has not counted for {self.time * 1e3:.0f} ms at {volts:+.2f} V with gravity asking "
                    f"{load:+.3f} N.m, under which the free joint turns by {self.turned / b.count:.0f} counts "
                    "or more: stuck encoder or blocked joint")
        return None
