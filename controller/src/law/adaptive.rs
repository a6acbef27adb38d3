//! The paper's adaptive Lyapunov-based law, docs/model.md §2 and §3 steps 3–7.
//!
//! [`AdaptiveLaw::compute`] evaluates one control step from a measurement and the current
//! states (ef, θ̂dk, θ̂r) and returns every intermediate; [`AdaptiveLaw::update`] then
//! applies the forward-Euler updates of step 7. [`AdaptiveLaw::step`] does both. Nothing
//! here allocates, locks, logs or reads a clock. The law knows only l1, l2, x0, the set
//! points and its gains, never the plant's masses or stiffnesses.

use super::projection::SmoothProjection;
use super::task_space::{Mat2, TaskSpace, mul_tr_vec};
use super::{Adaptation, Law, LawOutput, Measurement};
use msr_shared::config::{ControllerConfig, Gains, LawKind};

/// Every intermediate of one adaptive control step (docs/model.md §2.1–§2.9, §7 names in
/// brackets), computed from the measurement and the states *before* the update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AdaptiveIntermediates {
    /// Mass error em = xmd − xm (13) [`em`].
    pub em: f64,
    /// ėm = −ẋm [`em_d`].
    pub em_d: f64,
    /// Yd = xm − x0 (16) [`Yd`].
    pub yd: f64,
    /// Filtered mass error ηm (14) [`eta`].
    pub eta_m: f64,
    /// Filter derivative ėf (15) [`ef_d`].
    pub ef_d: f64,
    /// Unprojected adaptation rate μ = Γ Yd ηm (24) [`mu`].
    pub mu: f64,
    /// Projected rate P = proj(μ, θ̂dk) (R7) [`P`].
    pub p: f64,
    /// ∂P/∂μ [`P_mu`].
    pub p_mu: f64,
    /// ∂P/∂θ̂dk [`P_th`].
    pub p_theta: f64,
    /// The part of η̇m without ẍm, η̇m0 (R8).
    pub eta_m_d0: f64,
    /// The part of ëf without ẍm, ëf0 (R9).
    pub ef_dd0: f64,
    /// Desired tip trajectory xrd1 (22) [`xrd1`].
    pub xrd1: f64,
    /// ẋrd1 (37) [`xrd1_d`].
    pub xrd1_d: f64,
    /// ẍrd1 = a0 + b ẍm: the acceleration-free part a0 (R11) [`a0`].
    pub a0: f64,
    /// The ẍm coefficient b (R12) [`b`].
    pub b: f64,
    /// Measured tip position xr [`xr`].
    pub xr: [f64; 2],
    /// Tip velocity ẋr = J q̇ [`xrdot`].
    pub xrdot: [f64; 2],
    /// Jacobian J, row-major [`J`].
    pub j: Mat2,
    /// Tip error er = xrd − xr [`er`].
    pub er: [f64; 2],
    /// ėr = ẋrd − ẋr [`er_dot`].
    pub er_dot: [f64; 2],
    /// Filtered tip error rr = ėr + α er [`rr`].
    pub rr: [f64; 2],
    /// Measured contact flag Λ (0 or 1) [`Lambda`].
    pub lambda: f64,
    /// Measured penetration δ = xr1 − xm [`delta`].
    pub delta: f64,
    /// M̄ᵢ, order (1, s, 2), row-major [`Mbar`].
    pub mbar: [Mat2; 3],
    /// C̄ᵢ, order (1, s, 2), row-major [`Cbar`].
    pub cbar: [Mat2; 3],
    /// v_ref = ẋrd + α er [`v_ref`].
    pub v_ref: [f64; 2],
    /// a_ref0 = [a0, 0] + α ėr [`a_ref0`].
    pub a_ref0: [f64; 2],
    /// Regressor Yr, 2 rows of 10 in the column order of §2.8 [`Yr`].
    pub yr: [[f64; 10]; 2],
    /// Task-space force F (29) [`F`].
    pub f: [f64; 2],
    /// Joint torque τ = JᵀF (33), before saturation [`tau`].
    pub tau: [f64; 2],
}

