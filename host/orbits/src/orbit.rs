//! The shared result of every orbit solver: [`PeriodicOrbit`], its independent verification,
//! its JSON record, and its conversion into the flashed orbit table (the bytes of a `.eorb`;
//! writing the file is the tool's).
//!
//! Solvers (brake, disk, toroidal) fill a `PeriodicOrbit` through [`PeriodicOrbit::verified`],
//! which re-integrates the orbit over one full period with the state-only integrator, apart from
//! whatever the solver did, and records the closure residual and energy drift found there.
//! That one run keeps its dense output ([`PeriodicOrbit::trajectory`]), so [`to_table`] samples
//! the very integration that was verified instead of integrating the period a second time.

use std::ops::ControlFlow;
use std::sync::Arc;

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::{self, OrbitKind, OrbitTable, Sample, TableError};
use serde::{Deserialize, Serialize};

use crate::floquet::{Floquet, STABILITY_TOL};
use crate::ode::{self, DenseSolution, Dynamics, IntegrateError, Options, Phase, drive};

/// Default number of table samples.
pub const DEFAULT_SAMPLES: usize = 512;

/// Integration tolerance of the verification and table sampling (rtol = atol).
pub const VERIFY_TOL: f64 = 1e-13;

/// The largest closure residual ‖x(T) − x(0) − (2πα, 0)‖ of the independent re-integration an
/// orbit may have and still be reported or tabulated as a periodic orbit. Well-conditioned
/// orbits close to 1e-12..1e-9; near the end of a family, where the multipliers grow without
/// bound, the solver's own residual stays small while the re-integration no longer closes (the
/// point-mass mode-1 brake orbit: 1.8e-9 at 58 J, 8.5e-6 at 58.5 J, 6e-3 at 58.8 J, 15 at
/// 58.859 J). 1e-5 is 40 f32 steps of an angle near π, below what a table can tell apart.
pub const CLOSURE_TOL: f64 = 1e-5;

/// An orbit whose independent re-integration did not close (or whose figures are not finite).
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error(
    "the orbit at E = {energy} J does not close: its re-integration over one period misses by {residual:.3e} (tolerance {tol:.0e}); it is not a periodic orbit to this accuracy"
)]
pub struct NotClosed {
    /// Energy of the orbit, J.
    pub energy: f64,
    /// Its closure residual.
    pub residual: f64,
    /// The tolerance, [`CLOSURE_TOL`].
    pub tol: f64,
}

/// A periodic orbit of the conservative chain, with the figures that qualify it.
#[derive(Clone, Debug, PartialEq)]
pub struct PeriodicOrbit<const N: usize> {
    /// Brake, disk or toroidal.
    pub kind: OrbitKind,
    /// For brake orbits: the linear mode (1-based, by increasing frequency) the family grew from.
    pub mode: Option<usize>,
    /// Homology class α: joint i turns α_i times per period (zero for brake and disk orbits).
    pub class: [i16; N],
    /// Total energy E (U = 0 at the hanging rest), J.
    pub energy: f64,
    /// Period T, s.
    pub period: f64,
    /// State at t = 0 (for brake orbits: at rest at the first turning point).
    pub initial: Phase<N>,
    /// Rest points of the orbit, rad (brake orbits: q(0) and q(T/2); empty otherwise).
    pub turning_points: Vec<Vector<f64, N>>,
    /// ‖x(T) − x(0) − (2πα, 0)‖₂ from the independent re-integration.
    pub closure_residual: f64,
    /// max_t |E(t) − E| / E over the re-integration.
    pub energy_drift: f64,
    /// Non-trivial Floquet multipliers and verdict.
    pub floquet: Floquet,
    /// Linearly stable (all non-trivial multipliers on the unit circle).
    pub stable: bool,
    /// Segment starts x_j at t = jT/M (x₀ = `initial`) of a verification by segments
    /// ([`verify_segments`]: a strongly unstable orbit, whose one-period re-integration loses
    /// the closure to the growth of rounding by |λ|); empty when one full-period integration
    /// from `initial` verified it.
    pub segments: Vec<Phase<N>>,
    /// Dense output of the verification run over [0, T] (conservative model, tolerance
    /// [`VERIFY_TOL`]), which [`to_table`] samples. `None` (or a trajectory that does not start
    /// at `initial` or end at `period`) makes `to_table` integrate the period itself. Shared, so
    /// cloning an orbit is cheap.
    pub trajectory: Option<Arc<DenseSolution<Phase<N>>>>,
}

