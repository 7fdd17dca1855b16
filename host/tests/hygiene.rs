//! Resource hygiene through the real binary: running out of disk while logging, while writing
//! a table or a flash image, and an output directory that cannot be made. Each is a clear error
//! with exit status 1, leaves no file under the result's name (nothing partial to be taken as
//! valid), and leaves no process or shared memory behind.
//!
//! "Out of disk" is a file-size limit (`ulimit -f`) on the command and its children, with
//! SIGXFSZ ignored (the ignored disposition survives exec), so a write past the limit fails
//! with EFBIG as a write to a full disk fails with ENOSPC: the same error path, no root needed.

use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

mod common;

use common::{brake_table, eo};
use eigenorbit_tests::{instance, scratch, wait_gone, wait_no_files};

const EXE: &str = env!("CARGO_BIN_EXE_eigenorbit");
const TIMEOUT_S: u64 = 300;

/// Runs `eigenorbit args…` with files limited to `kib` KiB (hard timeout via `timeout`).
fn limited(kib: u64, args: &[&str]) -> Output {
    let mut script = format!(
        "trap '' XFSZ; ulimit -f {}; exec timeout 300 {EXE}",
        kib * 2
    );
    for a in args {
        script.push_str(&format!(" '{a}'"));
    }
    Command::new("sh").args(["-c", &script]).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// The disk fills while the plant logs: the run fails naming the log and the error, no log
/// (neither `run.csv` nor its partial file) is left, nor any process or shared memory.
#[test]
fn out_of_disk_while_logging_is_a_clear_error_and_leaves_no_log() {
    let dir = scratch("hyg-log");
    let inst = instance("hyg-log");
    let log = dir.join("run.csv");
    let o = limited(
        256,
        &[
            "sim",
            "run",
            "--instance",
            inst.as_str(),
            "--seconds",
            "20",
            "--q0",
            "0.5,0.1",
            "--log",
            log.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("plant failed") && e.contains("run log") && e.contains("File too large"),
        "{e}"
    );
    assert!(!e.contains("panicked"), "{e}");
    assert_eq!(names(&dir), Vec::<String>::new(), "files left");
    assert!(wait_gone(inst.as_str(), Duration::from_secs(30)).is_empty());
    assert!(wait_no_files(&inst, Duration::from_secs(10)).is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A table and a flash image that do not fit: clear errors, no file under their names.
#[test]
fn a_table_or_flash_image_that_does_not_fit_leaves_no_file() {
    let dir = scratch("hyg-files");
    let t = dir.join("t.eorb");
    let o = limited(
        4,
        &[
            "orbit",
            "brake",
            "--energy",
            "2",
            "--out",
            t.to_str().unwrap(),
        ],
    );
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("File too large"), "{}", stderr(&o));
    assert!(!t.exists());
    let t = brake_table(&dir, "t.eorb", "2");
    // The image (64 KiB) does not fit in 32 KiB.
    let img = dir.join("flash.img");
    let target = format!("file:{}", img.display());
    let o = limited(32, &["flash", t.to_str().unwrap(), "--target", &target]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("File too large"), "{}", stderr(&o));
    assert_eq!(
        names(&dir),
        ["t.eorb"],
        "a partial image or temporary file was left"
    );
    // With room, the same command works and the image boots the table.
    let o = eo(
        &["flash", t.to_str().unwrap(), "--target", &target],
        TIMEOUT_S,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Output directories that cannot be made (below a regular file): each command says which
/// path and why, exits 1 and starts nothing.
#[test]
fn an_output_directory_that_cannot_be_made_is_a_clear_error() {
    let dir = scratch("hyg-dir");
    let file = dir.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let below = file.join("sub");
    let b = below.to_str().unwrap();
    let inst = instance("hyg-dir");
    for args in [
        vec!["demo", "--seconds", "1", "--out", b],
        vec![
            "sim",
            "run",
            "--instance",
            inst.as_str(),
            "--seconds",
            "1",
            "--log",
            &format!("{b}/run.csv"),
        ],
        vec![
            "orbit",
            "brake",
            "--energy",
            "1",
            "--out",
            &format!("{b}/t.eorb"),
        ],
        vec![
            "family",
            "brake",
            "--to",
            "1",
            "--steps",
            "1",
            "--out-dir",
            b,
        ],
    ] {
        let o = eo(&args, TIMEOUT_S);
        assert_eq!(o.status.code(), Some(1), "{args:?}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("a-file/sub") && e.contains("Not a directory"),
            "{args:?}: {e}"
        );
    }
    assert!(wait_gone(inst.as_str(), Duration::from_secs(30)).is_empty());
    assert!(wait_no_files(&inst, Duration::from_secs(10)).is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}
