//! The f32 sine/cosine kernel against f64 references: the accuracy its module doc states, NaN
//! and the fallback beyond the kernel's range, and the dispatch (f32 → kernel, f64 untouched).

use eigenorbit_firmware::trig::{KERNEL_MAX, sin_cos, sin_cos_f32};

/// Units in the last place of `reference` (as f32) between `got` and the f64 `reference`.
fn ulps(got: f32, reference: f64) -> f64 {
    let r = reference as f32;
    let ulp = (f32::from_bits(r.abs().to_bits() + 1) - r.abs()) as f64;
    (got as f64 - reference).abs() / ulp
}

/// Max absolute error and max ulp error (where |result| ≥ 2⁻⁴) over `n` points of [lo, hi].
fn sweep(lo: f32, hi: f32, n: usize) -> (f64, f64) {
    let (mut abs, mut ulp) = (0.0f64, 0.0f64);
    for i in 0..=n {
        let x = lo + (hi - lo) * (i as f32 / n as f32);
        let (s, c) = sin_cos_f32(x);
        let (rs, rc) = (x as f64).sin_cos();
        abs = abs.max((s as f64 - rs).abs()).max((c as f64 - rc).abs());
        if rs.abs() >= 0.0625 {
            ulp = ulp.max(ulps(s, rs));
        }
        if rc.abs() >= 0.0625 {
            ulp = ulp.max(ulps(c, rc));
        }
    }
    (abs, ulp)
}

#[test]
fn kernel_is_within_its_stated_accuracy_on_one_turn() {
    let (abs, ulp) = sweep(-std::f32::consts::PI, std::f32::consts::PI, 200_000);
    println!("[-pi, pi]: max abs error {abs:.3e}, max {ulp:.2} ulp");
    assert!(abs <= 1e-7, "abs error {abs:e}");
    assert!(ulp <= 1.5, "{ulp} ulp");
}

#[test]
fn kernel_is_within_its_stated_accuracy_on_multi_turn_angles() {
    let (abs, ulp) = sweep(-KERNEL_MAX, KERNEL_MAX, 400_000);
    println!("[-8192, 8192]: max abs error {abs:.3e}, max {ulp:.2} ulp");
    assert!(abs <= 1e-7, "abs error {abs:e}");
    assert!(ulp <= 1.5, "{ulp} ulp");
}

#[test]
fn kernel_is_exact_at_zero_and_odd_even_in_sign() {
    assert_eq!(sin_cos_f32(0.0), (0.0, 1.0));
    for &x in &[0.3f32, 1.0, 2.5, 100.25, 4000.0] {
        let (s, c) = sin_cos_f32(x);
        let (sn, cn) = sin_cos_f32(-x);
        assert_eq!(sn, -s);
        assert_eq!(cn, c);
    }
}

#[test]
fn nan_and_out_of_range_inputs_fall_back_correctly() {
    let (s, c) = sin_cos_f32(f32::NAN);
    assert!(s.is_nan() && c.is_nan());
    let (s, c) = sin_cos_f32(f32::INFINITY);
    assert!(s.is_nan() && c.is_nan());
    let x = 3.0e5f32;
    let (s, c) = sin_cos_f32(x);
    assert_eq!((s, c), (libm::sinf(x), libm::cosf(x)));
}

#[test]
fn dispatch_takes_the_kernel_for_f32_and_leaves_f64_bit_identical() {
    for i in 0..1000 {
        let x = -20.0 + 0.04 * i as f64;
        let (s, c) = sin_cos(x);
        // What the generic model called before: the scalar's own (simba) sin_cos.
        let (rs, rc) = nalgebra::ComplexField::sin_cos(x);
        assert_eq!((s.to_bits(), c.to_bits()), (rs.to_bits(), rc.to_bits()));
        let xf = x as f32;
        assert_eq!(sin_cos(xf), sin_cos_f32(xf));
    }
}
