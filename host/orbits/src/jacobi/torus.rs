//! Toroidal periodic orbits by winding class α: a closed string of class α is relaxed to a
//! geodesic of the Jacobi metric ([`crate::jacobi::string`]), turned into an initial state and period,
//! refined by the engine's Newton shooting ([`crate::shooting`]) to closure ≤ 1e-10 modulo 2πα,
//! and qualified by its Floquet multipliers; several strings per class find the distinct minima,
//! and a found orbit is continued in energy (pseudo-arclength, [`crate::continuation`]).
//!
//! # From string to initial state
//! Toroidal orbits are strongly unstable (multipliers 10²–10⁴), so single shooting needs a good
//! guess. The guess comes from two converged strings, K and 2K nodes: both are cut by the same
//! section q_i = c (i the joint that turns most), the crossing point and tangent found by 8-point
//! Lagrange interpolation (error O(h⁸), far below the scheme's O(h²)), and the O(h²) error is
//! cancelled by Richardson extrapolation X = (4·X_2K − X_K)/3; likewise the traversal time.
//! The velocity is the tangent scaled to the energy, q̇ = sqrt(2(E − U)/(γ'ᵀMγ'))·γ'.

use std::f64::consts::PI;

use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::OrbitKind;

use crate::bvp::{BvpOptions, BvpPoint};
use crate::continuation::{
    self, Bifurcation, BifurcationKind, ContinuationError, ContinuationOptions, Heading,
};
use crate::jacobi::metric::{JacobiError, JacobiMetric};
use crate::jacobi::string::{
    DiscreteString, RelaxOptions, RelaxRecord, Scheme, StringError, class_offset, relax,
};
use crate::ode::{self, Dynamics, Options, Phase};
use crate::orbit::PeriodicOrbit;
use crate::shooting::{ShootingError, ShootingOptions, shoot_periodic, to_orbit};

/// Settings of the toroidal solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorusOptions {
    /// Nodes of the first, coarse relaxation from the straight string.
    pub coarse_nodes: usize,
    /// Nodes of the finer of the two strings used for the extrapolated guess (the other has half).
    /// At least 4 × `coarse_nodes` is not needed; levels double from `coarse_nodes`.
    pub fine_nodes: usize,
    /// Relaxation settings (tolerance, scheme) for every level.
    pub relax: RelaxOptions,
    /// Amplitude of the symmetry-breaking perturbation of the initial string, rad.
    pub perturbation: f64,
    /// Newton shooting settings (the engine's).
    pub shooting: ShootingOptions,
}

impl Default for TorusOptions {
    fn default() -> Self {
        Self {
            coarse_nodes: 64,
            // 512/1024 rather than 256/512: the extrapolated guess is good enough that the
            // shooting on the strongly unstable (1,1) orbit (|λ| ≈ 7e3) takes 5 Newton steps
            // instead of 15, which more than pays for the finer strings (BENCHMARKS.md, toroidal section).
            fine_nodes: 1024,
            // The coarse descent only has to reach the basin of the minimum; the finer levels
            // are polished by Newton (see `relax_class`).
            relax: RelaxOptions {
                tolerance: 1e-3,
                ..RelaxOptions::default()
            },
            perturbation: 0.3,
            shooting: ShootingOptions::default(),
        }
    }
}