/// The adaptive law with its states ef, θ̂dk and θ̂r.
#[derive(Debug, Clone, PartialEq)]
pub struct AdaptiveLaw {
    gains: Gains,
    xmd: f64,
    xrd2: f64,
    x0: f64,
    l1: f64,
    l2: f64,
    period_s: f64,
    proj: SmoothProjection,
    theta_r_lo: [f64; 10],
    theta_r_hi: [f64; 10],
    use_projection_derivative: bool,
    adapt: bool,
    ef0: f64,
    theta_dk0: f64,
    theta_r0: [f64; 10],
    ef: f64,
    theta_dk: f64,
    theta_r: [f64; 10],
}

impl AdaptiveLaw {
    /// A law configured from `cfg` (gains, set points, known geometry, bounds, initial
    /// states) with forward-Euler period `period_s`.
    ///
    /// With `cfg.adapt == false` the estimates are frozen: the law then runs with Γ = 0
    /// and Γr = 0, so that (37)/(38) stay the exact derivatives of (22) with θ̂dk constant.
    pub fn new(cfg: &ControllerConfig, period_s: f64) -> Self {
        Self {
            gains: cfg.gains,
            xmd: cfg.xmd,
            xrd2: cfg.xrd2,
            x0: cfg.x0,
            l1: cfg.l1,
            l2: cfg.l2,
            period_s,
            proj: SmoothProjection {
                lo: cfg.theta_dk_bounds[0],
                hi: cfg.theta_dk_bounds[1],
                width: cfg.theta_dk_layer,
            },
            theta_r_lo: cfg.theta_r_lo,
            theta_r_hi: cfg.theta_r_hi,
            use_projection_derivative: cfg.use_projection_derivative,
            adapt: cfg.adapt,
            ef0: cfg.ef0,
            theta_dk0: cfg.theta_dk0,
            theta_r0: cfg.theta_r0,
            ef: cfg.ef0,
            theta_dk: cfg.theta_dk0,
            theta_r: cfg.theta_r0,
        }
    }

    /// The gains in use.
    pub fn gains(&self) -> Gains {
        self.gains
    }

    /// Replaces the gains; takes effect at the next step. The caller validates them
    /// ([`Gains::validate`]).
    pub fn set_gains(&mut self, g: &Gains) {
        self.gains = *g;
    }

    /// Filter state ef.
    pub fn ef(&self) -> f64 {
        self.ef
    }

    /// Estimate θ̂dk.
    pub fn theta_dk(&self) -> f64 {
        self.theta_dk
    }

    /// Estimates θ̂r, column order of docs/model.md §2.8.
    pub fn theta_r(&self) -> [f64; 10] {
        self.theta_r
    }

    /// The forward-Euler period T, s.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Overwrites the states (e.g. to replay a recorded step or a test vector). The values
    /// are taken as given, not clamped.
    pub fn set_state(&mut self, ef: f64, theta_dk: f64, theta_r: [f64; 10]) {
        self.ef = ef;
        self.theta_dk = theta_dk;
        self.theta_r = theta_r;
    }

    /// Returns the states to their configured initial values.
    pub fn reset(&mut self) {
        self.ef = self.ef0;
        self.theta_dk = self.theta_dk0;
        self.theta_r = self.theta_r0;
    }

    /// Γ and Γr as used: zero when adaptation is off.
    #[inline]
    fn adaptation_gains(&self) -> (f64, [f64; 10]) {
        if self.adapt {
            (self.gains.gamma, self.gains.gamma_r)
        } else {
            (0.0, [0.0; 10])
        }
    }

