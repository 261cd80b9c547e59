//! Real-time scheduling for the real-time clock: SCHED_FIFO at a chosen priority for the
//! calling thread, which every thread and process started after it inherits (the node set's
//! children, their DDS threads). Without the privilege (CAP_SYS_NICE, or root) it is refused
//! with a reason and the run goes on under the normal scheduler.

use crate::error::{Error, Result};

/// The priority `ipiv run --clock real-time` asks for by default: above ordinary threads,
/// below the kernel's own real-time threads (50 for IRQ threads on PREEMPT_RT).
pub const DEFAULT_RT_PRIORITY: u8 = 10;

/// The SCHED_FIFO priorities (0 on a command line keeps the normal scheduler).
pub const FIFO: std::ops::RangeInclusive<u8> = 1..=99;

/// A SCHED_FIFO priority, within [`FIFO`]: a run plan's nodes are given one (the priority
/// granted to the launcher) and deserialise it through [`Priority::new`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(into = "u8", try_from = "u8")]
pub struct Priority(u8);

impl Priority {
    /// `p` if it is a SCHED_FIFO priority.
    pub fn new(p: u8) -> Result<Self> {
        if FIFO.contains(&p) {
            Ok(Self(p))
        } else {
            Err(Error::invalid(
                "--rt-priority",
                format!("{p} (SCHED_FIFO priorities are 1–99; 0 keeps the normal scheduler)"),
            ))
        }
    }

    /// Applies it to the calling thread (so to the threads started after it); a refusal is a
    /// warning, and the node runs under the normal scheduler.
    pub fn apply(self) {
        if let Err(e) = set_fifo(self.0) {
            eprintln!("warning: {e}");
        }
    }
}

impl From<Priority> for u8 {
    fn from(p: Priority) -> u8 {
        p.0
    }
}

impl TryFrom<u8> for Priority {
    type Error = Error;
    fn try_from(p: u8) -> Result<Self> {
        Self::new(p)
    }
}

/// Switches the calling thread to SCHED_FIFO at `priority` (1–99).
pub fn set_fifo(priority: u8) -> Result<()> {
    if !FIFO.contains(&priority) {
        return Err(Error::invalid(
            "--rt-priority",
            format!("{priority} (SCHED_FIFO priorities are 1–99; 0 keeps the normal scheduler)"),
        ));
    }
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: sched_setscheduler reads `param` only; pid 0 is the calling thread.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(Error::invalid(
            "--rt-priority",
            format!(
                "SCHED_FIFO {priority} refused ({}): needs root or CAP_SYS_NICE (or an rtprio \
                 limit in /etc/security/limits.conf); running under the normal scheduler",
                std::io::Error::last_os_error()
            ),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The calling thread's scheduling policy and priority.
    pub fn current() -> (i32, i32) {
        let mut param = libc::sched_param { sched_priority: 0 };
        // SAFETY: both calls only read or fill the caller's own thread's settings.
        let policy = unsafe { libc::sched_getscheduler(0) };
        unsafe { libc::sched_getparam(0, &mut param) };
        (policy, param.sched_priority)
    }

    #[test]
    fn a_priority_outside_fifo_s_range_is_refused_by_name() {
        for p in [0u8, 100, 255] {
            let e = set_fifo(p).unwrap_err().to_string();
            assert!(e.contains("--rt-priority") && e.contains("1–99"), "{e}");
        }
    }

    /// In a thread of its own (the policy stays with that thread): granted, the thread runs
    /// SCHED_FIFO at that priority; refused, the error says why and nothing changed.
    #[test]
    fn fifo_is_set_or_refused_with_the_reason() {
        std::thread::spawn(|| {
            let before = current();
            match set_fifo(3) {
                Ok(()) => assert_eq!(current(), (libc::SCHED_FIFO, 3)),
                Err(e) => {
                    assert!(e.to_string().contains("CAP_SYS_NICE"), "{e}");
                    assert_eq!(current(), before);
                }
            }
        })
        .join()
        .unwrap();
    }
}