/// Figures of one independent full-period re-integration.
#[derive(Clone, Debug, PartialEq)]
pub struct Verification<const N: usize> {
    /// ‖x(T) − x(0) − (2πα, 0)‖₂.
    pub closure_residual: f64,
    /// max_t |E(t) − E| / E, sampled at every accepted step.
    pub energy_drift: f64,
    /// x(T/2) (a turning point of a brake orbit).
    pub half: Phase<N>,
    /// Integrator work.
    pub stats: ode::Stats,
    /// The run's dense output over [0, T] (the interpolant of every accepted step).
    pub trajectory: DenseSolution<Phase<N>>,
}

/// Re-integrates x₀ over [0, T] (state only, tolerance [`VERIFY_TOL`]) and measures closure and
/// energy drift against `energy`, keeping the dense output of the run (three extra right-hand
/// side evaluations per step) for sampling. `model` is reduced to its conservative part first.
pub fn verify<const N: usize>(
    model: &Model<f64, N>,
    x0: &Phase<N>,
    period: f64,
    class: &[i16; N],
    energy: f64,
) -> Result<Verification<N>, IntegrateError> {
    verify_segments(model, std::slice::from_ref(x0), period, class, energy)
}

/// Re-integrates each segment start `states[j]` over [jT/M, (j+1)T/M] (state only, tolerance
/// [`VERIFY_TOL`], independent of the solver that produced them) and measures the closure as
/// the 2-norm of all the junction defects φ(x_j) − x_{j+1} (the last against x₀ + (2πα, 0)),
/// the energy drift over every segment; the dense outputs are joined into one over [0, T].
/// M = 1 is [`verify`]. A multiplier λ of the orbit enters each segment as |λ|^(1/M)
/// instead of |λ|, so orbits with |λ| of 10⁷ and more still verify to 1e-10.
pub fn verify_segments<const N: usize>(
    model: &Model<f64, N>,
    states: &[Phase<N>],
    period: f64,
    class: &[i16; N],
    energy: f64,
) -> Result<Verification<N>, IntegrateError> {
    let Some(&x0) = states.first() else {
        return Err(IntegrateError::InvalidInput {
            t0: 0.0,
            t1: period,
        });
    };
    let m = model.frictionless();
    let sys = Dynamics { model: &m };
    let scale = energy.abs().max(f64::MIN_POSITIVE);
    let shift = Vector::<f64, N>::from_fn(|i, _| std::f64::consts::TAU * f64::from(class[i]));
    let segs = states.len();
    let h = period / segs as f64;
    let t_half = 0.5 * period;
    let mut drift: f64 = 0.0;
    let mut half = x0;
    let mut steps = Vec::new();
    let mut stats = ode::Stats::default();
    let mut defect2 = 0.0;
    let mut last = None;
    for (j, x) in states.iter().enumerate() {
        let (t0, t1) = (
            h * j as f64,
            if j + 1 == segs {
                period
            } else {
                h * (j + 1) as f64
            },
        );
        let o = Options::scaled(VERIFY_TOL, state_scale(x));
        let end = drive(&sys, t0, *x, t1, &o, |s| {
            drift = drift.max((m.energy(&s.x1.q, &s.x1.qd) - energy).abs() / scale);
            let p = s.interpolant()?;
            if s.t0 <= t_half && t_half <= s.t1 {
                half = p.eval(t_half);
            }
            steps.push(p);
            Ok(ControlFlow::Continue(()))
        })?;
        stats += end.stats;
        let (next, sh) = if j + 1 == segs {
            (x0, shift)
        } else {
            (states[j + 1], Vector::zeros())
        };
        defect2 += (end.x.q - next.q - sh).norm_squared() + (end.x.qd - next.qd).norm_squared();
        last = Some(end);
    }
    let mut end = last.ok_or(IntegrateError::InvalidInput {
        t0: 0.0,
        t1: period,
    })?;
    end.stats = stats;
    Ok(Verification {
        closure_residual: defect2.sqrt(),
        energy_drift: drift,
        half,
        stats,
        trajectory: DenseSolution::from_steps(steps, 0.0, x0, end),
    })
}

