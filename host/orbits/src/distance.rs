//! How far a state is from a tabulated orbit: the one transverse metric that judges runs
//! (`eigenorbit demo`, `eigenorbit eval`, `eigenorbit plot run`).
//!
//! # The space
//! The distance is measured in the scaled state space (q, q̇/ω), ω = 2π/T, so both halves are in
//! rad: the Euclidean distance of (q, q̇/ω) to the closed polyline through the table's samples
//! (q_k, q̇_k/ω), angles compared modulo 2π. Velocity counts because a brake orbit passes q = 0
//! too: resting there is on the orbit's path but not on the orbit. It is the distance from the
//! orbit as a curve, not from a time-indexed reference, and it does not depend on any tracker's
//! state.
//!
//! # Angles
//! For segment k from sample a to the next sample b the state is compared in a's chart,
//! d = (wrap(q − q_a), q̇/ω − v_a), and the segment runs along (wrap(q_b − q_a), v_b − v_a), with
//! wrap the firmware's [`wrap_angle`] (to (−π, π]); so the closing segment of a toroidal table
//! (whose angles are stored unwrapped, q(T) = q(0) + 2πα) is a short step like every other, not
//! a chord across the torus.
//!
//! # Cost
//! A brute-force scan is O(S) per state. The segments are grouped in blocks of [`BLOCK`]
//! consecutive ones, each with a ball that holds them; a block whose ball is farther than the
//! best distance found so far cannot hold the nearest segment and is skipped. The result is the
//! brute-force minimum exactly (the same per-segment arithmetic; skipping only what is provably
//! farther), at a few blocks per state.

use std::f64::consts::TAU;

use eigenorbit_firmware::angle::wrap_angle;
use eigenorbit_firmware::table::OrbitTable;

/// Segments per block of the search.
pub const BLOCK: usize = 32;

/// A block is skipped only when its lower bound exceeds the best distance by this much, rad: far
/// above the rounding of the bound, far below any distance that matters.
const SKIP_MARGIN: f64 = 1e-9;

/// A point of the scaled state space (q, q̇/ω), or a difference of two.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Point<const N: usize> {
    q: [f64; N],
    v: [f64; N],
}

impl<const N: usize> Point<N> {
    /// `self − origin`, angles modulo 2π (the nearest image of `self`).
    #[inline]
    fn from(&self, origin: &Point<N>) -> Point<N> {
        Point {
            q: core::array::from_fn(|i| wrap_angle(self.q[i] - origin.q[i])),
            v: core::array::from_fn(|i| self.v[i] - origin.v[i]),
        }
    }

    /// The components, angles first.
    #[inline]
    fn components(&self) -> impl Iterator<Item = &f64> {
        self.q.iter().chain(&self.v)
    }

    /// The Euclidean norm.
    #[inline]
    fn norm(&self) -> f64 {
        self.dot(self).sqrt()
    }

    /// The Euclidean dot product.
    #[inline]
    fn dot(&self, other: &Point<N>) -> f64 {
        self.components()
            .zip(other.components())
            .map(|(x, y)| x * y)
            .sum()
    }
}

/// A segment of the polyline: its start and its direction.
#[derive(Clone, Copy, Debug)]
struct Segment<const N: usize> {
    start: Point<N>,
    dir: Point<N>,
    /// |dir|².
    len_sq: f64,
}

impl<const N: usize> Segment<N> {
    /// Squared distance of `x` to the segment, in the segment start's chart.
    #[inline]
    fn distance_sq(&self, x: &Point<N>) -> f64 {
        let d = x.from(&self.start);
        let t = if self.len_sq > 0.0 {
            (d.dot(&self.dir) / self.len_sq).clamp(0.0, 1.0)
        } else {
            0.0
        };
        d.components()
            .zip(self.dir.components())
            .map(|(d, s)| (d - t * s).powi(2))
            .sum()
    }
}

