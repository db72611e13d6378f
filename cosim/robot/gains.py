"""The starting PID gains `cosim system` writes, designed on what each joint's loop sees.

One joint's loop is the discrete PID of eq. (6) at the Sampler's period T, its output held over
the sample (the port order: no delay), on the motor behind its gear and the joint's inertia:

    L di/dt = v - R i - Kb G qd,    J qdd = G Kt i - Fv qd

(gravity is the integral's to hold; Coulomb friction and the limits are not linear). On a
coupled robot J is not one number: with the other joints held the joint sees M_jj, with them
free 1/(M^-1)_jj = M_jj - M_jo M_oo^-1 M_oj, smaller by up to 3.9 times on g1 with hands; M is
the joint-space inertia at the start pose with every rotor's G^2 Jm on its diagonal (the
Plant's model), so the joint's own reflected rotor inertia is in both. The gains are designed on
1/(M^-1)_jj, the largest loop gain the joint can meet (gains designed on M_jj made g1's coupled
loop unstable: a +-10 rad/s limit cycle against the voltage limit).

For a closed-loop natural frequency wn and damping ZETA the motor's second-order model (L left
out), J qdd = (G Kt / R) v - (G^2 Kt Kb / R + Fv) qd, gives Kp = wn^2 / b, Kd_c = (2 ZETA wn - a)
/ b, Ki_c = Kp wn / 10, with b = G Kt / (R J) and a = (G^2 Kt Kb / R + Fv) / J, per sample as eq.
(6) takes them (Ki = Ki_c T, Kd = Kd_c / T). A joint whose back-EMF and friction damp it more
than that (a > 2 ZETA wn) gets no derivative and Kp = wn a / (2 ZETA b): s^2 + a s + b Kp then
has its slow root near wn / (2 ZETA) (with wn^2 / b the root would be wn^2 / a, below the
integral on heavily damped joints, and the phase margin gone). The integral acts at a tenth of
the slowest root of s^2 + (a + b Kd_c) s + b Kp on either inertia (wn itself, on the nominal
loop): the same gains on M_jj make a slower loop (b and a go as 1 / J), whose phase margin an
integral at wn / 10 would take. They are kept where, on the third-order model sampled at T with zero-order hold:
- the closed loop's poles lie inside the unit circle and its phase margin is PM_MIN or more, on
  J = 1/(M^-1)_jj and on J = M_jj alike (the same gains: the loop sees something in between);
- the linear loop answers a STEP of position error (rad, or m) within V_max and with the
  motor's torque G Kt (v - Kb G qd) / R within the effort limit (the Plant saturates both) at
  every sample of its step response.
The fastest wn up to WN that passes is taken, down to WN_MIN; a joint that WN_MIN's gains do not
pass gets those and a note saying which check fails. The joints' loops together are checked at
the start pose too (coupled_poles): every mode of the coupled linear loop decays and none is
damped less than ZETA_MIN.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .analyze import JointModel

WN = 2 * math.pi * 5.0       # rad/s: a 5 Hz closed loop
WN_MIN = 2 * math.pi * 0.5   # the slowest loop the search goes down to
ZETA = 0.8
#: the least phase margin (degrees) of a joint's loop, and the least damping of a coupled mode
PM_MIN = 30.0
ZETA_MIN = 0.1
#: the position error step the starting gains answer inside the limits (rad, m)
STEP = {0: 0.02, 1: 0.002}


def continuous_gains(loop: JointModel, wn: float, period: float, held: JointModel | None = None) -> dict:
    """The per-sample gains of a wn, ZETA closed loop on the second-order model (the docstring);
    the integral at a tenth of the slowest root the proportional and derivative gains give
    s^2 + (a + b Kd_c) s + b Kp, on loop's inertia and on held's (M_jj: the same gains there
    make a slower loop, which an integral at wn / 10 would take the phase margin from)."""
    b = loop.G * loop.Kt / (loop.R * loop.J)
    a = (loop.G ** 2 * loop.Kt * loop.Kb / loop.R + loop.Fv) / loop.J
    kp = wn ** 2 * max(1.0, a / (2 * ZETA * wn)) / b
    kd = max(0.0, 2 * ZETA * wn - a) / b
    slowest = wn
    for other in (loop, held or loop):
        scale = loop.J / other.J   # b and a go as 1 / J
        slowest = min(slowest, *np.abs(np.roots([1.0, scale * (a + b * kd), scale * b * kp])))
    return {"Kp": kp, "Ki": kp * slowest / 10 * period, "Kd": kd / period}


def _pid(gains: dict):
    """Eq. (6) as C(z) = (k0 z^2 + k1 z + k2) / (z^2 - z): its numerator and denominator."""
    kp, ki, kd = gains["Kp"], gains["Ki"], gains["Kd"]
    return np.array([kp + ki + kd, -(kp + 2 * kd), kd]), np.array([1.0, -1.0, 0.0])


def _plant(loop: JointModel, period: float):
    """The sampled plant from the voltage to the position as numerator and denominator in z:
    det(zI - Ad + Bd C) = det(zI - Ad) (1 + C (zI - Ad)^-1 Bd) gives the numerator."""
    Ad, Bd = loop.sampled(period)
    den = np.poly(Ad)
    num = np.poly(Ad - np.outer(Bd, [1.0, 0.0, 0.0])) - den
    return num[1:], den   # the leading coefficients cancel


def closed_loop_poles(loop: JointModel, gains: dict, period: float) -> np.ndarray:
    """The poles (z) of the joint's loop closed with the PID."""
    num, den = _plant(loop, period)
    cn, cd = _pid(gains)
    return np.roots(np.polyadd(np.polymul(den, cd), np.polymul(num, cn)))


