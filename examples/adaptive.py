"""The paper's adaptive Lyapunov-based law in Python (NumPy) on the msr-hil client library.

The mass error em = xmd - xm is filtered (ef), the spring's unknown rest stiffness
ratio theta_dk is estimated with a smooth projection onto its bounds, the tip is
driven along the desired trajectory xrd1 (22) with its first and second derivatives
(37), (38), and the task-space force F = Yr theta_r + er + K3 rr (29) with the
regressor Yr and the estimates theta_r (10) gives tau = J^T F (33), saturated at the
scenario's limits; then the forward-Euler updates of the estimates and the filter.
Every parameter comes from the scenario's [controller] table.

Install the package (after `cargo build --release`) with NumPy: `pip install ./python numpy`.
Run:
    msr-hil run --scenario paper --mode lockstep --controller "python3 examples/adaptive.py"

It follows controller/src/law/adaptive.rs operation by operation, on IEEE doubles with
math's tanh, cosh, sinh, sin and cos (glibc's, as the Rust code's); the 2x2 matrix
products and the regressor's sums are NumPy's, whose summation order may differ from
the Rust code's in the last bit.
"""

import math
import sys
import tomllib

import numpy as np

import msr_client as msr


class AdaptiveLaw:
    """The law with its states ef, theta_dk and theta_r (docs/model.md sections 2 and 3)."""

    def __init__(self, c):
        g = lambda path: c.config("controller." + path)  # noqa: E731
        vec = lambda path, n: np.array([g(f"{path}[{i}]") for i in range(n)])  # noqa: E731
        with open(c.scenario_path, "rb") as f:
            table = tomllib.load(f).get("controller", {})
        self.k1, self.k2 = g("gains.k1"), g("gains.k2")
        self.k3 = vec("gains.k3", 2)
        self.alpha1, self.alpha2, self.alpha3 = g("gains.alpha1"), g("gains.alpha2"), g("gains.alpha3")
        self.alpha = vec("gains.alpha", 2)
        self.adapt = bool(table.get("adapt", True))
        self.use_projection_derivative = bool(table.get("use_projection_derivative", True))
        self.gamma = g("gains.gamma") if self.adapt else 0.0
        self.gamma_r = vec("gains.gamma_r", 10) if self.adapt else np.zeros(10)
        self.xmd, self.xrd2, self.x0 = g("xmd"), g("xrd2"), g("x0")
        self.l1, self.l2 = g("l1"), g("l2")
        self.lo, self.hi = g("theta_dk_bounds[0]"), g("theta_dk_bounds[1]")
        self.width = g("theta_dk_layer")
        self.theta_r_lo, self.theta_r_hi = vec("theta_r_lo", 10), vec("theta_r_hi", 10)
        self.period_s = c.period_s
        self.ef = g("ef0")
        self.theta_dk = g("theta_dk0")
        self.theta_r = vec("theta_r0", 10)

    def projection(self, mu, theta):
        """P = proj(mu, theta_dk) and its partial derivatives (R7): a smoothstep layer of
        width w inside each bound (a hard stop at w = 0)."""
        w = self.width
        if w > 0.0:
            if theta > self.hi - w and mu > 0.0:
                s, ds = smoothstep((theta - (self.hi - w)) / w)
                return mu * (1.0 - s), 1.0 - s, -mu * ds / w
            if theta < self.lo + w and mu < 0.0:
                s, ds = smoothstep(((self.lo + w) - theta) / w)
                return mu * (1.0 - s), 1.0 - s, mu * ds / w
        elif (theta >= self.hi and mu > 0.0) or (theta <= self.lo and mu < 0.0):
            return 0.0, 0.0, 0.0
        return mu, 1.0, 0.0

    def step(self, q, qdot, xm, xmdot):
        """One control step from the measurement; updates the states; returns the
        quantities the telemetry reports (values before the update)."""
        k1, k2 = self.k1, self.k2
        a1, a2, a3 = self.alpha1, self.alpha2, self.alpha3
        ef, thdk, gamma = self.ef, self.theta_dk, self.gamma

        # (13)-(15).
        em = self.xmd - xm
        em_d = -xmdot
        yd = xm - self.x0
        tanh_em, tanh_ef = math.tanh(em), math.tanh(ef)
        cosh_em = math.cosh(em)
        sech2_em = 1.0 / (cosh_em * cosh_em)
        cosh_ef = math.cosh(ef)
        cosh2_ef = cosh_ef * cosh_ef
        sech2_ef = 1.0 / cosh2_ef
        cosh_2ef, sinh_2ef = math.cosh(2.0 * ef), math.sinh(2.0 * ef)
        eta = em_d + a1 * tanh_em + a2 * tanh_ef
        ef_d = -a3 * tanh_ef + a2 * tanh_em - k1 * cosh2_ef * eta

        # (24), (R7).
        mu = gamma * yd * eta
        p, p_mu, p_theta = self.projection(mu, thdk)

        # (22), (37).
        xrd1 = yd * thdk + xm + k2 * tanh_em - k1 * k2 * cosh2_ef * tanh_ef
        xrd1_d = yd * p + (thdk + 1.0 - k2 * sech2_em) * xmdot - k1 * k2 * cosh_2ef * ef_d

        # (R8)-(R12): the second derivative of xrd1 is a0 + b * (the mass's acceleration).
        eta_m_d0 = -a1 * sech2_em * xmdot + a2 * sech2_ef * ef_d
        ef_dd0 = (-a3 * sech2_ef * ef_d - a2 * sech2_em * xmdot - k1 * sinh_2ef * ef_d * eta
                  - k1 * cosh2_ef * eta_m_d0)
        p_theta_p = p_theta * p if self.use_projection_derivative else 0.0
        a0 = (2.0 * p * xmdot + yd * (p_mu * gamma * (xmdot * eta + yd * eta_m_d0) + p_theta_p)
              - 2.0 * k2 * sech2_em * tanh_em * xmdot * xmdot
              - k1 * k2 * (2.0 * sinh_2ef * ef_d * ef_d + cosh_2ef * ef_dd0))
        b = (1.0 + thdk - k2 * sech2_em - k1 * k1 * k2 * cosh_2ef * cosh2_ef
             - gamma * yd * yd * p_mu)

        # Task space: tip, Jacobian, the inertia and Coriolis bases in task space.
        xr, j, mbar, cbar = task_space(q, qdot, self.l1, self.l2)
        xrdot = j @ qdot
        alpha = self.alpha
        er = np.array([xrd1 - xr[0], self.xrd2 - xr[1]])
        er_dot = np.array([xrd1_d - xrdot[0], -xrdot[1]])
        rr = er_dot + alpha * er
        delta = xr[0] - xm
        lam = 1.0 if delta >= 0.0 else 0.0
        v_ref = np.array([xrd1_d + alpha[0] * er[0], alpha[1] * er[1]])
        a_ref0 = np.array([a0 + alpha[0] * er_dot[0], alpha[1] * er_dot[1]])

        # Regressor, section 2.8: three columns per link body, one for the contact.
        yr = np.zeros((2, 10))
        for i in range(3):
            mb, cb = mbar[i], cbar[i]
            yr[:, 3 * i] = mb[:, 0] * (b * lam * delta)
            yr[:, 3 * i + 1] = mb[:, 0] * (-b * yd)
            yr[:, 3 * i + 2] = mb @ a_ref0 + cb @ v_ref
        yr[0, 9] = lam * delta

        # (29), (33).
        force = yr @ self.theta_r + er + self.k3 * rr
        tau = j.T @ force

        out = dict(em=em, ef=ef, ef_dot=ef_d, eta_m=eta, theta_dk=thdk,
                   theta_r=self.theta_r.copy(), xrd1=xrd1, xrd1_dot=xrd1_d, xr=xr, er=er,
                   rr=rr, contact=lam, force=force, tau=tau)

        # Step 7: forward-Euler updates, the estimates clipped to their bounds.
        t = self.period_s
        if self.adapt:
            rate = self.gamma_r * (yr[0] * rr[0] + yr[1] * rr[1])
            self.theta_r = np.minimum(np.maximum(self.theta_r + t * rate, self.theta_r_lo),
                                      self.theta_r_hi)
            self.theta_dk = min(max(self.theta_dk + t * p, self.lo), self.hi)
        self.ef += t * ef_d
        return out


