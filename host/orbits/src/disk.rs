//! Disk orbits — closed orbits that wrap no joint and never come to rest — as families born at
//! the bifurcations of the brake families (branch switching) and at one energy (those families
//! there, and the search): the third orbit class of the paper, with no topological guarantee,
//! found where the multipliers say a family branches off.
//!
//! # From the brake families
//! Every mode's brake orbit at a low energy is continued upward by pseudo-arclength on the
//! full-period problem ([`crate::continuation`]; the brake family's own quarter-period
//! continuation in [`crate::brake`] does not see the multipliers between its energies). At each
//! branch point and period doubling the new family is started ([`crate::bifurcation`]) and
//! continued; `depth` > 1 repeats that on the new families. On the point-mass preset the
//! anti-phase (mode 2) family branches at 14.04 J and the in-phase (mode 1) family at 39.63 J,
//! and both new families are disk orbits.

use eigenorbit_firmware::model::Model;
use eigenorbit_firmware::table::OrbitKind;

use crate::bifurcation::switch_branch;
use crate::brake::{BrakeError, BrakeOptions, brake_orbit};
use crate::bvp::{BvpError, BvpOptions, BvpPoint, BvpSolution, solve_periodic};
use crate::continuation::{
    BifurcationKind, ContinuationError, ContinuationOptions, Family, Heading, continue_family,
    orbit_of,
};
use crate::ode::Phase;
use crate::orbit::PeriodicOrbit;
use crate::search::seed_period;

/// Why the families could not be computed.
#[derive(Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DiskError {
    /// The energy range is malformed.
    #[error("invalid energy range: {0}")]
    InvalidRange(&'static str),
    /// The brake orbit that starts a mode's family failed.
    #[error("brake orbit of mode {mode}: {source}")]
    Brake {
        /// Mode.
        mode: usize,
        /// Why.
        source: BrakeError,
    },
    /// A continuation could not start.
    #[error(transparent)]
    Continuation(#[from] ContinuationError),
    /// The seed state does not come back near itself: no period guess.
    #[error(
        "the seed does not return within {near} of itself (scaled state space) before {t_max} s; give a period"
    )]
    NoReturn {
        /// Return distance asked for.
        near: f64,
        /// Longest time followed, s.
        t_max: f64,
    },
    /// Multiple shooting from the seed failed.
    #[error("multiple shooting from the seed: {0}")]
    Seed(#[from] BvpError),
    /// The seed converged to an orbit of another kind.
    #[error("the seed converged to a {kind} orbit (T = {period:.6} s), not a disk orbit")]
    NotDisk {
        /// What it converged to.
        kind: OrbitKind,
        /// Its period, s.
        period: f64,
    },
}

/// Where a family came from.
#[derive(Clone, Debug, PartialEq)]
pub enum Origin {
    /// The brake family of a linear mode (1-based).
    Brake {
        /// Mode.
        mode: usize,
    },
    /// Continued from a seed state refined at energy `energy`, J.
    Seed {
        /// The energy the seed was refined at, J.
        energy: f64,
    },
    /// Born at a bifurcation of family `parent` (an index into the same list).
    Switched {
        /// Index of the parent family.
        parent: usize,
        /// The bifurcation's kind.
        kind: BifurcationKind,
        /// Its energy, J.
        energy: f64,
    },
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Origin::Brake { mode } => write!(f, "brake mode {mode}"),
            Origin::Seed { energy } => write!(f, "seed refined at {energy:.6} J"),
            Origin::Switched {
                parent,
                kind,
                energy,
            } => write!(f, "{kind} of family {parent} at {energy:.6} J"),
        }
    }
}

/// A family with its origin.
#[derive(Clone, Debug)]
pub struct Tagged<const N: usize> {
    /// How it was found.
    pub origin: Origin,
    /// The family.
    pub family: Family<N>,
}

impl<const N: usize> Tagged<N> {
    /// The kind of the family's orbits (the most common among its solved orbits; disk when it
    /// has none).
    pub fn kind(&self) -> OrbitKind {
        let count = |k| self.family.orbits.iter().filter(|o| o.kind == k).count();
        OrbitKind::ALL
            .into_iter()
            .max_by_key(|&k| count(k))
            .filter(|&k| count(k) > 0)
            .unwrap_or(OrbitKind::Disk)
    }
}

/// Return distance (scaled state space) within which a seed's first return gives its period
/// guess ([`seed_period`]).
pub const SEED_NEAR: f64 = 0.5;

/// Longest time a seed is followed for its first return, s.
pub const SEED_T_MAX: f64 = 60.0;

