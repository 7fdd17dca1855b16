//! The orbit atlas of one model over an energy grid: per energy every brake, disk and toroidal
//! orbit the solvers find, with period, action, stability, the family it belongs to and the
//! bifurcations of the families — in records that can be written, read back and merged, so an
//! interrupted atlas continues where it stopped. Parallelism, files and figures are the tool's.
//!
//! # Two stages
//! 1. Families (once, over the whole grid): the brake families of every mode continued by
//!    pseudo-arclength with their bifurcations, and the families born there by branch switching
//!    ([`crate::disk::families_from_brake`]), with their orbits solved at every grid energy.
//! 2. Slices (one per energy, independent): the toroidal classes with |α_i| ≤ `max_winding`
//!    (or the classes asked for) above their existence bound, one of α and −α, which are time
//!    reversals of each other: the least-action orbit from the string relaxation
//!    ([`crate::jacobi::torus::first_orbit`]); every time-reversal-symmetric orbit of every
//!    class — brake, disk and toroidal, the higher-action ones included — by symmetric shooting
//!    ([`crate::symmetric`]); and the section search ([`crate::search`]), which finds
//!    asymmetric orbits no family reaches.
//!
//! Brake orbits of the normal-mode families carry their mode; a brake orbit that the searches
//! find off those families (a resonant one of longer period, say) has none.
//!
//! Only primitive orbits are kept (a k-fold traversal of a shorter orbit is not an orbit of its
//! own: [`crate::classify::Shape::cover`]). Merging deduplicates by (kind, class up to sign,
//! period, action) to 1e-6 relative: the symmetric images of an orbit (q → −q, time reversal,
//! phase) share all of them.
//!
//! # The Seifert count
//! Below the first critical energy (the lowest potential of an equilibrium other than the
//! hanging rest: [`critical_energies`]) the energy surface is a sphere and an N-link chain has
//! at least N distinct brake orbits (Seifert's conjecture, proven for this class of systems);
//! [`Slice::brake_count`] is the count the atlas reports against that bound.

use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::OrbitKind;
use serde::{Deserialize, Serialize};

use nalgebra::Complex;

use crate::bvp::BvpOptions;
use crate::classify::shape;
use crate::continuation::{BifurcationKind, ContinuationOptions};
use crate::disk::{DiskError, Tagged, families_from_brake};
use crate::floquet::Floquet;
use crate::jacobi::torus::{TorusOptions, class_threshold, first_orbit};
use crate::ode::Phase;
use crate::orbit::{OrbitRecord, PeriodicOrbit};
use crate::search::{SearchOptions, search};
use crate::symmetric::{SymmetricOptions, corners, symmetric_search};

/// Settings of an atlas.
#[derive(Clone, Debug, PartialEq)]
pub struct AtlasOptions {
    /// Brake families (and the families born on them).
    pub brake: bool,
    /// Disk orbits: branch switching on the brake families and the search.
    pub disk: bool,
    /// Toroidal classes.
    pub toroidal: bool,
    /// Largest |α_i| of the toroidal classes.
    pub max_winding: i16,
    /// Only these toroidal classes (each one of ±α; empty: every class with |α_i| ≤
    /// `max_winding`).
    pub toroidal_classes: Vec<Vec<i16>>,
    /// Starts of the section search per energy (0: no search).
    pub search_starts: usize,
    /// Directions per corner of the symmetric shooting (0: none).
    pub symmetric_directions: usize,
    /// Generations of branch switching.
    pub depth: usize,
}

impl Default for AtlasOptions {
    fn default() -> Self {
        Self {
            brake: true,
            disk: true,
            toroidal: true,
            max_winding: 2,
            toroidal_classes: Vec::new(),
            search_starts: 64,
            symmetric_directions: SymmetricOptions::default().directions,
            depth: 1,
        }
    }
}

impl AtlasOptions {
    /// The toroidal classes of an N-link atlas, each as the representative of ±α whose first
    /// non-zero entry is positive; a requested class of another length is skipped.
    pub fn classes<const N: usize>(&self) -> Vec<[i16; N]> {
        if self.toroidal_classes.is_empty() {
            return classes::<N>(self.max_winding);
        }
        let mut out: Vec<[i16; N]> = Vec::new();
        for c in &self.toroidal_classes {
            if let Ok(c) = <[i16; N]>::try_from(c.as_slice()) {
                let c = canonical_class(&c);
                if c.iter().any(|&a| a != 0) && !out.contains(&c) {
                    out.push(c);
                }
            }
        }
        out
    }

