//! The pure plant model of docs/model.md §1: a planar two-link direct-drive robot whose tip
//! collides with a mass–spring system, integrated by classical RK4 (docs/model.md §3).
//!
//! State `s = [q1, q2, q̇1, q̇2, xm, ẋm]`. The joint-space dynamics are
//! `M(q) q̈ + C(q,q̇) q̇ + diag(fv) q̇ − τd = τ` with `M = m1 A1 + ms As + m2 A2(q)` (R3),
//! the Christoffel form of C (R4) and h = 0 (horizontal plane). The contact is the
//! Kelvin–Voigt law `Fm = max(0, KI δ + cI δ̇)` while `δ = xr1 − xm ≥ 0` (0 otherwise), it
//! acts on the robot as `τd = Jᵀ[−Fm; 0]` (7) and on the mass as
//! `m ẍm + cs ẋm + ks (xm − x0) = Fm` (10). With `cI = cs = fv = 0` this is the paper's
//! loss-free model.
//!
//! Everything here is plain `f64` arithmetic on fixed-size arrays: no heap, no IO, no
//! state. One RK4 substep is four [`PlantModel::derivative`] evaluations.

use msr_shared::config::PlantConfig;
use msr_shared::kinematics::{Trig, inverse_elbow_negative, jacobian, tip_position};

/// Plant state `[q1, q2, q̇1, q̇2, xm, ẋm]` in rad, rad/s, m, m/s.
pub type State = [f64; 6];

/// Errors of the model's set-up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    /// The initial tip position cannot be reached by the arm.
    #[error("initial tip position {xr0:?} is out of reach of links {l1} m and {l2} m")]
    Unreachable {
        /// The requested tip position, m.
        xr0: [f64; 2],
        /// Link 1 length, m.
        l1: f64,
        /// Link 2 length, m.
        l2: f64,
    },
    /// A named state of the scenario is invalid.
    #[error(transparent)]
    State(#[from] msr_shared::config::ConfigError),
}

/// The contact between the robot tip and the mass at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Penetration δ = xr1 − xm, m (negative: apart).
    pub penetration: f64,
    /// Penetration rate δ̇ = (J q̇)₁ − ẋm, m/s.
    pub rate: f64,
    /// Contact force on the mass Fm ≥ 0, N (the robot feels −Fm along X1).
    pub force: f64,
}

/// Parameters of the plant, with the dissipation terms in force (0 when `lossless`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantModel {
    /// Link 1 length, m.
    pub l1: f64,
    /// Link 2 length, m.
    pub l2: f64,
    /// Link 1 mass (uniform rod), kg.
    pub m1: f64,
    /// Elbow motor point mass, kg.
    pub ms: f64,
    /// Link 2 mass (uniform rod), kg.
    pub m2: f64,
    /// Mass of the mass–spring system, kg.
    pub m: f64,
    /// Spring stiffness ks, N/m.
    pub ks: f64,
    /// Contact stiffness KI, N/m.
    pub ki: f64,
    /// Spring rest position x0, m.
    pub x0: f64,
    /// Contact damping cI in force, N·s/m.
    pub ci: f64,
    /// Mass damping cs in force, N·s/m.
    pub cs: f64,
    /// Joint viscous friction fv in force, N·m·s/rad.
    pub fv: [f64; 2],
    /// Initial tip position, m.
    pub xr0: [f64; 2],
    /// Initial mass position, m.
    pub xm0: f64,
}

impl PlantModel {
    /// The model of `cfg`, using its `effective_*` dissipation so that `lossless` works.
    pub fn from_config(cfg: &PlantConfig) -> Self {
        Self {
            l1: cfg.l1,
            l2: cfg.l2,
            m1: cfg.m1,
            ms: cfg.ms,
            m2: cfg.m2,
            m: cfg.m,
            ks: cfg.ks,
            ki: cfg.ki,
            x0: cfg.x0,
            ci: cfg.effective_contact_damping(),
            cs: cfg.effective_mass_damping(),
            fv: cfg.effective_joint_friction(),
            xr0: cfg.xr0,
            xm0: cfg.xm0,
        }
    }

