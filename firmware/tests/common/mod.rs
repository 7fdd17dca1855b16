//! Helpers shared by the firmware's integration tests (each test binary uses a part of them).
#![allow(dead_code)]

use eigenorbit_firmware::model::Vector;

/// A small deterministic generator (xorshift64*), so failures reproduce.
pub struct Rng(pub u64);
impl Rng {
    pub fn next_f64(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next_f64()
    }
    pub fn vec<const N: usize>(&mut self, a: f64, b: f64) -> Vector<f64, N> {
        Vector::<f64, N>::from_fn(|_, _| self.range(a, b))
    }
}
pub mod labelled;
pub mod physical;
pub mod spec_table;
