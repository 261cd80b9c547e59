//! Each node's `/diagnostics`: one `DiagnosticStatus` a second in diagnostic_updater's
//! conventions (name `<node>: <task>`, a level with a message, key-values), built from counters
//! the node's loop keeps in a [`Shared`] and published by a thread of its own, so a node
//! waiting for input still reports (a silent node is what monitors call stale). The counters
//! and their report are each node's own (`crate::ros::nodes::*_health`).

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros2_client::{Context, Node};

use crate::error::Result;
use crate::ros::framework::runtime;
use crate::wire::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue, ERROR, OK};
use crate::wire::msgs::Header;
use crate::wire::topics;

/// How often each node reports.
pub const PERIOD: Duration = Duration::from_secs(1);

/// The hardware every status names.
pub const HARDWARE_ID: &str = "cartpole";

/// Counters a node's loop updates and its reporter reads.
pub type Shared<T> = Arc<Mutex<T>>;

/// A status's level, message and key-values, before it is named.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Report {
    pub level: u8,
    pub message: String,
    pub values: Vec<KeyValue>,
}

impl Report {
    /// A report at `level` saying `message`.
    pub fn new(level: u8, message: impl Into<String>) -> Self {
        Self {
            level,
            message: message.into(),
            values: Vec::new(),
        }
    }

    /// The value of key `key`, if the report has it.
    pub fn value(&self, key: &str) -> Option<&str> {
        self.values
            .iter()
            .find(|kv| kv.key == key)
            .map(|kv| kv.value.as_str())
    }

    /// Adds the key-value `key: value`.
    pub fn kv(mut self, key: &str, value: impl std::fmt::Display) -> Self {
        self.values.push(KeyValue {
            key: key.to_string(),
            value: value.to_string(),
        });
        self
    }
}

/// The reporter thread; it stops (and is joined) when this is dropped.
pub struct Reporter {
    _thread: runtime::ServiceThread,
}

/// Starts publishing `name`'s status on `/diagnostics` every [`PERIOD`]: `report` gets the
/// counters and the time since the last report (for per-second rates); while the node is not
/// active (its `lifecycle`), the level is OK and the message says so.
pub fn start<T: Send + 'static>(
    ctx: &Context,
    node: &mut Node,
    name: &str,
    lifecycle: crate::ros::framework::lifecycle::Lifecycle,
    counters: Shared<T>,
    mut report: impl FnMut(&T, Duration) -> Report + Send + 'static,
) -> Result<Reporter> {
    let publisher = runtime::publisher::<DiagnosticArray>(ctx, node, topics::ROS_DIAGNOSTICS)?;
    let name = name.to_string();
    let thread = runtime::ServiceThread::spawn("diagnostics", move |mut stop| {
        let mut last = Instant::now();
        let mut next = last + PERIOD;
        while let Ok(None) = stop.try_recv() {
            let now = Instant::now();
            if now < next {
                std::thread::sleep((next - now).min(Duration::from_millis(50)));
                continue;
            }
            next += PERIOD;
            let mut r = match counters.lock() {
                Ok(c) => report(&c, now - last),
                Err(_) => Report::new(ERROR, "node state lost"),
            };
            if !lifecycle.is_active() {
                r.level = OK;
                r.message = format!(
                    "{} (lifecycle): publishing nothing",
                    crate::ros::framework::lifecycle::label(lifecycle.current())
                );
            }
            last = now;
            let msg = DiagnosticArray {
                header: Header {
                    stamp: runtime::stamp(ros2_client::ROSTime::from_nanos(runtime::now_ns())),
                    frame_id: String::new(),
                },
                status: vec![DiagnosticStatus {
                    level: r.level,
                    name: name.clone(),
                    message: r.message,
                    hardware_id: HARDWARE_ID.to_string(),
                    values: r.values,
                }],
            };
            if let Err(e) = publisher.publish(msg) {
                tracing::debug!("publishing {}: {e:?}", topics::ROS_DIAGNOSTICS.name);
            }
        }
    })?;
    Ok(Reporter { _thread: thread })
}

/// A per-second rate of a counter that went from `before` to `now` over `dt`.
pub fn rate(before: u64, now: u64, dt: Duration) -> f64 {
    now.saturating_sub(before) as f64 / dt.as_secs_f64().max(1e-9)
}

/// Applies `f` to the counters (a poisoned lock loses the update, never the node).
pub fn update<T>(counters: &Shared<T>, f: impl FnOnce(&mut T)) {
    if let Ok(mut c) = counters.lock() {
        f(&mut c);
    }
}
