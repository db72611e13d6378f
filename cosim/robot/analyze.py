"""`cosim analyze`: one joint of a system linearised and closed with its discrete PID, with
python-control.

The joint around an operating point q0 (the others held): the motor behind its gear on the
joint's inertia M_jj(q0) from pinocchio (rotor included as armature), viscous friction and the
gravity stiffness dg_j/dq_j at q0; Coulomb friction and the voltage limit are left out (they
are not linear). State (q, qd, current), input the voltage:

    L di/dt = v - R i - Kb G qd,   J qdd = G Kt i - Fv qd - Kg (q - q0) - g_j(q0)

The static gravity torque g_j(q0) is a constant disturbance: the PID's integrator comes to hold
it (the equilibrium the loop is linearised around), and the predicted step, which starts at
rest at q0 with the integrator empty as the co-simulation does, includes the sag it causes.

sampled with zero-order hold at the Sampler's period and closed with the PID of eq. (6),
C(z) = ((Kp + Ki + Kd) - (Kp + 2 Kd) z^-1 + Kd z^-2) / (1 - z^-1), whose output is applied in
the sample it is computed (the port order). The prediction is checked against a co-simulation
of the same step: the Plant and the PID FMUs of the system, alone in a loop, the other joints
braked.

Starting gains for a wanted closed-loop natural frequency wn and damping zeta: the gains whose
discrete closed loop follows a second-order step response with wn and zeta most closely, the
search started from the motor's second-order model J qdd = (G Kt / R) v - (G^2 Kt Kb / R +
Fv) qd (Kp = wn^2 / b, Kd_c = (2 zeta wn - a) / b, an integral at a tenth of wn).
"""
from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.component import ConfigurationError


@dataclass
class JointModel:
    J: float
    Kg: float
    G: float
    R: float
    L: float
    Kt: float
    Kb: float
    Fv: float
    tau_g: float = 0.0  # the static gravity torque at q0, g_j(q0) (N m)

    @classmethod
    def of(cls, drive: dict, J: float) -> "JointModel":
        """The joint of inertia J (kg m2, or kg) behind drive (GearRatio, R, L, Kt, Kb, Fv), no
        gravity stiffness."""
        return cls(J, 0.0, abs(drive["GearRatio"]), drive["R"], drive["L"], drive["Kt"], drive["Kb"], drive["Fv"])

    def sampled(self, period: float):
        """(Ad, Bd): the state (q, qd, i) from one sample to the next under a held voltage."""
        from scipy.linalg import expm
        E = expm(np.block([[np.array(self._A(), dtype=float), np.array([[0.0], [0.0], [1.0 / self.L]])],
                           [np.zeros((1, 4))]]) * period)
        return E[:3, :3], E[:3, 3]

    def _A(self):
        return [[0, 1, 0], [-self.Kg / self.J, -self.Fv / self.J, self.G * self.Kt / self.J],
                [0, -self.Kb * self.G / self.L, -self.R / self.L]]

    def plant(self):
        """From the voltage to the position."""
        import control
        return control.ss(self._A(), [[0], [0], [1 / self.L]], [[1, 0, 0]], [[0]])

    def torque(self):
        """From a torque on the joint to the position (gravity enters as -tau_g)."""
        import control
        return control.ss(self._A(), [[0], [1 / self.J], [0]], [[1, 0, 0]], [[0]])

    def gains(self, wn: float, zeta: float, period: float) -> dict:
        """PID gains (per sample) whose discrete closed loop follows the step response of a
        second-order system with wn and zeta most closely (least squares, Nelder-Mead), from
        the motor's second-order model's gains as the start."""
        import control
        from scipy import optimize
        b = self.G * self.Kt / (self.R * self.J)
        a = (self.G ** 2 * self.Kt * self.Kb / self.R + self.Fv) / self.J
        kp0 = max(1e-6, (wn ** 2 - self.Kg / self.J) / b)
        start = [kp0, kp0 * wn / 10 * period, max(1e-6, (2 * zeta * wn - a) / b) / period]
        t = np.arange(0, 8 / (min(zeta, 1) * wn), period)
        wd = wn * math.sqrt(max(1e-12, 1 - zeta ** 2))
        ideal = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t)) if zeta < 1 \
            else 1 - np.exp(-wn * t) * (1 + wn * t)
        plant = control.c2d(self.plant(), period, "zoh")

        def error(logk):
            kp, ki, kd = np.exp(logk)
            closed = control.feedback(control.series(pid_tf(kp, ki, kd, period), plant), 1)
            if np.any(np.abs(control.poles(closed)) >= 1):
                return 1e6
            _, y = control.forced_response(closed, t, np.ones_like(t))
            return float(np.sum((np.asarray(y) - ideal) ** 2))
        best = optimize.minimize(error, np.log(start), method="Nelder-Mead",
                                 options={"maxfev": 600, "xatol": 1e-4, "fatol": 1e-10})
        kp, ki, kd = np.exp(best.x)
        return {"Kp": float(kp), "Ki": float(ki), "Kd": float(kd)}


