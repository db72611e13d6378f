"""The Plant's equations written again in Python on pinocchio's own URDF parser: the
reference the FMU is checked against (it builds its model from parameter arrays in C++)."""
from __future__ import annotations

import ctypes

import fmpy
import numpy as np
import pinocchio as pin
from scipy.integrate import solve_ivp


def configuration(model, q):
    """pinocchio's configuration of joint angles or lengths q (one per joint with a coordinate):
    a continuous joint's is (cos q, sin q)."""
    out, values = [], iter(q)
    for j in range(1, model.njoints):
        nq = model.joints[j].nq  # 0 for a mimic joint of a model built with mimic=True
        if nq:
            value = next(values)
            out += [np.cos(value), np.sin(value)] if nq == 2 else [value]
    return np.array(out)


class PlantODE:
    def __init__(self, robot, **drive_overrides):
        self.robot = robot
        self.model = robot.pinocchio_model()
        self.data = self.model.createData()
        self.n = robot.n
        d = {k: np.array(robot.drive(k), dtype=float) for k in robot.drives[0]}
        for k, v in drive_overrides.items():
            d[k] = np.broadcast_to(np.asarray(v, dtype=float), (self.n,)).copy()
        self.d = d
        self.model.armature[:] = 0.0
        for b, a in zip(robot.bodies, d["Jm"] * d["GearRatio"] ** 2):
            self.model.armature[b] = a
        self.T, self.offset = robot.coupling()  # mimic joints: the bodies follow the joints
        self.vc = robot.friction_velocity
        # the limits as arrays once: f runs ~10^5 times per reference trajectory
        lim = robot.limits
        self.effort = np.array(lim["EffortLimit"], dtype=float)
        self.stop_k, self.stop_c = np.array(lim["StopStiffness"]), np.array(lim["StopDamping"])
        self.hi, self.lo = np.array(lim["PosMax"]), np.array(lim["PosMin"])
        self.stops = np.array(lim["HasStops"], dtype=bool)
        self.limited = self.effort > 0
        self.any_limited, self.any_stops = bool(self.limited.any()), bool(self.stops.any())
        nq = [self.model.joints[j].nq for j in range(1, self.model.njoints)]
        self.plain = len(nq) if all(k == 1 for k in nq) else None  # no continuous joint: q is q

    def torque(self, qd, current, q=None):
        """The joint torques: the motor's saturated at the URDF's effort limit, friction, and
        (given q) the end stops: a spring and a damper that never pulls, inside a stop only."""
        d, effort = self.d, self.effort
        motor = d["GearRatio"] * d["Kt"] * current
        # ndarray.any, not np.any, whose dispatch cost a sixth of f (it runs ~10^6 times a test)
        if self.any_limited and (self.limited & (np.abs(motor) > effort)).any():
            motor = np.where(self.limited, np.minimum(np.maximum(motor, -effort), effort), motor)
        tau = motor - d["Fv"] * qd - d["Fc"] * np.tanh(qd / self.vc)
        if q is not None and self.any_stops and (self.stops & ((q > self.hi) | (q < self.lo))).any():
            # (tested first: f runs ~10^5 times per reference, almost always outside the stops)
            k, c, hi, lo, on = self.stop_k, self.stop_c, self.hi, self.lo, self.stops
            above = np.minimum(0.0, -k * (q - hi) - c * qd)
            below = np.maximum(0.0, -k * (q - lo) - c * qd)
            tau = tau + np.where(on & (q > hi), above, 0.0) + np.where(on & (q < lo), below, 0.0)
        return tau

    def configuration(self, q):
        """pinocchio's configuration of joint angles q: a continuous joint is (cos, sin)."""
        if len(q) == self.plain:
            return np.array(q, dtype=float)
        return configuration(self.model, q)

    def f(self, x, voltage):
        n, d = self.n, self.d
        q, qd, i = x[:n], x[n:2 * n], x[2 * n:]
        v = np.minimum(np.maximum(voltage, -d["V_max"]), d["V_max"])  # np.clip, without its overhead
        di = (v - d["R"] * i - d["Kb"] * d["GearRatio"] * qd) / d["L"]
        tau = self.torque(qd, i, q)
        if self.T.shape[0] == n:  # no mimic joints
            qdd = pin.aba(self.model, self.data, self.configuration(q), qd, tau)
        else:  # the reduced dynamics of the actuated joints: (T' M T) qdd = T' (tau_bodies - nle)
            qb = self.configuration(self.T @ q + self.offset)
            M = pin.crba(self.model, self.data, qb)
            M = np.triu(M) + np.triu(M, 1).T
            nle = pin.rnea(self.model, self.data, qb, self.T @ qd, np.zeros(self.T.shape[0]))
            tau_b = np.zeros(self.T.shape[0])
            tau_b[self.robot.bodies] = tau
            qdd = np.linalg.solve(self.T.T @ M @ self.T, self.T.T @ (tau_b - nle))
        return np.concatenate([qd, qdd, di])

    def energy(self, q, qd):
        return (pin.computeKineticEnergy(self.model, self.data, q, qd)
                + pin.computePotentialEnergy(self.model, self.data, q))


