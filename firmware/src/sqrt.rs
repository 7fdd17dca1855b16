//! Square roots of `f32`, correctly rounded, in hard-float arithmetic on the target ([`sqrt`]),
//! and the tests of a norm against a bound that the squares decide without the root when
//! they are not close ([`root_below`], [`root_above`]).
//!
//! Why: `libm::sqrtf` has no Arm path (its `arch` module covers x86's `sqrtss`, AArch64 and
//! wasm), so on the Cortex-M4F it is the generic integer algorithm, ≈ 50 instructions a call
//! on the emulated board; the M4F's `vsqrt.f32` is reachable only through `asm!`, `unsafe`,
//! which this crate forbids. On Arm, [`sqrt`] is [`sqrt_newton`]: three Newton steps
//! `y ← (y + x/y)/2` in hardware `f32` (`vdiv`, `vadd`, `vmul`) from the exponent-halving
//! guess, then one exact integer check of the last place that rounds to nearest. Its result
//! is the correctly rounded root, the same bits as IEEE `sqrt` and `libm::sqrtf`: tested
//! exhaustively over [1, 4) (`firmware/tests/sqrt.rs`; the method repeats exactly on every
//! other pair of binades, scaled by a power of 4) and on a sweep of every exponent. Elsewhere
//! [`sqrt`] is `libm::sqrtf` (on x86-64 one `sqrtss`): host, SIL and board compute the same
//! bits. Zero, subnormals, negative numbers, infinities and NaN go to `libm::sqrtf` on every
//! target.

/// √x correctly rounded: [`sqrt_newton`] on Arm (the target), `libm::sqrtf` elsewhere; the
/// same bits (module doc).
#[inline]
pub fn sqrt(x: f32) -> f32 {
    if cfg!(target_arch = "arm") {
        sqrt_newton(x)
    } else {
        libm::sqrtf(x)
    }
}

/// √x correctly rounded by Newton steps in `f32` and an integer check of the last place (the
/// target's [`sqrt`]; public so the host tests it against `libm::sqrtf`).
#[inline]
pub fn sqrt_newton(x: f32) -> f32 {
    let ix = x.to_bits();
    // Positive normal numbers only: biased exponent 1..=254 and the sign clear.
    if ix.wrapping_sub(0x0080_0000) >= 0x7f00_0000 {
        return libm::sqrtf(x);
    }
    // The exponent halved, with the constant that spreads the error: within 3.5 %. Newton
    // squares the relative error (halved): 6e-4, 2e-7, then within an ulp or so by rounding.
    let mut y = f32::from_bits((ix >> 1) + 0x1fbd_1df5);
    y = 0.5 * (y + x / y);
    y = 0.5 * (y + x / y);
    y = 0.5 * (y + x / y);
    // x = m·2^(e−23) with the 24-bit significand m; the root is R·2^(k−23), k = ⌊e/2⌋, R the
    // rounded √N with N = m·2^(23 + e mod 2) < 2⁴⁸. R from y, in units of the root's binade.
    let e = (ix >> 23) as i32 - 127;
    let base = ((e >> 1) + 127) as u32;
    let base = base << 23;
    let m = (ix & 0x007f_ffff) | 0x0080_0000;
    let mut r = y.to_bits().wrapping_sub(base).wrapping_add(0x0080_0000);
    // N − R² is small (|·| < 2³¹ while R is within 64 ulp): its low 32 bits are exact.
    let n_lo = m << (23 + (e & 1) as u32);
    let d = n_lo.wrapping_sub(r.wrapping_mul(r)) as i32;
    // No tie exists ((R ± ½)² is not an integer): N > R² + R rounds up, N ≤ R² − R down.
    let ri = r as i32;
    if d > ri {
        r += 1;
    } else if d <= -ri {
        r -= 1;
    }
    // R = 2²⁴ (rounded up to the next power of two) carries into the exponent.
    f32::from_bits(base + r - 0x0080_0000)
}

/// 1/√x for a positive normal `x`, to within 5e-6 relative (4.7e-6 measured over every
/// exponent, `firmware/tests/sqrt.rs`), in hard-float multiplications alone: the
/// exponent-halving guess (within 3.5 %) and two Newton steps `y ← y(3/2 − x y²/2)`, each of
/// which takes the error ε to 1.5ε² (3.4e-2, 1.8e-3, 4.7e-6). For
/// directions, where a unit vector needs no correctly rounded length: the acquisition pump's
/// `v/‖v‖` took a correctly rounded root (≈ 35 instructions on the target), a division and the
/// bound's tests. Zero, subnormals, negative numbers, ∞ and NaN give 0 (no direction).
#[inline]
pub fn inv_sqrt(x: f32) -> f32 {
    let ix = x.to_bits();
    // Positive normal numbers only: biased exponent 1..=254 and the sign clear.
    if ix.wrapping_sub(0x0080_0000) >= 0x7f00_0000 {
        return 0.0;
    }
    let mut y = f32::from_bits(0x5f37_5a86 - (ix >> 1));
    let h = 0.5 * x;
    y *= 1.5 - h * y * y;
    y *= 1.5 - h * y * y;
    y
}

/// √max(x, 0), correctly rounded ([`sqrt`]): 0 for x ≤ 0 and for NaN, as `sqrt(x.max(0.0))`
/// (up to the sign of a zero) without `f32::max`, which is a library call (`fmaxf`) on the
/// Cortex-M4F. For a sum of squares that rounding can leave a hair below zero.
#[inline]
pub fn sqrt_clamped(x: f32) -> f32 {
    if x > 0.0 { sqrt(x) } else { 0.0 }
}

/// Smallest bound the squares' comparisons decide for: its square is a normal `f32` (full
/// precision). √`f32::MIN_POSITIVE` is 2⁻⁶³ ≈ 1.08e-19.
const MIN_BOUND: f32 = 1.1e-19;
/// The squares' relative margin, 2⁻¹⁹: `bound²` rounds within 2⁻²⁴ and its products with the
/// margins within as much again, so a square beyond it is ≈ 2⁻²⁰ off on the roots, more than
/// the half ulp by which rounding can move `√n2` onto the bound.
const LOW: f32 = 1.0 - 1.0 / 524_288.0;
/// See [`LOW`].
const HIGH: f32 = 1.0 + 1.0 / 524_288.0;

/// Whether the squares alone show `√n2 < bound` (correctly rounded, as [`sqrt`]): `n2` more
/// than the margin below `bound²`. False when they do not (close to the bound, NaN, a bound
/// below `MIN_BOUND` or NaN): the caller takes the root then. For `‖v‖ > max` tests that
/// are far from the bound on most ticks, without the square root there. A negative `n2`
/// counts as below (its root, NaN, compares false with any bound).
#[inline]
pub fn root_below(n2: f32, bound: f32) -> bool {
    // A bound of `f32::MAX`: its square is ∞, and every finite n2's root is below it.
    n2 < bound * bound * LOW && bound >= MIN_BOUND
}

/// Whether the squares alone show `√n2 > bound` (correctly rounded, as [`sqrt`]): `n2` more
/// than the margin above `bound²`. False when they do not ([`root_below`]'s cases).
#[inline]
pub fn root_above(n2: f32, bound: f32) -> bool {
    n2 > bound * bound * HIGH && bound >= MIN_BOUND
}