    /// docs/model.md §3 steps 3–5: every intermediate of one step, from `m` and the current
    /// states. Does not change the law.
    #[inline]
    pub fn compute(&self, m: &Measurement) -> AdaptiveIntermediates {
        let g = &self.gains;
        let (gamma, _) = self.adaptation_gains();
        let (ef, thdk) = (self.ef, self.theta_dk);
        let (k1, k2) = (g.k1, g.k2);
        let xmdot = m.xmdot;

        // (13)–(15).
        let em = self.xmd - m.xm;
        let em_d = -xmdot;
        let yd = m.xm - self.x0;
        let tanh_em = em.tanh();
        let tanh_ef = ef.tanh();
        let cosh_em = em.cosh();
        let sech2_em = 1.0 / (cosh_em * cosh_em);
        let cosh_ef = ef.cosh();
        let cosh2_ef = cosh_ef * cosh_ef;
        let sech2_ef = 1.0 / cosh2_ef;
        let cosh_2ef = (2.0 * ef).cosh();
        let sinh_2ef = (2.0 * ef).sinh();
        let eta = em_d + g.alpha1 * tanh_em + g.alpha2 * tanh_ef;
        let ef_d = -g.alpha3 * tanh_ef + g.alpha2 * tanh_em - k1 * cosh2_ef * eta;

        // (24), (R7).
        let mu = gamma * yd * eta;
        let pr = self.proj.eval(mu, thdk);
        let (p, p_mu, p_theta) = (pr.p, pr.p_mu, pr.p_theta);

        // (22), (37).
        let xrd1 = yd * thdk + m.xm + k2 * tanh_em - k1 * k2 * cosh2_ef * tanh_ef;
        let xrd1_d = yd * p + (thdk + 1.0 - k2 * sech2_em) * xmdot - k1 * k2 * cosh_2ef * ef_d;

        // (R8)–(R12).
        let eta_m_d0 = -g.alpha1 * sech2_em * xmdot + g.alpha2 * sech2_ef * ef_d;
        let ef_dd0 = -g.alpha3 * sech2_ef * ef_d
            - g.alpha2 * sech2_em * xmdot
            - k1 * sinh_2ef * ef_d * eta
            - k1 * cosh2_ef * eta_m_d0;
        let p_theta_p = if self.use_projection_derivative {
            p_theta * p
        } else {
            0.0
        };
        let a0 = 2.0 * p * xmdot + yd * (p_mu * gamma * (xmdot * eta + yd * eta_m_d0) + p_theta_p)
            - 2.0 * k2 * sech2_em * tanh_em * xmdot * xmdot
            - k1 * k2 * (2.0 * sinh_2ef * ef_d * ef_d + cosh_2ef * ef_dd0);
        let b = 1.0 + thdk
            - k2 * sech2_em
            - k1 * k1 * k2 * cosh_2ef * cosh2_ef
            - gamma * yd * yd * p_mu;

        // Robot errors (13), (14).
        let ts = TaskSpace::new(m.q, m.qdot, self.l1, self.l2);
        let xr = ts.xr;
        let xrdot = ts.xrdot;
        let alpha = g.alpha;
        let er = [xrd1 - xr[0], self.xrd2 - xr[1]];
        let er_dot = [xrd1_d - xrdot[0], -xrdot[1]];
        let rr = [er_dot[0] + alpha[0] * er[0], er_dot[1] + alpha[1] * er[1]];
        let delta = xr[0] - m.xm;
        let lambda = if delta >= 0.0 { 1.0 } else { 0.0 };
        let v_ref = [xrd1_d + alpha[0] * er[0], alpha[1] * er[1]];
        let a_ref0 = [a0 + alpha[0] * er_dot[0], alpha[1] * er_dot[1]];

        // Regressor, §2.8.
        let mut yr = [[0.0; 10]; 2];
        let ki_col = b * lambda * delta;
        let ks_col = -b * yd;
        for i in 0..3 {
            let mb = &ts.mbar[i];
            let cb = &ts.cbar[i];
            let c = 3 * i;
            for r in 0..2 {
                yr[r][c] = mb[r][0] * ki_col;
                yr[r][c + 1] = mb[r][0] * ks_col;
                yr[r][c + 2] = mb[r][0] * a_ref0[0]
                    + mb[r][1] * a_ref0[1]
                    + (cb[r][0] * v_ref[0] + cb[r][1] * v_ref[1]);
            }
        }
        yr[0][9] = lambda * delta;
        yr[1][9] = 0.0;

        // (29), (33).
        let th = &self.theta_r;
        let mut f = [0.0; 2];
        for r in 0..2 {
            let mut acc = 0.0;
            for i in 0..10 {
                acc += yr[r][i] * th[i];
            }
            f[r] = acc + er[r] + g.k3[r] * rr[r];
        }
        let tau = mul_tr_vec(&ts.j, f);

        AdaptiveIntermediates {
            em,
            em_d,
            yd,
            eta_m: eta,
            ef_d,
            mu,
            p,
            p_mu,
            p_theta,
            eta_m_d0,
            ef_dd0,
            xrd1,
            xrd1_d,
            a0,
            b,
            xr,
            xrdot,
            j: ts.j,
            er,
            er_dot,
            rr,
            lambda,
            delta,
            mbar: ts.mbar,
            cbar: ts.cbar,
            v_ref,
            a_ref0,
            yr,
            f,
            tau,
        }
    }

