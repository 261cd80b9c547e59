//! RustDDS's errors while a secured participant exchanges keys: for the first
//! [`KeyExchangeQuiet::WINDOW`] after a secured participant starts, RustDDS's ERROR events (its
//! receiver cannot yet decode what peers already encrypt, endpoints register twice) are held
//! back from stderr, with one WARN saying so when the participant starts; later ones, and all
//! of them under `RUST_LOG`, are shown. Measured: 60–140 such lines a secured run, all in its
//! first ~4 s, data flowing after.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use tracing::level_filters::LevelFilter;
use tracing::subscriber::Interest;
use tracing::{Level, Metadata};
use tracing_subscriber::layer::{Context, Filter};

/// When this process's secured participant started.
static STARTED: OnceLock<Instant> = OnceLock::new();
/// Whether this process's stderr filter holds them back (no `RUST_LOG`).
static ACTIVE: AtomicBool = AtomicBool::new(false);

/// A secured participant of this process starts now (its first one counts); says so once when
/// its errors are held back. (Not from inside the filter: an event emitted during a filter pass
/// would skip the other layers, `/rosout` among them.)
pub fn started() {
    let mut first = false;
    STARTED.get_or_init(|| {
        first = true;
        Instant::now()
    });
    if first && ACTIVE.load(Ordering::Relaxed) {
        tracing::warn!(
            "DDS Security: RustDDS's errors in the first {} s of the key exchange are not shown (RUST_LOG=warn,rustdds=error shows them)",
            KeyExchangeQuiet::WINDOW.as_secs()
        );
    }
}

/// The stderr filter that holds them back; inactive, it passes everything (a user's `RUST_LOG`
/// decides alone).
#[derive(Debug, Clone, Copy)]
pub struct KeyExchangeQuiet {
    active: bool,
}

impl KeyExchangeQuiet {
    /// The process's filter (one a process: it tells [`started`] whether to say so).
    pub fn new(active: bool) -> Self {
        ACTIVE.store(active, Ordering::Relaxed);
        Self { active }
    }

    /// How long after the start RustDDS's errors are held back.
    pub const WINDOW: Duration = Duration::from_secs(10);

    fn holds(&self, meta: &Metadata<'_>, now: Instant) -> bool {
        self.active
            && *meta.level() == Level::ERROR
            && meta.target().starts_with("rustdds")
            && STARTED
                .get()
                .is_some_and(|t| now.saturating_duration_since(*t) < Self::WINDOW)
    }
}

impl<S> Filter<S> for KeyExchangeQuiet {
    fn enabled(&self, meta: &Metadata<'_>, _: &Context<'_, S>) -> bool {
        !self.holds(meta, Instant::now())
    }

    // (no level of its own: combined with `and`, the other filter's hint stands)
    fn max_level_hint(&self) -> Option<LevelFilter> {
        Some(LevelFilter::TRACE)
    }

    // (time decides, so every RustDDS event is asked)
    fn callsite_enabled(&self, meta: &'static Metadata<'static>) -> Interest {
        match meta.target().starts_with("rustdds") {
            true => Interest::sometimes(),
            false => Interest::always(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_rustdds_errors_inside_the_window_are_held() {
        use tracing::callsite::Identifier;
        struct Site;
        impl tracing::callsite::Callsite for Site {
            fn set_interest(&self, _: Interest) {}
            fn metadata(&self) -> &Metadata<'_> {
                unreachable!()
            }
        }
        static SITE: Site = Site;
        let meta = |target: &'static str, level| {
            Metadata::new(
                "e",
                target,
                level,
                None,
                None,
                None,
                tracing::field::FieldSet::new(&[], Identifier(&SITE)),
                tracing::metadata::Kind::EVENT,
            )
        };
        let t0 = Instant::now();
        let _ = STARTED.set(t0);
        let t0 = *STARTED.get().unwrap();
        let quiet = KeyExchangeQuiet::new(true);
        let error = meta("rustdds::rtps::message_receiver", Level::ERROR);
        assert!(quiet.holds(&error, t0 + Duration::from_secs(1)));
        assert!(!quiet.holds(
            &error,
            t0 + KeyExchangeQuiet::WINDOW + Duration::from_millis(1)
        ));
        let warn = meta("rustdds::rtps::message_receiver", Level::WARN);
        assert!(!quiet.holds(&warn, t0));
        let ours = meta("ipiv::ros::nodes::sim_clock", Level::ERROR);
        assert!(!quiet.holds(&ours, t0));
        let told = KeyExchangeQuiet { active: false }; // RUST_LOG set
        assert!(!told.holds(&error, t0));
    }
}
