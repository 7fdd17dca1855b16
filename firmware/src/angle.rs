//! Joint angles compared modulo a full turn: [`wrap_angle`] maps an angle (or an angle
//! difference) to (−π, π].
//!
//! One definition for every crate: the tracker's metric (`f32`, per tick), and the host's plots
//! and metrics (`f64`). Encoders are multi-turn and toroidal orbits store unwrapped angles, so
//! two angles are the same joint position iff their difference wraps to 0.

use nalgebra::RealField;

/// Wraps an angle to (−π, π]: `π` stays `π`, `−π` becomes `π`. Inputs strictly inside cost
/// an absolute value and one compare (the tracker's hot path: 30 calls a tracking tick; two
/// compares cost 2 instructions more each on Thumb-2); others one `floor`. NaN stays NaN, ±∞
/// gives NaN.
#[inline]
pub fn wrap_angle<T: RealField + Copy>(d: T) -> T {
    let pi = T::pi();
    if d.abs() < pi {
        return d;
    }
    if d > pi || d <= -pi {
        let tau = T::two_pi();
        let w = d - tau * (d / tau + nalgebra::convert(0.5)).floor();
        if w <= -pi { w + tau } else { w }
    } else {
        d
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_and_f64_agree_on_the_interval_ends() {
        use core::f64::consts::PI;
        for (x, want) in [
            (PI, PI),
            (-PI, PI),
            (0.0, 0.0),
            (2.0 * PI, 0.0),
            (7.0, 7.0 - 2.0 * PI),
            (-7.0, -7.0 + 2.0 * PI),
        ] {
            let w = wrap_angle(x);
            assert!(w > -PI && w <= PI, "{x} → {w}");
            assert!((w - want).abs() < 1e-12, "f64 {x} → {w}, want {want}");
            let w32 = wrap_angle(x as f32);
            assert!(
                w32 > -core::f32::consts::PI && w32 <= core::f32::consts::PI,
                "{x} → {w32}"
            );
            assert!((f64::from(w32) - want).abs() < 1e-5, "f32 {x} → {w32}");
        }
        assert!(wrap_angle(f64::NAN).is_nan());
    }

    /// The wrap as written before its fast path (two compares for inputs inside).
    fn reference(d: f32) -> f32 {
        let pi = core::f32::consts::PI;
        if d > pi || d <= -pi {
            let tau = core::f32::consts::TAU;
            let w = d - tau * libm::floorf(d / tau + 0.5);
            if w <= -pi { w + tau } else { w }
        } else {
            d
        }
    }

    #[test]
    fn fast_path_changes_no_bit() {
        let pi = core::f32::consts::PI;
        let special = [
            pi,
            -pi,
            pi.next_up(),
            pi.next_down(),
            (-pi).next_up(),
            (-pi).next_down(),
            0.0,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            f32::MIN_POSITIVE,
        ];
        let grid = (-40_000..=40_000).map(|k| k as f32 * 2.5e-4);
        let wide = (-2000..=2000).map(|k| k as f32 * 0.0137);
        for x in special.into_iter().chain(grid).chain(wide) {
            let (w, r) = (wrap_angle(x), reference(x));
            assert!(
                w.to_bits() == r.to_bits() || (w.is_nan() && r.is_nan()),
                "{x}: {w} vs {r}"
            );
        }
    }
}
