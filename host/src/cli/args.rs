//! The leaf of the command line: argument types and parsers that several commands share
//! (`--model`, `--samples`, `--steps`, `--class`, comma-separated vectors) and the checks that
//! turn them into the solvers' inputs with messages naming the option.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use eigenorbit_firmware::model::{Model, Vector};
use eigenorbit_firmware::table::{MAX_SAMPLES, MIN_SAMPLES};
use eigenorbit_orbits::brake::energy_grid;
use eigenorbit_orbits::jacobi::torus::class_threshold;

use crate::model_file::{self, AnyModel};

/// Selects a model and the output format.
#[derive(Debug, Args)]
pub struct ModelArgs {
    /// A model file (TOML) or a preset: `point-mass`, `rods`.
    #[arg(long, short, default_value = "point-mass")]
    pub model: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

/// Loads the model named by `--model` ([`check_dynamics`] included).
pub fn load_model(args: &ModelArgs) -> Result<AnyModel> {
    let m = model_file::load(&args.model)?;
    crate::with_model!(&m, mm => check_dynamics(mm, &args.model)?);
    Ok(m)
}

/// Refuses a model whose parameters are each valid but whose dynamics overflow (a link of
/// 1e300 m: M(q), U and the modes become inf or NaN, and every figure computed from them would
/// be NaN with exit 0). Checked where every command's numbers start: U_max, M(q) and the
/// gravity torque at rest and at a generic posture must be finite, and M(0) positive.
pub fn check_dynamics<const N: usize>(m: &Model<f64, N>, name: &str) -> Result<()> {
    let generic = Vector::<f64, N>::from_fn(|i, _| 0.7 - 0.3 * i as f64);
    let finite = m.potential_max().is_finite()
        && [Vector::<f64, N>::zeros(), generic].iter().all(|q| {
            m.mass_matrix(q).iter().all(|x| x.is_finite())
                && m.gravity_torque(q).iter().all(|x| x.is_finite())
                && m.potential_energy(q).is_finite()
        });
    let positive = m.mass_matrix(&Vector::zeros()).cholesky().is_some();
    if !(finite && positive) {
        bail!(
            "model `{name}`: its dynamics are not finite (U_max = {:e} J): a mass, length or \
             inertia is too large or too small for double precision",
            m.potential_max()
        );
    }
    Ok(())
}

/// `--samples S` of a table: in the table format's range.
pub fn samples_arg(s: i64) -> Result<usize> {
    if s < MIN_SAMPLES as i64 || s > MAX_SAMPLES as i64 {
        bail!("--samples must be in {MIN_SAMPLES}..={MAX_SAMPLES}, got {s}");
    }
    Ok(s as usize)
}

/// `--steps N` of a family: 1..=100000.
pub fn steps_arg(s: i64) -> Result<usize> {
    if !(1..=100_000).contains(&s) {
        bail!("--steps must be in 1..=100000, got {s}");
    }
    Ok(s as usize)
}

/// The brake families to compute: `--mode`, and the energy grid `--to`, `--steps`.
#[derive(Debug, Args)]
pub struct BrakeGridArgs {
    /// Linear mode K (1-based); every mode when omitted.
    #[arg(long)]
    pub mode: Option<usize>,
    /// Largest energy E_MAX in J; orbits at E_MAX·k/steps, k = 1..=steps.
    #[arg(long, allow_negative_numbers = true)]
    pub to: f64,
    /// Number of energies.
    #[arg(long, default_value_t = 100, allow_negative_numbers = true)]
    pub steps: i64,
}

impl BrakeGridArgs {
    /// The modes: `--mode`, or every mode of an `n`-link model when omitted.
    pub fn modes(&self, n: usize) -> Vec<usize> {
        match self.mode {
            Some(k) => vec![k],
            None => (1..=n).collect(),
        }
    }

    /// The energies E_MAX·k/steps, k = 1..=steps, J (`--steps` checked).
    pub fn energies(&self) -> Result<Vec<f64>> {
        Ok(energy_grid(self.to, steps_arg(self.steps)?))
    }
}

/// Parses "a,b,c" into an N-vector, with an error naming the option.
pub fn parse_vector<const N: usize>(s: &str, name: &str) -> Result<Vector<f64, N>> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        bail!(
            "--{name} needs {N} comma-separated values, got {}",
            parts.len()
        );
    }
    let mut v = Vector::<f64, N>::zeros();
    for (i, p) in parts.iter().enumerate() {
        v[i] = p
            .parse::<f64>()
            .with_context(|| format!("--{name}: `{p}` is not a number"))?;
        if !v[i].is_finite() {
            bail!("--{name}: `{p}` is not finite");
        }
    }
    Ok(v)
}

/// Parses "a1,a2,…" into a winding class for an N-link model; rejects a wrong count, a
/// non-integer and the zero class with messages naming `--class`.
pub fn parse_class<const N: usize>(s: &str) -> Result<[i16; N]> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        bail!(
            "--class needs {N} comma-separated integers (one per joint of this {N}-link model), got {} (`{s}`)",
            parts.len()
        );
    }
    let mut c = [0i16; N];
    for (i, p) in parts.iter().enumerate() {
        c[i] = p
            .parse::<i16>()
            .with_context(|| format!("--class: `{p}` is not an integer"))?;
    }
    if c.iter().all(|&a| a == 0) {
        bail!("--class must not be all zero: a toroidal orbit turns at least one joint");
    }
    Ok(c)
}

/// Rejects an energy below the class's existence bound with a message giving the bound.
pub fn check_class_energy<const N: usize>(
    m: &Model<f64, N>,
    class: &[i16; N],
    e: f64,
) -> Result<()> {
    if !e.is_finite() {
        bail!("--energy must be finite");
    }
    let th = class_threshold(m, class);
    if e <= th {
        bail!(
            "no orbit of class {class:?} exists at E = {e} J: every joint with α_i ≠ 0 must pass \
             q_i = π, which needs E > {th:.6} J (U_max = {:.6} J)",
            m.potential_max()
        );
    }
    Ok(())
}

/// The k-th of several output files: FILE itself for k = 1, FILE-k.ext after it.
pub fn numbered(path: &Path, k: usize) -> PathBuf {
    if k == 1 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let ext = path
        .extension()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "eorb".into());
    path.with_file_name(format!("{stem}-{k}.{ext}"))
}
