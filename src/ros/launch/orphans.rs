//! No orphans: every process a launcher starts (its nodes, recorder and live view, and the run
//! inside a private namespace) dies with the launcher, however it dies (Linux
//! `PR_SET_PDEATHSIG`), so a launcher killed outright (SIGKILL, an OOM killer, a CI timeout)
//! leaves nothing on the user's graph.
//!
//! One mechanism for every launcher, Rust or shell: the launcher names itself in
//! [`PARENT_ENV`] (`ipiv run` through [`die_with_parent`], `launch_scripts/ipiv_nodes.sh` by
//! exporting `$$`), and the child, first thing in `main`, asks the kernel for SIGTERM when its
//! parent dies ([`follow_parent`]). The child sets it on itself, after exec, so the launcher
//! spawns as it always did (no `pre_exec` hook, which would make std fork a multi-threaded
//! process instead of using `posix_spawn`). SIGTERM, not SIGKILL: a node stops as on Ctrl-C,
//! leaving the graph and closing its bag.

use std::process::Command;

/// The environment variable a launcher sets to its own process id for the children that must
/// die with it.
pub const PARENT_ENV: &str = "IPIV_DIE_WITH_PARENT";

/// Makes `cmd`'s process get SIGTERM when this process dies ([`follow_parent`] in the child).
/// The kernel ties the signal to the *thread* that spawned the child: spawn from a thread that
/// lives as long as the launcher (the launchers here spawn from their main thread).
pub fn die_with_parent(cmd: &mut Command) {
    cmd.env(PARENT_ENV, std::process::id().to_string());
}

/// Why a child cannot follow its launcher.
#[derive(Debug, thiserror::Error)]
pub enum OrphanError {
    #[error("{PARENT_ENV}={value:?}: not a process id")]
    NotAPid { value: String },
    #[error("its launcher (process {launcher}) is gone already (this process's parent is now {parent}): not starting on its own")]
    LauncherGone { launcher: i32, parent: i32 },
    #[error("asking to die with its launcher (prctl PR_SET_PDEATHSIG): {0}")]
    Prctl(std::io::Error),
}

/// In a child started by a launcher that set [`PARENT_ENV`]: get SIGTERM when the parent
/// dies, or fail at once if it died already (between its spawn and this call). The variable
/// is removed from this process's environment, so what this process starts does not inherit a
/// parent that is not its own. Call it first in `main`, before any other thread starts.
pub fn follow_parent() -> Result<(), OrphanError> {
    let value = std::env::var_os(PARENT_ENV);
    if value.is_some() {
        std::env::remove_var(PARENT_ENV);
    }
    follow(value.map(|v| v.to_string_lossy().into_owned()).as_deref())
}

/// [`follow_parent`] for the launcher's process id as `value` says it (None: no launcher).
fn follow(value: Option<&str>) -> Result<(), OrphanError> {
    let Some(value) = value else {
        return Ok(());
    };
    let launcher: i32 = match value.trim().parse() {
        Ok(p) if p > 0 => p,
        _ => {
            return Err(OrphanError::NotAPid {
                value: value.to_string(),
            })
        }
    };
    // SAFETY: prctl with PR_SET_PDEATHSIG and a valid signal number touches no memory.
    if unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) } != 0 {
        return Err(OrphanError::Prctl(std::io::Error::last_os_error()));
    }
    // The launcher may have died before the prctl: then this process was handed to another
    // parent and no signal will come.
    let parent = std::os::unix::process::parent_id() as i32;
    if parent != launcher {
        return Err(OrphanError::LauncherGone { launcher, parent });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_child_whose_launcher_is_not_its_parent_refuses_to_start() {
        assert!(follow(None).is_ok());
        // (a process is never its own parent)
        let me = std::process::id() as i32;
        match follow(Some(&me.to_string())) {
            Err(OrphanError::LauncherGone { launcher, parent }) => {
                assert_eq!(launcher, me);
                assert_eq!(parent, std::os::unix::process::parent_id() as i32);
            }
            other => panic!("{other:?}"),
        }
        // ... and its real parent is followed
        let parent = std::os::unix::process::parent_id().to_string();
        assert!(follow(Some(&parent)).is_ok());
        for bad in ["seven", "", "-3", "0"] {
            assert!(
                matches!(follow(Some(bad)), Err(OrphanError::NotAPid { .. })),
                "{bad:?}"
            );
        }
    }
}