    /// The initial state: q(0) from the inverse kinematics of `xr0` with the elbow on the
    /// q2 < 0 side, zero velocities, the mass at `xm0` at rest.
    pub fn initial_state(&self) -> Result<State, ModelError> {
        let q =
            inverse_elbow_negative(self.xr0, self.l1, self.l2).ok_or(ModelError::Unreachable {
                xr0: self.xr0,
                l1: self.l1,
                l2: self.l2,
            })?;
        Ok([q[0], q[1], 0.0, 0.0, self.xm0, 0.0])
    }

    /// Joint-space inertia M(q) (R3); it depends on q2 only.
    #[inline]
    pub fn mass_matrix(&self, q2: f64) -> [[f64; 2]; 2] {
        let (l1, l2) = (self.l1, self.l2);
        let c2 = q2.cos();
        let l2sq3 = l2 * l2 / 3.0;
        let m11 = self.m1 * l1 * l1 / 3.0
            + self.ms * l1 * l1
            + self.m2 * (l1 * l1 + l2sq3 + l1 * l2 * c2);
        let m12 = self.m2 * (l2sq3 + 0.5 * l1 * l2 * c2);
        let m22 = self.m2 * l2sq3;
        [[m11, m12], [m12, m22]]
    }

    /// The contact at state `s`: penetration, its rate and the force on the mass.
    #[inline]
    pub fn contact(&self, s: &State) -> Contact {
        let q = [s[0], s[1]];
        let xr = tip_position(q, self.l1, self.l2);
        let j = jacobian(q, self.l1, self.l2);
        let penetration = xr[0] - s[4];
        let rate = j[0][0] * s[2] + j[0][1] * s[3] - s[5];
        Contact {
            penetration,
            rate,
            force: contact_law(self.ki, self.ci, penetration, rate),
        }
    }

    /// The contact force on the mass Fm at state `s`, N.
    #[inline]
    pub fn contact_force(&self, s: &State) -> f64 {
        self.contact(s).force
    }

    /// The state derivative ṡ for joint torques `tau` (N·m).
    #[inline]
    pub fn derivative(&self, s: &State, tau: [f64; 2]) -> State {
        let (l1, l2) = (self.l1, self.l2);
        let q = [s[0], s[1]];
        let (qd1, qd2) = (s[2], s[3]);
        let (xm, xmd) = (s[4], s[5]);

        let trig = Trig::new(q);
        let xr = trig.tip_position(l1, l2);
        let j = trig.jacobian(l1, l2);
        let delta = xr[0] - xm;
        let delta_d = j[0][0] * qd1 + j[0][1] * qd2 - xmd;
        let fm = contact_law(self.ki, self.ci, delta, delta_d);

        // τd = Jᵀ [−Fm; 0] (7).
        let taud = [-j[0][0] * fm, -j[0][1] * fm];

        // C(q,q̇) q̇ with C = m2 (l1 l2 / 2) s2 [−q̇2, −(q̇1+q̇2); q̇1, 0] (R4).
        // sin q2 and cos q2 from the terms already at hand (angle difference): one libm
        // sin_cos less per evaluation, a quarter of the substep; equal to q2.sin_cos() to
        // a few ulp.
        let s2 = trig.s12 * trig.c1 - trig.c12 * trig.s1;
        let c2 = trig.c12 * trig.c1 + trig.s12 * trig.s1;
        let k = self.m2 * 0.5 * l1 * l2 * s2;
        let cqd = [k * (-qd2 * qd1 - (qd1 + qd2) * qd2), k * qd1 * qd1];

        let rhs = [
            tau[0] + taud[0] - cqd[0] - self.fv[0] * qd1,
            tau[1] + taud[1] - cqd[1] - self.fv[1] * qd2,
        ];

        // M(q) (R3), solved by hand (M is symmetric positive definite).
        let l2sq3 = l2 * l2 / 3.0;
        let m11 = self.m1 * l1 * l1 / 3.0
            + self.ms * l1 * l1
            + self.m2 * (l1 * l1 + l2sq3 + l1 * l2 * c2);
        let m12 = self.m2 * (l2sq3 + 0.5 * l1 * l2 * c2);
        let m22 = self.m2 * l2sq3;
        let inv_det = 1.0 / (m11 * m22 - m12 * m12);
        let qdd1 = (m22 * rhs[0] - m12 * rhs[1]) * inv_det;
        let qdd2 = (m11 * rhs[1] - m12 * rhs[0]) * inv_det;

        // m ẍm + cs ẋm + ks (xm − x0) = Fm (10).
        let xmdd = (fm - self.cs * xmd - self.ks * (xm - self.x0)) / self.m;

        [qd1, qd2, qdd1, qdd2, xmd, xmdd]
    }