def pid_tf(kp: float, ki: float, kd: float, period: float):
    """Eq. (6) as C(z) = ((Kp + Ki + Kd) z^2 - (Kp + 2 Kd) z + Kd) / (z^2 - z); with Ki = 0 its
    zero at 1 cancels the integrator's pole, which would stay in the closed loop (python-control
    cancels nothing), marking a P or PD loop unstable."""
    import control
    if ki == 0:
        return control.tf([kp + kd, -kd], [1, 0], period)
    return control.tf([kp + ki + kd, -kp - 2 * kd, kd], [1, -1, 0], period)


def _plant_data(spec, plant: str):
    """The Plant's parameters (its FMU's start values, the system file's on top) and its URDF."""
    import fmpy
    c = spec.components[plant]
    md = fmpy.read_model_description(str(c.fmu))
    starts = {v.name: v.start for v in md.modelVariables if v.start is not None}
    starts.update(c.parameters)
    with zipfile.ZipFile(c.fmu) as z:
        urdf = next((n for n in z.namelist() if n.startswith("resources/") and n.endswith(".urdf")), None)
        if urdf is None:
            raise ConfigurationError(f"{c.fmu}: no URDF in its resources (built by cosim build --robot?)")
        text = z.read(urdf).decode()
    return starts, text


def _value(starts: dict, name: str, joint: int) -> float:
    return float(starts.get(f"{name}[{joint}]", starts.get(name, 0.0)))


def joint_model(starts: dict, urdf: str, joint: int, q0) -> JointModel:
    import pinocchio as pin
    model = pin.buildModelFromXML(urdf, mimic=True)  # mimic joints follow, as in the Plant
    n = model.nv
    if not 1 <= joint <= n:
        raise ConfigurationError(f"joint {joint}: the plant has {n} joints")
    model.armature[:] = [_value(starts, "Jm", k) * _value(starts, "GearRatio", k) ** 2 for k in range(1, n + 1)]
    data = model.createData()
    q = np.array(q0, float)
    j = joint - 1
    M = pin.crba(model, data, q)
    e = np.zeros(n)
    e[j] = 1e-6
    g = [pin.rnea(model, data, x, np.zeros(n), np.zeros(n))[j] for x in (q + e, q - e, q)]
    v = {k: _value(starts, k, joint) for k in ("GearRatio", "R", "L", "Kt", "Kb", "Fv")}
    return JointModel(float(M[j, j]), float((g[0] - g[1]) / 2e-6), v["GearRatio"], v["R"], v["L"], v["Kt"],
                      v["Kb"], v["Fv"], float(g[2]))


def analyze(spec, joint: int, pid: str | None = None, at=None, step: float = 0.1, duration: float = 2.0,
            wn: float | None = None, zeta: float = 0.7, out: Path | None = None) -> dict:
    """The analysis as a dict (poles, margins, bandwidth, the predicted and simulated steps),
    with bode.png and step.png in out."""
    import control
    plant = next((n for n, c in spec.components.items() if c.fmu is not None and _model_name(c.fmu) == "Plant"), None)
    if plant is None:
        raise ConfigurationError("the system has no Plant FMU to analyse")
    pid = pid or f"pid{joint}"
    if pid not in spec.components or spec.components[pid].fmu is None:
        raise ConfigurationError(f"no PID component {pid!r} (give --pid NAME)")
    gains = _pid_gains(spec, pid)
    starts, urdf = _plant_data(spec, plant)
    n = sum(1 for k in starts if k.startswith("R["))
    q0 = [float(x) for x in at] if at is not None else [_value(starts, "InitialPos", k) for k in range(1, n + 1)]
    if len(q0) != n:
        raise ConfigurationError(f"--at needs {n} positions, one per joint")
    _within_limits(starts, q0, at)
    T = spec.period
    if duration < T:  # no step response of a single sample
        raise ConfigurationError(f"--duration {duration:g} s is shorter than the system's period ({T:g} s)")
    model = joint_model(starts, urdf, joint, q0)
    Pd = control.c2d(model.plant(), T, "zoh")
    loop = control.series(pid_tf(gains["Kp"], gains["Ki"], gains["Kd"], T), Pd)
    closed = control.feedback(loop, 1)
    poles = control.poles(closed)
    gm, pm, wcg, wcp = margins(loop, T)
    t = np.arange(0, duration + T / 2, T)
    _, y = control.forced_response(closed, t, np.full_like(t, step))
    # the co-simulation starts at rest at q0 with the integrator empty: gravity pulls from t = 0
    # until the integrator holds it (the equilibrium the linear model is taken around)
    sag = control.series(control.c2d(model.torque(), T, "zoh"), control.feedback(1, loop))
    _, y_g = control.forced_response(sag, t, np.full_like(t, -model.tau_g))
    y = np.asarray(y) + np.asarray(y_g)
    simulated = _simulate(spec, plant, pid, joint, q0, step, duration, n)
    result = {"joint": joint, "gains": gains, "operating_point": q0, "model": model, "poles": poles,
              "gain_margin": gm, "phase_margin": pm, "crossover": wcp, "phase_crossover": wcg,
              "bandwidth": _bandwidth(closed, T),
              "time": t, "predicted": q0[joint - 1] + y, "simulated": simulated,
              "stable": bool(np.all(np.abs(poles) < 1))}
    if wn:
        suggested = model.gains(wn, zeta, T)
        c2 = control.feedback(control.series(pid_tf(suggested["Kp"], suggested["Ki"], suggested["Kd"], T), Pd), 1)
        result["suggested"] = suggested
        result["suggested_poles"] = control.poles(c2)
        result["suggested_stable"] = bool(np.all(np.abs(result["suggested_poles"]) < 1))
    if out is not None:
        _plots(result, loop, out)
    return result


