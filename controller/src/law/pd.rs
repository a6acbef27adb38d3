//! The task-space PD set-point baseline: `F = Kp (xd − xr) − Kd ẋr`, `Kp = k3·α`
//! (element-wise, both diagonal), `Kd = k3`, `xd = (xmd, xrd2)`, `τ = JᵀF`.
//!
//! With xd constant, ėr = −ẋr, so `F = k3 (ėr + α er) = k3 rr`: the PD law is the
//! adaptive law's feedback part with xrd frozen at the mass set point and no feedforward.
//! It has no model of the spring, so it leaves a spring-load bias on the mass.

use super::task_space::{TaskSpace, mul_tr_vec};
use super::{Law, LawOutput, Measurement};
use msr_shared::config::{ControllerConfig, Gains, LawKind};

/// The PD baseline law (stateless apart from its configuration).
#[derive(Debug, Clone, PartialEq)]
pub struct PdLaw {
    gains: Gains,
    xd: [f64; 2],
    l1: f64,
    l2: f64,
}

impl PdLaw {
    /// A PD law from `cfg`: k3 and α of its gains, the set points and link lengths.
    pub fn new(cfg: &ControllerConfig) -> Self {
        Self {
            gains: cfg.gains,
            xd: [cfg.xmd, cfg.xrd2],
            l1: cfg.l1,
            l2: cfg.l2,
        }
    }

    /// One step. Fills em, xr, er = xd − xr, rr = −ẋr + α er, the measured contact flag,
    /// F and τ; xrd1 is the constant target xmd with zero rate; no adaptation.
    #[inline]
    pub fn step(&self, m: &Measurement) -> LawOutput {
        let ts = TaskSpace::new(m.q, m.qdot, self.l1, self.l2);
        let (k3, alpha) = (self.gains.k3, self.gains.alpha);
        let er = [self.xd[0] - ts.xr[0], self.xd[1] - ts.xr[1]];
        let rr = [
            -ts.xrdot[0] + alpha[0] * er[0],
            -ts.xrdot[1] + alpha[1] * er[1],
        ];
        let force = [
            k3[0] * alpha[0] * er[0] - k3[0] * ts.xrdot[0],
            k3[1] * alpha[1] * er[1] - k3[1] * ts.xrdot[1],
        ];
        let tau = mul_tr_vec(&ts.j, force);
        let delta = ts.xr[0] - m.xm;
        LawOutput {
            em: self.xd[0] - m.xm,
            xrd1: self.xd[0],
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

    /// Only k3 and α matter.
    fn gains(&self) -> Gains {
        self.gains
    }

    fn set_gains(&mut self, g: &Gains) {
        self.gains = *g;
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index-based math reads like the equations
mod tests {
    use super::*;
    use msr_shared::kinematics::{inverse_elbow_negative, jacobian, tip_position};

    #[test]
    fn pd_force_and_torque() {
        let cfg = ControllerConfig::default();
        let law = PdLaw::new(&cfg);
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
        let law = PdLaw::new(&cfg);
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
}
