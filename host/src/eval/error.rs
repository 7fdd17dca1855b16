//! Why an evaluation could not run: the one error type of [`crate::eval`].

use eigenorbit_firmware::table::TableError;
use eigenorbit_orbits::brake::BrakeError;
use eigenorbit_orbits::disk::DiskError;
use eigenorbit_orbits::jacobi::torus::TorusError;
use eigenorbit_orbits::orbit::TabulateError;
use eigenorbit_sim::plant::PlantError;

/// Why an evaluation could not run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The brake-orbit engine failed.
    #[error("brake orbit: {0}")]
    Orbit(#[from] BrakeError),
    /// The disk orbit could not be refined from its seed.
    #[error("disk orbit: {0}")]
    Disk(#[from] DiskError),
    /// The toroidal-orbit solver failed.
    #[error("toroidal orbit: {0}")]
    Torus(#[from] TorusError),
    /// The orbit could not be tabulated.
    #[error("orbit table: {0}")]
    Tabulate(#[from] TabulateError),
    /// The orbit table failed its checks.
    #[error("orbit table: {0}")]
    Table(#[from] TableError),
    /// The plant rejected its configuration or diverged.
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
    /// The model does not fit `f32`.
    #[error("model cast: {0}")]
    Model(String),
    /// A scenario's evaluation did not deliver its result (its worker stopped).
    #[error("the evaluation of this scenario did not finish")]
    Aborted,
    /// No scenario has that name.
    #[error("unknown scenario `{0}` (see `eigenorbit eval --list`)")]
    UnknownScenario(String),
}
