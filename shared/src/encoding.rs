//! Sensor encodings of the emulated I/O board (docs/model.md §3), used by both sides.
//!
//! Resolvers are single-turn absolute: a count in `0..614_400` with zero at q = 0 and
//! wrap-around at one revolution. The LVDT is a signed 16-bit ADC over ±50.8 mm around
//! `x_c = 0.227 m`.

use crate::constants::*;
use core::f64::consts::{PI, TAU};

/// One resolver count in radians, Δq = 2π/614 400.
pub const RESOLVER_RAD_PER_COUNT: f64 = TAU / RESOLVER_COUNTS_PER_REV as f64;
/// One LVDT LSB in metres, 0.1016/65 536.
pub const LVDT_M_PER_LSB: f64 = LVDT_SPAN_M / 65_536.0;

/// Encodes a joint angle as the resolver's raw count: `round(q/Δq)` wrapped into
/// `0..614_400`. Non-finite angles give count 0 (a real resolver always reads something).
#[inline]
pub fn angle_to_counts(q: f64) -> u32 {
    if !q.is_finite() {
        return 0;
    }
    let x = q / RESOLVER_RAD_PER_COUNT + 0.5;
    if x.abs() < EXACT {
        return floor_exact(x).rem_euclid(i64::from(RESOLVER_COUNTS_PER_REV)) as u32;
    }
    let r = x.floor().rem_euclid(RESOLVER_COUNTS_PER_REV as f64);
    (r as u32) % RESOLVER_COUNTS_PER_REV
}

/// Below this magnitude every `f64` integer is exact and [`floor_exact`] is `floor`.
const EXACT: f64 = (1u64 << 52) as f64;

/// `x.floor()` as an integer, for `|x| <` [`EXACT`]: the conversion truncates toward zero,
/// and a negative non-integer steps down one. The same value as `x.floor()` (the register
/// encodings are hot: a board latches them for every read instant), without the libm
/// calls `floor` and `rem_euclid` make on a baseline x86-64 target.
#[inline]
fn floor_exact(x: f64) -> i64 {
    let t = x as i64;
    if (t as f64) > x { t - 1 } else { t }
}

/// Decodes a raw resolver count to an angle in `(-π, π]`. Counts outside the resolver's
/// range are reduced modulo one revolution.
pub fn counts_to_angle(counts: u32) -> f64 {
    let c = counts % RESOLVER_COUNTS_PER_REV;
    let a = c as f64 * RESOLVER_RAD_PER_COUNT;
    if a > PI { a - TAU } else { a }
}

/// Unwraps a decoded angle so it lies within ±π of `reference` (the previous sample), so
/// that a joint crossing ±π does not look like a jump of one revolution.
pub fn unwrap_near(angle: f64, reference: f64) -> f64 {
    let d = (angle - reference + PI).rem_euclid(TAU) - PI;
    reference + d
}

/// The signed step `a − b` between two resolver register values, counts, the short way
/// round one revolution: in [−n/2, n/2) for n = [`RESOLVER_COUNTS_PER_REV`].
pub fn counts_step(a: i64, b: i64) -> i64 {
    let n = i64::from(RESOLVER_COUNTS_PER_REV);
    (a - b + n / 2).rem_euclid(n) - n / 2
}

/// A count taken modulo one revolution, as a resolver register holds it.
pub fn wrap_counts(c: i64) -> u32 {
    c.rem_euclid(i64::from(RESOLVER_COUNTS_PER_REV)) as u32
}

/// The quantised angle a resolver reports for true angle `q`: `Δq·floor(q/Δq + 0.5)`.
pub fn quantize_angle(q: f64) -> f64 {
    RESOLVER_RAD_PER_COUNT * (q / RESOLVER_RAD_PER_COUNT + 0.5).floor()
}

/// Encodes a mass position (plus optional noise already added) as the LVDT ADC code,
/// clipped at the rails. Non-finite input reads as the upper rail.
#[inline]
pub fn position_to_lvdt(xm: f64) -> i16 {
    if !xm.is_finite() {
        return LVDT_CODE_MAX as i16;
    }
    let x = (xm - LVDT_CENTRE_M) / LVDT_M_PER_LSB + 0.5;
    if x.abs() < EXACT {
        return floor_exact(x).clamp(i64::from(LVDT_CODE_MIN), i64::from(LVDT_CODE_MAX)) as i16;
    }
    x.floor().clamp(LVDT_CODE_MIN as f64, LVDT_CODE_MAX as f64) as i16
}

/// Decodes an LVDT ADC code to metres: `x_c + code·LSB`.
pub fn lvdt_to_position(code: i16) -> f64 {
    LVDT_CENTRE_M + code as f64 * LVDT_M_PER_LSB
}

