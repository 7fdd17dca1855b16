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
//!    above their existence bound (one of α and −α, which are time reversals of each other:
//!    [`crate::jacobi::torus::first_orbit`]), and the section search ([`crate::search`]), which
//!    also finds the higher-action orbits of a class and orbits no family reaches.
//!
//! Merging deduplicates by (kind, period, action) to 1e-6 relative: the symmetric images of an
//! orbit (q → −q, time reversal, phase) share both.

use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::OrbitKind;
use serde::{Deserialize, Serialize};

use nalgebra::Complex;

use crate::classify::shape;
use crate::continuation::{BifurcationKind, ContinuationOptions};
use crate::disk::{DiskError, Origin, Tagged, families_from_brake};
use crate::floquet::Floquet;
use crate::jacobi::torus::{TorusOptions, class_threshold, first_orbit};
use crate::ode::Phase;
use crate::orbit::{OrbitRecord, PeriodicOrbit};
use crate::search::{SearchOptions, search};

/// Settings of an atlas.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AtlasOptions {
    /// Brake families (and the families born on them).
    pub brake: bool,
    /// Disk orbits: branch switching on the brake families and the search.
    pub disk: bool,
    /// Toroidal classes.
    pub toroidal: bool,
    /// Largest |α_i| of the toroidal classes.
    pub max_winding: i16,
    /// Starts of the section search per energy (0: no search).
    pub search_starts: usize,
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
            search_starts: 64,
            depth: 1,
        }
    }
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
    /// Closure of the independent re-integration within 1e-10.
    pub verified: bool,
    /// How it was found.
    pub source: Source,
    /// q at 64 evenly spaced times (for galleries), one `Vec` of N angles per sample.
    pub path: Vec<Vec<f64>>,
}

impl AtlasOrbit {
    /// The record of `o` with its shape figures.
    pub fn of<const N: usize>(
        model: &Model<f64, N>,
        o: &PeriodicOrbit<N>,
        source: Source,
    ) -> Option<Self> {
        let sh = shape(model, o).ok()?;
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
        let x0 = Phase::<N>::from_slice(
            &[r.initial_state.q.clone(), r.initial_state.qdot.clone()].concat(),
        )?;
        let fl = Floquet {
            multipliers: r.floquet.iter().map(|z| Complex::new(z[0], z[1])).collect(),
            trivial: [Complex::new(1.0, 0.0); 2],
            determinant: r.monodromy_determinant,
            max_modulus: self.max_modulus,
            stable: r.stable,
        };
        PeriodicOrbit::verified(model, kind, r.mode, class, r.energy, r.period, x0, fl).ok()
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
            origin: match &f.origin {
                Origin::Brake { mode } => format!("brake mode {mode}"),
                Origin::Switched {
                    parent,
                    kind,
                    energy,
                } => format!("{kind} of family {parent} at {energy:.6} J"),
            },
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

/// The slice at one energy: toroidal classes and the search.
pub fn slice<const N: usize>(model: &Model<f64, N>, energy: f64, opts: &AtlasOptions) -> Slice {
    let m = model.frictionless();
    let mut s = Slice {
        energy,
        orbits: Vec::new(),
        coverage: Vec::new(),
        failures: Vec::new(),
    };
    let push = |r: AtlasOrbit, s: &mut Slice| {
        if !s.orbits.iter().any(|x| x.same_as(&r, 1e-6)) {
            s.orbits.push(r);
        }
    };
    if opts.toroidal {
        for c in classes::<N>(opts.max_winding) {
            if energy <= class_threshold(&m, &c) {
                continue;
            }
            match first_orbit(&m, energy, c, &TorusOptions::default()) {
                Ok(t) => {
                    if let Some(r) = AtlasOrbit::of(&m, &t.orbit, Source::Toroidal) {
                        push(r, &mut s);
                    }
                }
                Err(e) => s.failures.push(format!("class {c:?}: {e}")),
            }
        }
    }
    if opts.search_starts > 0 {
        let so = SearchOptions {
            starts: opts.search_starts,
            ..SearchOptions::default()
        };
        if let Ok(rep) = search(&m, energy, &so, &mut |_, _| {}) {
            s.coverage = rep.coverage.clone();
            for f in &rep.orbits {
                let keep = match f.orbit.kind {
                    OrbitKind::Toroidal => opts.toroidal,
                    OrbitKind::Disk => opts.disk,
                    OrbitKind::Brake => opts.brake,
                };
                if keep && let Some(r) = AtlasOrbit::of(&m, &f.orbit, Source::Search) {
                    push(r, &mut s);
                }
            }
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