    /// docs/model.md §3 step 7 with this step's quantities: `θ̂r ← clip(θ̂r + T Γr Yrᵀ rr)`,
    /// `θ̂dk ← clip(θ̂dk + T P)` and `ef ← ef + T ėf`. `it` must come from
    /// [`compute`](Self::compute) on the current states.
    #[inline]
    pub fn update(&mut self, it: &AdaptiveIntermediates) {
        let t = self.period_s;
        if self.adapt {
            let gr = &self.gains.gamma_r;
            let bounds = self.theta_r_lo.iter().zip(&self.theta_r_hi);
            for (i, (th, (lo, hi))) in self.theta_r.iter_mut().zip(bounds).enumerate() {
                let rate = gr[i] * (it.yr[0][i] * it.rr[0] + it.yr[1][i] * it.rr[1]);
                *th = clip(*th + t * rate, *lo, *hi);
            }
            self.theta_dk = clip(self.theta_dk + t * it.p, self.proj.lo, self.proj.hi);
        }
        self.ef += t * it.ef_d;
    }

    /// One full control step: [`compute`](Self::compute) then [`update`](Self::update).
    /// The returned intermediates hold the values before the update.
    #[inline]
    pub fn step(&mut self, m: &Measurement) -> AdaptiveIntermediates {
        let it = self.compute(m);
        self.update(&it);
        it
    }
}

impl Law for AdaptiveLaw {
    fn kind(&self) -> LawKind {
        LawKind::Adaptive
    }

    #[inline]
    fn control(&mut self, m: &Measurement) -> LawOutput {
        let (ef, theta_dk, theta_r) = (self.ef, self.theta_dk, self.theta_r);
        let it = self.step(m);
        LawOutput {
            em: it.em,
            xrd1: it.xrd1,
            xrd1_dot: it.xrd1_d,
            xr: it.xr,
            er: it.er,
            rr: it.rr,
            contact: it.lambda,
            force: it.f,
            tau: it.tau,
            adaptation: Some(Adaptation {
                ef,
                ef_dot: it.ef_d,
                eta_m: it.eta_m,
                theta_dk,
                theta_r,
            }),
        }
    }

    fn gains(&self) -> Gains {
        AdaptiveLaw::gains(self)
    }

    fn set_gains(&mut self, g: &Gains) {
        AdaptiveLaw::set_gains(self, g)
    }

    fn reset(&mut self) {
        AdaptiveLaw::reset(self)
    }
}