    /// Whether an orbit of `kind` and `class` belongs in the atlas.
    fn wants<const N: usize>(
        &self,
        kind: OrbitKind,
        class: &[i16; N],
        classes: &[[i16; N]],
    ) -> bool {
        match kind {
            OrbitKind::Brake => self.brake,
            OrbitKind::Disk => self.disk,
            OrbitKind::Toroidal => self.toroidal && classes.contains(&canonical_class(class)),
        }
    }
}

/// The representative of ±α whose first non-zero entry is positive (α and −α are time
/// reversals of each other).
pub fn canonical_class<const N: usize>(class: &[i16; N]) -> [i16; N] {
    if class.iter().find(|&&a| a != 0).is_some_and(|&a| a < 0) {
        class.map(|a| -a)
    } else {
        *class
    }
}

/// The potentials of the chain's equilibria other than the hanging rest, ascending, J: the
/// configurations with every q_i ∈ {0, π} (each link vertical; the only critical points of U).
/// The first is the first critical energy, below which the Seifert count holds.
pub fn critical_energies<const N: usize>(model: &Model<f64, N>) -> Vec<f64> {
    let mut u: Vec<f64> = corners(model, f64::INFINITY)
        .iter()
        .filter(|c| c.iter().any(|&q| q != 0.0))
        .map(|c| model.potential_energy(c))
        .collect();
    u.sort_by(f64::total_cmp);
    u
}

/// How an atlas orbit was found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// On family `index` of the families stage.
    Family {
        /// Index into the atlas's families.
        index: usize,
    },
    /// The toroidal solver (string relaxation, then shooting) for its class.
    Toroidal,
    /// Symmetric shooting between fixed points of q → −q with time reversal.
    Symmetric,
    /// The section search.
    Search,
}

/// One orbit of the atlas.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AtlasOrbit {
    /// The orbit's record (kind, class, energy, period, multipliers, stability, closure).
    pub orbit: OrbitRecord,
    /// Action ∫2T dt, J·s.
    pub action: f64,
    /// Largest multiplier modulus.
    pub max_modulus: f64,
    /// Closure of the independent re-integration (by segments for strongly unstable orbits)
    /// within 1e-10.
    pub verified: bool,
    /// How it was found.
    pub source: Source,
    /// q at 64 evenly spaced times (for galleries), one `Vec` of N angles per sample.
    pub path: Vec<Vec<f64>>,
}

impl AtlasOrbit {
    /// The record of `o` with its shape figures; `None` when its shape cannot be computed or it
    /// is a k-fold traversal of a shorter orbit (not an orbit of its own).
    pub fn of<const N: usize>(
        model: &Model<f64, N>,
        o: &PeriodicOrbit<N>,
        source: Source,
    ) -> Option<Self> {
        let sh = shape(model, o).ok()?;
        if sh.cover != 1 {
            return None;
        }
        let step = (sh.samples.len() / 64).max(1);
        Some(Self {
            orbit: o.record(),
            action: sh.action,
            max_modulus: o.floquet.max_modulus,
            verified: o.closure_residual <= 1e-10,
            source,
            path: sh
                .samples
                .iter()
                .step_by(step)
                .map(|x| x.q.iter().copied().collect())
                .collect(),
        })
    }

    /// The orbit again from its record: re-verified from the initial state and period (the
    /// multipliers are the record's); `None` for a record of another N or kind.
    pub fn to_orbit<const N: usize>(&self, model: &Model<f64, N>) -> Option<PeriodicOrbit<N>> {
        let r = &self.orbit;
        let kind = OrbitKind::ALL
            .into_iter()
            .find(|k| k.to_string() == r.kind)?;
        let class: [i16; N] = r.class.clone().try_into().ok()?;
        let state = |p: &crate::orbit::PhaseRecord| {
            Phase::<N>::from_slice(&[p.q.clone(), p.qdot.clone()].concat())
        };
        let x0 = state(&r.initial_state)?;
        let segments: Vec<Phase<N>> = r.segments.iter().map(state).collect::<Option<_>>()?;
        let fl = Floquet {
            multipliers: r.floquet.iter().map(|z| Complex::new(z[0], z[1])).collect(),
            trivial: [Complex::new(1.0, 0.0); 2],
            determinant: r.monodromy_determinant,
            max_modulus: self.max_modulus,
            stable: r.stable,
        };
        if segments.len() > 1 && segments[0] == x0 {
            PeriodicOrbit::verified_segments(
                model, kind, r.mode, class, r.energy, r.period, &segments, fl,
            )
            .ok()
        } else {
            PeriodicOrbit::verified(model, kind, r.mode, class, r.energy, r.period, x0, fl).ok()
        }
    }

