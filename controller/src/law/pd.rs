//! The task-space PD set-point baseline: `F = Kp (xd − xr) − Kd ẋr` (both diagonal, from
//! `[controller.pd]`, [`PdConfig`]), `xd = (xmd, xrd2)`, `τ = JᵀF`.
//!
//! With xd constant, ėr = −ẋr, so `F = Kd rr` with `rr = ėr + Kd⁻¹Kp er`: with the default
//! gains (Kp = k3·α, Kd = k3 of the paper's gains) the PD law is the adaptive law's feedback
//! part with xrd frozen at the mass set point and no feedforward. It has no model of the
//! spring, so it leaves a spring-load bias on the mass.

use super::task_space::{TaskSpace, mul_tr_vec};
use super::{Law, LawOutput, Measurement, Task};
use msr_shared::config::{Gains, LawKind, PdConfig};

/// The PD baseline law (stateless apart from its configuration).
#[derive(Debug, Clone, PartialEq)]
pub struct PdLaw {
    kp: [f64; 2],
    kd: [f64; 2],
    /// Kd⁻¹Kp, the weight of er in the reported rr.
    kp_over_kd: [f64; 2],
    task: Task,
    /// The adaptive law's gains live tuning hands every law; the PD law does not use them
    /// (see [`Law::set_gains`]).
    tuned: Gains,
}

impl PdLaw {
    /// A PD law with the gains of `pd` (validated: Kd > 0) on the set points and link
    /// lengths of `task`.
    pub fn new(pd: &PdConfig, task: Task) -> Self {
        Self {
            kp: pd.kp,
            kd: pd.kd,
            kp_over_kd: [pd.kp[0] / pd.kd[0], pd.kp[1] / pd.kd[1]],
            task,
            tuned: Gains::default(),
        }
    }

    /// One step. Fills em, xr, er = xd − xr, rr = −ẋr + Kd⁻¹Kp er, the measured contact
    /// flag, F and τ; xrd1 is the constant target xmd with zero rate; no adaptation.
    #[inline]
    pub fn step(&self, m: &Measurement) -> LawOutput {
        let Task { xd, l1, l2 } = self.task;
        let ts = TaskSpace::new(m.q, m.qdot, l1, l2);
        let (kp, kd, w) = (self.kp, self.kd, self.kp_over_kd);
        let er = [xd[0] - ts.xr[0], xd[1] - ts.xr[1]];
        let rr = [-ts.xrdot[0] + w[0] * er[0], -ts.xrdot[1] + w[1] * er[1]];
        let force = [
            kp[0] * er[0] - kd[0] * ts.xrdot[0],
            kp[1] * er[1] - kd[1] * ts.xrdot[1],
        ];
        let tau = mul_tr_vec(&ts.j, force);
        let delta = ts.xr[0] - m.xm;
        LawOutput {
            em: xd[0] - m.xm,
            xrd1: xd[0],
            xrd1_dot: 0.0,
            xr: ts.xr,
            er,
            rr,
            contact: if delta >= 0.0 { 1.0 } else { 0.0 },
            force,
            tau,
            adaptation: None,
        }
    }
}

impl Law for PdLaw {
    fn kind(&self) -> LawKind {
        LawKind::Pd
    }

    #[inline]
    fn control(&mut self, m: &Measurement) -> LawOutput {
        self.step(m)
    }

    /// The gains last set; the PD law's own are Kp and Kd.
    fn gains(&self) -> Gains {
        self.tuned
    }