/// Why no toroidal orbit was produced.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TorusError {
    /// The request is malformed (zero class, bad node counts, energy not finite).
    #[error("invalid request: {0}")]
    InvalidRequest(&'static str),
    /// The string could not be relaxed (it left the allowed region, or diverged).
    #[error("string relaxation failed: {0}")]
    Relax(#[from] StringError),
    /// The relaxation ran out of iterations.
    #[error(
        "string relaxation did not converge: residual {residual:.3e} after {iterations} iterations"
    )]
    RelaxNotConverged {
        /// Iterations done.
        iterations: usize,
        /// Relative residual reached.
        residual: f64,
    },
    /// The section used to align the strings was not crossed.
    #[error("the string does not cross the section q{joint} = {value:.6}", joint = .joint + 1)]
    NoSection {
        /// 0-based joint.
        joint: usize,
        /// Section value, rad.
        value: f64,
    },
    /// A metric evaluation failed on the guess.
    #[error("metric: {0}")]
    Metric(#[from] JacobiError),
    /// Newton shooting failed.
    #[error("shooting: {0}")]
    Shooting(#[from] ShootingError),
    /// The multiple-shooting fallback from the string failed.
    #[error("multiple shooting: {0}")]
    MultipleShooting(#[from] crate::bvp::BvpError),
    /// The continuation in energy could not start.
    #[error("continuation: {0}")]
    Continuation(#[from] ContinuationError),
    /// Integrating the refined orbit failed.
    #[error("integration: {0}")]
    Integrate(#[from] ode::IntegrateError),
    /// The refined orbit does not have the requested winding (the Newton step jumped class).
    #[error("refined orbit winds {got:?}, requested {want:?}")]
    WrongClass {
        /// Requested.
        want: Vec<i16>,
        /// Net turns of the refined orbit.
        got: Vec<f64>,
    },
}

/// The closed-string starting guess for one orbit: where the straight string starts and how it
/// is perturbed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StringStart<const N: usize> {
    /// First node of the straight string, rad.
    pub start: Vector<f64, N>,
    /// Perturbation direction (scaled by [`TorusOptions::perturbation`]), rad.
    pub direction: Vector<f64, N>,
    /// Perturbation mode (cos(2π·mode·s)); 0 = no perturbation.
    pub mode: u32,
}

impl<const N: usize> StringStart<N> {
    /// Straight from q = 0, perturbed along a fixed asymmetric direction.
    pub fn default_for(class: &[i16; N]) -> Self {
        Self {
            start: Vector::zeros(),
            direction: default_direction(class),
            mode: 1,
        }
    }
}

/// A unit direction transverse to 2πα (Gram–Schmidt of (1, −1, 1, …) against α).
fn default_direction<const N: usize>(class: &[i16; N]) -> Vector<f64, N> {
    let a = class_offset(class);
    let mut d = Vector::<f64, N>::from_fn(|i, _| if i % 2 == 0 { 1.0 } else { -0.7 });
    let an = a.norm_squared();
    if an > 0.0 {
        d -= a * (d.dot(&a) / an);
    }
    if d.norm() < 1e-9 {
        d = Vector::<f64, N>::from_fn(|i, _| if i == 0 { 1.0 } else { 0.0 });
    }
    d.normalize()
}

/// Initial state and period extrapolated from the strings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitGuess<const N: usize> {
    /// State on the section, energy exactly E.
    pub initial: Phase<N>,
    /// Period estimate, s.
    pub period: f64,
    /// Richardson-extrapolated Jacobi length of the string, J·s.
    pub length: f64,
}

/// A relaxed string pair (K/2 and K nodes) and the relaxation history of every level.
#[derive(Clone, Debug, PartialEq)]
pub struct Relaxed<const N: usize> {
    /// The string with `fine_nodes / 2` nodes.
    pub half: DiscreteString<N>,
    /// The string with `fine_nodes` nodes.
    pub fine: DiscreteString<N>,
    /// History of the coarse relaxation from the straight string (for plots and tests).
    pub coarse_history: Vec<RelaxRecord>,
    /// Snapshots of the coarse relaxation.
    pub coarse_snapshots: Vec<(usize, Vec<Vector<f64, N>>)>,
    /// Iterations per level, coarse first.
    pub iterations: Vec<(usize, usize)>,
}

/// A toroidal orbit with its geometric figures.
#[derive(Clone, Debug, PartialEq)]
pub struct ToroidalOrbit<const N: usize> {
    /// The verified periodic orbit (kind toroidal, class α).
    pub orbit: PeriodicOrbit<N>,
    /// Jacobi length of the relaxed string (extrapolated), J·s.
    pub string_length: f64,
    /// Action ∫ 2T dt over one period of the refined orbit, J·s.
    pub action: f64,
    /// Jacobi length of the refined orbit's path (polyline of dense samples, extrapolated), J·s.
    pub path_length: f64,
    /// The guess the shooting started from.
    pub guess: OrbitGuess<N>,
    /// Relaxation iterations per level (nodes, iterations).
    pub relax_iterations: Vec<(usize, usize)>,
    /// Newton iterations of the shooting.
    pub newton_iterations: usize,
}

impl<const N: usize> ToroidalOrbit<N> {
    /// A toroidal orbit that no string produced (continuation, symmetric shooting): its action
    /// and path length measured, the string figures NaN, the guess its own initial state.
    pub fn without_string(
        model: &Model<f64, N>,
        orbit: PeriodicOrbit<N>,
    ) -> Result<Self, TorusError> {
        let (action, path_length) = action_and_length(model, &orbit, 2048)?;
        Ok(Self {
            string_length: f64::NAN,
            action,
            path_length,
            guess: OrbitGuess {
                initial: orbit.initial,
                period: orbit.period,
                length: f64::NAN,
            },
            relax_iterations: Vec::new(),
            newton_iterations: 0,
            orbit: PeriodicOrbit {
                kind: OrbitKind::Toroidal,
                ..orbit
            },
        })
    }
}

fn check_class<const N: usize>(class: &[i16; N]) -> Result<(), TorusError> {
    if class.iter().all(|&a| a == 0) {
        return Err(TorusError::InvalidRequest(
            "class must have a non-zero winding",
        ));
    }
    Ok(())
}

/// Relaxes a straight string of class α from `start` at energy E, then refines the node count
/// by doubling up to `opts.fine_nodes`, relaxing at every level (each level starts from the
/// interpolated previous one, so the fine levels take few iterations).
pub fn relax_class<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    start: &StringStart<N>,
    opts: &TorusOptions,
) -> Result<Relaxed<N>, TorusError> {
    check_class(&class)?;
    if !energy.is_finite() {
        return Err(TorusError::InvalidRequest("energy must be finite"));
    }
    if opts.coarse_nodes < crate::jacobi::string::MIN_NODES
        || opts.fine_nodes < 2 * opts.coarse_nodes
        || !opts.fine_nodes.is_power_of_two()
        || !opts.coarse_nodes.is_power_of_two()
    {
        return Err(TorusError::InvalidRequest(
            "node counts must be powers of two with fine ≥ 2 × coarse ≥ 16",
        ));
    }
    let metric = JacobiMetric::new(model, energy);
    let mut s = DiscreteString::closed_straight(start.start, class, opts.coarse_nodes)?;
    if start.mode > 0 {
        s.perturb(opts.perturbation, start.mode, &start.direction);
    }
    let mut coarse_opts = opts.relax;
    coarse_opts.snapshot_every = coarse_opts.snapshot_every.or(Some(5));
    let rep = relax(&mut s, &metric, &coarse_opts)?;
    let not_conv = |r: &crate::jacobi::string::RelaxReport<N>| TorusError::RelaxNotConverged {
        iterations: r.iterations,
        residual: r.history.last().map_or(f64::NAN, |h| h.residual),
    };
    if !rep.converged {
        return Err(not_conv(&rep));
    }
    let mut iterations = vec![(opts.coarse_nodes, rep.iterations)];
    let coarse_history = rep.history;
    let coarse_snapshots = rep.snapshots;
    let mut half = s.clone();
    let mut k = opts.coarse_nodes;
    let newton = RelaxOptions {
        scheme: Scheme::Newton { dt: 1.0 },
        tolerance: 1e-10,
        ..opts.relax
    };
    while k < opts.fine_nodes {
        k *= 2;
        half = s;
        s = half.resampled(k)?;
        let r = relax(&mut s, &metric, &newton)?;
        if !r.converged {
            return Err(not_conv(&r));
        }
        iterations.push((k, r.iterations));
    }
    Ok(Relaxed {
        half,
        fine: s,
        coarse_history,
        coarse_snapshots,
        iterations,
    })
}

/// Value and derivative (per unit node index) of the 8-point Lagrange interpolant of a closed
/// string at fractional node index `x`.
fn lagrange<const N: usize>(s: &DiscreteString<N>, x: f64) -> (Vector<f64, N>, Vector<f64, N>) {
    let base = x.floor() as isize - 3;
    let xs: [f64; 8] = core::array::from_fn(|j| (base + j as isize) as f64);
    let mut val = Vector::<f64, N>::zeros();
    let mut der = Vector::<f64, N>::zeros();
    for j in 0..8 {
        let mut lj = 1.0;
        let mut dlj = 0.0;
        for m in 0..8 {
            if m == j {
                continue;
            }
            let den = xs[j] - xs[m];
            // Product rule: d/dx Π (x − x_m)/den.
            dlj = dlj * (x - xs[m]) / den + lj / den;
            lj *= (x - xs[m]) / den;
        }
        let p = s.node(base + j as isize);
        val += p * lj;
        der += p * dlj;
    }
    (val, der)
}

/// The crossing of section q_joint = c nearest to node index `near`, as (index x, point, tangent
/// dγ/ds).
fn section_crossing<const N: usize>(
    s: &DiscreteString<N>,
    joint: usize,
    c: f64,
    near: f64,
) -> Result<(f64, Vector<f64, N>, Vector<f64, N>), TorusError> {
    let k = s.intervals() as isize;
    let f = |i: isize| s.node(i)[joint] - c;
    let centre = near.round() as isize;
    let mut best: Option<isize> = None;
    for d in 0..=(k / 2) {
        for i in [centre + d, centre - d - 1] {
            if f(i) == 0.0 || f(i) * f(i + 1) < 0.0 {
                best = Some(i);
                break;
            }
        }
        if best.is_some() {
            break;
        }
    }
    let i = best.ok_or(TorusError::NoSection { joint, value: c })?;
    // Bisection then Newton on the interpolant in [i, i+1].
    let (mut a, mut b) = (i as f64, i as f64 + 1.0);
    let g = |x: f64| lagrange(s, x).0[joint] - c;
    let (mut ga, _) = (g(a), g(b));
    for _ in 0..60 {
        let m = 0.5 * (a + b);
        let gm = g(m);
        if gm == 0.0 {
            a = m;
            b = m;
            break;
        }
        if (gm < 0.0) == (ga < 0.0) {
            a = m;
            ga = gm;
        } else {
            b = m;
        }
    }
    let x = 0.5 * (a + b);
    let (p, d) = lagrange(s, x);
    Ok((x, p, d * s.intervals() as f64))
}

/// The Richardson-extrapolated initial state and period from a relaxed pair.
pub fn guess_from_strings<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    relaxed: &Relaxed<N>,
) -> Result<OrbitGuess<N>, TorusError> {
    let metric = JacobiMetric::new(model, energy);
    let Some(class) = (match relaxed.fine.ends() {
        crate::jacobi::string::Ends::Closed { class } => Some(class),
        crate::jacobi::string::Ends::Fixed => None,
    }) else {
        return Err(TorusError::InvalidRequest("strings must be closed"));
    };
    let joint = (0..N).max_by_key(|&i| class[i].unsigned_abs()).unwrap_or(0);
    let c = relaxed.fine.nodes()[0][joint];
    let (_, p_fine, t_fine) = section_crossing(&relaxed.fine, joint, c, 0.0)?;
    let (_, p_half, t_half) = section_crossing(&relaxed.half, joint, c, 0.0)?;
    let rich = |h: Vector<f64, N>, f: Vector<f64, N>| (f * 4.0 - h) / 3.0;
    let q0 = rich(p_half, p_fine);
    let tangent = rich(t_half, t_fine);
    let qd0 = metric.velocity_from_tangent(&q0, &tangent)?;
    let t_f = relaxed.fine.traversal_time(&metric)?;
    let t_h = relaxed.half.traversal_time(&metric)?;
    let l_f = relaxed.fine.jacobi_length(&metric);
    let l_h = relaxed.half.jacobi_length(&metric);
    Ok(OrbitGuess {
        initial: Phase::new(q0, qd0),
        period: (4.0 * t_f - t_h) / 3.0,
        length: (4.0 * l_f - l_h) / 3.0,
    })
}