/// Clamp that never panics (bounds are validated with lo ≤ hi by the configuration).
#[inline]
fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    x.max(lo).min(hi)
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index-based math reads like the equations
mod tests {
    use super::*;
    use msr_shared::constants::{THETA_DK_TRUE, THETA_R_TRUE};

    fn meas(q: [f64; 2], qdot: [f64; 2], xm: f64, xmdot: f64) -> Measurement {
        Measurement { q, qdot, xm, xmdot }
    }

    /// A contact-ish state: tip just past the mass.
    fn contact_meas() -> Measurement {
        let q = msr_shared::kinematics::inverse_elbow_negative([0.2325, 0.37], 0.35, 0.35)
            .expect("reachable");
        meas(q, [0.05, -0.08], 0.2322, 0.01)
    }

    #[test]
    fn theta_r_update_clamps_at_both_bounds() {
        let cfg = ControllerConfig::default();
        let mut law = AdaptiveLaw::new(&cfg, 0.5e-3);
        let m = contact_meas();
        // Sit each estimate on a bound and find the sign of its rate.
        let it = law.compute(&m);
        assert_eq!(it.lambda, 1.0);
        let rate: Vec<f64> = (0..10)
            .map(|i| cfg.gains.gamma_r[i] * (it.yr[0][i] * it.rr[0] + it.yr[1][i] * it.rr[1]))
            .collect();
        assert!(rate.iter().all(|r| *r != 0.0), "{rate:?}");
        let mut th = [0.0; 10];
        for i in 0..10 {
            th[i] = if rate[i] > 0.0 {
                cfg.theta_r_hi[i]
            } else {
                cfg.theta_r_lo[i]
            };
        }
        law.set_state(0.0, 0.0025, th);
        let it = law.compute(&m);
        law.update(&it);
        for i in 0..10 {
            let r = cfg.gains.gamma_r[i] * (it.yr[0][i] * it.rr[0] + it.yr[1][i] * it.rr[1]);
            let want = if r > 0.0 {
                cfg.theta_r_hi[i]
            } else if r < 0.0 {
                cfg.theta_r_lo[i]
            } else {
                th[i]
            };
            assert_eq!(law.theta_r()[i], want, "theta_r[{i}] rate {r}");
        }
        // Away from the bounds the update is the plain Euler step.
        law.set_state(0.0, 0.0025, THETA_R_TRUE);
        let it = law.compute(&m);
        law.update(&it);
        for i in 0..10 {
            let r = cfg.gains.gamma_r[i] * (it.yr[0][i] * it.rr[0] + it.yr[1][i] * it.rr[1]);
            assert_eq!(law.theta_r()[i], THETA_R_TRUE[i] + 0.5e-3 * r);
        }
    }

    #[test]
    fn theta_dk_update_clamps_at_bounds() {
        // Hard projection (zero layer) so a large step overshoots the bound and must be
        // clamped by the Euler update itself.
        let cfg = ControllerConfig {
            theta_dk_layer: 0.0,
            ..ControllerConfig::default()
        };
        let mut law = AdaptiveLaw::new(&cfg, 0.5e-3);
        // xm > x0 and ηm > 0 (xm below xmd, moving away): μ > 0.
        let m = meas(
            [2.3672822837163388, -1.626232880406169],
            [0.0, 0.0],
            0.212,
            0.0,
        );
        law.set_state(0.0, 0.0499999, THETA_R_TRUE);
        let it = law.compute(&m);
        assert!(it.mu > 0.0 && it.p > 0.0 && 0.0499999 + 0.5e-3 * it.p > 0.05);
        law.update(&it);
        assert_eq!(law.theta_dk(), 0.05);
        // Now on the bound: P = 0, stays.
        let it = law.compute(&m);
        assert_eq!(it.p, 0.0);
        law.update(&it);
        assert_eq!(law.theta_dk(), 0.05);
        // Lower bound: xm beyond xmd moving on makes ηm < 0, μ < 0.
        let m = meas(
            [2.3672822837163388, -1.626232880406169],
            [0.0, 0.0],
            0.25,
            0.5,
        );
        law.set_state(0.0, 1e-7, THETA_R_TRUE);
        let it = law.compute(&m);
        assert!(it.mu < 0.0 && 1e-7 + 0.5e-3 * it.p < 0.0, "{it:?}");
        law.update(&it);
        assert_eq!(law.theta_dk(), 0.0);
        // With the smooth layer the rate is already zero on the bound.
        let mut law = AdaptiveLaw::new(&ControllerConfig::default(), 0.5e-3);
        law.set_state(0.0, 0.0, THETA_R_TRUE);
        let it = law.compute(&m);
        assert_eq!(it.p, 0.0);
        law.update(&it);
        assert_eq!(law.theta_dk(), 0.0);
    }

