//! The process's log events on `/rosout`, as rclcpp puts them there: a `tracing` layer that
//! publishes every event of this crate at INFO and above as an `rcl_interfaces/msg/Log` (the
//! logger name, level, message, file, function and line, stamped with the wall clock) through
//! the rosout writer of the process's node, so that `ros2 topic echo /rosout` and rqt_console
//! see a node's warnings and not only its stderr.
//!
//! tracing's dispatcher is process-wide, and so is the one thing this layer keeps: the node it
//! publishes for, which [`attach`] sets when the process makes its node (a layer installed at
//! start-up cannot be handed a node made later in some command). It holds the node's writer
//! weakly: once the node is gone, its events go to stderr alone.

use std::cell::Cell;
use std::fmt::Write as _;
use std::sync::{Arc, Mutex, OnceLock, Weak};

use ros2_client::{log::Log as ClientLog, Publisher, RosoutRaw};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};

use crate::wire::rcl_interfaces::Log;

/// The node whose `/rosout` writer the layer publishes on.
struct Attached {
    /// The logger name: the node's namespace and name joined by dots (`ipiv.policy`).
    name: String,
    writer: Weak<Option<Publisher<ClientLog>>>,
}

fn attached() -> &'static Mutex<Option<Attached>> {
    static ATTACHED: OnceLock<Mutex<Option<Attached>>> = OnceLock::new();
    ATTACHED.get_or_init(|| Mutex::new(None))
}

/// rclcpp's logger name of a node: `/ipiv/policy` → `ipiv.policy`.
pub fn logger_name(fully_qualified: &str) -> String {
    fully_qualified
        .trim_start_matches('/')
        .split('/')
        .filter(|s| !s.is_empty())
        .collect::<Vec<_>>()
        .join(".")
}

/// Publishes the process's log events for `node` from now on (the first node a process makes
/// keeps them: a later one, e.g. the launcher's lifecycle clients' node, does not take over).
pub fn attach(node: &ros2_client::Node) {
    let handle = node.logging_handle();
    let writer: Arc<Option<Publisher<ClientLog>>> = handle.rosout_writer();
    let mut slot = attached().lock().unwrap_or_else(|e| e.into_inner());
    if slot.as_ref().is_some_and(|a| a.writer.strong_count() > 0) {
        return;
    }
    *slot = Some(Attached {
        name: logger_name(&node.fully_qualified_name()),
        writer: Arc::downgrade(&writer),
    });
}

/// The rosout level of a tracing level (`None`: below INFO, not published).
pub fn level(l: Level) -> Option<u8> {
    match l {
        Level::ERROR => Some(Log::ERROR),
        Level::WARN => Some(Log::WARN),
        Level::INFO => Some(Log::INFO),
        _ => None,
    }
}

/// The event's text: its message, then its other fields as ` key=value`.
#[derive(Default)]
struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let rest = std::mem::take(&mut self.0);
            let _ = write!(self.0, "{value:?}{rest}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.insert_str(0, value);
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }
}

/// The layer: install it with a filter that passes this crate's events at INFO and above
/// ([`filter`]).
pub struct RosoutLayer;

/// Which events reach `/rosout`: this crate's, at INFO and above (ros2-client's and RustDDS's
/// own logging stays on stderr, as an rmw's does).
pub fn filter() -> tracing_subscriber::filter::Targets {
    tracing_subscriber::filter::Targets::new().with_target("ipiv", Level::INFO)
}

thread_local! {
    /// Set while this thread publishes a log event: anything logged on the way is not published
    /// again.
    static PUBLISHING: Cell<bool> = const { Cell::new(false) };
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        let Some(level) = level(*meta.level()) else {
            return;
        };
        // Not while this thread publishes already, nor while its thread-locals are torn down.
        if PUBLISHING.try_with(|p| p.replace(true)).unwrap_or(true) {
            return;
        }
        struct Done;
        impl Drop for Done {
            fn drop(&mut self) {
                let _ = PUBLISHING.try_with(|p| p.set(false));
            }
        }
        let _done = Done; // reset however this returns
        let target = {
            let slot = attached().lock().unwrap_or_else(|e| e.into_inner());
            slot.as_ref()
                .and_then(|a| a.writer.upgrade().map(|w| (a.name.clone(), w)))
        };
        if let Some((name, writer)) = target {
            if let Some(w) = writer.as_ref() {
                let mut text = Text::default();
                event.record(&mut text);
                let ns = crate::ros::framework::runtime::now_ns();
                let _ = w.publish(ClientLog {
                    stamp: ros2_client::ROSTime::from_nanos(ns).into(),
                    level,
                    name,
                    msg: text.0,
                    file: meta.file().unwrap_or_default().to_string(),
                    function: meta.module_path().unwrap_or_default().to_string(),
                    line: meta.line().unwrap_or(0),
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logger_names_are_rclcpp_s() {
        assert_eq!(logger_name("/ipiv/policy"), "ipiv.policy");
        assert_eq!(logger_name("/talker"), "talker");
        assert_eq!(logger_name("/a/b/c"), "a.b.c");
    }

    #[test]
    fn info_and_above_are_published_debug_is_not() {
        assert_eq!(level(Level::ERROR), Some(Log::ERROR));
        assert_eq!(level(Level::WARN), Some(Log::WARN));
        assert_eq!(level(Level::INFO), Some(Log::INFO));
        assert_eq!(level(Level::DEBUG), None);
        assert_eq!(level(Level::TRACE), None);
    }

    /// The message comes first, then the other fields, whatever order they were recorded in.
    #[test]
    fn the_text_is_the_message_then_the_fields() {
        use tracing_subscriber::layer::SubscriberExt;
        struct Capture(Arc<Mutex<Vec<String>>>);
        impl<S: Subscriber> Layer<S> for Capture {
            fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
                let mut t = Text::default();
                event.record(&mut t);
                self.0.lock().unwrap().push(t.0);
            }
        }
        let seen = Arc::new(Mutex::new(Vec::new()));
        let subscriber = tracing_subscriber::registry().with(Capture(seen.clone()));
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(step = 3, "non-finite observation {}", "x");
            tracing::info!("plain");
        });
        assert_eq!(
            *seen.lock().unwrap(),
            ["non-finite observation x step=3", "plain"]
        );
    }
}