/// A ball holding a run of consecutive segments (angles modulo 2π): no point of them is nearer
/// to x than |x − centre| − radius.
#[derive(Clone, Debug)]
struct Block<const N: usize> {
    segments: std::ops::Range<usize>,
    centre: Point<N>,
    radius: f64,
}

/// The distance of states from one tabulated orbit in the scaled state space (q, q̇/ω)
/// (module docs), prepared once per table.
#[derive(Clone, Debug)]
pub struct OrbitDistance<const N: usize> {
    omega: f64,
    segments: Vec<Segment<N>>,
    blocks: Vec<Block<N>>,
}

impl<const N: usize> OrbitDistance<N> {
    /// Prepares the polyline of `table`'s samples, velocities scaled by 1/ω, ω = 2π/T.
    pub fn new(table: &OrbitTable<N>) -> Self {
        let omega = TAU / table.period();
        let pts: Vec<Point<N>> = table
            .samples()
            .iter()
            .map(|s| Point {
                q: core::array::from_fn(|i| f64::from(s.q[i])),
                v: core::array::from_fn(|i| f64::from(s.qd[i]) / omega),
            })
            .collect();
        Self::from_points(omega, &pts)
    }

    /// The polyline through `pts` = (q, q̇/ω) per sample, closed back to the first.
    fn from_points(omega: f64, pts: &[Point<N>]) -> Self {
        let segments: Vec<Segment<N>> = (0..pts.len())
            .map(|k| {
                let dir = pts[(k + 1) % pts.len()].from(&pts[k]);
                Segment {
                    start: pts[k],
                    dir,
                    len_sq: dir.dot(&dir),
                }
            })
            .collect();
        let blocks = (0..segments.len())
            .step_by(BLOCK)
            .map(|start| block(&segments, start..(start + BLOCK).min(segments.len())))
            .collect();
        Self {
            omega,
            segments,
            blocks,
        }
    }

    /// ω = 2π/T, rad/s: the velocity scale of the space.
    pub fn omega(&self) -> f64 {
        self.omega
    }

    fn scaled(&self, q: &[f64; N], qd: &[f64; N]) -> Point<N> {
        Point {
            q: *q,
            v: core::array::from_fn(|i| qd[i] / self.omega),
        }
    }

    /// The distance of the state (q, q̇) from the orbit, rad (NaN for a table without samples
    /// or a non-finite state).
    pub fn distance(&self, q: &[f64; N], qd: &[f64; N]) -> f64 {
        let x = self.scaled(q, qd);
        let mut order: Vec<(f64, usize)> = self
            .blocks
            .iter()
            .enumerate()
            .map(|(b, blk)| (x.from(&blk.centre).norm() - blk.radius, b))
            .collect();
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
        let mut best = f64::INFINITY;
        for (bound, b) in order {
            if bound - SKIP_MARGIN > best.sqrt() {
                break;
            }
            for s in &self.segments[self.blocks[b].segments.clone()] {
                best = best.min(s.distance_sq(&x));
            }
        }
        root(best)
    }

    /// The same distance by scanning every segment (the reference of [`distance`](Self::distance)).
    #[cfg(test)]
    fn distance_brute_force(&self, q: &[f64; N], qd: &[f64; N]) -> f64 {
        let x = self.scaled(q, qd);
        root(
            self.segments
                .iter()
                .map(|s| s.distance_sq(&x))
                .fold(f64::INFINITY, f64::min),
        )
    }
}

/// √(best squared distance); NaN when nothing was measured.
fn root(best: f64) -> f64 {
    if best.is_finite() {
        best.sqrt()
    } else {
        f64::NAN
    }
}