/// The size of a state for the absolute tolerance: its largest component (at least 1e-6, at
/// most 1), so small-amplitude orbits are integrated to the same relative accuracy.
pub fn state_scale<const N: usize>(x: &Phase<N>) -> f64 {
    x.q.amax().max(x.qd.amax()).clamp(1e-6, 1.0)
}

/// The JSON form of an orbit (`--json` output, `family` files); plain vectors so any N reads it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrbitRecord {
    /// `brake`, `disk` or `toroidal`.
    pub kind: String,
    /// Linear mode a brake family grew from (1-based), if any.
    pub mode: Option<usize>,
    /// Homology class α.
    pub class: Vec<i16>,
    /// Energy, J.
    pub energy: f64,
    /// Period, s.
    pub period: f64,
    /// Initial state.
    pub initial_state: PhaseRecord,
    /// Rest points, rad.
    pub turning_points: Vec<Vec<f64>>,
    /// Closure residual of the independent re-integration.
    pub closure_residual: f64,
    /// Relative energy drift of the independent re-integration.
    pub energy_drift: f64,
    /// Non-trivial Floquet multipliers as [re, im], largest modulus first.
    pub floquet: Vec<[f64; 2]>,
    /// Linear stability verdict.
    pub stable: bool,
    /// Product of all 2N multipliers (det of the monodromy), 1 up to rounding.
    pub monodromy_determinant: f64,
    /// The trivial pair as computed (ideally [1, 0], [1, 0]).
    pub trivial_multipliers: Vec<[f64; 2]>,
    /// Segment starts of a verification by segments (absent: verified over one period).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub segments: Vec<PhaseRecord>,
}

/// A phase-space state (q, q̇) in the JSON form.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseRecord {
    /// Joint angles, rad.
    pub q: Vec<f64>,
    /// Joint velocities, rad/s.
    pub qdot: Vec<f64>,
}

impl<const N: usize> PeriodicOrbit<N> {
    /// Builds the orbit record after an independent re-integration ([`verify`]); the turning
    /// points of a brake orbit are q(0) and the re-integrated q(T/2).
    #[allow(clippy::too_many_arguments)]
    pub fn verified(
        model: &Model<f64, N>,
        kind: OrbitKind,
        mode: Option<usize>,
        class: [i16; N],
        energy: f64,
        period: f64,
        initial: Phase<N>,
        floquet: Floquet,
    ) -> Result<Self, IntegrateError> {
        Self::verified_segments(
            model,
            kind,
            mode,
            class,
            energy,
            period,
            &[initial],
            floquet,
        )
    }