/// True when the code sits on either rail (open circuit or out of range).
pub fn lvdt_at_rail(code: i16) -> bool {
    code as i32 == LVDT_CODE_MIN || code as i32 == LVDT_CODE_MAX
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolver_round_trip_within_half_count() {
        for &q in &[
            0.0,
            0.1,
            -0.1,
            2.367282823716339,
            -1.626232880406169,
            3.1,
            -3.1,
        ] {
            let back = counts_to_angle(angle_to_counts(q));
            assert!(
                (back - q).abs() <= 0.5 * RESOLVER_RAD_PER_COUNT + 1e-15,
                "{q} -> {back}"
            );
            assert!((back - quantize_angle(q)).abs() < 1e-12);
        }
    }

    #[test]
    fn counts_step_goes_the_short_way_round() {
        let n = i64::from(RESOLVER_COUNTS_PER_REV);
        assert_eq!(counts_step(10, 3), 7);
        assert_eq!(counts_step(3, 10), -7);
        // Across the wrap, both ways.
        assert_eq!(counts_step(2, n - 3), 5);
        assert_eq!(counts_step(n - 3, 2), -5);
        // Half a revolution is the boundary: [-n/2, n/2).
        assert_eq!(counts_step(n / 2, 0), -n / 2);
        assert_eq!(counts_step(n / 2 - 1, 0), n / 2 - 1);
        assert_eq!(wrap_counts(-1), RESOLVER_COUNTS_PER_REV - 1);
        assert_eq!(wrap_counts(n + 4), 4);
        // Stepping back by a step returns the start, whatever the wrap.
        for (a, b) in [(0, n - 1), (n - 1, 0), (12_345, 600_000), (300_000, 7)] {
            assert_eq!(wrap_counts(b + counts_step(a, b)), a as u32);
        }
    }

    #[test]
    fn resolver_wraps_at_one_revolution() {
        assert_eq!(angle_to_counts(TAU), 0);
        assert_eq!(
            angle_to_counts(-RESOLVER_RAD_PER_COUNT),
            RESOLVER_COUNTS_PER_REV - 1
        );
        let a = counts_to_angle(RESOLVER_COUNTS_PER_REV - 1);
        assert!((a + RESOLVER_RAD_PER_COUNT).abs() < 1e-12);
        // Unwrapping across ±π keeps continuity.
        let prev = PI - 1e-3;
        let next = counts_to_angle(angle_to_counts(PI + 1e-3));
        assert!((unwrap_near(next, prev) - (PI + 1e-3)).abs() < 1e-5);
    }

    /// The encodings as first written (`floor`, then `rem_euclid` or `clamp`, in `f64`):
    /// the integer paths must give the same code for every input.
    fn angle_to_counts_f64(q: f64) -> u32 {
        if !q.is_finite() {
            return 0;
        }
        let n = (q / RESOLVER_RAD_PER_COUNT + 0.5).floor();
        let r = n.rem_euclid(RESOLVER_COUNTS_PER_REV as f64);
        (r as u32) % RESOLVER_COUNTS_PER_REV
    }

    fn position_to_lvdt_f64(xm: f64) -> i16 {
        if !xm.is_finite() {
            return LVDT_CODE_MAX as i16;
        }
        let code = ((xm - LVDT_CENTRE_M) / LVDT_M_PER_LSB + 0.5).floor();
        code.clamp(LVDT_CODE_MIN as f64, LVDT_CODE_MAX as f64) as i16
    }

    #[test]
    fn the_integer_encodings_are_the_f64_ones_bit_for_bit() {
        let mut rng = crate::rng::Rng::new(11);
        let check = |q: f64, x: f64| {
            assert_eq!(angle_to_counts(q), angle_to_counts_f64(q), "q = {q:e}");
            assert_eq!(position_to_lvdt(x), position_to_lvdt_f64(x), "xm = {x:e}");
        };
        for _ in 0..200_000 {
            let u = rng.uniform();
            // Angles over many turns both ways; positions across and beyond the rails.
            check(
                (u - 0.5) * 200.0 * TAU,
                LVDT_CENTRE_M + (rng.uniform() - 0.5) * 0.3,
            );
            // Exactly on, and one ulp either side of, a count or code boundary.
            let k = ((u - 0.5) * 4e6).round();
            let on = (k - 0.5) * RESOLVER_RAD_PER_COUNT;
            let at = LVDT_CENTRE_M + (k.rem_euclid(70_000.0) - 35_000.0 - 0.5) * LVDT_M_PER_LSB;
            for (q, x) in [
                (on, at),
                (on.next_up(), at.next_up()),
                (on.next_down(), at.next_down()),
            ] {
                check(q, x);
            }
        }
        for v in [
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            1e15,
            -1e15,
            1e30,
            -1e30,
            f64::MAX,
            f64::MIN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
        ] {
            check(v, v);
        }
    }

    #[test]
    fn lvdt_codes_and_rails() {
        assert_eq!(position_to_lvdt(LVDT_CENTRE_M), 0);
        let x = 0.232;
        assert!((lvdt_to_position(position_to_lvdt(x)) - x).abs() <= 0.5 * LVDT_M_PER_LSB + 1e-15);
        assert_eq!(position_to_lvdt(1.0), i16::MAX);
        assert_eq!(position_to_lvdt(-1.0), i16::MIN);
        assert!(lvdt_at_rail(position_to_lvdt(1.0)));
        assert!(!lvdt_at_rail(position_to_lvdt(0.202)));
    }
}