/// The disk orbit at `energy` from a seed state (its energy moved to `energy` by the solver) and
/// a period guess (`None`: the seed's first near return, [`seed_period`]), with the multiple-
/// shooting solution it came from. [`DiskError::NotDisk`] when it converges to a brake or
/// toroidal orbit.
pub fn disk_from_seed<const N: usize>(
    model: &Model<f64, N>,
    energy: f64,
    seed: &Phase<N>,
    period: Option<f64>,
    opts: &BvpOptions,
) -> Result<(PeriodicOrbit<N>, BvpSolution<N>), DiskError> {
    let m = model.frictionless();
    let t = match period {
        Some(t) => t,
        None => seed_period(&m, seed, SEED_NEAR, SEED_T_MAX).ok_or(DiskError::NoReturn {
            near: SEED_NEAR,
            t_max: SEED_T_MAX,
        })?,
    };
    let guess = BvpPoint::from_trajectory(&m, *seed, t, opts.segments, 1e-12)?;
    let sol = solve_periodic(&m, energy, [0; N], &guess, opts)?;
    let o = orbit_of(&m, [0; N], &sol)?;
    if o.kind != OrbitKind::Disk {
        return Err(DiskError::NotDisk {
            kind: o.kind,
            period: o.period,
        });
    }
    Ok((o, sol))
}

/// The disk family through the orbit refined from `seed` at `e_from` ([`disk_from_seed`]),
/// continued up to `e_to` (J) with the orbits at `targets`.
pub fn family_from_seed<const N: usize>(
    model: &Model<f64, N>,
    seed: &Phase<N>,
    period: Option<f64>,
    e_from: f64,
    e_to: f64,
    targets: &[f64],
    opts: &ContinuationOptions,
) -> Result<Tagged<N>, DiskError> {
    if !(e_from.is_finite() && e_to.is_finite() && e_from > 0.0 && e_to >= e_from) {
        return Err(DiskError::InvalidRange("need finite 0 < from <= to"));
    }
    let (_, sol) = disk_from_seed(model, e_from, seed, period, &opts.exact)?;
    let copts = ContinuationOptions {
        e_max: e_to,
        ..*opts
    };
    let family = continue_family(
        model,
        [0; N],
        &sol.point,
        Heading::Up,
        targets,
        &copts,
        &mut |_, _| {},
    )?;
    Ok(Tagged {
        origin: Origin::Seed { energy: e_from },
        family,
    })
}

/// The brake families of every mode continued over (0, `e_hi`] from a low start, and the
/// families born at their branch points and period doublings (to `depth` generations), with
/// the orbits at `targets` (J). `progress(families done)` after each family.
pub fn families_from_brake<const N: usize>(
    model: &Model<f64, N>,
    e_hi: f64,
    targets: &[f64],
    depth: usize,
    opts: &ContinuationOptions,
    progress: &mut dyn FnMut(usize),
) -> Result<Vec<Tagged<N>>, DiskError> {
    let m = model.frictionless();
    let u_max = m.potential_max();
    if !(e_hi.is_finite() && e_hi > 0.0) {
        return Err(DiskError::InvalidRange(
            "the upper energy must be finite and > 0",
        ));
    }
    // Below every requested energy, so the family's first solved orbit is the lowest one.
    let e_lo = targets
        .iter()
        .copied()
        .filter(|&e| e > 0.0)
        .fold(e_hi, f64::min);
    let e_start = (0.02 * u_max).min(0.5 * e_lo);
    let copts = ContinuationOptions {
        e_max: e_hi.min(opts.e_max),
        ..*opts
    };
    let mut out: Vec<Tagged<N>> = Vec::new();
    for mode in 1..=N {
        let b = brake_orbit(&m, mode, e_start, &BrakeOptions::default())
            .map_err(|source| DiskError::Brake { mode, source })?;
        let start =
            BvpPoint::from_trajectory(&m, b.initial, b.period, copts.corrector.segments, 1e-12)
                .map_err(|e| DiskError::Continuation(ContinuationError::Start(e)))?;
        let mut family = continue_family(
            &m,
            [0; N],
            &start,
            Heading::Up,
            targets,
            &copts,
            &mut |_, _| {},
        )?;
        for o in family
            .orbits
            .iter_mut()
            .filter(|o| o.kind == OrbitKind::Brake)
        {
            o.mode = Some(mode);
        }
        out.push(Tagged {
            origin: Origin::Brake { mode },
            family,
        });
        progress(out.len());
    }
    let mut generation = 0..out.len();
    for _ in 0..depth {
        let mut born = Vec::new();
        for parent in generation.clone() {
            for b in &out[parent].family.bifurcations {
                if b.kind == BifurcationKind::Fold || b.energy() > copts.e_max {
                    continue;
                }
                // A failed switch is not fatal: the family simply has no child there.
                if let Ok(fams) = switch_branch(
                    &m,
                    out[parent].family.class,
                    b,
                    targets,
                    false,
                    &copts,
                    &mut |_, _| {},
                ) {
                    for family in fams {
                        born.push(Tagged {
                            origin: Origin::Switched {
                                parent,
                                kind: b.kind,
                                energy: b.energy(),
                            },
                            family,
                        });
                    }
                }
            }
        }
        let first = out.len();
        out.extend(born);
        progress(out.len());
        generation = first..out.len();
        if generation.is_empty() {
            break;
        }
    }
    Ok(out)
}