/// Action ∫2T dt and Jacobi path length of an orbit from its dense output (`samples` chords and
/// half as many, Richardson-extrapolated; trapezoid for the action, which is spectrally accurate
/// for a periodic integrand).
pub fn action_and_length<const N: usize>(
    model: &Model<f64, N>,
    orbit: &PeriodicOrbit<N>,
    samples: usize,
) -> Result<(f64, f64), TorusError> {
    let m = model.frictionless();
    let sys = Dynamics { model: &m };
    let sol = ode::integrate_dense(
        &sys,
        0.0,
        orbit.initial,
        orbit.period,
        &Options::with_tol(crate::orbit::VERIFY_TOL),
    )?;
    let metric = JacobiMetric::new(&m, orbit.energy);
    let dt = orbit.period / samples as f64;
    let pts: Vec<Phase<N>> = (0..=samples).map(|k| sol.eval(k as f64 * dt)).collect();
    let action = pts[..samples]
        .iter()
        .map(|x| m.kinetic_energy(&x.q, &x.qd) * 2.0)
        .sum::<f64>()
        * dt;
    let q: Vec<Vector<f64, N>> = pts.iter().map(|x| x.q).collect();
    let l_fine = metric.polyline_length(&q);
    let q_half: Vec<Vector<f64, N>> = q.iter().step_by(2).copied().collect();
    let l_half = metric.polyline_length(&q_half);
    Ok((action, (4.0 * l_fine - l_half) / 3.0))
}