def _within_limits(starts: dict, q0, at) -> None:
    """q0 inside the end stops of the joints that have them (HasStops, PosMin, PosMax): a
    joint there is thrown out, not linear."""
    for k, q in enumerate(q0, start=1):
        if str(starts.get(f"HasStops[{k}]", "false")).lower() not in ("true", "1"):
            continue
        lo, hi = _value(starts, "PosMin", k), _value(starts, "PosMax", k)
        if not lo <= q <= hi:
            given = "--at " + ",".join(f"{x:g}" for x in at) if at is not None else "InitialPos"
            raise ConfigurationError(f"{given}: joint {k} at {q!r} lies outside its limits [{lo!r}, {hi!r}] "
                                     "(in its end stop)")


def _model_name(fmu: Path) -> str:
    import fmpy
    return fmpy.read_model_description(str(fmu)).modelName


def _pid_gains(spec, pid: str) -> dict:
    import fmpy
    c = spec.components[pid]
    md = fmpy.read_model_description(str(c.fmu))
    starts = {v.name: float(v.start) for v in md.modelVariables if v.name in ("Kp", "Ki", "Kd")}
    if len(starts) != 3:
        raise ConfigurationError(f"{pid} is no PID component (it has no Kp, Ki, Kd): give --pid NAME")
    starts.update({k: float(v) for k, v in c.parameters.items() if k in ("Kp", "Ki", "Kd")})
    return starts


def margins(loop, period: float) -> tuple[float, float, float, float]:
    """The discrete open loop's (gain margin, phase margin in degrees, phase crossover, gain
    crossover in rad/s) as control.margin defines them: the least of each (in |log| and in
    degrees) over where L(e^jwT) crosses the negative real axis and the unit circle, the
    crossings found on a grid to the Nyquist frequency and refined by brentq on L itself.
    control.margin takes them from the roots of polynomials, which for these loops (eq. (6)'s
    poles at 0 and 1, the joint's at 1) gave a crossover at 6e-5 rad/s where |L| is 201, or
    one 2 rad/s off with numpy 2.5."""
    from scipy.optimize import brentq

    def response(w):
        return np.squeeze(loop(np.exp(1j * np.asarray(w) * period)))
    w = np.geomspace(1e-6, 1, 20001) * math.pi / period
    L = response(w)

    def crossings(f):  # where f(L(w)) changes sign between grid points
        above = f(L) > 0
        return [brentq(lambda x: float(f(response(x))), w[k], w[k + 1], xtol=1e-14 * w[k])
                for k in np.flatnonzero(above[:-1] != above[1:])]
    with np.errstate(divide="ignore"):
        wc = crossings(lambda v: np.log(np.abs(v)))
        w180 = [x for x in crossings(np.imag) if response(x).real < 0]
        if L[-1].real < 0:  # L(-1) is real: a crossing at the Nyquist frequency itself
            w180.append(w[-1])
        pm = [float(np.remainder(np.angle(response(x), deg=True), 360) - 180) for x in wc]
        gm = [float(1 / abs(response(x))) for x in w180]
        k = int(np.argmin(np.abs(pm))) if pm else None
        j = int(np.argmin(np.abs(np.log(gm)))) if gm else None
    return (gm[j] if gm else math.inf, pm[k] if pm else math.inf,
            w180[j] if gm else math.nan, wc[k] if pm else math.nan)