    /// One classical RK4 step of length `h` (s) with the torque `tau` held over the four
    /// stages (zero-order hold).
    #[inline]
    pub fn rk4_step(&self, s: &State, tau: [f64; 2], h: f64) -> State {
        let k1 = self.derivative(s, tau);
        let k2 = self.derivative(&axpy(s, 0.5 * h, &k1), tau);
        let k3 = self.derivative(&axpy(s, 0.5 * h, &k2), tau);
        let k4 = self.derivative(&axpy(s, h, &k3), tau);
        let w = h / 6.0;
        let mut out = *s;
        for i in 0..6 {
            out[i] = s[i] + w * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        out
    }

    /// Total mechanical energy at `s`, J: robot kinetic ½q̇ᵀMq̇, mass kinetic ½m ẋm²,
    /// spring ½ks(xm − x0)², and the contact spring ½KI δ² while δ ≥ 0.
    pub fn energy(&self, s: &State) -> f64 {
        let mm = self.mass_matrix(s[1]);
        let (a, b) = (s[2], s[3]);
        let robot = 0.5 * (mm[0][0] * a * a + 2.0 * mm[0][1] * a * b + mm[1][1] * b * b);
        let mass = 0.5 * self.m * s[5] * s[5];
        let spring = 0.5 * self.ks * (s[4] - self.x0).powi(2);
        let delta = tip_position([s[0], s[1]], self.l1, self.l2)[0] - s[4];
        let contact = if delta >= 0.0 {
            0.5 * self.ki * delta * delta
        } else {
            0.0
        };
        robot + mass + spring + contact
    }
}

/// The Kelvin–Voigt contact law: `max(0, KI δ + cI δ̇)` while δ ≥ 0, else 0.
#[inline]
fn contact_law(ki: f64, ci: f64, delta: f64, delta_d: f64) -> f64 {
    if delta >= 0.0 {
        (ki * delta + ci * delta_d).max(0.0)
    } else {
        0.0
    }
}

#[inline]
fn axpy(s: &State, a: f64, k: &State) -> State {
    let mut out = *s;
    for i in 0..6 {
        out[i] = s[i] + a * k[i];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;
    use std::path::PathBuf;

    fn vectors_dir() -> PathBuf {
        match std::env::var_os("MSR_VECTORS_DIR") {
            Some(d) => PathBuf::from(d),
            None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/vectors"),
        }
    }

    fn arr<const N: usize>(v: &Value) -> [f64; N] {
        let a = v.as_array().expect("array");
        assert_eq!(a.len(), N);
        core::array::from_fn(|i| a[i].as_f64().expect("number"))
    }

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs().max(1e-12)
    }

    fn vector_model(meta: &Value, case: &Value) -> PlantModel {
        let p = &meta["plant"];
        let f = |k: &str| p[k].as_f64().expect(k);
        PlantModel {
            l1: f("l1"),
            l2: f("l2"),
            m1: f("m1"),
            ms: f("ms"),
            m2: f("m2"),
            m: f("m"),
            ks: f("ks"),
            ki: f("KI"),
            x0: f("x0"),
            ci: case["cI"].as_f64().expect("cI"),
            cs: case["cs"].as_f64().expect("cs"),
            fv: arr::<2>(&p["fv"]),
            xr0: msr_shared::constants::XR0_M,
            xm0: f("x0"),
        }
    }

    #[test]
    fn reproduces_plant_vectors() {
        let path = vectors_dir().join("plant_vectors.json");
        let text = std::fs::read_to_string(&path)
            .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
        let v: Value = serde_json::from_str(&text).expect("vectors parse");
        let cases = v["cases"].as_array().expect("cases");
        assert_eq!(cases.len(), 6);
        let mut contacts = 0;
        for (n, case) in cases.iter().enumerate() {
            let model = vector_model(&v["meta"], case);
            let s = arr::<6>(&case["state"]);
            let tau = arr::<2>(&case["tau"]);
            let d = model.derivative(&s, tau);
            let want_d = arr::<6>(&case["deriv"]);
            for i in 0..6 {
                assert!(
                    close(d[i], want_d[i], 1e-9),
                    "case {n} ({}): deriv[{i}] = {} want {}",
                    case["label"],
                    d[i],
                    want_d[i]
                );
            }
            let step = model.rk4_step(&s, tau, 50e-6);
            let want_s = arr::<6>(&case["rk4_step_50us"]);
            for i in 0..6 {
                assert!(
                    close(step[i], want_s[i], 1e-9),
                    "case {n} ({}): rk4[{i}] = {} want {}",
                    case["label"],
                    step[i],
                    want_s[i]
                );
            }
            if model.contact_force(&s) > 0.0 {
                contacts += 1;
            }
        }
        // The vectors exercise contact, so a sign error in Fm cannot hide.
        assert!(contacts >= 2, "only {contacts} cases in contact");
    }

    #[test]
    fn initial_state_from_default_config() {
        let m = PlantModel::from_config(&PlantConfig::default());
        let s = m.initial_state().unwrap();
        assert!((s[0] - 2.3672822837163388).abs() < 1e-12);
        assert!((s[1] + 1.626232880406169).abs() < 1e-12);
        assert_eq!(&s[2..], &[0.0, 0.0, msr_shared::constants::X0_M, 0.0]);
        let mut far = m;
        far.xr0 = [1.0, 1.0];
        assert!(matches!(
            far.initial_state(),
            Err(ModelError::Unreachable { .. })
        ));
    }

    #[test]
    fn lossless_config_has_no_dissipation() {
        let mut cfg = PlantConfig {
            joint_friction: [0.3, 0.2],
            ..PlantConfig::default()
        };
        let m = PlantModel::from_config(&cfg);
        assert_eq!((m.ci, m.cs, m.fv), (155.0, 2.2, [0.3, 0.2]));
        cfg.lossless = true;
        let m = PlantModel::from_config(&cfg);
        assert_eq!((m.ci, m.cs, m.fv), (0.0, 0.0, [0.0, 0.0]));
    }

    #[test]
    fn contact_cannot_pull_and_starts_at_zero_penetration() {
        let m = PlantModel::from_config(&PlantConfig::default());
        let s0 = m.initial_state().unwrap();
        let xr1 = tip_position([s0[0], s0[1]], m.l1, m.l2)[0];
        // δ = 0 exactly: in contact, zero force when at rest.
        let at = [s0[0], s0[1], 0.0, 0.0, xr1, 0.0];
        let c = m.contact(&at);
        assert_eq!(c.penetration, 0.0);
        assert_eq!(c.force, 0.0);
        // δ = 0 with the mass approaching: the damper pushes.
        let approaching = [s0[0], s0[1], 0.0, 0.0, xr1, -0.1];
        assert!((m.contact(&approaching).force - 155.0 * 0.1).abs() < 1e-12);
        // Slight penetration but separating fast: the damper would pull, the law clamps.
        let separating = [s0[0], s0[1], 0.0, 0.0, xr1 - 1e-6, 1.0];
        let c = m.contact(&separating);
        assert!(c.penetration > 0.0 && c.force == 0.0);
        // Apart: no force however fast they approach.
        let apart = [s0[0], s0[1], 0.0, 0.0, xr1 + 1e-6, -10.0];
        assert_eq!(m.contact(&apart).force, 0.0);
    }

    #[test]
    fn joint_friction_opposes_motion() {
        let mut m = PlantModel::from_config(&PlantConfig {
            lossless: true,
            ..PlantConfig::default()
        });
        let s = [2.2, -1.7, 0.0, 0.0, 0.202, 0.0];
        let s_moving = [2.2, -1.7, 0.4, -0.6, 0.202, 0.0];
        let free = m.derivative(&s_moving, [0.0; 2]);
        m.fv = [0.5, 0.25];
        let fric = m.derivative(&s_moving, [0.0; 2]);
        // The friction torque diag(fv) q̇ acts like an applied torque −fv q̇.
        let as_torque = {
            let mut m0 = m;
            m0.fv = [0.0; 2];
            m0.derivative(&s_moving, [-0.5 * 0.4, -0.25 * -0.6])
        };
        for i in 0..6 {
            assert!((fric[i] - as_torque[i]).abs() < 1e-12, "{i}");
        }
        assert_ne!(fric[2], free[2]);
        // At rest friction does nothing.
        assert_eq!(m.derivative(&s, [1.0, 0.5]), {
            m.fv = [0.0; 2];
            m.derivative(&s, [1.0, 0.5])
        });
    }

    /// Runs `n` RK4 steps and returns the largest relative energy deviation from the start.
    fn energy_drift(m: &PlantModel, mut s: State, n: usize, h: f64) -> (f64, State, bool) {
        let e0 = m.energy(&s);
        let mut worst: f64 = 0.0;
        let mut touched = false;
        for _ in 0..n {
            s = m.rk4_step(&s, [0.0; 2], h);
            touched |= m.contact_force(&s) > 0.0;
            worst = worst.max(((m.energy(&s) - e0) / e0).abs());
        }
        (worst, s, touched)
    }

    fn lossless() -> PlantModel {
        PlantModel::from_config(&PlantConfig {
            lossless: true,
            ..PlantConfig::default()
        })
    }

    #[test]
    fn lossless_energy_is_conserved_in_free_motion() {
        let m = lossless();
        let s0 = m.initial_state().unwrap();
        // The arm swings away from the mass (tip moving towards −X1), the mass oscillates on
        // its spring without touching the tip.
        let s = [s0[0], s0[1], 0.8, -1.5, m.x0 + 0.02, 0.0];
        let (drift, end, touched) = energy_drift(&m, s, 20_000, 50e-6);
        println!("free-motion relative energy drift over 1 s: {drift:e}");
        assert!(!touched, "free-motion case touched the mass");
        assert!(end[2] != s[2], "the arm did not move");
        assert!(drift < 5e-5, "free-motion energy drift {drift:e}");
    }

    /// The tip 12 mm short of the mass (resting at x0) and moving towards it along +X1 at
    /// `speed` m/s: it hits after ~40 ms and the bodies then exchange energy repeatedly.
    fn approach_state(m: &PlantModel, speed: f64) -> State {
        let q = inverse_elbow_negative([m.x0 - 0.012, 0.42], m.l1, m.l2).unwrap();
        let j = jacobian(q, m.l1, m.l2);
        // q̇ with J q̇ = (speed, 0).
        let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
        let qd = [speed * j[1][1] / det, -speed * j[1][0] / det];
        [q[0], q[1], qd[0], qd[1], m.x0, 0.0]
    }

    #[test]
    fn lossless_energy_is_conserved_through_impacts() {
        let m = lossless();
        let s = approach_state(&m, 0.3);
        let (drift, _, touched) = energy_drift(&m, s, 20_000, 50e-6);
        println!("impact relative energy drift over 1 s: {drift:e}");
        assert!(touched, "the impact case never made contact");
        assert!(drift < 5e-5, "energy drift through impact {drift:e}");
    }

    #[test]
    fn dissipation_makes_energy_decrease() {
        let cfg = PlantConfig {
            joint_friction: [0.2, 0.1],
            ..PlantConfig::default()
        };
        let m = PlantModel::from_config(&cfg);
        let mut s = approach_state(&m, 0.3);
        let e0 = m.energy(&s);
        let mut prev = e0;
        let mut touched = false;
        for k in 0..20_000 {
            s = m.rk4_step(&s, [0.0; 2], 50e-6);
            touched |= m.contact_force(&s) > 0.0;
            let e = m.energy(&s);
            assert!(e <= prev, "energy rose at step {k}: {prev} -> {e}");
            prev = e;
        }
        println!("dissipative run: energy {e0} J -> {prev} J over 1 s");
        assert!(touched, "the dissipation case never made contact");
        assert!(
            prev < 0.9 * e0,
            "energy {e0} -> {prev}: too little dissipated"
        );
    }
}