/// Net turns per joint of the orbit over one period (should be the class α).
pub fn winding<const N: usize>(
    orbit: &PeriodicOrbit<N>,
    model: &Model<f64, N>,
) -> Result<Vector<f64, N>, TorusError> {
    let m = model.frictionless();
    let end = ode::integrate(
        &Dynamics { model: &m },
        0.0,
        orbit.initial,
        orbit.period,
        &Options::with_tol(crate::orbit::VERIFY_TOL),
    )?;
    Ok((end.x.q - orbit.initial.q) / (2.0 * PI))
}

/// Shoots from a guess and qualifies the result (class check, action, path length).
pub fn refine<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    guess: OrbitGuess<N>,
    opts: &TorusOptions,
) -> Result<ToroidalOrbit<N>, TorusError> {
    let sol = shoot_periodic(
        model,
        energy,
        class,
        guess.initial,
        guess.period,
        &opts.shooting,
    )?;
    let orbit = to_orbit(model, OrbitKind::Toroidal, class, energy, &sol)?;
    qualified(model, class, orbit, guess, sol.iterations)
}

/// A refined orbit checked for its class, with its action and path length.
fn qualified<const N: usize>(
    model: &Model<f64, N>,
    class: [i16; N],
    orbit: PeriodicOrbit<N>,
    guess: OrbitGuess<N>,
    newton_iterations: usize,
) -> Result<ToroidalOrbit<N>, TorusError> {
    let w = winding(&orbit, model)?;
    if (0..N).any(|i| (w[i] - f64::from(class[i])).abs() > 1e-6) {
        return Err(TorusError::WrongClass {
            want: class.to_vec(),
            got: w.iter().copied().collect(),
        });
    }
    let (action, path_length) = action_and_length(model, &orbit, 2048)?;
    Ok(ToroidalOrbit {
        orbit,
        string_length: guess.length,
        action,
        path_length,
        guess,
        relax_iterations: Vec::new(),
        newton_iterations,
    })
}