    /// [`PeriodicOrbit::verified`] by segments ([`verify_segments`]) from the segment starts
    /// `states` (x₀ = `states[0]`, at least one); one segment is the one-period verification.
    #[allow(clippy::too_many_arguments)]
    pub fn verified_segments(
        model: &Model<f64, N>,
        kind: OrbitKind,
        mode: Option<usize>,
        class: [i16; N],
        energy: f64,
        period: f64,
        states: &[Phase<N>],
        floquet: Floquet,
    ) -> Result<Self, IntegrateError> {
        let v = verify_segments(model, states, period, &class, energy)?;
        let initial = *v.trajectory.x0();
        let turning_points = if kind == OrbitKind::Brake {
            vec![initial.q, v.half.q]
        } else {
            Vec::new()
        };
        Ok(Self {
            kind,
            mode,
            class,
            energy,
            period,
            initial,
            turning_points,
            closure_residual: v.closure_residual,
            energy_drift: v.energy_drift,
            stable: floquet.stable,
            floquet,
            segments: if states.len() > 1 {
                states.to_vec()
            } else {
                Vec::new()
            },
            trajectory: Some(Arc::new(v.trajectory)),
        })
    }

    /// Whether the independent re-integration closed to [`CLOSURE_TOL`] with finite figures;
    /// a solver's result that does not is no periodic orbit, whatever the solver's residual.
    pub fn check_closed(&self) -> Result<(), NotClosed> {
        let finite = self.period.is_finite() && self.energy.is_finite();
        if finite && self.closure_residual <= CLOSURE_TOL {
            Ok(())
        } else {
            Err(NotClosed {
                energy: self.energy,
                residual: self.closure_residual,
                tol: CLOSURE_TOL,
            })
        }
    }

    /// The same closed curve traversed backward in time, y(t) = (q(−t), −q̇(−t)): class −α,
    /// the same multipliers (the monodromy becomes its inverse, whose multipliers are the
    /// reciprocals: the same set for a conservative chain), verified again (by segments
    /// x'_j = (q_{M−j} − 2πα, −q̇_{M−j}) when this one was).
    pub fn reversed(&self, model: &Model<f64, N>) -> Result<Self, IntegrateError> {
        let class = self.class.map(|a| -a);
        let shift =
            Vector::<f64, N>::from_fn(|i, _| std::f64::consts::TAU * f64::from(self.class[i]));
        let x0 = Phase::new(self.initial.q, -self.initial.qd);
        let m = self.segments.len();
        let mut states = vec![x0];
        states.extend((1..m).map(|j| {
            let x = self.segments[m - j];
            Phase::new(x.q - shift, -x.qd)
        }));
        let mut o = Self::verified_segments(
            model,
            self.kind,
            self.mode,
            class,
            self.energy,
            self.period,
            &states,
            self.floquet.clone(),
        )?;
        if self.kind == OrbitKind::Brake {
            o.turning_points = self.turning_points.clone();
        }
        Ok(o)
    }

    /// The dense path over [0, T]: the verification run's ([`PeriodicOrbit::trajectory`]) when
    /// it matches the orbit, else a fresh one at [`VERIFY_TOL`] (by segments when the orbit was
    /// verified by segments).
    pub fn dense(
        &self,
        model: &Model<f64, N>,
    ) -> Result<std::borrow::Cow<'_, DenseSolution<Phase<N>>>, IntegrateError> {
        if let Some(t) = &self.trajectory
            && trajectory_matches(t, self)
        {
            return Ok(std::borrow::Cow::Borrowed(t.as_ref()));
        }
        let fresh = if self.segments.len() > 1 && self.segments[0] == self.initial {
            verify_segments(model, &self.segments, self.period, &self.class, self.energy)?
                .trajectory
        } else {
            let m = model.frictionless();
            let o = Options::scaled(VERIFY_TOL, state_scale(&self.initial));
            ode::integrate_dense(&Dynamics { model: &m }, 0.0, self.initial, self.period, &o)?
        };
        Ok(std::borrow::Cow::Owned(fresh))
    }

    /// The JSON record.
    pub fn record(&self) -> OrbitRecord {
        OrbitRecord {
            kind: self.kind.to_string(),
            mode: self.mode,
            class: self.class.to_vec(),
            energy: self.energy,
            period: self.period,
            initial_state: PhaseRecord {
                q: self.initial.q.iter().copied().collect(),
                qdot: self.initial.qd.iter().copied().collect(),
            },
            turning_points: self
                .turning_points
                .iter()
                .map(|q| q.iter().copied().collect())
                .collect(),
            closure_residual: self.closure_residual,
            energy_drift: self.energy_drift,
            floquet: self.floquet.pairs(),
            stable: self.stable,
            monodromy_determinant: self.floquet.determinant,
            trivial_multipliers: self.floquet.trivial.iter().map(|z| [z.re, z.im]).collect(),
            segments: self
                .segments
                .iter()
                .map(|x| PhaseRecord {
                    q: x.q.iter().copied().collect(),
                    qdot: x.qd.iter().copied().collect(),
                })
                .collect(),
        }
    }
}

