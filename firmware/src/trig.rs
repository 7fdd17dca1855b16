//! Sine and cosine for the model's scalar: an `f32` kernel (range reduction and a minimax
//! polynomial) for the target's `f32` model, the scalar's own `sin_cos` for everything else.
//!
//! Why: `libm::sinf` computes in `f64`, which the Cortex-M4F does in software: ≈ 1,200
//! instructions per call on the emulated board (docs/architecture.md §10), and the controller's
//! tick needs N of them. The kernel here is all single-precision hard-float arithmetic.
//!
//! # The `f32` kernel
//! `x = j·π/4 + r` with `j` even (`j = 2·round(|x|·2/π)`) and `|r| ≤ π/4`, reduced in three
//! Cody–Waite parts of π/4 whose leading parts have few significant bits, so `j·part` is exact
//! for `|x| ≤` [`KERNEL_MAX`]. On `[−π/4, π/4]` Cephes' single-precision minimax polynomials:
//! sine of degree 7 (odd), cosine of degree 8 (even). The quadrant `j/2 mod 4` picks signs and
//! swaps. Measured against `f64` sine and cosine (`firmware/tests/trig.rs`, 200k points on
//! `[−π, π]`, 400k on `[−8192, 8192]`): absolute error ≤ 7.8e-8 on both, ≤ 1.47 ulp wherever
//! the result is ≥ 2⁻⁴ (the tests assert 1e-7 and 1.5 ulp); NaN in, NaN out. Beyond [`KERNEL_MAX`] (a multi-turn angle after 1,300 turns) it falls back to
//! `libm`, correct and slow.
//!
//! # Dispatch
//! [`sin_cos`] is generic over the model's scalar (`nalgebra::RealField`, which is `'static`):
//! for `f32` it runs the kernel, for any other type (`f64` on host and plant) the type's own
//! `sin_cos`, so the `f64` path is bit for bit what it was. The type test is a `TypeId`
//! comparison the compiler folds away.

use core::any::Any;

use nalgebra::RealField;

/// Largest |x| the kernel reduces exactly; beyond, `libm` is used.
pub const KERNEL_MAX: f32 = 8192.0;

/// 4/π.
const FOPI: f32 = 1.273_239_5;
/// π/4 in three parts: 0.78515625 (8 bits) + 2.4187564849853515625e-4 (11 bits) + the rest.
const DP1: f32 = 0.785_156_25;
const DP2: f32 = 2.418_756_5e-4;
const DP3: f32 = 3.774_895e-8;

/// Sine and cosine of `x` in single precision (see the module doc for the accuracy).
#[inline]
pub fn sin_cos_f32(x: f32) -> (f32, f32) {
    let ax = libm::fabsf(x);
    if ax.is_nan() || ax > KERNEL_MAX {
        // NaN, or out of the kernel's range.
        return (libm::sinf(x), libm::cosf(x));
    }
    // j = the even integer nearest to |x|·4/π (in [0, 10431], so exact in f32).
    let mut j = (ax * FOPI) as u32;
    j = (j + 1) & !1;
    let y = j as f32;
    let r = ((ax - y * DP1) - y * DP2) - y * DP3;
    let z = r * r;
    let s = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r;
    let c = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    let (sn, cs) = match (j >> 1) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    };
    (if x < 0.0 { -sn } else { sn }, cs)
}

/// Sine and cosine of the model's scalar: the `f32` kernel for `f32`, the scalar's own
/// `sin_cos` otherwise (module doc).
#[inline]
pub fn sin_cos<T: RealField + Copy>(x: T) -> (T, T) {
    if cfg!(feature = "libm-trig") {
        return x.sin_cos();
    }
    if let Some(&v) = (&x as &dyn Any).downcast_ref::<f32>() {
        let (s, c) = sin_cos_f32(v);
        if let (Some(&s), Some(&c)) = (
            (&s as &dyn Any).downcast_ref::<T>(),
            (&c as &dyn Any).downcast_ref::<T>(),
        ) {
            return (s, c);
        }
    }
    x.sin_cos()
}
