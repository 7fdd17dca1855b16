//! Phase tracking: where on the flashed orbit the measured state is, as a fractional sample
//! position, with bounded work per tick.
//!
//! # Metric
//! The distance of a state x = (q, q̇) to the orbit point x*(k) is
//!
//! ```text
//! d² = Σ_i wrap(q_i − q*_i)² + c² (q̇_i − q̇*_i)²      (rad²)
//! ```
//!
//! with angle differences wrapped to (−π, π] (so toroidal orbits, which store unwrapped angles,
//! and multi-turn encoder readings compare modulo 2π) and the velocity scaled by `c = T/2π` (s),
//! which makes a velocity error count like the angle error of the same harmonic motion. Using
//! (q, q̇) rather than q alone is what separates the two branches of a brake orbit, which trace
//! the same path with opposite velocities: the velocity sign picks the branch.
//!
//! # Search
//! A tracking tick searches a window of `±window` samples around the predicted position
//! `s + S·Δt/T`. When the best distance in the window exceeds `reacquire_distance` (after a
//! push, a restart or a table switch) a global search runs: a coarse pass over every
//! `stride`-th sample (at most [`GLOBAL_POINTS`] points, `stride = ⌈S / GLOBAL_POINTS⌉`) and a
//! window of `±stride` around its best point. Both are bounded by the table size (≤ 1024).
//!
//! # Interpolation
//! Around the best sample k the state is projected onto the two segments [k−1, k] and [k, k+1]
//! (linear in (q, q̇), in the same metric); the better projection gives the fractional position
//! and the reference point x*(s), q̈*(s) interpolated alike. On a table point the phase is
//! exactly that point's.
//!
//! # Parameters and state
//! [`Tracker`] holds the configuration; [`TrackerState`] the last position. `update` takes the
//! state (`tracker.update(&mut state, …)`), `locate` none.

use crate::angle::wrap_angle;
use crate::model::Vector;
use crate::table::{OrbitTable, Sample};

/// Coarse points of a global search (bounds the re-acquisition cost independently of S).
pub const GLOBAL_POINTS: usize = 128;

/// Tracker parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default)]
pub struct TrackerConfig {
    /// Half-width of the tracking window, samples. The window is centred on the predicted
    /// position, so it only has to cover the phase-rate error of one tick: ±2 samples is 5× the
    /// nominal advance `S·Δt/T` of a 1024-sample, 2.6 s table at 1 kHz. A larger jump is
    /// followed at up to ±2 samples per tick, or, once the best distance in the window exceeds
    /// `reacquire_distance`, found by the global search.
    pub window: u16,
    /// Weighted distance (rad) above which a tick searches the whole table.
    pub reacquire_distance: f32,
    /// Velocity scale `c` of the metric, s; `0` means `T/2π` of the active table.
    pub velocity_scale: f32,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            window: 2,
            reacquire_distance: 0.05,
            velocity_scale: 0.0,
        }
    }
}

/// Where the state is on the orbit, and the orbit point there.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhaseEstimate<const N: usize> {
    /// Fractional sample position s ∈ [0, S).
    pub position: f32,
    /// Phase s/S ∈ [0, 1).
    pub phase: f32,
    /// Weighted distance of the state to the orbit point at s, rad.
    pub distance: f32,
    /// Orbit angles at s, rad, in the table's (unwrapped) coordinates.
    pub q_ref: Vector<f32, N>,
    /// Orbit velocities at s, rad/s.
    pub qd_ref: Vector<f32, N>,
    /// Orbit accelerations at s, rad/s².
    pub qdd_ref: Vector<f32, N>,
    /// Angle error `wrap(q − q_ref)`, rad.
    pub e_q: Vector<f32, N>,
    /// Velocity error `q̇ − q̇_ref`, rad/s.
    pub e_qd: Vector<f32, N>,
    /// Whether this tick ran the global search.
    pub global: bool,
}

