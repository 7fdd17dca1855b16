//! Files written whole or not at all: the bytes go to a temporary file beside the target, are
//! synced, and the temporary file is renamed over the target. A full disk, a missing or
//! unwritable directory, or a process killed half-way leaves either the old file or none, never
//! a truncated one under the final name (an orbit table, a flash image, a summary). And
//! scratch files a process needs for a while go to a [`PrivateDir`], never to a predictable
//! name in a shared directory.

use std::io::Write;
use std::path::{Path, PathBuf};

/// Why a file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    /// The file that was to be written.
    pub path: PathBuf,
    /// The I/O error (e.g. `No space left on device`, `Permission denied`).
    #[source]
    pub source: std::io::Error,
}

/// The temporary name of `path` for this process (same directory, so the rename is atomic).
fn temp_of(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(format!(".tmp-{}", std::process::id()));
    path.with_file_name(name)
}

/// Writes `bytes` to `path` atomically (module doc); the file is synced before the rename, and
/// the directory after it, so the new content survives a power cut once this returns.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let tmp = temp_of(path);
    let err = |source| WriteError {
        path: path.to_owned(),
        source,
    };
    let r = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = r {
        let _ = std::fs::remove_file(&tmp);
        return Err(err(e));
    }
    // The rename is durable once the directory is synced (best effort: not every file system
    // lets a directory be opened for it).
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = std::fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(())
}

/// A private directory (mode 0700, a name nobody can guess in advance) under `parent`, removed
/// with everything in it when dropped.
#[derive(Debug)]
pub struct PrivateDir(PathBuf);

impl PrivateDir {
    /// Creates `parent` if needed and in it `.eigenorbit-<label>-<unique>`.
    /// Also removes the private directories under `parent` whose maker is gone (a process
    /// killed by SIGKILL cannot remove its own), with what is in them: scratch by construction.
    pub fn new(parent: &Path, label: &str) -> std::io::Result<Self> {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::create_dir_all(parent)?;
        remove_orphans(parent);
        let unique = crate::transport::Instance::unique("p");
        let dir = parent.join(format!(".eigenorbit-{label}-{}", unique.as_str()));
        std::fs::DirBuilder::new().mode(0o700).create(&dir)?;
        Ok(Self(dir))
    }

    /// [`PrivateDir::new`] under the system's temporary directory.
    pub fn temp(label: &str) -> std::io::Result<Self> {
        Self::new(&std::env::temp_dir(), label)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.0
    }
}

/// The pid in a private directory's name, `.eigenorbit-<label>-<stem>-<pid>-<ns>`: the one
/// before the last dash-separated field.
fn maker_pid(name: &str) -> Option<u32> {
    let rest = name.strip_prefix(".eigenorbit-")?;
    let mut fields = rest.rsplit('-');
    fields.next()?.parse::<u64>().ok()?;
    fields.next()?.parse().ok()
}

/// Removes the private directories under `parent` whose maker's pid is not a live process,
/// contents and all: only real directories (not links) owned by this user. A reused pid only
/// keeps a directory a while longer.
fn remove_orphans(parent: &Path) {
    use std::os::unix::fs::MetadataExt;
    let Ok(entries) = std::fs::read_dir(parent) else {
        return;
    };
    // `/proc/self` belongs to this process's effective user.
    let Ok(me) = std::fs::metadata("/proc/self").map(|m| m.uid()) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(pid) = name.to_str().and_then(maker_pid) else {
            continue;
        };
        let ours = std::fs::symlink_metadata(e.path())
            .is_ok_and(|m| m.file_type().is_dir() && m.uid() == me);
        if ours && !Path::new(&format!("/proc/{pid}")).exists() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

impl Drop for PrivateDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A private directory of a dead maker is removed by the next one, with its files (a killed
    /// PIL run leaves its flash image and socket); one of a live maker stays, and so does a link
    /// named like one.
    #[test]
    fn orphaned_private_directories_are_removed() {
        let parent = std::env::temp_dir().join(format!("eo-files-orphans-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&parent);
        std::fs::create_dir_all(&parent).unwrap();
        // pid 0 is never a process (no /proc/0).
        let dead = parent.join(".eigenorbit-run-x-p-0-123");
        let full = parent.join(".eigenorbit-run-y-p-0-124");
        let live = parent.join(format!(".eigenorbit-run-z-p-{}-125", std::process::id()));
        for d in [&dead, &full, &live] {
            std::fs::create_dir(d).unwrap();
        }
        std::fs::write(full.join("flash.img"), b"x").unwrap();
        std::fs::write(live.join("flash.img"), b"x").unwrap();
        let link = parent.join(".eigenorbit-run-l-p-0-126");
        std::os::unix::fs::symlink(&live, &link).unwrap();
        assert_eq!(maker_pid(".eigenorbit-run-x-p-0-123"), Some(0));
        let d = PrivateDir::new(&parent, "w").unwrap();
        assert!(!dead.exists() && !full.exists());
        assert!(live.join("flash.img").exists() && d.path().exists());
        assert!(
            link.symlink_metadata().is_ok(),
            "a link was followed or removed"
        );
        drop(d);
        std::fs::remove_dir_all(&parent).unwrap();
    }

    #[test]
    fn a_failed_write_leaves_the_old_file_and_no_temporary() {
        let dir = std::env::temp_dir().join(format!("eo-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("a.bin");
        write_atomically(&p, b"old").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        // A directory in the way of the rename: the write fails, the old file stays.
        let blocked = dir.join("b");
        std::fs::create_dir_all(blocked.join("inner")).unwrap();
        let e = write_atomically(&blocked, b"new").unwrap_err();
        assert_eq!(e.path, blocked);
        assert!(blocked.is_dir());
        // A directory that does not exist: a clear error naming the file.
        let missing = dir.join("no/such/dir/c.bin");
        let e = write_atomically(&missing, b"x").unwrap_err();
        assert!(e.to_string().starts_with("cannot write"), "{e}");
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
