//! Joint angles compared modulo a full turn: [`wrap_angle`] maps an angle (or an angle
//! difference) to (−π, π].
//!
//! One definition for every crate: the tracker's metric (`f32`, per tick), and the host's plots
//! and metrics (`f64`). Encoders are multi-turn and toroidal orbits store unwrapped angles, so
//! two angles are the same joint position iff their difference wraps to 0.

use nalgebra::RealField;

/// Wraps an angle to (−π, π]: `π` stays `π`, `−π` becomes `π`. Inputs already inside cost
/// two compares (the tracker's hot path); others one `floor`. NaN stays NaN, ±∞ gives NaN.
#[inline]
pub fn wrap_angle<T: RealField + Copy>(d: T) -> T {
    let pi = T::pi();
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
}
