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

/// Writes a table to a `.eorb` file, whole or not at all (a temporary file, synced and renamed:
/// a full disk or an unwritable directory is an error and leaves no truncated table).
pub fn write_table<const N: usize>(path: &Path, t: &OrbitTable<N>) -> Result<(), TableFileError> {
    let bytes = encode_table(t)?;
    eigenorbit_sim::files::write_atomically(path, &bytes).map_err(|e| TableFileError::Io {
        path: path.to_owned(),
        source: e.source,
    })
}
