//! The target's square root against `libm::sqrtf` (correctly rounded; `sqrtss` on x86-64): the
//! same bits over [1, 4) exhaustively, on a sweep of every exponent and on the special values;
//! the clamped root; and the squares' verdicts on a root against a bound.

use eigenorbit_firmware::sqrt::{
    inv_sqrt, root_above, root_below, sqrt, sqrt_clamped, sqrt_newton,
};

mod common;
use common::Rng;

fn same(x: f32) {
    let (got, want) = (sqrt_newton(x), libm::sqrtf(x));
    assert!(
        got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
        "sqrt({x:e} = {:#010x}): {got:e} ({:#010x}), libm {want:e} ({:#010x})",
        x.to_bits(),
        got.to_bits(),
        want.to_bits()
    );
}

#[test]
fn newton_root_is_correctly_rounded_on_two_whole_binades() {
    // [1, 4): every significand with an even and with an odd exponent; the method's steps
    // are exact scalings of these by powers of 4 on every other pair of binades.
    for bits in 1.0f32.to_bits()..4.0f32.to_bits() {
        same(f32::from_bits(bits));
    }
}

#[test]
fn newton_root_is_correctly_rounded_on_every_exponent() {
    // Every 997th bit pattern of the positive numbers (all exponents, subnormals and the
    // ends included), and random ones.
    let mut bits = 0u32;
    while bits < 0x7f80_0000 {
        same(f32::from_bits(bits));
        bits += 997;
    }
    let mut rng = Rng(13);
    for _ in 0..200_000 {
        same(f32::from_bits(
            (rng.range(0.0, f64::from(0x7f80_0000u32)) as u32) & 0x7fff_ffff,
        ));
    }
    for x in [
        f32::MIN_POSITIVE,
        f32::MIN_POSITIVE.next_down(),
        f32::MAX,
        f32::EPSILON,
        1.0,
        4.0f32.next_down(),
        0.25,
        2.0,
        f32::from_bits(1),
    ] {
        same(x);
    }
}

#[test]
fn special_values_are_libms() {
    assert_eq!(sqrt_newton(0.0).to_bits(), 0.0f32.to_bits());
    assert_eq!(sqrt_newton(-0.0).to_bits(), (-0.0f32).to_bits());
    assert_eq!(sqrt_newton(f32::INFINITY), f32::INFINITY);
    assert!(sqrt_newton(-1.0).is_nan());
    assert!(sqrt_newton(-f32::INFINITY).is_nan());
    assert!(sqrt_newton(f32::NAN).is_nan());
    assert!(sqrt_newton(-f32::MIN_POSITIVE).is_nan());
    // The dispatching root is the same function of x on every target.
    for x in [0.0, 1e-40, 0.5, 2.0, 3.0e38, f32::INFINITY] {
        assert_eq!(sqrt(x).to_bits(), libm::sqrtf(x).to_bits());
    }
}

#[test]
fn clamped_root_is_the_root_of_the_positive_part() {
    for x in [4.0f32, 1e-30, 2.5e38, 1e-40] {
        assert_eq!(sqrt_clamped(x).to_bits(), libm::sqrtf(x).to_bits());
    }
    for x in [0.0f32, -0.0, -1e-30, -4.0, f32::NAN, -f32::INFINITY] {
        assert_eq!(sqrt_clamped(x).to_bits(), 0.0f32.to_bits(), "{x}");
    }
    assert_eq!(sqrt_clamped(f32::INFINITY), f32::INFINITY);
}

#[test]
fn squares_decide_only_where_the_root_agrees() {
    let mut rng = Rng(5);
    let (mut below, mut above) = (0, 0);
    for _ in 0..400_000 {
        let b = (10f64.powf(rng.range(-19.5, 19.5))) as f32;
        // Around b² within ±1e-5 relative, and far from it.
        let n2 = if rng.range(0.0, 1.0) < 0.5 {
            (f64::from(b) * f64::from(b) * (1.0 + rng.range(-1e-5, 1e-5))) as f32
        } else {
            (f64::from(b) * f64::from(b) * 10f64.powf(rng.range(-3.0, 3.0))) as f32
        };
        let root = libm::sqrtf(n2);
        if root_below(n2, b) {
            below += 1;
            assert!(root < b, "√{n2:e} = {root:e} not below {b:e}");
        }
        if root_above(n2, b) {
            above += 1;
            assert!(root > b, "√{n2:e} = {root:e} not above {b:e}");
        }
    }
    assert!(
        below > 100_000 && above > 100_000,
        "decided {below} below, {above} above"
    );
    // The squares one ulp around the bound's: none decides; the root does.
    for b in [2.0f32, 3.0, 0.3, 9.3, 1.0e-19, 1.0e19] {
        let b2 = b * b;
        for n2 in [b2.next_down(), b2, b2.next_up()] {
            assert!(
                !root_below(n2, b) && !root_above(n2, b),
                "{n2:e} against {b:e}"
            );
        }
    }
    // Far away, both ways; and what never decides: no usable bound, NaN.
    assert!(root_below(0.0, 1.0) && root_below(3.9, 2.0) && root_below(-1.0, 1.0));
    assert!(root_above(4.1, 2.0) && root_above(f32::INFINITY, 1.0));
    assert!(root_below(f32::MAX, f32::MAX));
    for (n2, b) in [
        (1.0, 0.0),
        (1.0, -1.0),
        (0.0, -1.0),
        (1.0, 1e-20),
        (1e-45, 1e-25),
        (f32::NAN, 1.0),
        (1.0, f32::NAN),
        (f32::INFINITY, f32::MAX),
    ] {
        assert!(!root_below(n2, b), "below: {n2:e} against {b:e}");
        assert!(!root_above(n2, b), "above: {n2:e} against {b:e}");
    }
}

#[test]
fn inverse_root_is_within_its_stated_error_on_every_exponent() {
    // Every 61st bit pattern of the positive normal numbers, against the f64 value.
    let mut worst = 0.0f64;
    for b in (0x0080_0000u32..0x7f80_0000).step_by(61) {
        let x = f32::from_bits(b);
        let want = 1.0 / f64::from(x).sqrt();
        let err = (f64::from(inv_sqrt(x)) / want - 1.0).abs();
        worst = worst.max(err);
    }
    assert!(worst <= 5e-6, "worst relative error {worst:e}");
    // The stated bound, not a loose one: a third step would take it to rounding (≈ 1e-7).
    assert!(worst > 1e-6, "{worst:e}");
    for x in [
        0.0f32,
        -0.0,
        -1.0,
        1e-40,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
    ] {
        assert_eq!(inv_sqrt(x), 0.0, "{x}");
    }
}