/// The multiple-shooting guess along a relaxed string: `segments` states at equal times of
/// its traversal (time by [`JacobiMetric::chord_time`] chord by chord, q and the tangent
/// interpolated linearly between nodes, q̇ the tangent scaled to the energy) and its
/// traversal time as the period. Unlike one initial state, it carries no growth of the
/// guess's error by the orbit's multipliers over the period.
pub fn string_segments<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    string: &DiscreteString<N>,
    segments: usize,
) -> Result<BvpPoint<N>, TorusError> {
    if segments == 0 {
        return Err(TorusError::InvalidRequest("at least one segment"));
    }
    let metric = JacobiMetric::new(model, energy);
    let mut t = vec![0.0];
    for dt in string.chord_times(&metric)? {
        t.push(t[t.len() - 1] + dt);
    }
    let period = t[t.len() - 1];
    let k = string.intervals();
    let mut states = Vec::with_capacity(segments);
    for j in 0..segments {
        let tj = period * j as f64 / segments as f64;
        let i = t.partition_point(|&x| x <= tj).clamp(1, k) - 1;
        let w = if t[i + 1] > t[i] {
            (tj - t[i]) / (t[i + 1] - t[i])
        } else {
            0.0
        };
        let q = string.node(i as isize) * (1.0 - w) + string.node(i as isize + 1) * w;
        let i1 = (i + 1) % k;
        let tangent = string.tangent(i) * (1.0 - w) + string.tangent(i1) * w;
        states.push(Phase::new(q, metric.velocity_from_tangent(&q, &tangent)?));
    }
    Ok(BvpPoint {
        states,
        period,
        energy,
    })
}

/// Segments of the multiple-shooting fallback of [`toroidal_orbit`].
pub const FALLBACK_SEGMENTS: usize = 8;

/// Multiple shooting from the string's segments ([`string_segments`]), verified by segments
/// when a one-period re-integration cannot close (see [`crate::bvp::to_orbit`]).
fn refine_segments<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    relaxed: &Relaxed<N>,
    guess: OrbitGuess<N>,
    opts: &TorusOptions,
) -> Result<ToroidalOrbit<N>, TorusError> {
    let start = string_segments(model, energy, &relaxed.fine, FALLBACK_SEGMENTS)?;
    let bopts = BvpOptions {
        segments: FALLBACK_SEGMENTS,
        tol: opts.shooting.tol,
        ..BvpOptions::default()
    };
    let sol = crate::bvp::solve_periodic(model, energy, class, &start, &bopts)?;
    let orbit = crate::bvp::to_orbit(model, OrbitKind::Toroidal, class, &sol)?;
    qualified(model, class, orbit, guess, sol.iterations)
}