def phase_margin(loop: JointModel, gains: dict, period: float) -> float:
    """The least phase margin (degrees) over the open loop's gain crossovers (inf without one):
    180 degrees less the angle between L(e^jwT) and -1 there."""
    num, den = _plant(loop, period)
    cn, cd = _pid(gains)
    w = np.geomspace(1e-6 * math.pi, math.pi, 4000)
    z = np.exp(1j * w)
    L = np.polyval(np.polymul(num, cn), z) / np.polyval(np.polymul(den, cd), z)
    above = np.abs(L) >= 1
    cross = np.flatnonzero(above[:-1] != above[1:])
    if not len(cross):
        return math.inf
    margins = []
    for k in cross:   # the crossover between grid points k and k+1, in log |L|
        a, b = np.log(np.abs(L[k])), np.log(np.abs(L[k + 1]))
        x = w[k] * (w[k + 1] / w[k]) ** (a / (a - b))
        Lx = np.polyval(np.polymul(num, cn), np.exp(1j * x)) / np.polyval(np.polymul(den, cd), np.exp(1j * x))
        margins.append(180.0 - abs(math.degrees(np.angle(Lx))))
    return float(min(margins))


def step_peaks(loop: JointModel, gains: dict, period: float, step: float) -> tuple[float, float]:
    """(the largest |voltage|, the largest |motor torque|) of the linear loop's answer to a step
    of position error, sample by sample, the PID starting empty as the co-simulation does;
    the torque is G Kt (v - Kb G qd) / R, the current the held voltage drives once L/R is past."""
    Ad, Bd = loop.sampled(period)
    cn, _ = _pid(gains)
    x, u, e1, e2 = np.zeros(3), 0.0, 0.0, 0.0
    volts = torque = 0.0
    wn = math.sqrt(max(gains["Kp"], 1e-300) * loop.G * loop.Kt / (loop.R * loop.J))
    for _ in range(int(min(2000, max(20, 6 / (ZETA * wn * period))))):
        e = step - x[0]
        u = u + cn[0] * e + cn[1] * e1 + cn[2] * e2
        volts = max(volts, abs(u))
        torque = max(torque, abs(loop.G * loop.Kt * (u - loop.Kb * loop.G * x[1]) / loop.R))
        x, e1, e2 = Ad @ x + Bd * u, e, e1
    return volts, torque


@dataclass
class Design:
    """A joint's starting gains (eq. (6)'s, per sample, with the PID's output limits), the
    natural frequency they were designed for, and what a reader should know (None: WN's pass)."""
    gains: dict
    wn: float
    note: str | None = None


def failures(loops: dict, gains: dict, period: float, step: float, v_max: float, effort: float,
             units: tuple[str, str, str]) -> list[str]:
    """What gains fail of the checks (the docstring), one phrase each; loops: the joint on
    each inertia it may see, by the inertia's name; effort: the torque limit (inf: none); units:
    the torque's, the inertia's and the position's."""
    out, peaks = [], []
    for what, loop in loops.items():
        at = f"on J = {what} = {loop.J:.3g} {units[1]} at the {period * 1e3:g} ms sample"
        if np.max(np.abs(closed_loop_poles(loop, gains, period))) >= 1:
            out.append(f"its loop is unstable {at}")
        elif (pm := phase_margin(loop, gains, period)) < PM_MIN:
            out.append(f"its loop has a {pm:.0f} deg phase margin (under {PM_MIN:g}) {at}")
        peaks.append(step_peaks(loop, gains, period, step))
    volts, torque = (max(p) for p in zip(*peaks))
    above = ([f"{volts:.3g} V, above V_max {v_max:.3g} V"] if volts > v_max * (1 + 1e-9) else []) + (
        [f"{torque:.3g} {units[0]}, above its effort limit {effort:.3g} {units[0]}"] if torque > effort * (1 + 1e-9) else [])
    if above:
        out.append(f"a {step:g} {units[2]} step of error asks " + " and ".join(above))
    return out


