//! Task-space robot quantities of docs/model.md §1.2, §1.3 and §1.6 per mass basis: the
//! kinematics, J⁻¹, J̇, and M̄ᵢ = J⁻ᵀAᵢJ⁻¹, C̄ᵢ = J⁻ᵀ(Cᵢ − AᵢJ⁻¹J̇)J⁻¹ for i ∈ {1, s, 2}.
//!
//! Everything is fixed-size `[[f64; 2]; 2]` arithmetic (row-major), no allocation.

use msr_shared::kinematics::{jacobian, tip_position};

/// A row-major 2×2 matrix.
pub type Mat2 = [[f64; 2]; 2];

/// `a · b`.
#[inline]
pub fn mul(a: &Mat2, b: &Mat2) -> Mat2 {
    [
        [
            a[0][0] * b[0][0] + a[0][1] * b[1][0],
            a[0][0] * b[0][1] + a[0][1] * b[1][1],
        ],
        [
            a[1][0] * b[0][0] + a[1][1] * b[1][0],
            a[1][0] * b[0][1] + a[1][1] * b[1][1],
        ],
    ]
}

/// `a · v`.
#[inline]
pub fn mul_vec(a: &Mat2, v: [f64; 2]) -> [f64; 2] {
    [
        a[0][0] * v[0] + a[0][1] * v[1],
        a[1][0] * v[0] + a[1][1] * v[1],
    ]
}

/// `aᵀ · v`.
#[inline]
pub fn mul_tr_vec(a: &Mat2, v: [f64; 2]) -> [f64; 2] {
    [
        a[0][0] * v[0] + a[1][0] * v[1],
        a[0][1] * v[0] + a[1][1] * v[1],
    ]
}

/// `aᵀ`.
#[inline]
pub fn transpose(a: &Mat2) -> Mat2 {
    [[a[0][0], a[1][0]], [a[0][1], a[1][1]]]
}

/// `a − b`.
#[inline]
pub fn sub(a: &Mat2, b: &Mat2) -> Mat2 {
    [
        [a[0][0] - b[0][0], a[0][1] - b[0][1]],
        [a[1][0] - b[1][0], a[1][1] - b[1][1]],
    ]
}

/// `a⁻¹` by the adjugate. A singular matrix gives non-finite entries (no panic); the
/// measurement path keeps the arm away from the elbow singularity.
#[inline]
pub fn inverse(a: &Mat2) -> Mat2 {
    let inv_det = 1.0 / (a[0][0] * a[1][1] - a[0][1] * a[1][0]);
    [
        [a[1][1] * inv_det, -a[0][1] * inv_det],
        [-a[1][0] * inv_det, a[0][0] * inv_det],
    ]
}

/// J̇(q, q̇) of (R2), row-major.
#[inline]
pub fn jacobian_dot(q: [f64; 2], qdot: [f64; 2], l1: f64, l2: f64) -> Mat2 {
    let (s1, c1) = q[0].sin_cos();
    let (s12, c12) = (q[0] + q[1]).sin_cos();
    let w12 = qdot[0] + qdot[1];
    [
        [-l1 * c1 * qdot[0] - l2 * c12 * w12, -l2 * c12 * w12],
        [-l1 * s1 * qdot[0] - l2 * s12 * w12, -l2 * s12 * w12],
    ]
}

/// The joint-space inertia bases A1, As, A2(q) of (R3), in the order (1, s, 2), so that
/// M(q) = m1 A1 + ms As + m2 A2.
#[inline]
pub fn inertia_bases(q2: f64, l1: f64, l2: f64) -> [Mat2; 3] {
    let c2 = q2.cos();
    let a2_11 = l1 * l1 + l2 * l2 / 3.0 + l1 * l2 * c2;
    let a2_12 = l2 * l2 / 3.0 + 0.5 * l1 * l2 * c2;
    let a2_22 = l2 * l2 / 3.0;
    [
        [[l1 * l1 / 3.0, 0.0], [0.0, 0.0]],
        [[l1 * l1, 0.0], [0.0, 0.0]],
        [[a2_11, a2_12], [a2_12, a2_22]],
    ]
}

/// The joint-space Coriolis basis C2(q, q̇) of (R4) (C1 = Cs = 0), so that C = m2 C2.
#[inline]
pub fn coriolis_basis(q2: f64, qdot: [f64; 2], l1: f64, l2: f64) -> Mat2 {
    let h = 0.5 * l1 * l2 * q2.sin();
    [[-h * qdot[1], -h * (qdot[0] + qdot[1])], [h * qdot[0], 0.0]]
}

/// The task-space quantities of one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TaskSpace {
    /// Tip position xr(q) (R1).
    pub xr: [f64; 2],
    /// Tip velocity ẋr = J q̇.
    pub xrdot: [f64; 2],
    /// Jacobian J(q).
    pub j: Mat2,
    /// M̄ᵢ = J⁻ᵀAᵢJ⁻¹, order (1, s, 2) (R5).
    pub mbar: [Mat2; 3],
    /// C̄ᵢ = J⁻ᵀ(Cᵢ − AᵢJ⁻¹J̇)J⁻¹, order (1, s, 2) (R6).
    pub cbar: [Mat2; 3],
}

