//! A launcher's scratch directory: one private directory under the temporary directory for the
//! files a run's processes share (its plan, the simulator's or plant's summary, the namespace's
//! marker), removed when the launcher ends, and swept by the next launcher when it was killed
//! outright (SIGKILL, an OOM killer, a CI timeout), so that no kill leaves files behind for long.
//!
//! A live launcher holds an exclusive lock (`flock`) on the directory's lock file for its whole
//! life; the kernel releases it when the process dies, however it dies. A sweep removes every
//! scratch directory whose lock it can take. The lock file is locked under another name and
//! renamed into place, so a sweep never sees it unlocked while its launcher lives; a directory
//! with no lock file (a launcher killed between the two steps) is removed once it is older than
//! [`UNLOCKED_GRACE`].

use anyhow::Context;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// What every scratch directory's name starts with.
pub const PREFIX: &str = "ipiv-scratch-";

/// The lock file a live launcher holds locked.
const LOCK: &str = "lock";

/// How old a scratch directory without its lock file must be before a sweep removes it.
pub const UNLOCKED_GRACE: Duration = Duration::from_secs(60);

/// A launcher's scratch directory, removed (with everything in it) when dropped.
#[derive(Debug)]
pub struct Scratch {
    dir: tempfile::TempDir,
    _lock: File,
}

impl Scratch {
    /// Sweeps the directories that killed launchers left, then makes this launcher's own.
    pub fn new() -> anyhow::Result<Self> {
        let tmp = std::env::temp_dir();
        // (TMPDIR="": the current directory, as tempfile takes it)
        let tmp = if tmp.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            tmp
        };
        Self::new_in(&tmp)
    }

    /// [`Scratch::new`] in the directory `tmp`.
    fn new_in(tmp: &Path) -> anyhow::Result<Self> {
        let swept = sweep(tmp, UNLOCKED_GRACE);
        if swept > 0 {
            tracing::info!(
                "removed {swept} scratch director{} left in {} by launchers killed outright",
                if swept == 1 { "y" } else { "ies" },
                tmp.display()
            );
        }
        let dir = tempfile::Builder::new()
            .prefix(PREFIX)
            .tempdir_in(tmp)
            .with_context(|| {
                format!("creating the run's scratch directory in {}", tmp.display())
            })?;
        let unnamed = dir.path().join(format!("{LOCK}.new"));
        let lock = File::create(&unnamed)
            .with_context(|| format!("creating the lock file {}", unnamed.display()))?;
        lock.try_lock()
            .with_context(|| format!("locking {}", unnamed.display()))?;
        std::fs::rename(&unnamed, dir.path().join(LOCK))
            .with_context(|| format!("renaming {} into place", unnamed.display()))?;
        Ok(Self { dir, _lock: lock })
    }

    /// The path of the file `name` in this directory.
    pub fn file(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// The directory itself.
    pub fn path(&self) -> &Path {
        self.dir.path()
    }
}