/// One toroidal orbit of class α at energy E from one starting string: single shooting from
/// the extrapolated guess, and where that fails or does not verify (strongly unstable orbits,
/// |λ| ≳ 10⁴), multiple shooting from segments along the string.
pub fn toroidal_orbit<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    start: &StringStart<N>,
    opts: &TorusOptions,
) -> Result<ToroidalOrbit<N>, TorusError> {
    let relaxed = relax_class(model, energy, class, start, opts)?;
    let guess = guess_from_strings(model, energy, &relaxed)?;
    let mut t = match refine(model, energy, class, guess, opts) {
        Ok(t) if t.orbit.closure_residual <= crate::bvp::SEGMENT_VERIFY_ABOVE => t,
        first => match (
            refine_segments(model, energy, class, &relaxed, guess, opts),
            first,
        ) {
            (Ok(t), _) => t,
            // The one-period orbit that did not verify is still the better answer than none.
            (Err(_), Ok(t)) => t,
            (Err(_), Err(e)) => return Err(e),
        },
    };
    t.relax_iterations = relaxed.iterations;
    Ok(t)
}

/// One toroidal orbit of class α at energy E: from the straight string through q = 0, or, if that
/// fails (e.g. just above the class threshold, where the perturbed string leaves U < E), from
/// the other [`default_starts`] in turn. The error of the first attempt if none succeeds.
pub fn first_orbit<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    opts: &TorusOptions,
) -> Result<ToroidalOrbit<N>, TorusError> {
    let first = match toroidal_orbit(
        model,
        energy,
        class,
        &StringStart::default_for(&class),
        opts,
    ) {
        Ok(t) => return Ok(t),
        Err(err) => err,
    };
    for st in default_starts(&class) {
        if let Ok(t) = toroidal_orbit(model, energy, class, &st, opts) {
            return Ok(t);
        }
    }
    Err(first)
}

/// The starting strings [`toroidal_orbits`] tries: straight strings from every corner of
/// {0, π}ᴺ, unperturbed (→ the best symmetric geodesic through that fixed point of q → −q) and
/// perturbed both ways along a transverse direction, in modes 1 and 2.
pub fn default_starts<const N: usize>(class: &[i16; N]) -> Vec<StringStart<N>> {
    let dir = default_direction(class);
    let mut out = Vec::new();
    for corner in 0..(1usize << N) {
        let start = Vector::<f64, N>::from_fn(|i, _| if corner >> i & 1 == 1 { PI } else { 0.0 });
        out.push(StringStart {
            start,
            direction: dir,
            mode: 0,
        });
        for (sign, mode) in [(1.0, 1), (-1.0, 1), (1.0, 2)] {
            out.push(StringStart {
                start,
                direction: dir * sign,
                mode,
            });
        }
    }
    out
}