    /// Same orbit as `other` by (kind, class up to sign, period, action) to `rel`.
    pub fn same_as(&self, other: &AtlasOrbit, rel: f64) -> bool {
        let neg: Vec<i16> = other.orbit.class.iter().map(|a| -a).collect();
        self.orbit.kind == other.orbit.kind
            && (self.orbit.class == other.orbit.class || self.orbit.class == neg)
            && (self.orbit.period - other.orbit.period).abs() <= rel * self.orbit.period
            && (self.action - other.action).abs() <= rel * self.action.abs().max(1e-9)
    }
}

/// One bifurcation of the families stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AtlasBifurcation {
    /// Index of the family it lies on.
    pub family: usize,
    /// `fold`, `branch_point` or `period_doubling`.
    pub kind: String,
    /// Energy, J.
    pub energy: f64,
    /// Period, s.
    pub period: f64,
    /// Stability before and after along the family.
    pub stable_before: bool,
    /// Stability after.
    pub stable_after: bool,
}

/// A family of the families stage, summarised.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AtlasFamily {
    /// Index.
    pub index: usize,
    /// Kind of its orbits.
    pub kind: String,
    /// `brake mode K` or `<kind> of family P at E J`.
    pub origin: String,
    /// Why its continuation stopped.
    pub end: String,
    /// (energy, period, stable) at every continuation point (the bifurcation diagram's line).
    pub branch: Vec<(f64, f64, bool)>,
}

/// The families stage: summaries, bifurcations, and the family orbits at each grid energy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FamiliesStage {
    /// The families.
    pub families: Vec<AtlasFamily>,
    /// Their bifurcations.
    pub bifurcations: Vec<AtlasBifurcation>,
    /// Family orbits per grid energy (same order as the grid).
    pub orbits: Vec<Vec<AtlasOrbit>>,
}

/// One energy of the atlas.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Slice {
    /// Energy, J.
    pub energy: f64,
    /// The orbits found at it (families stage merged in by [`merge`]).
    pub orbits: Vec<AtlasOrbit>,
    /// (starts, distinct orbits) of the search.
    pub coverage: Vec<(usize, usize)>,
    /// Toroidal classes tried and why they failed, if they did.
    pub failures: Vec<String>,
}

impl Slice {
    /// Number of distinct brake orbits (the Seifert count).
    pub fn brake_count(&self) -> usize {
        self.orbits
            .iter()
            .filter(|o| o.orbit.kind == OrbitKind::Brake.to_string() && o.verified)
            .count()
    }
}

/// The toroidal classes with |α_i| ≤ `max`, one of each ±α pair (first non-zero entry > 0).
pub fn classes<const N: usize>(max: i16) -> Vec<[i16; N]> {
    let span = (2 * max + 1) as usize;
    let mut out = Vec::new();
    for idx in 0..span.pow(N as u32) {
        let mut c = [0i16; N];
        let mut r = idx;
        for a in c.iter_mut() {
            *a = (r % span) as i16 - max;
            r /= span;
        }
        if c.iter().find(|&&a| a != 0).is_some_and(|&a| a > 0) {
            out.push(c);
        }
    }
    out
}

/// The families stage over the grid `energies` (J).
pub fn families_stage<const N: usize>(
    model: &Model<f64, N>,
    energies: &[f64],
    opts: &AtlasOptions,
) -> Result<FamiliesStage, DiskError> {
    let mut stage = FamiliesStage {
        families: Vec::new(),
        bifurcations: Vec::new(),
        orbits: vec![Vec::new(); energies.len()],
    };
    let e_hi = energies.iter().copied().fold(0.0, f64::max);
    let m = model.frictionless();
    if !opts.brake || e_hi <= 0.0 {
        return Ok(stage);
    }
    let depth = if opts.disk { opts.depth } else { 0 };
    let fams: Vec<Tagged<N>> = families_from_brake(
        &m,
        e_hi.min(m.potential_max()),
        energies,
        depth,
        &ContinuationOptions::default(),
        &mut |_| {},
    )?;
    for (k, f) in fams.iter().enumerate() {
        stage.families.push(AtlasFamily {
            index: k,
            kind: f.kind().to_string(),
            origin: f.origin.to_string(),
            end: f.family.end.to_string(),
            branch: f
                .family
                .points
                .iter()
                .map(|p| (p.energy(), p.period(), p.stable))
                .collect(),
        });
        for b in &f.family.bifurcations {
            stage.bifurcations.push(AtlasBifurcation {
                family: k,
                kind: match b.kind {
                    BifurcationKind::Fold => "fold",
                    BifurcationKind::BranchPoint => "branch_point",
                    BifurcationKind::PeriodDoubling => "period_doubling",
                }
                .to_string(),
                energy: b.energy(),
                period: b.period(),
                stable_before: b.stable_before,
                stable_after: b.stable_after,
            });
        }
        for o in &f.family.orbits {
            if let Some(i) = energies.iter().position(|&e| e == o.energy)
                && let Some(r) = AtlasOrbit::of(&m, o, Source::Family { index: k })
                && !stage.orbits[i].iter().any(|x| x.same_as(&r, 1e-6))
            {
                stage.orbits[i].push(r);
            }
        }
    }
    Ok(stage)
}

