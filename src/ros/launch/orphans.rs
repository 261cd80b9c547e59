//! No orphans: the `ipiv run` inside its private namespace dies with the one outside (Linux
//! `PR_SET_PDEATHSIG`), so killing the run a user started (SIGKILL) leaves no node running.

use std::os::unix::process::CommandExt;
use std::process::Command;

/// Makes `cmd`'s process get SIGTERM when its parent dies (Linux `PR_SET_PDEATHSIG`), so a
/// launcher killed outright (SIGKILL) leaves no node running on its own. The signal follows
/// the death of the thread that spawns, so spawn from a thread that lives as long as the
/// launcher (the launchers here spawn from their main thread).
pub fn die_with_parent(cmd: &mut Command) {
    // SAFETY: the closure runs in the child between fork and exec and calls only prctl and
    // getppid, which are async-signal-safe; it touches no memory of the parent's.
    unsafe {
        let parent = libc::getpid();
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // The parent may have died before the prctl: then act on it at once.
            if libc::getppid() != parent {
                libc::raise(libc::SIGTERM);
            }
            Ok(())
        });
    }
}