/// The ball of `segments[range]`: the chain of their points unrolled from the first one
/// (p_{j+1} = p_j + dir_j, so each segment is [p_j, p_{j+1}] modulo 2π), centred on its bounding
/// box, radius the farthest point (widened by the rounding of the unrolled sums).
fn block<const N: usize>(segments: &[Segment<N>], range: std::ops::Range<usize>) -> Block<N> {
    let mut pts = vec![segments[range.start].start];
    for s in &segments[range.clone()] {
        let p = pts[pts.len() - 1];
        pts.push(Point {
            q: core::array::from_fn(|i| p.q[i] + s.dir.q[i]),
            v: core::array::from_fn(|i| p.v[i] + s.dir.v[i]),
        });
    }
    let mid = |f: &dyn Fn(&Point<N>) -> f64| {
        let lo = pts.iter().map(f).fold(f64::INFINITY, f64::min);
        let hi = pts.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lo + hi)
    };
    let centre = Point {
        q: core::array::from_fn(|i| mid(&|p| p.q[i])),
        v: core::array::from_fn(|i| mid(&|p| p.v[i])),
    };
    let radius = pts
        .iter()
        .map(|p| {
            p.components()
                .zip(centre.components())
                .map(|(a, c)| (a - c).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .fold(0.0, f64::max);
    Block {
        segments: range,
        centre,
        radius: radius * (1.0 + 1e-12) + 1e-12,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A square (q, q̇/ω) curve, ω = 1 so q̇ is the second coordinate as given.
    fn square() -> OrbitDistance<1> {
        let pts =
            [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)].map(|(q, v)| Point { q: [q], v: [v] });
        OrbitDistance::from_points(1.0, &pts)
    }

    #[test]
    fn distance_to_a_square_curve() {
        let d = square();
        assert!((d.distance(&[0.5], &[-0.25]) - 0.25).abs() < 1e-12);
        assert!((d.distance(&[0.5], &[0.5]) - 0.5).abs() < 1e-12);
        // Angles wrap: 2π + 0.5 is 0.5.
        let q = [0.5 + TAU];
        assert!((d.distance(&q, &[-0.25]) - 0.25).abs() < 1e-9);
        assert!(
            d.distance(&[0.5], &[-0.25 + TAU]) > 5.0,
            "velocities do not wrap"
        );
    }

    /// An unwrapped closed curve of class 1 in q (q(T) = q(0) + 2π): the closing segment is a
    /// short step, not a chord back across the torus (which would pass through (π, 1.9), about
    /// 1.75 from the curve).
    #[test]
    fn the_closing_segment_of_a_toroidal_curve_is_a_step_not_a_chord() {
        let k = 64;
        let v = |q: f64| 1.0 + 0.9 * q.cos();
        let pts: Vec<Point<1>> = (0..k)
            .map(|j| {
                let q = TAU * j as f64 / k as f64;
                Point { q: [q], v: [v(q)] }
            })
            .collect();
        let d = OrbitDistance::from_points(1.0, &pts);
        let far = d.distance(&[std::f64::consts::PI], &[1.9]);
        assert!(far > 1.7 && far < 1.8, "{far}");
        for q in [0.0, 1.0, 3.0, 6.2, 6.27] {
            assert!(d.distance(&[q], &[v(q)]) < 1e-2, "q = {q}");
        }
    }

    /// The block search returns exactly the brute-force minimum, for states near and far, on a
    /// curve with several blocks.
    #[test]
    fn block_search_equals_brute_force() {
        let k = 300;
        let pts: Vec<Point<2>> = (0..k)
            .map(|j| {
                let s = TAU * j as f64 / k as f64;
                Point {
                    q: [1.2 * s.sin(), 0.8 * (2.0 * s).sin()],
                    v: [1.2 * s.cos(), 1.6 * (2.0 * s).cos()],
                }
            })
            .collect();
        let d = OrbitDistance::from_points(2.0, &pts);
        let mut seed = 12345u64;
        let mut next = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64 * 8.0 - 4.0
        };
        for _ in 0..2000 {
            let q = [next(), next()];
            let qd = [next(), next()];
            assert_eq!(d.distance(&q, &qd), d.distance_brute_force(&q, &qd));
        }
        for j in 0..k {
            let Point { q, v } = pts[j];
            let qd = [2.0 * v[0] + 1e-3, 2.0 * v[1]];
            assert_eq!(d.distance(&q, &qd), d.distance_brute_force(&q, &qd));
            assert!(d.distance(&q, &qd) < 1e-3);
        }
    }
}
