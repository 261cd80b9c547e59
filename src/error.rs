//! The library's typed errors, each naming the file, field or value that is wrong, and how a
//! number reads in them ([`shown`]).

use std::path::PathBuf;

/// A number as an error message or a header shows it: exactly, as `Display` writes it, but in
/// exponent form when huge or tiny (`Display` writes 1e308 with 309 digits).
pub fn shown(v: f64) -> String {
    if v.is_finite() && v != 0.0 && !(1e-4..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// What caused an error, kept as its source.
pub type Cause = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A cause whose type has only `Debug` (some of ros2-client's name errors), kept as a source
/// by its `Debug` text.
#[derive(Debug)]
pub struct Debugged(pub String);

impl Debugged {
    /// `e` as a source.
    pub fn of(e: &impl std::fmt::Debug) -> Self {
        Self(format!("{e:?}"))
    }
}

impl std::fmt::Display for Debugged {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Debugged {}

/// The exit status of a node that gave up on discovery ([`Error::DiscoveryStalled`]):
/// EX_TEMPFAIL, "try again", which `ipiv run` answers by starting the node afresh.
pub const DISCOVERY_STALLED_EXIT: u8 = 75;

/// Everything the offline core can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A parameter or config field has a value outside its domain.
    #[error("invalid {field}: {message}")]
    Invalid { field: String, message: String },
    /// A config file could not be read or parsed.
    #[error("config {}: {message}", path.display())]
    Config { path: PathBuf, message: String },
    /// A checkpoint directory is missing a file, or its contents do not fit the model.
    #[error("checkpoint {}: {message}", path.display())]
    Checkpoint { path: PathBuf, message: String },
    /// Reading or writing a file failed.
    /// (The OS error is part of the message, not a `source`, so an error chain does not print
    /// it twice.)
    #[error("{}: {cause}", path.display())]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    /// The DDS layer (RustDDS, ros2-client) refused a participant, node, topic, publisher or
    /// subscription: what (a topic, a node), what was being done, and its own error as the
    /// source (an error chain, `{:#}`, prints it after them).
    #[error("DDS {what}: {doing}")]
    Dds {
        what: String,
        doing: String,
        #[source]
        cause: Cause,
    },
    /// A bag (directory or .mcap file) is malformed, or cannot be written.
    #[error("bag {}: {message}", path.display())]
    Bag { path: PathBuf, message: String },
    /// A run was stopped by Ctrl-C or SIGTERM before it finished.
    #[error("interrupted (Ctrl-C or SIGTERM)")]
    Interrupted,
    /// A run did not finish within its time limit.
    #[error("timed out: {0}")]
    Timeout(String),
    /// A writer met only `have` of the `want` readers it waits for in `after_s` seconds (a
    /// discovery or key exchange that never completed): the node exits with
    /// [`DISCOVERY_STALLED_EXIT`] so that its launcher starts it on a fresh participant.
    #[error("{topic}: {have} of {want} reader(s) matched after {after_s} s (discovery stalled; a fresh participant starts discovery again)")]
    DiscoveryStalled {
        topic: String,
        have: usize,
        want: usize,
        after_s: u32,
    },
    /// A process or thread of the node set could not start, or ended wrongly.
    #[error("{what}: {message}")]
    Process { what: String, message: String },
    /// A tensor operation failed (a bug, or a shape that validation should have caught).
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
}

/// The item of `all` whose `name` is `s`, or an error naming `field`, the unknown `s` (a `what`)
/// and the choices — the one lookup behind every name table's `FromStr`.
pub fn by_name<T: Copy>(
    all: &[T],
    name: fn(T) -> &'static str,
    s: &str,
    field: &str,
    what: &str,
) -> Result<T> {
    all.iter().copied().find(|&x| name(x) == s).ok_or_else(|| {
        let known: Vec<&str> = all.iter().map(|&x| name(x)).collect();
        Error::invalid(
            field,
            format!(
                "unknown {what} {s:?} (expected one of {})",
                known.join(", ")
            ),
        )
    })
}

impl Error {
    /// An [`Error::Invalid`] for `field`.
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }

    /// An [`Error::Checkpoint`] for the file or directory `path`.
    pub fn checkpoint(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Checkpoint {
            path: path.into(),
            message: message.into(),
        }
    }

    /// An [`Error::Dds`] for `what`, failing at `doing` with `cause`.
    pub fn dds(
        what: impl Into<String>,
        doing: impl Into<String>,
        cause: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Self::Dds {
            what: what.into(),
            doing: doing.into(),
            cause: Box::new(cause),
        }
    }

    /// An [`Error::Bag`] for the file or directory `path`.
    pub fn bag(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        Self::Bag {
            path: path.into(),
            message: message.into(),
        }
    }

    /// An [`Error::Process`] for `what`.
    pub fn process(what: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Process {
            what: what.into(),
            message: message.into(),
        }
    }

    /// An [`Error::Io`] that names `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            cause: source,
        }
    }
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

#[cfg(test)]
mod tests {
    use super::*;

    /// Each kind names what failed, so a user sees a DDS, bag or run problem for what it is
    /// (not "invalid run: interrupted").
    #[test]
    fn typed_errors_say_what_kind_of_failure_they_are() {
        let e = Error::dds(
            "/cartpole/state",
            "creating a publisher",
            Debugged::of(&"NoDomain"),
        );
        assert_eq!(e.to_string(), "DDS /cartpole/state: creating a publisher");
        // the DDS layer's own error is the source, which an error chain prints
        let source = std::error::Error::source(&e).map(|c| c.to_string());
        assert_eq!(source.as_deref(), Some("\"NoDomain\""));
        assert_eq!(
            format!("{:#}", anyhow::Error::from(e)),
            "DDS /cartpole/state: creating a publisher: \"NoDomain\""
        );
        assert_eq!(
            Error::bag("bags/x", "has metadata.yaml but no .mcap file").to_string(),
            "bag bags/x: has metadata.yaml but no .mcap file"
        );
        assert_eq!(
            Error::Interrupted.to_string(),
            "interrupted (Ctrl-C or SIGTERM)"
        );
        assert_eq!(
            Error::Timeout("after 600 s with 3 of 5 episodes".into()).to_string(),
            "timed out: after 600 s with 3 of 5 episodes"
        );
        assert_eq!(
            Error::process("recorder", "exited with 1").to_string(),
            "recorder: exited with 1"
        );
    }

    #[test]
    fn numbers_in_messages_read_as_written() {
        for (v, says) in [
            (1e308, "1e308"),
            (-2.5e-300, "-2.5e-300"),
            (1.0000000001, "1.0000000001"),
            (0.65, "0.65"),
            (-1.0, "-1"),
            (0.0, "0"),
            (f64::NAN, "NaN"),
            (f64::INFINITY, "inf"),
        ] {
            assert_eq!(shown(v), says);
        }
    }
}