    #[test]
    fn contact_flag_is_one_at_zero_penetration() {
        let cfg = ControllerConfig::default();
        let law = AdaptiveLaw::new(&cfg, 0.5e-3);
        let q = [2.0, -1.7];
        let xr = msr_shared::kinematics::tip_position(q, cfg.l1, cfg.l2);
        // xm equal to the computed xr1 bit for bit: δ = 0 exactly, Λ = 1 (6).
        let it = law.compute(&meas(q, [0.0; 2], xr[0], 0.0));
        assert_eq!(it.delta, 0.0);
        assert_eq!(it.lambda, 1.0);
        // Columns 1, 4, 7 and 10 are proportional to Λδ, hence zero.
        for c in [0, 3, 6, 9] {
            assert_eq!((it.yr[0][c], it.yr[1][c]), (0.0, 0.0), "column {}", c + 1);
        }
        // One ulp further out of contact: Λ = 0.
        let it = law.compute(&meas(q, [0.0; 2], xr[0] + xr[0].abs() * f64::EPSILON, 0.0));
        assert!(it.delta < 0.0);
        assert_eq!(it.lambda, 0.0);
    }

    /// With frozen, exact estimates the regressor reproduces the model:
    /// Yr θr = M(ẍrd + αėr) + C(ẋrd + αer) + [KIΛδ, 0] with ẍm from (R13).
    #[test]
    fn regressor_times_true_theta_matches_model() {
        let cfg = ControllerConfig::default();
        let mut law = AdaptiveLaw::new(&cfg, 0.5e-3);
        law.set_state(0.02, 0.004, THETA_R_TRUE);
        let m = contact_meas();
        let it = law.compute(&m);
        let (ki, ks, mass) = (3.0e5, 1500.0, 2.0);
        let xm_dd = (ki * it.lambda * it.delta - ks * it.yd) / mass;
        let xrd1_dd = it.a0 + it.b * xm_dd;
        let acc = [xrd1_dd + cfg.gains.alpha[0] * it.er_dot[0], it.a_ref0[1]];
        let masses = [5.0, 18.0, 4.0];
        let mut want = [ki * it.lambda * it.delta, 0.0];
        for k in 0..3 {
            for r in 0..2 {
                want[r] += masses[k]
                    * (it.mbar[k][r][0] * acc[0]
                        + it.mbar[k][r][1] * acc[1]
                        + it.cbar[k][r][0] * it.v_ref[0]
                        + it.cbar[k][r][1] * it.v_ref[1]);
            }
        }
        for r in 0..2 {
            let got: f64 = (0..10).map(|i| it.yr[r][i] * THETA_R_TRUE[i]).sum();
            assert!(
                (got - want[r]).abs() <= 1e-9 * want[r].abs().max(1.0),
                "row {r}: {got} vs {want:?}"
            );
        }
        let _ = THETA_DK_TRUE;
    }

