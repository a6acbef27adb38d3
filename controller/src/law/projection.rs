//! The smooth boundary-layer projection (R7) of the θ̂dk update (24), with the partial
//! derivatives that (38)/(R10) need.

/// The smooth projection of docs/model.md (R7) on `[lo, hi]` with a boundary layer of width
/// `width` inside each bound.
///
/// With `width == 0` it degenerates to the hard (discontinuous) projection: the update is
/// stopped once the estimate sits on a bound and `μ` points outwards, and both partial
/// derivatives are taken as zero there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothProjection {
    /// Lower bound θ_lo.
    pub lo: f64,
    /// Upper bound θ_hi.
    pub hi: f64,
    /// Boundary-layer width w (≥ 0).
    pub width: f64,
}

/// The projected rate and its partial derivatives at one point.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProjectionValue {
    /// P = proj(μ, θ̂).
    pub p: f64,
    /// P_μ = ∂P/∂μ.
    pub p_mu: f64,
    /// P_θ = ∂P/∂θ̂.
    pub p_theta: f64,
}

/// `S(x) = 3x² − 2x³` on [0, 1] (0 below, 1 above) and its derivative `S′(x) = 6x(1 − x)`
/// (0 outside [0, 1]).
#[inline]
fn smoothstep(x: f64) -> (f64, f64) {
    if x <= 0.0 {
        (0.0, 0.0)
    } else if x >= 1.0 {
        (1.0, 0.0)
    } else {
        (x * x * (3.0 - 2.0 * x), 6.0 * x * (1.0 - x))
    }
}

impl SmoothProjection {
    /// Evaluates (R7): `P(μ, θ̂)`, `P_μ` and `P_θ`.
    #[inline]
    pub fn eval(&self, mu: f64, theta: f64) -> ProjectionValue {
        let w = self.width;
        if w > 0.0 {
            if theta > self.hi - w && mu > 0.0 {
                let (s, ds) = smoothstep((theta - (self.hi - w)) / w);
                return ProjectionValue {
                    p: mu * (1.0 - s),
                    p_mu: 1.0 - s,
                    p_theta: -mu * ds / w,
                };
            }
            if theta < self.lo + w && mu < 0.0 {
                let (s, ds) = smoothstep(((self.lo + w) - theta) / w);
                return ProjectionValue {
                    p: mu * (1.0 - s),
                    p_mu: 1.0 - s,
                    p_theta: mu * ds / w,
                };
            }
        } else if (theta >= self.hi && mu > 0.0) || (theta <= self.lo && mu < 0.0) {
            return ProjectionValue {
                p: 0.0,
                p_mu: 0.0,
                p_theta: 0.0,
            };
        }
        ProjectionValue {
            p: mu,
            p_mu: 1.0,
            p_theta: 0.0,
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index-based math reads like the equations
mod tests {
    use super::*;

    const PR: SmoothProjection = SmoothProjection {
        lo: 0.0,
        hi: 0.05,
        width: 0.001,
    };

    fn fd_check(mu: f64, th: f64) {
        let v = PR.eval(mu, th);
        // Central differences; step sizes well inside the layer and away from μ = 0.
        let hm = 1e-6 * mu.abs().max(1e-3);
        let ht = 1e-9;
        let dmu = (PR.eval(mu + hm, th).p - PR.eval(mu - hm, th).p) / (2.0 * hm);
        let dth = (PR.eval(mu, th + ht).p - PR.eval(mu, th - ht).p) / (2.0 * ht);
        assert!(
            (dmu - v.p_mu).abs() <= 1e-7 * v.p_mu.abs().max(1.0),
            "P_mu at mu={mu} th={th}: analytic {} vs fd {dmu}",
            v.p_mu
        );
        assert!(
            (dth - v.p_theta).abs() <= 1e-5 * v.p_theta.abs().max(1.0),
            "P_theta at mu={mu} th={th}: analytic {} vs fd {dth}",
            v.p_theta
        );
    }

    #[test]
    fn interior_is_identity() {
        for &mu in &[-3.0, -0.1, 0.0, 0.2, 5.0] {
            let v = PR.eval(mu, 0.01);
            assert_eq!(
                v,
                ProjectionValue {
                    p: mu,
                    p_mu: 1.0,
                    p_theta: 0.0
                }
            );
        }
    }

    #[test]
    fn both_signs_in_both_layers_match_finite_differences() {
        // Upper layer: μ > 0 is attenuated, μ < 0 passes unchanged.
        for &th in &[0.04905, 0.0493, 0.0495, 0.0498, 0.04995] {
            let v = PR.eval(0.7, th);
            assert!(v.p < 0.7 && v.p > 0.0 && v.p_theta < 0.0, "{v:?}");
            fd_check(0.7, th);
            fd_check(2.3, th);
            let v = PR.eval(-0.7, th);
            assert_eq!((v.p, v.p_mu, v.p_theta), (-0.7, 1.0, 0.0));
            fd_check(-0.7, th);
        }
        // Lower layer: μ < 0 is attenuated, μ > 0 passes unchanged.
        for &th in &[0.00005, 0.0002, 0.0004, 0.0007, 0.00095] {
            let v = PR.eval(-2.5, th);
            assert!(v.p > -2.5 && v.p < 0.0 && v.p_theta < 0.0, "{v:?}");
            fd_check(-2.5, th);
            fd_check(-0.01, th);
            let v = PR.eval(2.5, th);
            assert_eq!((v.p, v.p_mu, v.p_theta), (2.5, 1.0, 0.0));
            fd_check(2.5, th);
        }
    }

    #[test]
    fn layer_values_and_bounds() {
        // Middle of the upper layer: S(0.5) = 0.5, S'(0.5) = 1.5.
        let v = PR.eval(2.0, 0.0495);
        assert!((v.p_mu - 0.5).abs() < 1e-12);
        assert!((v.p - 1.0).abs() < 1e-12);
        assert!((v.p_theta - (-2.0 * 1.5 / 0.001)).abs() < 1e-6);
        // At and beyond the bound outward motion stops completely.
        for &th in &[0.05, 0.06] {
            let v = PR.eval(2.0, th);
            assert_eq!((v.p, v.p_mu, v.p_theta), (0.0, 0.0, 0.0));
        }
        for &th in &[0.0, -0.01] {
            let v = PR.eval(-2.0, th);
            assert_eq!((v.p, v.p_mu, v.p_theta), (0.0, 0.0, 0.0));
        }
        // μ = 0 inside a layer: P = 0, P_μ = 1, P_θ = 0 ("otherwise" branch).
        let v = PR.eval(0.0, 0.0495);
        assert_eq!((v.p, v.p_mu, v.p_theta), (0.0, 1.0, 0.0));
    }

    #[test]
    fn zero_width_is_hard_projection() {
        let hard = SmoothProjection { width: 0.0, ..PR };
        assert_eq!(hard.eval(1.0, 0.05).p, 0.0);
        assert_eq!(hard.eval(-1.0, 0.05).p, -1.0);
        assert_eq!(hard.eval(-1.0, 0.0).p, 0.0);
        assert_eq!(hard.eval(1.0, 0.0).p, 1.0);
        assert_eq!(hard.eval(1.0, 0.049).p, 1.0);
    }
}