def design(drive: dict, kind: int, effort: float, inertias: tuple[float, float], period: float) -> Design:
    """The starting gains of one joint: the fastest wn <= WN whose gains pass every check on the
    joint's inertias (1/(M^-1)_jj, M_jj), found by going down from WN in steps of 10 % and
    bisecting the last step; WN_MIN's with a note saying why where none passes."""
    units = (("N.m", "kg.m2", "rad"), ("N", "kg", "m"))[kind]
    loops = {"1/(M^-1)_jj": JointModel.of(drive, inertias[0]), "M_jj": JointModel.of(drive, inertias[1])}
    limit = effort if effort > 0 else math.inf

    def failed(wn):
        return failures(loops, continuous_gains(loops["1/(M^-1)_jj"], wn, period, loops["M_jj"]), period, STEP[kind],
                        drive["V_max"], limit, units)

    def result(wn, note=None):
        g = continuous_gains(loops["1/(M^-1)_jj"], wn, period, loops["M_jj"])
        return Design({**g, "u_min": -drive["V_max"], "u_max": drive["V_max"]}, wn, note)
    why = failed(WN)
    if not why:
        return result(WN)
    hi, lo = WN, WN * 0.9
    while lo > WN_MIN and failed(lo):
        hi, lo = lo, lo * 0.9
    if lo <= WN_MIN:
        lo, last = WN_MIN, failed(WN_MIN)
        if last:
            return result(WN_MIN, f"no starting gains pass: even a {WN_MIN / 2 / math.pi:.2g} Hz loop's fail "
                                  f"({'; '.join(last)}); tune them (cosim tune)")
    for _ in range(30):  # lo passes, hi fails
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if not failed(mid) else (lo, mid)
    hz = next((t for t in (f"{lo / 2 / math.pi:.{k}g}" for k in (2, 3, 4)) if t != f"{WN / 2 / math.pi:.2g}"),
              f"{lo / 2 / math.pi:.6g}")   # never "a 5 Hz loop, not 5 Hz"
    return result(lo, f"a {hz} Hz loop, not {WN / 2 / math.pi:.2g} Hz: at "
                      f"{WN / 2 / math.pi:.2g} Hz {'; '.join(why)}")


def coupled_poles(drives: list[dict], M: np.ndarray, gains: list[dict], period: float) -> tuple[np.ndarray, np.ndarray]:
    """(the poles, the joints' share of each pole's mode) of every joint's loop together, the
    joints coupled through the joint-space inertia M: the state (q, qd, i) of all joints
    sampled with zero-order hold, each PID of eq. (6) with its memory (u[k-1], e[k-1], e[k-2])."""
    from scipy.linalg import expm
    n = len(drives)
    G = np.array([abs(d["GearRatio"]) for d in drives])
    Kt, Kb, R, L, Fv = (np.array([d[k] for d in drives]) for k in ("Kt", "Kb", "R", "L", "Fv"))
    Mi = np.linalg.inv(M)
    Z, I = np.zeros((n, n)), np.eye(n)
    A = np.block([[Z, I, Z], [Z, -Mi * Fv, Mi * (G * Kt)], [Z, -np.diag(Kb * G / L), -np.diag(R / L)]])
    B = np.vstack([Z, Z, np.diag(1 / L)])
    E = expm(np.block([[A, B], [np.zeros((n, 4 * n))]]) * period)
    Ad, Bd = E[:3 * n, :3 * n], E[:3 * n, 3 * n:]
    kp, ki, kd = (np.array([g[k] for g in gains]) for k in ("Kp", "Ki", "Kd"))
    C = np.hstack([I, Z, Z])
    # u[k] = u[k-1] + (Kp + Ki + Kd) e[k] - (Kp + 2 Kd) e[k-1] + Kd e[k-2], e[k] = -q[k]
    U = np.hstack([-np.diag(kp + ki + kd) @ C, I, -np.diag(kp + 2 * kd), np.diag(kd)])
    closed = np.vstack([np.hstack([Ad, np.zeros((3 * n, 3 * n))]) + Bd @ U, U,
                        np.hstack([-C, Z, Z, Z]), np.hstack([np.zeros((n, 3 * n)), Z, I, Z])])
    poles, modes = np.linalg.eig(closed)
    share = np.abs(modes[:n]) + np.abs(modes[n:2 * n]) * period  # position, and velocity over a sample
    return poles, share / np.maximum(share.sum(axis=0), 1e-300)


def damping(poles: np.ndarray, period: float) -> np.ndarray:
    """Each pole's damping ratio as a continuous pole s = ln(z) / T (1 at z = 0)."""
    z = np.asarray(poles, dtype=complex)
    s = np.log(np.where(np.abs(z) > 1e-12, z, 1e-12)) / period
    return np.where(np.abs(z) > 1e-12, -s.real / np.maximum(np.abs(s), 1e-300), 1.0)