impl TaskSpace {
    /// Evaluates every task-space quantity at (q, q̇) for link lengths l1, l2.
    #[inline]
    pub fn new(q: [f64; 2], qdot: [f64; 2], l1: f64, l2: f64) -> Self {
        let xr = tip_position(q, l1, l2);
        let j = jacobian(q, l1, l2);
        let xrdot = mul_vec(&j, qdot);
        let ji = inverse(&j);
        let jit = transpose(&ji);
        let jdot = jacobian_dot(q, qdot, l1, l2);
        let ji_jdot = mul(&ji, &jdot);
        let a = inertia_bases(q[1], l1, l2);
        let c2 = coriolis_basis(q[1], qdot, l1, l2);
        let zero = [[0.0; 2]; 2];
        let c_joint = [zero, zero, c2];
        let mut mbar = [zero; 3];
        let mut cbar = [zero; 3];
        for i in 0..3 {
            mbar[i] = mul(&mul(&jit, &a[i]), &ji);
            let inner = sub(&c_joint[i], &mul(&a[i], &ji_jdot));
            cbar[i] = mul(&mul(&jit, &inner), &ji);
        }
        Self {
            xr,
            xrdot,
            j,
            mbar,
            cbar,
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index-based math reads like the equations
mod tests {
    use super::*;

    const L: f64 = 0.35;
    const MASSES: [f64; 3] = [5.0, 18.0, 4.0];

    fn total(parts: &[Mat2; 3]) -> Mat2 {
        let mut m = [[0.0; 2]; 2];
        for (k, p) in parts.iter().enumerate() {
            for r in 0..2 {
                for c in 0..2 {
                    m[r][c] += MASSES[k] * p[r][c];
                }
            }
        }
        m
    }

    #[test]
    fn inverse_is_inverse() {
        let a = [[0.3, -1.2], [0.7, 0.25]];
        let p = mul(&a, &inverse(&a));
        for r in 0..2 {
            for c in 0..2 {
                let want = if r == c { 1.0 } else { 0.0 };
                assert!((p[r][c] - want).abs() < 1e-14);
            }
        }
    }

    #[test]
    fn jacobian_dot_matches_finite_difference() {
        let (q, qd) = ([2.2, -1.7], [0.8, -1.3]);
        let h = 1e-6;
        let jp = jacobian([q[0] + h * qd[0], q[1] + h * qd[1]], L, L);
        let jm = jacobian([q[0] - h * qd[0], q[1] - h * qd[1]], L, L);
        let jd = jacobian_dot(q, qd, L, L);
        for r in 0..2 {
            for c in 0..2 {
                let fd = (jp[r][c] - jm[r][c]) / (2.0 * h);
                assert!((fd - jd[r][c]).abs() < 1e-8, "{r}{c}: {fd} vs {}", jd[r][c]);
            }
        }
    }

    /// Property 2 per basis: d/dt M̄ᵢ − 2C̄ᵢ is skew-symmetric along a trajectory, and
    /// hence also for the total.
    #[test]
    fn mbar_dot_minus_two_cbar_is_skew_per_basis() {
        let (q, qd) = ([2.1, -1.8], [0.9, -1.4]);
        let h = 1e-6;
        let at = |t: f64| TaskSpace::new([q[0] + t * qd[0], q[1] + t * qd[1]], qd, L, L);
        let (p, m, c) = (at(h), at(-h), at(0.0));
        let mut parts = [[[0.0; 2]; 2]; 3];
        for i in 0..3 {
            for r in 0..2 {
                for k in 0..2 {
                    let md = (p.mbar[i][r][k] - m.mbar[i][r][k]) / (2.0 * h);
                    parts[i][r][k] = md - 2.0 * c.cbar[i][r][k];
                }
            }
            let n = parts[i];
            assert!(
                n[0][0].abs() < 1e-6 && n[1][1].abs() < 1e-6,
                "basis {i}: {n:?}"
            );
            assert!((n[0][1] + n[1][0]).abs() < 1e-6, "basis {i}: {n:?}");
        }
        let n = total(&parts);
        assert!(n[0][0].abs() < 1e-5 && (n[0][1] + n[1][0]).abs() < 1e-5);
    }

    /// The task-space dynamics reproduce the joint-space ones:
    /// Mx ẍr + Cx ẋr = J⁻ᵀ(M q̈ + C q̇) for ẍr = J q̈ + J̇ q̇.
    #[test]
    fn task_space_form_matches_joint_space() {
        let (q, qd, qdd) = ([2.3, -1.65], [0.4, -0.9], [3.0, -2.0]);
        let ts = TaskSpace::new(q, qd, L, L);
        let a = inertia_bases(q[1], L, L);
        let mq = total(&a);
        let c2 = coriolis_basis(q[1], qd, L, L);
        let cq = c2.map(|row| row.map(|x| MASSES[2] * x));
        let tau_like = {
            let a = mul_vec(&mq, qdd);
            let b = mul_vec(&cq, qd);
            [a[0] + b[0], a[1] + b[1]]
        };
        let want = mul_tr_vec(&inverse(&ts.j), tau_like);
        let jd = jacobian_dot(q, qd, L, L);
        let xrdd = {
            let a = mul_vec(&ts.j, qdd);
            let b = mul_vec(&jd, qd);
            [a[0] + b[0], a[1] + b[1]]
        };
        let mx = total(&ts.mbar);
        let cx = total(&ts.cbar);
        let got = {
            let a = mul_vec(&mx, xrdd);
            let b = mul_vec(&cx, ts.xrdot);
            [a[0] + b[0], a[1] + b[1]]
        };
        for r in 0..2 {
            assert!((got[r] - want[r]).abs() < 1e-10 * want[r].abs().max(1.0));
        }
    }
}
