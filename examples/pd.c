/* The PD baseline law in C on the msr-hil client library: the task-space PD set-point
 * law F = Kp (xd - xr) - Kd xr', tau = J^T F, saturated at the scenario's torque limits.
 *
 * Build (from the repository root, after `cargo build --release`):
 *   cc -O2 -ffp-contract=off -Iclient/include examples/pd.c \
 *      -Ltarget/release -lmsr_client -Wl,-rpath,$PWD/target/release -lm -o target/pd-c
 * Run:
 *   msr-hil run --scenario pd-baseline --mode lockstep --controller target/pd-c
 *
 * Its torques equal our `pd` law's bit for bit (tested to 1e-12): the same decoding, the
 * same backward difference (the library's), and the same arithmetic in the same order as
 * controller/src/law/pd.rs and shared/src/kinematics.rs, with glibc's sin and cos and no
 * fused multiply-adds (-ffp-contract=off). */
#include <msr_client.h>
#include <math.h>
#include <stdio.h>

static double config(MsrClient *c, const char *path) {
    double v = 0.0;
    if (msr_config_f64(c, path, &v) != MSR_OK) {
        fprintf(stderr, "pd-c: %s\n", msr_last_error());
    }
    return v;
}

int main(void) {
    MsrOpenOptions opts = {MSR_CONTRACT_VERSION, 0, "pd-c", 0, 0};
    MsrClient *c = NULL;
    if (msr_open(&opts, &c) != MSR_OK) {
        fprintf(stderr, "pd-c: %s\n", msr_last_error());
        return 2;
    }
    const double kp[2] = {config(c, "controller.pd.kp[0]"), config(c, "controller.pd.kp[1]")};
    const double kd[2] = {config(c, "controller.pd.kd[0]"), config(c, "controller.pd.kd[1]")};
    const double xd[2] = {config(c, "controller.xmd"), config(c, "controller.xrd2")};
    const double l1 = config(c, "controller.l1"), l2 = config(c, "controller.l2");
    double limit[2];
    msr_torque_limit(c, limit);
    const double period = msr_period_s(c);
    msr_apply_rt(c);

    int r = msr_wait_for_plant(c, 10.0);
    if (r != MSR_OK) {
        if (r < 0) fprintf(stderr, "pd-c: %s\n", msr_last_error());
        msr_stop(c, r == MSR_INTERRUPTED ? MSR_INTERRUPTED : MSR_OK);
        msr_close(c);
        return r < 0 ? 1 : 0;
    }
    double q[2] = {0, 0}, qdot[2] = {0, 0}, tau[2] = {0, 0};
    double xm_prev = 0.0;
    int first = 1;
    /* The telemetry our controller reports for its PD law; the library fills the header,
     * the frame, the instants, the status and the applied torque. */
    MsrControllerTelemetry t = {0};
    for (;;) {
        msr_wait_period(c, NULL);
        MsrSensorFrame f;
        r = msr_read(c, &f);
        if (r >= MSR_END) break;
        if (r == MSR_FRESH) {
            double raw[2], xm;
            msr_decode(&f, raw, &xm);
            for (int i = 0; i < 2; i++) {
                double qi = first ? raw[i] : msr_unwrap_near(raw[i], q[i]);
                qdot[i] = first ? 0.0 : msr_backward_difference(qi, q[i], 1, period);
                q[i] = qi;
            }
            t.xmdot = first ? 0.0 : msr_backward_difference(xm, xm_prev, 1, period);
            xm_prev = xm;
            first = 0;
            const double s1 = sin(q[0]), c1 = cos(q[0]);
            const double s12 = sin(q[0] + q[1]), c12 = cos(q[0] + q[1]);
            const double xr[2] = {l1 * c1 + l2 * c12, l1 * s1 + l2 * s12};
            const double j[2][2] = {{-l1 * s1 - l2 * s12, -l2 * s12}, {l1 * c1 + l2 * c12, l2 * c12}};
            const double xrdot[2] = {j[0][0] * qdot[0] + j[0][1] * qdot[1],
                                     j[1][0] * qdot[0] + j[1][1] * qdot[1]};
            const double er[2] = {xd[0] - xr[0], xd[1] - xr[1]};
            const double force[2] = {kp[0] * er[0] - kd[0] * xrdot[0], kp[1] * er[1] - kd[1] * xrdot[1]};
            tau[0] = j[0][0] * force[0] + j[1][0] * force[1];
            tau[1] = j[0][1] * force[0] + j[1][1] * force[1];
            for (int i = 0; i < 2; i++) {
                t.q[i] = q[i];
                t.qdot[i] = qdot[i];
                t.xr[i] = xr[i];
                t.er[i] = er[i];
                t.rr[i] = -xrdot[i] + kp[i] / kd[i] * er[i];
                t.force[i] = force[i];
                t.tau_computed[i] = tau[i];
            }
            t.xm = xm;
            t.em = xd[0] - xm;
            t.xrd1 = xd[0];
            t.contact = xr[0] - xm >= 0.0 ? 1.0 : 0.0;
            for (int i = 0; i < 2; i++) {
                if (tau[i] > limit[i]) tau[i] = limit[i];
                else if (tau[i] < -limit[i]) tau[i] = -limit[i];
            }
        }
        /* A held read sends the last torque again, as our controller does. */
        if (msr_send(c, tau, 1, &t) != MSR_OK) {
            fprintf(stderr, "pd-c: %s\n", msr_last_error());
        }
    }
    msr_stop(c, r);
    msr_close(c);
    return 0;
}
