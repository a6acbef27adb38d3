//! Torque saturation, docs/model.md §3 step 6: `τ_app = clip(τ, ±limit)` per joint.

/// Clips each joint torque to `±limit[i]` and reports whether any joint was limited.
///
/// A NaN torque passes through unchanged (and does not count as limited), so the
/// caller's finiteness check still sees it; check finiteness before sending. Limits are
/// expected to be positive (the configuration validates them).
#[inline]
pub fn saturate(tau: [f64; 2], limit: [f64; 2]) -> ([f64; 2], bool) {
    let mut out = tau;
    let mut limited = false;
    for i in 0..2 {
        if tau[i] > limit[i] {
            out[i] = limit[i];
            limited = true;
        } else if tau[i] < -limit[i] {
            out[i] = -limit[i];
            limited = true;
        }
    }
    (out, limited)
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIM: [f64; 2] = [60.0, 15.0];

    #[test]
    fn inside_the_limits_is_unchanged() {
        assert_eq!(saturate([59.9, -14.9], LIM), ([59.9, -14.9], false));
        assert_eq!(saturate([60.0, -15.0], LIM), ([60.0, -15.0], false));
        assert_eq!(saturate([0.0, -0.0], LIM), ([0.0, -0.0], false));
    }

    #[test]
    fn each_joint_is_clipped_to_its_own_limit() {
        assert_eq!(saturate([-1193.75, -1018.2], LIM), ([-60.0, -15.0], true));
        assert_eq!(saturate([61.0, 3.0], LIM), ([60.0, 3.0], true));
        assert_eq!(saturate([-3.0, 15.5], LIM), ([-3.0, 15.0], true));
        assert_eq!(
            saturate([f64::INFINITY, f64::NEG_INFINITY], LIM),
            ([60.0, -15.0], true)
        );
    }

    #[test]
    fn nan_passes_through() {
        let (t, lim) = saturate([f64::NAN, 100.0], LIM);
        assert!(t[0].is_nan());
        assert_eq!(t[1], 15.0);
        assert!(lim);
        let (t, lim) = saturate([f64::NAN, 1.0], LIM);
        assert!(t[0].is_nan() && !lim);
    }
}
