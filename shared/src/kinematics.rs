//! Planar two-link kinematics of docs/model.md §1.2, in plain arrays so both the plant and the
//! controller (and the bench's analysis) evaluate exactly the same expressions.

/// The sines and cosines of q1 and q1 + q2, computed once for the position and the
/// Jacobian (the plant evaluates both four times per RK4 substep).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trig {
    /// sin q1.
    pub s1: f64,
    /// cos q1.
    pub c1: f64,
    /// sin(q1 + q2).
    pub s12: f64,
    /// cos(q1 + q2).
    pub c12: f64,
}

impl Trig {
    /// The terms of `q`.
    #[inline]
    pub fn new(q: [f64; 2]) -> Self {
        let (s1, c1) = q[0].sin_cos();
        let (s12, c12) = (q[0] + q[1]).sin_cos();
        Self { s1, c1, s12, c12 }
    }

    /// Tip position (R1), as [`tip_position`].
    #[inline]
    pub fn tip_position(&self, l1: f64, l2: f64) -> [f64; 2] {
        [l1 * self.c1 + l2 * self.c12, l1 * self.s1 + l2 * self.s12]
    }

    /// Jacobian, as [`jacobian`].
    #[inline]
    pub fn jacobian(&self, l1: f64, l2: f64) -> [[f64; 2]; 2] {
        [
            [-l1 * self.s1 - l2 * self.s12, -l2 * self.s12],
            [l1 * self.c1 + l2 * self.c12, l2 * self.c12],
        ]
    }
}

/// Tip position xr(q) = [l1 c1 + l2 c12, l1 s1 + l2 s12] (R1).
#[inline]
pub fn tip_position(q: [f64; 2], l1: f64, l2: f64) -> [f64; 2] {
    Trig::new(q).tip_position(l1, l2)
}

/// Jacobian J(q), row-major, so that ẋr = J q̇ (2).
#[inline]
pub fn jacobian(q: [f64; 2], l1: f64, l2: f64) -> [[f64; 2]; 2] {
    Trig::new(q).jacobian(l1, l2)
}

/// Tip velocity ẋr = J(q) q̇.
#[inline]
pub fn tip_velocity(q: [f64; 2], qd: [f64; 2], l1: f64, l2: f64) -> [f64; 2] {
    let j = jacobian(q, l1, l2);
    [
        j[0][0] * qd[0] + j[0][1] * qd[1],
        j[1][0] * qd[0] + j[1][1] * qd[1],
    ]
}

/// Inverse kinematics with the elbow on the q2 < 0 side (docs/model.md §1.1–1.2). Returns
/// `None` when the point is out of reach.
pub fn inverse_elbow_negative(x: [f64; 2], l1: f64, l2: f64) -> Option<[f64; 2]> {
    let c2 = (x[0] * x[0] + x[1] * x[1] - l1 * l1 - l2 * l2) / (2.0 * l1 * l2);
    if !(-1.0..=1.0).contains(&c2) {
        return None;
    }
    let q2 = -c2.acos();
    let q1 = x[1].atan2(x[0]) - (l2 * q2.sin()).atan2(l1 + l2 * q2.cos());
    Some([q1, q2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn initial_pose_matches_model() {
        let q = inverse_elbow_negative([0.008, 0.481], 0.35, 0.35).unwrap();
        // docs/model.md §1.2 prints q1 = 2.367282823716339 (two digits transposed); the
        // controller vectors' initial case and this formula agree on 2.3672822837163388.
        assert!((q[0] - 2.3672822837163388).abs() < 1e-12);
        assert!((q[1] + 1.626232880406169).abs() < 1e-12);
        let x = tip_position(q, 0.35, 0.35);
        assert!((x[0] - 0.008).abs() < 1e-12 && (x[1] - 0.481).abs() < 1e-12);
    }

    #[test]
    fn jacobian_matches_finite_difference() {
        let q = [2.2, -1.7];
        let j = jacobian(q, 0.35, 0.35);
        let h = 1e-7;
        for c in 0..2 {
            let mut qp = q;
            qp[c] += h;
            let mut qm = q;
            qm[c] -= h;
            let (p, m) = (tip_position(qp, 0.35, 0.35), tip_position(qm, 0.35, 0.35));
            for r in 0..2 {
                assert!(((p[r] - m[r]) / (2.0 * h) - j[r][c]).abs() < 1e-8);
            }
        }
    }
}