def smoothstep(x):
    """3x^2 - 2x^3 on [0, 1] and its derivative."""
    if x <= 0.0:
        return 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0
    return x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x)


def task_space(q, qdot, l1, l2):
    """Tip position, Jacobian J, and M_bar_i = J^-T A_i J^-1, C_bar_i = J^-T (C_i - A_i
    J^-1 J') J^-1 for the three bodies (link 1, its motor's stator, link 2)."""
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    xr = np.array([l1 * c1 + l2 * c12, l1 * s1 + l2 * s12])
    j = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    inv_det = 1.0 / (j[0, 0] * j[1, 1] - j[0, 1] * j[1, 0])
    ji = np.array([[j[1, 1] * inv_det, -j[0, 1] * inv_det],
                   [-j[1, 0] * inv_det, j[0, 0] * inv_det]])
    w12 = qdot[0] + qdot[1]
    jdot = np.array([[-l1 * c1 * qdot[0] - l2 * c12 * w12, -l2 * c12 * w12],
                     [-l1 * s1 * qdot[0] - l2 * s12 * w12, -l2 * s12 * w12]])
    ji_jdot = ji @ jdot
    c2 = math.cos(q[1])
    a2_11 = l1 * l1 + l2 * l2 / 3.0 + l1 * l2 * c2
    a2_12 = l2 * l2 / 3.0 + 0.5 * l1 * l2 * c2
    a2_22 = l2 * l2 / 3.0
    bases = [np.array([[l1 * l1 / 3.0, 0.0], [0.0, 0.0]]),
             np.array([[l1 * l1, 0.0], [0.0, 0.0]]),
             np.array([[a2_11, a2_12], [a2_12, a2_22]])]
    h = 0.5 * l1 * l2 * math.sin(q[1])
    zero = np.zeros((2, 2))
    coriolis = [zero, zero, np.array([[-h * qdot[1], -h * w12], [h * qdot[0], 0.0]])]
    jit = ji.T
    mbar = [(jit @ a) @ ji for a in bases]
    cbar = [(jit @ (cj - a @ ji_jdot)) @ ji for a, cj in zip(bases, coriolis)]
    return xr, j, mbar, cbar