def _bandwidth(closed, T: float) -> float:
    """The first frequency (rad/s) at which the closed loop's gain |T(e^jwT)| falls 3 dB below
    its DC gain |T(1)|: found on a grid, refined by brentq."""
    from scipy.optimize import brentq

    def gain(w):
        return np.abs(np.squeeze(closed(np.exp(1j * np.asarray(w) * T))))
    dc = float(gain(0.0)) / math.sqrt(2)
    w = np.concatenate([[0.0], np.logspace(-2, math.log10(math.pi / T), 2000)])
    below = np.flatnonzero(gain(w) < dc)
    if not len(below) or not math.isfinite(dc):  # never 3 dB down, or a pole at 1
        return float("nan")
    k = below[0]
    return float(brentq(lambda x: float(gain(x)) - dc, w[k - 1], w[k], xtol=1e-14 * w[k]))


def _simulate(spec, plant, pid, joint, q0, step, duration, n):
    """The Plant and the PID FMUs alone in a loop, the other joints braked, a step of the
    PID's reference at t = 0: what the linear model predicts."""
    from ..core import master
    from ..core.fmu import FMU
    pc, dc = spec.components[plant], spec.components[pid]
    params = {**pc.parameters, **{f"InitialPos[{k}]": q0[k - 1] for k in range(1, n + 1)},
              **{f"brake[{k}]": k != joint for k in range(1, n + 1)}}
    comps = {"plant": FMU(pc.fmu).instantiate("plant", params),
             "pid": FMU(dc.fmu).instantiate("pid", {**dc.parameters, "Ref": q0[joint - 1] + step})}
    sampler = master.Sampler(comps, [("plant", f"q[{joint}]", "pid", "Sen"),
                                     ("pid", "Out", "plant", f"voltage[{joint}]")], spec.period)
    res = sampler.run(duration, [("plant", f"q[{joint}]")])
    return res[f"plant.q[{joint}]"]


def _plots(r, loop, out: Path) -> None:
    import control

    from ..core.plots import pyplot
    plt = pyplot()
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(r["time"], r["predicted"], "--", label="predicted (python-control)")
    ax.plot(r["time"], r["simulated"], label="co-simulation (Plant + PID FMUs)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"joint {r['joint']} (rad)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "step.png", dpi=110)
    plt.close(fig)
    w = np.logspace(-1, math.log10(math.pi / loop.dt), 500)
    mag, phase, w = control.frequency_response(loop, w)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    a1.semilogx(w, 20 * np.log10(np.abs(mag)))
    a1.set_ylabel("open loop gain (dB)")
    a2.semilogx(w, np.degrees(np.unwrap(phase)))
    a2.set_ylabel("phase (deg)")
    a2.set_xlabel("frequency (rad/s)")
    for a in (a1, a2):
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "bode.png", dpi=110)
    plt.close(fig)


def report(r: dict) -> str:
    m = r["model"]
    s = [f"joint {r['joint']} at q0 = {', '.join(f'{q:g}' for q in r['operating_point'])} rad: J = {m.J:.4g} kg m2 "
         f"(rotor included), gravity torque {m.tau_g:.4g} N m (held by the integrator), "
         f"gravity stiffness {m.Kg:.4g} N m/rad",
         f"PID: Kp = {r['gains']['Kp']:g}, Ki = {r['gains']['Ki']:g}, Kd = {r['gains']['Kd']:g} (per sample)",
         "closed-loop poles (z): " + ", ".join(f"{p:.4f}" for p in r["poles"]) +
         ("" if r["stable"] else "  -- UNSTABLE"),
         f"gain margin {20 * math.log10(r['gain_margin']) if r['gain_margin'] and math.isfinite(r['gain_margin']) else float('inf'):.1f} dB, "
         f"phase margin {r['phase_margin']:.1f} deg at {r['crossover']:.3g} rad/s; bandwidth {r['bandwidth']:.3g} rad/s",
         f"step of {r['predicted'][-1] - r['operating_point'][r['joint'] - 1]:.3g} rad: predicted and co-simulated "
         f"differ by at most {np.max(np.abs(r['predicted'] - r['simulated'])):.3g} rad"]
    if "suggested" in r:
        g = r["suggested"]
        s.append(f"for the wanted wn and damping: Kp = {g['Kp']:.4g}, Ki = {g['Ki']:.4g}, Kd = {g['Kd']:.4g} "
                 f"(closed-loop poles {', '.join(f'{abs(p):.3f}' for p in r['suggested_poles'])} in |z|)"
                 + ("" if r["suggested_stable"] else "  -- UNSTABLE: no stable gains found for this wn "
                    "(ask for a lower --wn)"))
    return "\n".join(s)