/// Whether two orbits of one class and energy are the same periodic orbit: equal periods and
/// the initial point of one lies on the path of the other (angles modulo 2π).
pub fn same_orbit<const N: usize>(
    model: &Model<f64, N>,
    a: &PeriodicOrbit<N>,
    b: &PeriodicOrbit<N>,
    tol: f64,
) -> bool {
    if (a.period - b.period).abs() > tol * a.period.max(1.0) * 10.0 {
        return false;
    }
    let m = model.frictionless();
    let Ok(sol) = ode::integrate_dense(
        &Dynamics { model: &m },
        0.0,
        b.initial,
        b.period,
        &Options::with_tol(1e-11),
    ) else {
        return false;
    };
    let samples = 2048;
    let wrap = |x: f64| {
        let y = x.rem_euclid(2.0 * PI);
        y.min(2.0 * PI - y)
    };
    let mut best = f64::INFINITY;
    for k in 0..samples {
        let x = sol.eval(b.period * k as f64 / samples as f64);
        let d = (0..N)
            .map(|i| wrap(x.q[i] - a.initial.q[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        best = best.min(d);
    }
    // The path is sampled at ~T/2048; a point on it is within half a sample step of a sample.
    let step = a.initial.qd.norm() * b.period / samples as f64;
    best <= step + tol
}

/// All distinct toroidal orbits of class α found from the given starting strings, sorted by
/// action (the global minimum first). Starts that fail are skipped; the errors are returned
/// alongside so callers can report them.
pub fn toroidal_orbits<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    starts: &[StringStart<N>],
    opts: &TorusOptions,
) -> (Vec<ToroidalOrbit<N>>, Vec<TorusError>) {
    let mut found: Vec<ToroidalOrbit<N>> = Vec::new();
    let mut errors = Vec::new();
    for st in starts {
        match toroidal_orbit(model, energy, class, st, opts) {
            Ok(t) => {
                if !found
                    .iter()
                    .any(|f| same_orbit(model, &t.orbit, &f.orbit, 1e-6))
                {
                    found.push(t);
                }
            }
            Err(e) => errors.push(e),
        }
    }
    found.sort_by(|a, b| a.action.total_cmp(&b.action));
    (found, errors)
}

/// Every distinct orbit of class α (or −α, reversed into α) at energy E that the solvers find:
/// the strings from every default start ([`toroidal_orbits`]) and the symmetric shooting
/// ([`crate::symmetric`]), which finds the time-reversal-symmetric orbits of higher action that
/// no string relaxes to; sorted by action. The errors of the starts that failed alongside.
pub fn class_orbits<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    class: [i16; N],
    opts: &TorusOptions,
) -> (Vec<ToroidalOrbit<N>>, Vec<TorusError>) {
    let (mut found, mut errors) =
        toroidal_orbits(model, energy, class, &default_starts(&class), opts);
    let sym = crate::symmetric::SymmetricOptions {
        max_winding: class.iter().map(|a| a.abs()).max().unwrap_or(0),
        ..crate::symmetric::SymmetricOptions::default()
    };
    let rev = class.map(|a| -a);
    if let Ok(rep) = crate::symmetric::symmetric_search(model, energy, &sym, &mut |_, _| {}) {
        {
            for f in rep.orbits {
                // Reversed in time, an orbit of −α is one of α.
                let o = if f.orbit.class == class {
                    f.orbit
                } else if f.orbit.class == rev {
                    match f.orbit.reversed(model) {
                        Ok(o) => o,
                        Err(e) => {
                            errors.push(e.into());
                            continue;
                        }
                    }
                } else {
                    continue;
                };
                if found.iter().any(|t| same_orbit(model, &o, &t.orbit, 1e-6)) {
                    continue;
                }
                match ToroidalOrbit::without_string(model, o) {
                    Ok(t) => found.push(t),
                    Err(e) => errors.push(e),
                }
            }
        }
    }
    found.sort_by(|a, b| a.action.total_cmp(&b.action));
    (found, errors)
}

/// How the energy continuation of a toroidal family ended.
#[derive(Clone, Debug, PartialEq)]
pub enum TorusFamilyEnd {
    /// The target energy was reached.
    Reached,
    /// The family did not reach the target: it folded back (`singular`: a multiplier pair at
    /// +1 where dE/ds = 0, located by bisection on the arclength; the continuation went on along
    /// the branch until it left the energy interval on the start's side) or it ended (the
    /// corrector failed at the smallest step, or the orbit became too unstable to resolve).
    Stopped {
        /// For a fold: its energy, the family's extreme toward the target; otherwise the energy
        /// of the last branch point, J.
        last_energy: f64,
        /// The next requested energy beyond it (not reached), J.
        failed_energy: f64,
        /// Whether the end is a fold.
        singular: bool,
        /// What happened, in words.
        reason: String,
    },
}

impl std::fmt::Display for TorusFamilyEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TorusFamilyEnd::Reached => write!(f, "target energy reached"),
            TorusFamilyEnd::Stopped {
                last_energy,
                failed_energy,
                singular,
                reason,
            } => write!(
                f,
                "{} at E = {last_energy:.9} J (not reached: {failed_energy:.9} J; {reason})",
                if *singular { "fold" } else { "family ends" }
            ),
        }
    }
}

/// A toroidal family continued in energy.
#[derive(Clone, Debug, PartialEq)]
pub struct TorusFamily<const N: usize> {
    /// The first orbit, then the orbits at the requested energies in arclength order (after a
    /// fold the energies turn back: the orbits stay on the one branch).
    pub orbits: Vec<ToroidalOrbit<N>>,
    /// Folds, branch points and period doublings along the branch.
    pub bifurcations: Vec<Bifurcation<N>>,
    /// How it ended.
    pub end: TorusFamilyEnd,
}