/// Removes every scratch directory in `tmp` that this user owns and no live launcher holds
/// (its lock free, or no lock file and older than `grace`); how many it removed. Another user's
/// directories, and anything that is not a directory with a plain lock file in it (a link, a
/// FIFO someone planted), are left alone, as is what cannot be removed.
pub fn sweep(tmp: &Path, grace: Duration) -> usize {
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    let Ok(entries) = std::fs::read_dir(tmp) else {
        return 0;
    };
    // SAFETY: geteuid has no preconditions and cannot fail.
    let me = unsafe { libc::geteuid() };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        if !name.to_str().is_some_and(|n| n.starts_with(PREFIX)) {
            continue;
        }
        // (the entry itself, not what a link points to)
        let Ok(meta) = entry.metadata() else { continue };
        if !meta.is_dir() || meta.uid() != me {
            continue;
        }
        let dir = entry.path();
        // never blocks (a FIFO) and never follows a link
        let lock = std::fs::OpenOptions::new()
            .read(true)
            .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK)
            .open(dir.join(LOCK));
        let orphaned = match &lock {
            // held while the directory is removed, so that no other sweep counts it twice
            Ok(f) => f.metadata().is_ok_and(|m| m.is_file()) && f.try_lock().is_ok(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                (meta.modified()).is_ok_and(|t| t.elapsed().is_ok_and(|age| age >= grace))
            }
            Err(_) => false,
        };
        if orphaned && std::fs::remove_dir_all(&dir).is_ok() {
            removed += 1;
        }
        drop(lock);
    }
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch_in(tmp: &Path) -> Scratch {
        Scratch::new_in(tmp).unwrap()
    }

    /// A live launcher's directory survives a sweep; once its launcher is gone (its lock
    /// released) the next sweep removes it, files and all. Other entries are left alone.
    #[test]
    fn a_sweep_removes_only_the_directories_of_launchers_that_are_gone() {
        let tmp = tempfile::tempdir().unwrap();
        let live = scratch_in(tmp.path());
        std::fs::write(live.file("plan.json"), "{}").unwrap();
        let dead = scratch_in(tmp.path());
        std::fs::write(dead.file("plan.json"), "{}").unwrap();
        let dead_path = dead.path().to_path_buf();
        // killed outright: its lock is released, its directory stays (no drop ran)
        let Scratch { dir, _lock } = dead;
        let _ = dir.keep();
        drop(_lock);
        let other = tmp.path().join(format!("{PREFIX}not-a-directory"));
        std::fs::write(&other, "").unwrap();
        std::fs::create_dir(tmp.path().join("ipiv-something-else")).unwrap();

        assert_eq!(sweep(tmp.path(), UNLOCKED_GRACE), 1);
        assert!(!dead_path.exists());
        assert!(
            live.file("plan.json").exists(),
            "a live launcher's files were swept"
        );
        assert!(other.exists() && tmp.path().join("ipiv-something-else").exists());
        // a lock that is not a plain file (a FIFO would block an open without O_NONBLOCK)
        let odd = tmp.path().join(format!("{PREFIX}fifo"));
        std::fs::create_dir(&odd).unwrap();
        let fifo = std::ffi::CString::new(odd.join(LOCK).to_str().unwrap()).unwrap();
        // SAFETY: a valid, NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o600) }, 0);
        assert_eq!(sweep(tmp.path(), Duration::ZERO), 0);
        assert!(odd.exists());
        assert_eq!(sweep(tmp.path(), UNLOCKED_GRACE), 0);
        let live_path = live.path().to_path_buf();
        drop(live);
        assert!(!live_path.exists(), "a launcher that ends removes its own");
    }

    /// A directory without its lock file (a launcher killed while it made it) is kept while it
    /// is younger than the grace, and removed after.
    #[test]
    fn a_directory_without_its_lock_is_swept_only_after_the_grace() {
        let tmp = tempfile::tempdir().unwrap();
        let half_made = tmp.path().join(format!("{PREFIX}abc123"));
        std::fs::create_dir(&half_made).unwrap();
        assert_eq!(sweep(tmp.path(), Duration::from_secs(3600)), 0);
        assert!(half_made.exists());
        assert_eq!(sweep(tmp.path(), Duration::ZERO), 1);
        assert!(!half_made.exists());
    }

    /// The launcher's own directory is made under the temporary directory, locked, and
    /// removed on drop.
    #[test]
    fn a_new_scratch_directory_is_locked_and_removed_on_drop() {
        let s = Scratch::new().unwrap();
        let path = s.path().to_path_buf();
        assert!(path
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .starts_with(PREFIX));
        let other = File::open(path.join(LOCK)).unwrap();
        assert!(other.try_lock().is_err(), "the lock is not held");
        drop(other);
        drop(s);
        assert!(!path.exists());
    }
}