/// The tracker's parameters. Its state is a [`TrackerState`], passed to [`Tracker::update`]: one
/// configuration can serve several states, and either can be replaced without the other.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tracker {
    config: TrackerConfig,
}

/// The tracker's state: the last position, and whether it is valid.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrackerState {
    position: f32,
    valid: bool,
}

impl TrackerState {
    /// Forgets the position: the next update searches globally.
    pub fn reset(&mut self) {
        self.valid = false;
    }

    /// The last fractional sample position, if the last update found the orbit.
    pub fn position(&self) -> Option<f32> {
        self.valid.then_some(self.position)
    }
}

impl Tracker {
    /// The tracker with `config`. A fresh [`TrackerState`] (`default()`) has no position yet,
    /// so its first update searches globally.
    pub fn new(config: TrackerConfig) -> Self {
        Self { config }
    }

    /// Configuration in use.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The velocity scale c (s) of the metric for `table`.
    pub fn velocity_scale<const N: usize>(&self, table: &OrbitTable<N>) -> f32 {
        if self.config.velocity_scale > 0.0 {
            self.config.velocity_scale
        } else {
            table.period_f32() / core::f32::consts::TAU
        }
    }

    /// One tick: advance the predicted position in `state` by `dt` seconds, search around it
    /// (globally if needed) and remember the result in `state`.
    pub fn update<const N: usize>(
        &self,
        state: &mut TrackerState,
        table: &OrbitTable<N>,
        q: &Vector<f32, N>,
        qd: &Vector<f32, N>,
        dt: f32,
    ) -> PhaseEstimate<N> {
        let c = self.velocity_scale(table);
        self.update_metric(state, table, q, qd, dt, c * c, 1.0)
    }

    /// [`Tracker::update`] on the orbit's *path*: the nearest point in configuration alone
    /// (velocity weight zero), and no advance predicted (the state may move along the path at
    /// any speed, or stand). For following the path of an orbit the state cannot fly yet (a
    /// toroidal orbit from below its energy). The estimate's velocity error is still
    /// `q̇ − q̇*(s)`; its distance is the angle part alone.
    pub fn update_path<const N: usize>(
        &self,
        state: &mut TrackerState,
        table: &OrbitTable<N>,
        q: &Vector<f32, N>,
        qd: &Vector<f32, N>,
    ) -> PhaseEstimate<N> {
        self.update_metric(state, table, q, qd, 0.0, 0.0, 0.0)
    }

    /// The tick of [`Tracker::update`] with the metric's velocity weight `c2` (s²) and the
    /// predicted advance at `rate` times the orbit's own.
    #[allow(clippy::too_many_arguments)]
    fn update_metric<const N: usize>(
        &self,
        state: &mut TrackerState,
        table: &OrbitTable<N>,
        q: &Vector<f32, N>,
        qd: &Vector<f32, N>,
        dt: f32,
        c2: f32,
        rate: f32,
    ) -> PhaseEstimate<N> {
        let s = table.len();
        let mut global = !state.valid;
        let mut best = (0usize, f32::INFINITY);
        if state.valid {
            let pred = state.position + rate * dt * s as f32 / table.period_f32();
            best = search(
                table,
                q,
                qd,
                c2,
                round_index(pred),
                i32::from(self.config.window),
                1,
            );
            let limit = self.config.reacquire_distance * self.config.reacquire_distance;
            if best.1.is_nan() || best.1 > limit {
                global = true;
            }
        }
        if global {
            let stride = s.div_ceil(GLOBAL_POINTS).max(1);
            let coarse = search(table, q, qd, c2, 0, 0, stride);
            let fine = search(table, q, qd, c2, coarse.0 as i32, stride as i32, 1);
            if fine.1 < best.1 {
                best = fine;
            }
        }
        let est = refine(table, q, qd, c2, best.0, global);
        state.position = est.position;
        state.valid = est.distance.is_finite();
        est
    }