class ModelExchange:
    """A Plant FMU instantiated for model exchange (FMPy's FMU2Model / FMU3Model)."""

    def __init__(self, path, tmp, parameters=None):
        import fmpy.fmi2 as f2
        import fmpy.fmi3 as f3
        self.md = md = fmpy.read_model_description(str(path))
        fmpy.extract(str(path), str(tmp))
        self.vr = {v.name: v for v in md.modelVariables}
        kw = dict(modelIdentifier=md.modelExchange.modelIdentifier, unzipDirectory=str(tmp),
                  instanceName="plant")
        self.v3 = md.fmiVersion.startswith("3")
        if self.v3:
            self.fmu = f3.FMU3Model(guid=md.instantiationToken, **kw)
        else:
            self.fmu = f2.FMU2Model(guid=md.guid, **kw)
        self.fmu.instantiate()
        for name, value in (parameters or {}).items():
            self.set(name, value)
        if not self.v3:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
        else:
            self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()
        (self.fmu.updateDiscreteStates if self.v3 else self.fmu.newDiscreteStates)()
        self.fmu.enterContinuousTimeMode()
        self.nx = len(md.derivatives)
        self._x = (ctypes.c_double * self.nx)()
        self._dx = (ctypes.c_double * self.nx)()

    def set(self, name, value):
        v = self.vr[name]
        if v.type in ("Real", "Float64"):
            (self.fmu.setFloat64 if self.v3 else self.fmu.setReal)([v.valueReference], [value])
        elif v.type == "Boolean":
            self.fmu.setBoolean([v.valueReference], [value])
        else:
            (self.fmu.setInt32 if self.v3 else self.fmu.setInteger)([v.valueReference], [value])

    def derivatives(self, x):
        self._x[:] = list(x)
        self.fmu.setContinuousStates(self._x, self.nx)
        if self.v3:
            self.fmu.getContinuousStateDerivatives(self._dx, self.nx)
        else:
            self.fmu.getDerivatives(self._dx, self.nx)
        return np.array(self._dx[:])

    def state_names(self):
        return [d.variable.derivative.name for d in self.md.derivatives]

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


class FallingChain:
    """The Plant's equations with every power stage off (no current: the joint torque is the
    end stops' alone), integrated by scipy's solve_ivp on pinocchio's ABA with each end stop's
    entry and exit, and the instant its damper would start to pull, located as events: between
    events every stop's branch is fixed, so the right-hand side is smooth and DOP853 at rtol
    1e-12 is exact to its tolerance where fixed substeps across a contact are not."""

    def __init__(self, ode: PlantODE):
        self.ode = ode
        lim = ode.robot.limits
        self.k, self.c = np.array(lim["StopStiffness"]), np.array(lim["StopDamping"])
        self.hi, self.lo = np.array(lim["PosMax"]), np.array(lim["PosMin"])
        self.on = np.array(lim["HasStops"], dtype=bool)

    def _push(self, x):
        """Per joint the spring-damper of the stop it is beyond (0 between the stops)."""
        n = self.ode.n
        q, qd = x[:n], x[n:2 * n]
        edge = np.where(q > self.hi, self.hi, self.lo)
        return -self.k * (q - edge) - self.c * qd

    def _branch(self, x, dx):
        """Per joint: 0 free, +1 pushed by the upper stop, -1 by the lower (the side a point a
        moment later is on, so that a segment that starts on an event surface takes the right one)."""
        n = self.ode.n
        ahead = x + 1e-9 * dx
        q, push = ahead[:n], self._push(ahead)
        return np.where(self.on & (q > self.hi) & (push < 0), 1, 0) + np.where(self.on & (q < self.lo) & (push > 0), -1, 0)

    def _f(self, x, branch):
        n, ode = self.ode.n, self.ode
        q, qd = x[:n], x[n:2 * n]
        tau = np.where(branch == 1, -self.k * (q - self.hi) - self.c * qd,
                       np.where(branch == -1, -self.k * (q - self.lo) - self.c * qd, 0.0))
        qdd = pin.aba(ode.model, ode.data, ode.configuration(q), qd, tau)
        return np.concatenate([qd, qdd])

    def _events(self, x, dx, branch):
        """The surfaces where a stop's torque changes its formula, each counted in the one
        direction that leaves the current branch (so the crossing a segment starts on is not
        found again): a joint's entry into or exit from a stop, and the damper starting or
        ceasing to pull (where the torque is clamped to 0)."""
        n, out = self.ode.n, []
        q = (x + 1e-9 * dx)[:n]
        for j in np.flatnonzero(self.on):
            def g(t, y, j=j, e=self.hi[j]):
                return y[j] - e

            def h(t, y, j=j, e=self.lo[j]):
                return y[j] - e
            if q[j] > self.hi[j]:
                g.direction, edge, sign = -1, self.hi[j], (1 if branch[j] else -1)
                out += [g]
            elif q[j] < self.lo[j]:
                h.direction, edge, sign = 1, self.lo[j], (-1 if branch[j] else 1)
                out += [h]
            else:
                g.direction, h.direction, edge = 1, -1, None
                out += [g, h]
            if edge is not None:
                def push(t, y, j=j, e=edge):
                    return -self.k[j] * (y[j] - e) - self.c[j] * y[n + j]
                push.direction = sign
                out.append(push)
        for e in out:
            e.terminal = True
        return out

    def solve(self, q0, times):
        """q at each of the increasing times from rest at q0; and the number of events."""
        n = self.ode.n
        x, t, out, events = np.concatenate([q0, np.zeros(n)]), 0.0, [], 0
        times = list(times)
        while times:
            dx = self._f(x, self._branch(x, self._f(x, np.zeros(n, int))))
            branch = self._branch(x, dx)
            sol = solve_ivp(lambda s, y: self._f(y, branch), (t, times[-1]), x, method="DOP853",
                            rtol=1e-12, atol=1e-12, events=self._events(x, dx, branch), dense_output=True)
            end = sol.t[-1]
            while times and times[0] <= end:
                out.append(sol.sol(times.pop(0))[:n])
            if sol.status == 1:
                events += 1
            x, t = sol.y[:, -1], end
        return np.array(out), events
