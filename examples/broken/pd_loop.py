"""A PD controller on the msr-hil client library with one deliberate defect, for the
controllers in this folder that `msr-hil conform` must catch: each breaks exactly one
rule of the bench's contract. Not an example to follow (examples/pd.py is).
"""

import math
import os
import time

import msr_client as msr


def run(law, nan_at=None, saturate=True, stop_at_end=True, dawdle_periods=0):
    """The PD set-point law of examples/pd.py. ``nan_at``: the cycle whose torque is NaN
    (the library refuses it; the previous torque goes instead); ``saturate=False`` skips
    the torque limits; ``stop_at_end=False`` exits at the plant's end without the final
    command; ``dawdle_periods``: in realtime, sleeps that many periods after each
    command (every cycle overruns its deadline)."""
    with msr.Client(law=law) as c:
        kp = (c.config("controller.pd.kp[0]"), c.config("controller.pd.kp[1]"))
        kd = (c.config("controller.pd.kd[0]"), c.config("controller.pd.kd[1]"))
        xd = (c.config("controller.xmd"), c.config("controller.xrd2"))
        l1, l2 = c.config("controller.l1"), c.config("controller.l2")
        limit = c.torque_limit
        c.apply_rt()
        r = c.wait_for_plant(10.0)
        if r != msr.MSR_OK:
            c.stop(r if r == msr.MSR_INTERRUPTED else msr.MSR_OK)
            return 0
        q, qdot, tau, first, cycle = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], True, 0
        sent = tau
        while True:
            c.wait_period()
            r = c.read()
            if r >= msr.MSR_END:
                break
            if r == msr.MSR_FRESH:
                raw, _ = c.decode()
                for i in range(2):
                    qi = raw[i] if first else msr.unwrap_near(raw[i], q[i])
                    qdot[i] = 0.0 if first else msr.backward_difference(qi, q[i], 1, c.period_s)
                    q[i] = qi
                first = False
                s1, c1 = math.sin(q[0]), math.cos(q[0])
                s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
                xr = (l1 * c1 + l2 * c12, l1 * s1 + l2 * s12)
                j = ((-l1 * s1 - l2 * s12, -l2 * s12), (l1 * c1 + l2 * c12, l2 * c12))
                xrdot = (j[0][0] * qdot[0] + j[0][1] * qdot[1],
                         j[1][0] * qdot[0] + j[1][1] * qdot[1])
                f = (kp[0] * (xd[0] - xr[0]) - kd[0] * xrdot[0],
                     kp[1] * (xd[1] - xr[1]) - kd[1] * xrdot[1])
                tau = [j[0][0] * f[0] + j[1][0] * f[1], j[0][1] * f[0] + j[1][1] * f[1]]
                if saturate:
                    tau = [max(-limit[i], min(limit[i], tau[i])) for i in range(2)]
                if cycle == nan_at:
                    tau = [float("nan"), tau[1]]
                cycle += 1
            try:
                c.send(tau, telemetry=False)
                sent = tau
            except msr.MsrError:
                c.send(sent, telemetry=False)
            if dawdle_periods and c.realtime:
                time.sleep(dawdle_periods * c.period_s)
        if r == msr.MSR_END and not stop_at_end:
            # The defect: gone without the final command (zero torque, disabled).
            os._exit(0)
        c.stop(r)
    return 0
