//! Orbit-table files (`.eorb`) on disk: writing the bytes the orbit library encodes.

use std::path::{Path, PathBuf};

use eigenorbit_firmware::table::{OrbitTable, TableError};
use eigenorbit_orbits::orbit::encode_table;

/// Why a table file could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TableFileError {
    /// The table could not be encoded.
    #[error("encoding the table: {0}")]
    Encode(#[from] TableError),
    /// File I/O.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// Writes a table to a `.eorb` file.
pub fn write_table<const N: usize>(path: &Path, t: &OrbitTable<N>) -> Result<(), TableFileError> {
    let bytes = encode_table(t)?;
    std::fs::write(path, bytes).map_err(|source| TableFileError::Io {
        path: path.to_owned(),
        source,
    })
}