/// Pseudo-arclength continuation ([`crate::continuation`]) of a toroidal orbit in energy toward
/// `target` (J), with the orbits solved exactly at the `steps` energies E₀ + k(target − E₀)/steps.
/// A fold does not switch branch: the continuation follows the family around it (and reports
/// it); it stops when the energy leaves the interval between E₀ and the target.
pub fn continue_family<const N: usize>(
    model: &Model<f64, N>,
    first: ToroidalOrbit<N>,
    target: f64,
    steps: usize,
    opts: &TorusOptions,
) -> Result<TorusFamily<N>, TorusError> {
    if !(target.is_finite()) || steps == 0 {
        return Err(TorusError::InvalidRequest(
            "target energy finite and steps ≥ 1",
        ));
    }
    let class = first.orbit.class;
    let e0 = first.orbit.energy;
    let h = (target - e0) / steps as f64;
    let targets: Vec<f64> = (1..=steps)
        .map(|k| {
            if k == steps {
                target
            } else {
                e0 + h * k as f64
            }
        })
        .collect();
    let (lo, hi) = (e0.min(target), e0.max(target));
    let copts = ContinuationOptions {
        e_min: lo - 1e-9 * lo.abs().max(1.0),
        e_max: hi + 1e-9 * hi.abs().max(1.0),
        exact: BvpOptions {
            tol: opts.shooting.tol,
            ..BvpOptions::default()
        },
        ..ContinuationOptions::default()
    };
    let start = BvpPoint::from_trajectory(
        model,
        first.orbit.initial,
        first.orbit.period,
        copts.corrector.segments,
        1e-12,
    )
    .map_err(|e| TorusError::Continuation(ContinuationError::Start(e)))?;
    let heading = if target >= e0 {
        Heading::Up
    } else {
        Heading::Down
    };
    let fam = continuation::continue_family(
        model,
        class,
        &start,
        heading,
        &targets,
        &copts,
        &mut |_, _| {},
    )?;
    let mut orbits = vec![first];
    for o in fam.orbits {
        if o.closure_residual > 1e-10 {
            continue;
        }
        orbits.push(ToroidalOrbit::without_string(model, o)?);
    }
    let reached = orbits
        .last()
        .is_some_and(|o| (o.orbit.energy - target).abs() <= 1e-12 * target.abs().max(1.0));
    let fold = fam
        .bifurcations
        .iter()
        .find(|b| b.kind == BifurcationKind::Fold);
    let end = if reached {
        TorusFamilyEnd::Reached
    } else {
        let beyond = |e: f64| if target >= e0 { e } else { -e };
        let extreme = match fold {
            Some(b) => b.energy(),
            None => fam
                .points
                .last()
                .map_or(e0, crate::continuation::FamilyPoint::energy),
        };
        let failed = targets
            .iter()
            .copied()
            .find(|&e| beyond(e) > beyond(extreme))
            .unwrap_or(target);
        TorusFamilyEnd::Stopped {
            last_energy: extreme,
            failed_energy: failed,
            singular: fold.is_some(),
            reason: match fold {
                Some(b) => format!(
                    "the family turns back at T = {:.6} s and was followed to {}",
                    b.period(),
                    fam.end
                ),
                None => fam.end.to_string(),
            },
        }
    };
    Ok(TorusFamily {
        orbits,
        bifurcations: fam.bifurcations,
        end,
    })
}

/// The lowest energy at which an orbit of class α can exist, J: a closed curve of class α
/// crosses every hypersurface q_i ≡ π (mod 2π) with α_i ≠ 0, and the motion stays in U ≤ E,
/// so E must exceed max_i min_{q : q_i = π} U(q). This is a necessary condition (a lower bound):
/// above it the class may still be empty, below it certainly is. With every α_i ≠ 0 for a
/// point-mass double pendulum it is the "one joint rotating" pass, well below U_max for α_1 = 0.
///
/// The inner minimum is found on a 24-point grid per free joint refined by a shrinking
/// coordinate search (N ≤ 3 keeps this below ~10⁴ potential evaluations).
pub fn class_threshold<const N: usize>(model: &Model<f64, N>, class: &[i16; N]) -> f64 {
    let mut worst = f64::NEG_INFINITY;
    for i in (0..N).filter(|&i| class[i] != 0) {
        let free: Vec<usize> = (0..N).filter(|&j| j != i).collect();
        let u = |q: &Vector<f64, N>| model.potential_energy(q);
        let mut best_q = Vector::<f64, N>::zeros();
        best_q[i] = PI;
        let mut best = u(&best_q);
        // Grid over the free joints.
        let g = 24usize;
        let total = g.pow(free.len() as u32);
        for idx in 0..total {
            let mut q = Vector::<f64, N>::zeros();
            q[i] = PI;
            let mut r = idx;
            for &j in &free {
                q[j] = -PI + 2.0 * PI * (r % g) as f64 / g as f64;
                r /= g;
            }
            let v = u(&q);
            if v < best {
                best = v;
                best_q = q;
            }
        }
        // Coordinate search with a shrinking step.
        let mut step = PI / g as f64;
        while step > 1e-10 {
            let mut improved = false;
            for &j in &free {
                for s in [step, -step] {
                    let mut q = best_q;
                    q[j] += s;
                    let v = u(&q);
                    if v < best {
                        best = v;
                        best_q = q;
                        improved = true;
                    }
                }
            }
            if !improved {
                step *= 0.5;
            }
        }
        worst = worst.max(best);
    }
    worst
}