/// Why an orbit could not be tabulated.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TabulateError {
    /// The sample count is outside the table format's range.
    #[error("samples must be in {min}..={max}, got {got}", min = table::MIN_SAMPLES, max = table::MAX_SAMPLES)]
    SampleCount {
        /// Samples requested.
        got: i64,
    },
    /// Re-integrating the orbit failed.
    #[error("integrating the orbit for sampling failed: {0}")]
    Integrate(#[from] IntegrateError),
    /// The accelerations could not be evaluated at a sample.
    #[error("dynamics not evaluable at sample {0}")]
    Dynamics(usize),
    /// The table's own checks rejected it (e.g. it does not close).
    #[error("table rejected: {0}")]
    Table(TableError),
    /// The orbit's own verification did not close: no table is made of it.
    #[error(transparent)]
    NotClosed(#[from] NotClosed),
}

impl From<TableError> for TabulateError {
    fn from(e: TableError) -> Self {
        TabulateError::Table(e)
    }
}

/// Samples `orbit` uniformly in time, t_k = k·T/S for k = 0..S, into an orbit table: q, q̇ from
/// the dense output of the orbit's verification run ([`PeriodicOrbit::trajectory`]; a fresh
/// integration at [`VERIFY_TOL`] only if the orbit carries none that matches it), q̈ from the
/// model. An orbit that fails [`PeriodicOrbit::check_closed`] is refused.
/// Angles are unwrapped (toroidal orbits keep q(T) = q(0) + 2πα).
pub fn to_table<const N: usize>(
    model: &Model<f64, N>,
    orbit: &PeriodicOrbit<N>,
    samples: usize,
) -> Result<OrbitTable<N>, TabulateError> {
    if !(table::MIN_SAMPLES..=table::MAX_SAMPLES).contains(&samples) {
        return Err(TabulateError::SampleCount {
            got: samples as i64,
        });
    }
    // The one gate to a flashed table: an orbit that did not close is never tabulated.
    orbit.check_closed()?;
    let m = model.frictionless();
    let sol = orbit.dense(&m)?;
    let dt = orbit.period / samples as f64;
    let mut out = Vec::with_capacity(samples);
    for k in 0..samples {
        let x = sol.eval(k as f64 * dt);
        let qdd = m
            .forward_dynamics(&x.q, &x.qd, &Vector::zeros())
            .ok_or(TabulateError::Dynamics(k))?;
        out.push(Sample {
            q: core::array::from_fn(|i| x.q[i] as f32),
            qd: core::array::from_fn(|i| x.qd[i] as f32),
            qdd: core::array::from_fn(|i| qdd[i] as f32),
        });
    }
    let floquet: Vec<[f32; 2]> = orbit
        .floquet
        .multipliers
        .iter()
        .take(table::MAX_MULTIPLIERS)
        .map(|z| [z.re as f32, z.im as f32])
        .collect();
    Ok(OrbitTable::new(
        orbit.kind,
        orbit.class,
        orbit.energy,
        orbit.period,
        model.fingerprint(),
        &floquet,
        &out,
    )?)
}

/// Whether a stored trajectory is the one of this orbit: starts at t = 0 at `initial`, ends at
/// `period` (guards against orbit fields edited after verification).
fn trajectory_matches<const N: usize>(
    t: &DenseSolution<Phase<N>>,
    orbit: &PeriodicOrbit<N>,
) -> bool {
    t.t0() == 0.0 && t.t1() == orbit.period && *t.x0() == orbit.initial && !t.steps().is_empty()
}

/// A table at a glance: the range of each angle, the largest speed of each joint and the
/// stability verdict of the multipliers it stores.
#[derive(Clone, Debug, PartialEq)]
pub struct TableSummary {
    /// Smallest q_i over the samples, rad (unwrapped, as stored).
    pub q_min: Vec<f64>,
    /// Largest q_i over the samples, rad.
    pub q_max: Vec<f64>,
    /// Largest |q̇_i| over the samples, rad/s.
    pub qdot_abs_max: Vec<f64>,
    /// Largest modulus of a stored multiplier (1 if none is stored).
    pub max_modulus: f64,
    /// Every stored multiplier within the unit circle up to `max(STABILITY_TOL, 1e-5)`: the
    /// table keeps them as `f32`, so the tolerance of [`crate::floquet`] is widened to f32
    /// rounding.
    pub stable: bool,
}

impl TableSummary {
    /// The summary of `t`.
    pub fn of<const N: usize>(t: &OrbitTable<N>) -> Self {
        let mut q_min = vec![f64::INFINITY; N];
        let mut q_max = vec![f64::NEG_INFINITY; N];
        let mut qdot_abs_max = vec![0.0f64; N];
        for s in t.samples() {
            for i in 0..N {
                q_min[i] = q_min[i].min(s.q[i].into());
                q_max[i] = q_max[i].max(s.q[i].into());
                qdot_abs_max[i] = qdot_abs_max[i].max(f64::from(s.qd[i]).abs());
            }
        }
        let max_modulus = t
            .floquet()
            .iter()
            .map(|z| (f64::from(z[0]).powi(2) + f64::from(z[1]).powi(2)).sqrt())
            .fold(1.0, f64::max);
        Self {
            q_min,
            q_max,
            qdot_abs_max,
            max_modulus,
            stable: max_modulus <= 1.0 + STABILITY_TOL.max(1e-5),
        }
    }
}

/// Encodes a table into bytes (header + payload).
pub fn encode_table<const N: usize>(t: &OrbitTable<N>) -> Result<Vec<u8>, TableError> {
    let mut buf = vec![0u8; OrbitTable::<N>::MAX_ENCODED_LEN];
    let n = t.encode(&mut buf)?;
    buf.truncate(n);
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_count_is_checked_before_work() {
        let model = eigenorbit_firmware::model::point_mass_preset::<f64>();
        let orbit = PeriodicOrbit::<2> {
            kind: OrbitKind::Brake,
            mode: Some(1),
            class: [0, 0],
            energy: 1.0,
            period: 1.0,
            initial: Phase::at_rest(Vector::<f64, 2>::new(0.1, 0.0)),
            turning_points: vec![],
            closure_residual: 0.0,
            energy_drift: 0.0,
            floquet: Floquet {
                multipliers: vec![],
                trivial: [nalgebra::Complex::new(1.0, 0.0); 2],
                determinant: 1.0,
                max_modulus: 1.0,
                stable: true,
            },
            stable: true,
            segments: Vec::new(),
            trajectory: None,
        };
        for s in [0, 15, 1025] {
            assert!(matches!(
                to_table(&model, &orbit, s),
                Err(TabulateError::SampleCount { .. })
            ));
        }
        // An orbit whose re-integration did not close (or whose residual is NaN) gets no table.
        for r in [2.0 * CLOSURE_TOL, f64::NAN] {
            let open = PeriodicOrbit {
                closure_residual: r,
                ..orbit.clone()
            };
            assert!(open.check_closed().is_err());
            assert!(matches!(
                to_table(&model, &open, 64),
                Err(TabulateError::NotClosed(NotClosed { .. }))
            ));
        }
        assert!(orbit.check_closed().is_ok());
    }
}