def main():
    with msr.Client(law="adaptive-py", adapts=True) as c:
        law = AdaptiveLaw(c)
        limit = np.array(c.torque_limit)
        period = c.period_s
        c.apply_rt()
        r = c.wait_for_plant(10.0)
        if r != msr.MSR_OK:
            c.stop(r if r == msr.MSR_INTERRUPTED else msr.MSR_OK)
            return 0
        t = c.telemetry
        q = np.zeros(2)
        qdot = np.zeros(2)
        xm_prev = 0.0
        tau = np.zeros(2)
        first = True
        last_index = 0
        while True:
            index = c.wait_period()
            r = c.read()
            if r >= msr.MSR_END:
                break
            if r == msr.MSR_FRESH:
                # The velocities' interval: the periods since the last fresh frame
                # (realtime: a held read or an overrun makes it longer; lockstep: one).
                ticks = max(1, index - last_index) if c.realtime else 1
                last_index = index
                raw, xm = c.decode()
                for i in range(2):
                    qi = raw[i] if first else msr.unwrap_near(raw[i], q[i])
                    qdot[i] = 0.0 if first else msr.backward_difference(qi, q[i], ticks, period)
                    q[i] = qi
                xmdot = 0.0 if first else msr.backward_difference(xm, xm_prev, ticks, period)
                xm_prev = xm
                first = False
                o = law.step(q, qdot, xm, xmdot)
                tau = np.minimum(np.maximum(o["tau"], -limit), limit)
                t.q[:], t.qdot[:], t.xm, t.xmdot = q, qdot, xm, xmdot
                t.em, t.ef, t.ef_dot, t.eta_m = o["em"], o["ef"], o["ef_dot"], o["eta_m"]
                t.xrd1, t.xrd1_dot, t.theta_dk = o["xrd1"], o["xrd1_dot"], o["theta_dk"]
                t.theta_r[:] = o["theta_r"]
                t.xr[:], t.er[:], t.rr[:] = o["xr"], o["er"], o["rr"]
                t.contact = o["contact"]
                t.force[:], t.tau_computed[:] = o["force"], o["tau"]
            # A held read sends the last torque again, as our controller does.
            c.send(tau)
        c.stop(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
