"""The PD baseline law in Python on the msr-hil client library: the task-space PD
set-point law F = Kp (xd - xr) - Kd xr', tau = J^T F, saturated at the scenario's limits.

Install the package (after `cargo build --release`): `pip install ./python`. Run:
    msr-hil run --scenario pd-baseline --mode lockstep --controller "python3 examples/pd.py"

Its torques equal our `pd` law's bit for bit: the library's decoding and backward
difference, then the arithmetic of controller/src/law/pd.rs in the same order, on Python
floats (IEEE doubles) with math.sin and math.cos (glibc's, as the Rust code's). NumPy's
sin and cos may differ in the last bit, so they are not used here.
"""

import math
import sys

import msr_client as msr


def main():
    with msr.Client(law="pd-py") as c:
        kp = (c.config("controller.pd.kp[0]"), c.config("controller.pd.kp[1]"))
        kd = (c.config("controller.pd.kd[0]"), c.config("controller.pd.kd[1]"))
        xd = (c.config("controller.xmd"), c.config("controller.xrd2"))
        l1, l2 = c.config("controller.l1"), c.config("controller.l2")
        limit = c.torque_limit
        period = c.period_s
        c.apply_rt()
        r = c.wait_for_plant(10.0)
        if r != msr.MSR_OK:
            c.stop(r if r == msr.MSR_INTERRUPTED else msr.MSR_OK)
            return 0
        t = c.telemetry
        q = [0.0, 0.0]
        qdot = [0.0, 0.0]
        xm_prev = 0.0
        tau = [0.0, 0.0]
        first = True
        while True:
            c.wait_period()
            r = c.read()
            if r >= msr.MSR_END:
                break
            if r == msr.MSR_FRESH:
                raw, xm = c.decode()
                for i in range(2):
                    qi = raw[i] if first else msr.unwrap_near(raw[i], q[i])
                    qdot[i] = 0.0 if first else msr.backward_difference(qi, q[i], 1, period)
                    q[i] = qi
                t.xmdot = 0.0 if first else msr.backward_difference(xm, xm_prev, 1, period)
                xm_prev = xm
                first = False
                s1, c1 = math.sin(q[0]), math.cos(q[0])
                s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
                xr = (l1 * c1 + l2 * c12, l1 * s1 + l2 * s12)
                j = ((-l1 * s1 - l2 * s12, -l2 * s12), (l1 * c1 + l2 * c12, l2 * c12))
                xrdot = (j[0][0] * qdot[0] + j[0][1] * qdot[1],
                         j[1][0] * qdot[0] + j[1][1] * qdot[1])
                er = (xd[0] - xr[0], xd[1] - xr[1])
                force = (kp[0] * er[0] - kd[0] * xrdot[0], kp[1] * er[1] - kd[1] * xrdot[1])
                tau = [j[0][0] * force[0] + j[1][0] * force[1],
                       j[0][1] * force[0] + j[1][1] * force[1]]
                for i in range(2):
                    t.q[i], t.qdot[i], t.xr[i], t.er[i] = q[i], qdot[i], xr[i], er[i]
                    t.rr[i] = -xrdot[i] + kp[i] / kd[i] * er[i]
                    t.force[i] = force[i]
                    t.tau_computed[i] = tau[i]
                    if tau[i] > limit[i]:
                        tau[i] = limit[i]
                    elif tau[i] < -limit[i]:
                        tau[i] = -limit[i]
                t.xm, t.em, t.xrd1 = xm, xd[0] - xm, xd[0]
                t.contact = 1.0 if xr[0] - xm >= 0.0 else 0.0
            # A held read sends the last torque again, as our controller does.
            c.send(tau)
        c.stop(r)
    return 0


if __name__ == "__main__":
    sys.exit(main())