    /// ẋrd1 (37) and ẍrd1 = a0 + b ẍm (38) against finite differences of (22) along an
    /// exact trajectory of (xm, ef, θ̂dk), inside the projection's upper layer.
    #[test]
    fn xrd1_derivatives_match_finite_differences() {
        let cfg = ControllerConfig::default();
        let law0 = AdaptiveLaw::new(&cfg, 0.5e-3);
        let q = [2.2, -1.7];
        // State (xm, ẋm, ef, θ̂dk) and a constant ẍm.
        let (xm0, v0, ef0, th0, acc) = (0.2200, 0.03, 0.01, 0.0495, 0.7);
        let eval = |s: [f64; 4]| {
            let mut l = law0.clone();
            l.set_state(s[2], s[3], THETA_R_TRUE);
            l.compute(&meas(q, [0.0; 2], s[0], s[1]))
        };
        // d/dt of the state: (ẋm, ẍm, ėf, P).
        let deriv = |s: [f64; 4]| {
            let it = eval(s);
            [s[1], acc, it.ef_d, it.p]
        };
        let rk4 = |s: [f64; 4], h: f64| {
            let add = |a: [f64; 4], b: [f64; 4], k: f64| {
                [
                    a[0] + k * b[0],
                    a[1] + k * b[1],
                    a[2] + k * b[2],
                    a[3] + k * b[3],
                ]
            };
            let k1 = deriv(s);
            let k2 = deriv(add(s, k1, h / 2.0));
            let k3 = deriv(add(s, k2, h / 2.0));
            let k4 = deriv(add(s, k3, h));
            let mut o = s;
            for i in 0..4 {
                o[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            o
        };
        let s0 = [xm0, v0, ef0, th0];
        // The FD error is truncation-dominated and falls as h² (checked from 1e-3 down to
        // 1e-6); at h = 1e-6 it is ~3e-9 on ẋrd1 and ~5e-7 on ẍrd1.
        let h = 1e-6;
        let (sp, sm) = (rk4(s0, h), rk4(s0, -h));
        let (ip, i0, im) = (eval(sp), eval(s0), eval(sm));
        assert!(
            i0.p_theta != 0.0 && i0.p_mu < 1.0,
            "must be inside the layer"
        );
        let d1 = (ip.xrd1 - im.xrd1) / (2.0 * h);
        let d2 = (ip.xrd1 - 2.0 * i0.xrd1 + im.xrd1) / (h * h);
        assert!(
            (d1 - i0.xrd1_d).abs() <= 1e-6 * i0.xrd1_d.abs().max(1e-3),
            "xrd1_d {} vs fd {d1}",
            i0.xrd1_d
        );
        let want2 = i0.a0 + i0.b * acc;
        assert!(
            (d2 - want2).abs() <= 1e-5 * want2.abs().max(1e-2),
            "xrd1_dd {want2} vs fd {d2}"
        );
        // The derivative of ẋrd1 itself is a better conditioned check of a0 + b ẍm.
        let dd = (ip.xrd1_d - im.xrd1_d) / (2.0 * h);
        assert!(
            (dd - want2).abs() <= 1e-6 * want2.abs().max(1e-2),
            "xrd1_dd {want2} vs fd of xrd1_d {dd}"
        );
    }

    #[test]
    fn frozen_adaptation_keeps_estimates_and_drops_rate_terms() {
        let cfg = ControllerConfig {
            adapt: false,
            ..ControllerConfig::default()
        };
        let mut law = AdaptiveLaw::new(&cfg, 0.5e-3);
        let m = contact_meas();
        let it = law.step(&m);
        assert_eq!((it.mu, it.p), (0.0, 0.0));
        assert_eq!(law.theta_r(), cfg.theta_r0);
        assert_eq!(law.theta_dk(), cfg.theta_dk0);
        assert_eq!(law.ef(), cfg.ef0 + 0.5e-3 * it.ef_d);
        law.reset();
        assert_eq!(law.ef(), cfg.ef0);
    }
}