    /// Kept, to be read back; the torque does not change (Kp and Kd are `[controller.pd]`).
    fn set_gains(&mut self, g: &Gains) {
        self.tuned = *g;
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index-based math reads like the equations
mod tests {
    use super::*;
    use msr_shared::config::ControllerConfig;
    use msr_shared::kinematics::{inverse_elbow_negative, jacobian, tip_position};

    #[test]
    fn pd_force_and_torque() {
        let cfg = ControllerConfig::default();
        let law = PdLaw::new(&cfg.pd, Task::of(&cfg));
        let q = [2.3672822837163388, -1.626232880406169];
        let qdot = [0.3, -0.2];
        let m = Measurement {
            q,
            qdot,
            xm: 0.21,
            xmdot: 0.0,
        };
        let out = law.step(&m);
        let xr = tip_position(q, 0.35, 0.35);
        let j = jacobian(q, 0.35, 0.35);
        let v = [
            j[0][0] * qdot[0] + j[0][1] * qdot[1],
            j[1][0] * qdot[0] + j[1][1] * qdot[1],
        ];
        let f = [
            185.0 * 60.0 * (0.232 - xr[0]) - 185.0 * v[0],
            170.0 * 90.0 * (0.370 - xr[1]) - 170.0 * v[1],
        ];
        for r in 0..2 {
            assert!((out.force[r] - f[r]).abs() < 1e-9 * f[r].abs());
            assert!((out.force[r] - [185.0, 170.0][r] * out.rr[r]).abs() < 1e-9 * f[r].abs());
        }
        let tau = [
            j[0][0] * f[0] + j[1][0] * f[1],
            j[0][1] * f[0] + j[1][1] * f[1],
        ];
        for r in 0..2 {
            assert!((out.tau[r] - tau[r]).abs() < 1e-9 * tau[r].abs());
        }
        assert!((out.em - 0.022).abs() < 1e-15);
        assert_eq!(out.contact, 0.0);
        assert_eq!(out.adaptation, None);
    }

    #[test]
    fn pd_is_zero_at_rest_on_target() {
        let cfg = ControllerConfig::default();
        let law = PdLaw::new(&cfg.pd, Task::of(&cfg));
        let q = inverse_elbow_negative([0.232, 0.370], 0.35, 0.35).expect("reachable");
        let out = law.step(&Measurement {
            q,
            qdot: [0.0; 2],
            xm: 0.232,
            xmdot: 0.0,
        });
        for r in 0..2 {
            assert!(
                out.force[r].abs() < 1e-9 && out.tau[r].abs() < 1e-9,
                "{out:?}"
            );
        }
        // δ = xr1 − xm is ~0 (round-off either side); the flag must be consistent with it.
        let delta = out.xr[0] - 0.232;
        assert_eq!(out.contact, if delta >= 0.0 { 1.0 } else { 0.0 });
    }

    /// The law's own gains decide its torque: other Kp, Kd (given, not derived from the
    /// adaptive gains) give another force, exactly Kp er − Kd ẋr; the adaptive gains do not.
    #[test]
    fn pd_gains_of_its_own_config_set_the_torque() {
        let cfg = ControllerConfig::default();
        let m = Measurement {
            q: [2.3672822837163388, -1.626232880406169],
            qdot: [0.3, -0.2],
            xm: 0.21,
            xmdot: 0.0,
        };
        let base = PdLaw::new(&cfg.pd, Task::of(&cfg)).step(&m);
        let pd = PdConfig {
            kp: [2.0 * cfg.pd.kp[0], 5000.0],
            kd: [cfg.pd.kd[0], 40.0],
        };
        let mut law = PdLaw::new(&pd, Task::of(&cfg));
        let out = law.step(&m);
        let ts = TaskSpace::new(m.q, m.qdot, 0.35, 0.35);
        for r in 0..2 {
            let f = pd.kp[r] * out.er[r] - pd.kd[r] * ts.xrdot[r];
            assert_eq!(out.force[r], f, "axis {r}");
            assert_ne!(out.force[r], base.force[r], "axis {r}");
            assert!((out.force[r] - pd.kd[r] * out.rr[r]).abs() < 1e-9 * f.abs());
            assert_ne!(out.tau[r], base.tau[r], "axis {r}");
        }
        // Live tuning hands the adaptive law's gains to every law: the PD law keeps them
        // to read back, and its torque stays.
        let mut g = cfg.gains;
        g.k3 = [1.0, 1.0];
        law.set_gains(&g);
        assert_eq!(law.gains(), g);
        assert_eq!(law.step(&m), out);
    }
}