/// The string settings of the atlas: the defaults with the relaxation of each level capped at
/// [`ATLAS_RELAX_ITERATIONS`] — a string that converges does so in ≤ 150 iterations
/// (BENCHMARKS.md, toroidal section); one that does not (a class just above its threshold, a
/// string leaving U < E) would otherwise take the default 2000 before failing — and the single
/// shooting capped at [`ATLAS_SHOOTING_ITERATIONS`]: an orbit it reaches it reaches in a few,
/// and a strongly unstable one goes on to multiple shooting from the string
/// ([`crate::jacobi::torus::toroidal_orbit`]) instead of spending 30 first.
pub fn torus_options() -> TorusOptions {
    let d = TorusOptions::default();
    TorusOptions {
        relax: crate::jacobi::string::RelaxOptions {
            max_iterations: ATLAS_RELAX_ITERATIONS,
            ..d.relax
        },
        shooting: crate::shooting::ShootingOptions {
            max_iter: ATLAS_SHOOTING_ITERATIONS,
            ..d.shooting
        },
        ..d
    }
}

/// Iterations per relaxation level in the atlas ([`torus_options`]).
pub const ATLAS_RELAX_ITERATIONS: usize = 300;

/// Single-shooting iterations in the atlas ([`torus_options`]).
pub const ATLAS_SHOOTING_ITERATIONS: usize = 8;

/// The slice at one energy: the toroidal classes' least-action orbits, the symmetric shooting
/// and the section search.
pub fn slice<const N: usize>(model: &Model<f64, N>, energy: f64, opts: &AtlasOptions) -> Slice {
    let m = model.frictionless();
    let mut s = Slice {
        energy,
        orbits: Vec::new(),
        coverage: Vec::new(),
        failures: Vec::new(),
    };
    let classes = opts.classes::<N>();
    let push = |o: &PeriodicOrbit<N>, source: Source, s: &mut Slice| {
        if opts.wants(o.kind, &o.class, &classes)
            && let Some(r) = AtlasOrbit::of(&m, o, source)
            && !s.orbits.iter().any(|x| x.same_as(&r, 1e-6))
        {
            s.orbits.push(r);
        }
    };
    if opts.toroidal {
        for c in &classes {
            if energy <= class_threshold(&m, c) {
                continue;
            }
            match first_orbit(&m, energy, *c, &torus_options()) {
                Ok(t) => push(&t.orbit, Source::Toroidal, &mut s),
                Err(e) => s.failures.push(format!("class {c:?}: {e}")),
            }
        }
    }
    if opts.symmetric_directions > 0 {
        let so = SymmetricOptions {
            directions: opts.symmetric_directions,
            max_winding: classes.iter().flatten().map(|a| a.abs()).max().unwrap_or(0),
            ..SymmetricOptions::default()
        };
        match symmetric_search(&m, energy, &so, &mut |_, _| {}) {
            Ok(rep) => {
                for f in &rep.orbits {
                    push(&f.orbit, Source::Symmetric, &mut s);
                }
            }
            Err(e) => s.failures.push(format!("symmetric shooting: {e}")),
        }
    }
    if opts.search_starts > 0 {
        let d = SearchOptions::default();
        let so = SearchOptions {
            starts: opts.search_starts,
            // A near return that is an orbit converges in a few iterations; a budget of 12
            // instead of 25 halves the cost of the candidates that are not.
            bvp: BvpOptions {
                max_iter: 12,
                ..d.bvp
            },
            ..d
        };
        match search(&m, energy, &so, &mut |_, _| {}) {
            Ok(rep) => {
                s.coverage = rep.coverage.clone();
                for f in &rep.orbits {
                    push(&f.orbit, Source::Search, &mut s);
                }
            }
            Err(e) => s.failures.push(format!("section search: {e}")),
        }
    }
    s
}

/// The slice with the families stage's orbits at its energy merged in (families first),
/// deduplicated, sorted by kind then action.
pub fn merge(mut slice: Slice, family_orbits: &[AtlasOrbit]) -> Slice {
    let mut all: Vec<AtlasOrbit> = family_orbits.to_vec();
    for o in slice.orbits.drain(..) {
        if !all.iter().any(|x| x.same_as(&o, 1e-6)) {
            all.push(o);
        }
    }
    all.sort_by(|a, b| {
        a.orbit
            .kind
            .cmp(&b.orbit.kind)
            .then(a.action.total_cmp(&b.action))
    });
    slice.orbits = all;
    slice
}