    /// The nearest orbit point over the whole table (no state used or changed).
    pub fn locate<const N: usize>(
        &self,
        table: &OrbitTable<N>,
        q: &Vector<f32, N>,
        qd: &Vector<f32, N>,
    ) -> PhaseEstimate<N> {
        let c = self.velocity_scale(table);
        let stride = table.len().div_ceil(GLOBAL_POINTS).max(1);
        let coarse = search(table, q, qd, c * c, 0, 0, stride);
        let fine = search(table, q, qd, c * c, coarse.0 as i32, stride as i32, 1);
        refine(table, q, qd, c * c, fine.0, true)
    }
}

/// Squared metric distance of (q, q̇) to sample `p`.
#[inline(always)]
fn dist2<const N: usize>(p: &Sample<N>, q: &Vector<f32, N>, qd: &Vector<f32, N>, c2: f32) -> f32 {
    let mut d = 0.0;
    for i in 0..N {
        let a = wrap_angle(q[i] - p.q[i]);
        let b = qd[i] - p.qd[i];
        d += a * a + c2 * b * b;
    }
    d
}

/// The nearest integer to `x` (halves up), as `floor(x + 0.5)` in `i32` (saturating; NaN
/// gives 0): a float-to-int conversion and a compare, where `libm::floorf` and an `i64` are
/// software on a Cortex-M4F. Any centre beyond ±2³¹ samples is reduced mod S all the same.
#[inline(always)]
fn round_index(x: f32) -> i32 {
    let y = x + 0.5;
    let t = y as i32;
    // Truncation rounds a negative non-integer up: one down from there is the floor.
    if (t as f32) > y {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// `k mod s` for `s > 0`: a compare or two for the window starts a tick produces (within a
/// table length of [0, S)), the division only beyond.
#[inline(always)]
fn wrap_index(k: i32, s: i32) -> usize {
    if (0..s).contains(&k) {
        k as usize
    } else if (-s..0).contains(&k) {
        (k + s) as usize
    } else {
        k.rem_euclid(s) as usize
    }
}

/// Best sample among `centre + j·step`, j = −half..=half when `step == 1`, or every `step`-th
/// sample of the table when `half == 0`. Returns (index mod S, squared distance).
///
/// The window (the tracking tick's search) walks the samples in two runs, up to the end of the
/// table and on from its start, so the loop has no wrap test and no bounds check.
fn search<const N: usize>(
    table: &OrbitTable<N>,
    q: &Vector<f32, N>,
    qd: &Vector<f32, N>,
    c2: f32,
    centre: i32,
    half: i32,
    step: usize,
) -> (usize, f32) {
    let samples = table.samples();
    let s = samples.len() as i32;
    let mut best = (0usize, f32::INFINITY);
    if half == 0 {
        let mut k = 0usize;
        while let Some(p) = samples.get(k) {
            let d = dist2(p, q, qd, c2);
            if d < best.1 {
                best = (k, d);
            }
            k += step;
        }
    } else {
        let half = half.min(s / 2);
        let start = wrap_index(centre.saturating_sub(half), s);
        let len = (2 * half + 1) as usize;
        let (tail, head) = samples.split_at(start);
        let first = &head[..len.min(head.len())];
        let second = &tail[..(len - first.len()).min(tail.len())];
        for (j, p) in first.iter().enumerate() {
            let d = dist2(p, q, qd, c2);
            if d < best.1 {
                best = (start + j, d);
            }
        }
        for (k, p) in second.iter().enumerate() {
            let d = dist2(p, q, qd, c2);
            if d < best.1 {
                best = (k, d);
            }
        }
    }
    best
}

/// Projects the state onto the segments next to sample `k` and interpolates the reference.
///
/// Both segments are taken from k: with x = (wrap(q − q_k), q̇ − q̇_k) and the segment vectors
/// b± = (wrap(q_{k±1} − q_k), q̇_{k±1} − q̇_k), the projection is u± = clamp(⟨x, b±⟩/⟨b±, b±⟩)
/// and its squared distance |x|² − 2u±⟨x, b±⟩ + u±²⟨b±, b±⟩: the state's offset is wrapped
/// once, not once per segment and again for the distance (−110 instructions a tick, measured).
fn refine<const N: usize>(
    table: &OrbitTable<N>,
    q: &Vector<f32, N>,
    qd: &Vector<f32, N>,
    c2: f32,
    k: usize,
    global: bool,
) -> PhaseEstimate<N> {
    let s = table.len();
    let pk = table.sample(k);
    let prev = table.sample(k + s - 1);
    let next = table.sample(k + 1);
    let mut xq = [0.0f32; N];
    let mut xv = [0.0f32; N];
    let (mut bq_n, mut bv_n, mut bq_p, mut bv_p) =
        ([0.0f32; N], [0.0f32; N], [0.0f32; N], [0.0f32; N]);
    let (mut xx, mut xb_n, mut bb_n, mut xb_p, mut bb_p) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for i in 0..N {
        xq[i] = wrap_angle(q[i] - pk.q[i]);
        xv[i] = qd[i] - pk.qd[i];
        bq_n[i] = wrap_angle(next.q[i] - pk.q[i]);
        bv_n[i] = next.qd[i] - pk.qd[i];
        bq_p[i] = wrap_angle(prev.q[i] - pk.q[i]);
        bv_p[i] = prev.qd[i] - pk.qd[i];
        xx += xq[i] * xq[i] + c2 * xv[i] * xv[i];
        xb_n += xq[i] * bq_n[i] + c2 * xv[i] * bv_n[i];
        bb_n += bq_n[i] * bq_n[i] + c2 * bv_n[i] * bv_n[i];
        xb_p += xq[i] * bq_p[i] + c2 * xv[i] * bv_p[i];
        bb_p += bq_p[i] * bq_p[i] + c2 * bv_p[i] * bv_p[i];
    }
    let project = |xb: f32, bb: f32| -> (f32, f32) {
        let u = if bb > 0.0 {
            (xb / bb).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (u, xx - 2.0 * u * xb + u * u * bb)
    };
    let (u_n, d_n) = project(xb_n, bb_n);
    let (u_p, d_p) = project(xb_p, bb_p);
    let forward = d_n <= d_p;
    let (u, d2, other, bq, bv) = if forward {
        (u_n, d_n, next, bq_n, bv_n)
    } else {
        (u_p, d_p, prev, bq_p, bv_p)
    };
    let mut est = PhaseEstimate {
        position: 0.0,
        phase: 0.0,
        // Rounding can leave the expanded form a hair below zero on the orbit.
        distance: crate::sqrt::sqrt_clamped(d2),
        q_ref: Vector::zeros(),
        qd_ref: Vector::zeros(),
        qdd_ref: Vector::zeros(),
        e_q: Vector::zeros(),
        e_qd: Vector::zeros(),
        global,
    };
    for i in 0..N {
        est.q_ref[i] = pk.q[i] + u * bq[i];
        est.qd_ref[i] = pk.qd[i] + u * bv[i];
        est.qdd_ref[i] = pk.qdd[i] + u * (other.qdd[i] - pk.qdd[i]);
        est.e_q[i] = xq[i] - u * bq[i];
        est.e_qd[i] = xv[i] - u * bv[i];
    }
    let mut pos = if forward { k as f32 + u } else { k as f32 - u };
    if pos < 0.0 {
        pos += s as f32;
    }
    if pos >= s as f32 {
        pos -= s as f32;
    }
    est.position = pos;
    est.phase = pos / s as f32;
    if est.phase >= 1.0 {
        est.phase = 0.0;
        est.position = 0.0;
    }
    est
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Fingerprint;
    use crate::table::OrbitKind;

    /// A table of `s` samples of a closed curve (period 2π) through ±π, so angle differences
    /// wrap.
    fn table(s: usize) -> OrbitTable<2> {
        let samples: heapless::Vec<Sample<2>, 256> = (0..s)
            .map(|k| {
                let t = core::f32::consts::TAU * k as f32 / s as f32;
                Sample {
                    q: [3.0 * libm::cosf(t), 0.5 * libm::sinf(2.0 * t)],
                    qd: [-3.0 * libm::sinf(t), libm::cosf(2.0 * t)],
                    qdd: [-3.0 * libm::cosf(t), -2.0 * libm::sinf(2.0 * t)],
                }
            })
            .collect();
        OrbitTable::new(
            OrbitKind::Brake,
            [0, 0],
            1.0,
            core::f64::consts::TAU,
            Fingerprint(1),
            &[],
            &samples,
        )
        .unwrap()
    }

    /// The window search as it was written first: `centre + j`, j = −half..=half, each index
    /// reduced by `rem_euclid`, the first minimum kept.
    fn reference(
        t: &OrbitTable<2>,
        q: &Vector<f32, 2>,
        qd: &Vector<f32, 2>,
        c2: f32,
        centre: i32,
        half: i32,
    ) -> (usize, f32) {
        let s = t.len() as i32;
        let half = half.min(s / 2);
        let mut best = (0usize, f32::INFINITY);
        for j in -half..=half {
            let k = (i64::from(centre) + i64::from(j)).rem_euclid(i64::from(s)) as usize;
            let d = dist2(&t.samples()[k], q, qd, c2);
            if d < best.1 {
                best = (k, d);
            }
        }
        best
    }

    #[test]
    fn window_search_is_the_wrapped_reference_for_every_centre() {
        for s in [64usize, 65, 101, 256] {
            let t = table(s);
            let si = s as i32;
            for probe in 0..12 {
                let x = t.sample(probe * 5 + 1);
                let q = Vector::<f32, 2>::new(x.q[0] + 0.01 * probe as f32, x.q[1] - 0.02);
                let qd = Vector::<f32, 2>::new(x.qd[0], x.qd[1] + 0.05);
                for half in [1i32, 2, 3, 7, 100] {
                    for centre in (-3 * si..4 * si).chain([i32::MIN / 2, i32::MAX / 2, i32::MAX]) {
                        let got = search(&t, &q, &qd, 0.3, centre, half, 1);
                        let want = reference(&t, &q, &qd, 0.3, centre, half);
                        assert_eq!(got.0, want.0, "S {s} centre {centre} half {half}");
                        assert_eq!(got.1.to_bits(), want.1.to_bits());
                    }
                }
            }
        }
    }

    #[test]
    fn wrap_index_is_rem_euclid() {
        for s in [1i32, 16, 1024] {
            for k in (-3 * s..3 * s).chain([i32::MIN, i32::MAX, i32::MIN + 1]) {
                assert_eq!(wrap_index(k, s), k.rem_euclid(s) as usize, "{k} mod {s}");
            }
        }
    }

    #[test]
    fn round_index_is_floor_of_x_plus_a_half() {
        let xs = [
            0.0f32, 0.49, 0.5, 0.51, 1.5, 2.5, 1023.4, 1023.5, -0.0, -0.49, -0.5, -0.51, -1.5,
            -2.5, -1e-7, 1e-7, 3e9, -3e9,
        ];
        for x in xs.into_iter().chain((-4000..4000).map(|k| k as f32 * 0.37)) {
            let want = libm::floorf(x + 0.5) as i32;
            assert_eq!(round_index(x), want, "{x}");
        }
        assert_eq!(round_index(f32::NAN), 0);
        assert_eq!(round_index(f32::INFINITY), i32::MAX);
        assert_eq!(round_index(f32::NEG_INFINITY), i32::MIN);
    }
}
