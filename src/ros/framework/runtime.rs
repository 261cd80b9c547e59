//! What every node process shares: the spinner thread, Ctrl-C/SIGTERM as an event, periodic
//! ticks, header stamps, and waiting for matched readers before the first sample.

use std::pin::pin;
use std::time::{Duration, Instant};

use futures::channel::mpsc::{unbounded, UnboundedReceiver, UnboundedSender};
use futures::StreamExt;
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, Publisher, ROSTime, Subscription,
};

use crate::error::{Debugged, Error, Result};
use crate::wire::msgs::{Header, Time};
use crate::wire::topics::{self, AnyTopic, Topic};

/// The DDS topic for `t`: the node set's QoS plus a reliable send window of [`topics::WINDOW`]
/// samples (ros2-client's QoS profile has no resource limits, so the topic carries them and
/// the writers inherit them).
fn dds_topic(ctx: &Context, t: AnyTopic, limit: usize) -> Result<ros2_client::dds::rustdds::Topic> {
    use ros2_client::dds::rustdds::{policy, QosPolicies, QosPolicyBuilder, TopicKind};
    let (ns, base) = t.namespace_and_base();
    let name = Name::new(ns, base)
        .map_err(|e| Error::dds(t.name, "naming the topic", Debugged::of(&e)))?;
    let anchor = NodeName::new("/", "ipiv")
        .map_err(|e| Error::dds(t.name, "naming the topic", Debugged::of(&e)))?;
    let window = i32::try_from(limit).unwrap_or(i32::MAX);
    let qos = QosPolicies::from(&topics::qos()).modify_by(
        &QosPolicyBuilder::new()
            .resource_limits(policy::ResourceLimits {
                max_samples: window,
                max_instances: 1,
                max_samples_per_instance: window,
            })
            .build(),
    );
    ctx.domain_participant()
        .create_topic(
            name.to_dds_name("rt", &anchor, ""),
            MessageTypeName::new(t.package(), t.type_short()).dds_msg_type(),
            &qos,
            TopicKind::NoKey,
        )
        .map_err(|e| Error::dds(t.name, "creating the topic", Debugged::of(&e)))
}

/// A publisher on `t` with the QoS its writers offer ([`topics::offered_qos`]).
pub fn publisher<M: serde::Serialize>(
    ctx: &Context,
    node: &mut Node,
    t: Topic<M>,
) -> Result<Publisher<M>> {
    let topic = dds_topic(ctx, t.any, topics::WINDOW)?;
    node.create_publisher(&topic, Some(topics::offered_qos(t.name)))
        .map_err(|e| Error::dds(t.name, "creating a publisher", Debugged::of(&e)))
}

/// A subscription to `t` with the node set's QoS (volatile: no old samples, for a restarted
/// node and for an observer alike; see [`topics`]).
pub fn subscription<M: 'static>(
    ctx: &Context,
    node: &mut Node,
    t: Topic<M>,
) -> Result<Subscription<M>> {
    subscription_with(ctx, node, t, topics::qos())
}

/// A subscription to `t` requesting `qos` (a robot's sensor stream: [`topics::sensor_qos`]).
pub fn subscription_with<M: 'static>(
    ctx: &Context,
    node: &mut Node,
    t: Topic<M>,
    qos: ros2_client::QosProfile,
) -> Result<Subscription<M>> {
    let topic = dds_topic(ctx, t.any, topics::READER_LIMIT)?;
    node.create_subscription(&topic, Some(qos))
        .map_err(|e| Error::dds(t.name, "creating a subscription", Debugged::of(&e)))
}

/// Runs the node's background tasks (discovery, parameters, graph, and the parameter services
/// ros2-client starts itself for a node with `start_parameter_services`) on their own thread;
/// the returned guard joins it. The spinner owns those services' DDS entities, so it must end
/// while the node's participant still runs: declare the guard after the context and before the
/// node (`let _spinner; let mut node = …; _spinner = spawn_spinner(&mut node)?;`). Then the
/// node drops first, which tells the spinner to stop, and the guard's drop waits for it. (A
/// spinner left running past the participant removed its six services' twelve readers and
/// writers from a stopped event loop and logged "Cannot remove Reader/Writer … Disconnected"
/// at exit; a guard dropped before its node stops the spinner itself, and the node's drop
/// then logs "Cannot notify spin task to stop".)
pub fn spawn_spinner(node: &mut Node) -> Result<ServiceThread> {
    use futures::FutureExt;
    let spinner = node
        .spinner()
        .map_err(|e| Error::dds("node", "starting its spinner", Debugged::of(&e)))?;
    ServiceThread::spawn("ros-spinner", move |stop| {
        futures::executor::block_on(async {
            futures::select! {
                r = spinner.spin().fuse() => if let Err(e) = r {
                    tracing::error!("spinner stopped: {e:?}");
                },
                _ = stop.fuse() => {}
            }
        })
    })
}

/// What ends a [`ServiceThread`]'s work: resolves when the thread's owner is dropped.
pub type Stop = futures::channel::oneshot::Receiver<()>;

/// A node's background thread (its services, its status reports) holding DDS entities,
/// stopped and joined when dropped — while the node and its DDS participant still exist:
/// entities removed after the participant's event loop has stopped make RustDDS log "Cannot
/// remove Reader/Writer … Disconnected" at exit (3 of 8 runs of `ipiv run` did, before). A
/// thread still busy after [`SERVICE_STOP`] is left to the process's exit.
pub struct ServiceThread {
    stop: Option<futures::channel::oneshot::Sender<()>>,
    done: std::sync::mpsc::Receiver<()>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How long dropping a [`ServiceThread`] waits for it.
pub const SERVICE_STOP: Duration = Duration::from_secs(1);

impl ServiceThread {
    /// Runs `work` on a thread named `name`; `work` returns once its [`Stop`] resolves.
    pub fn spawn(name: &str, work: impl FnOnce(Stop) + Send + 'static) -> Result<Self> {
        let (tx, rx) = futures::channel::oneshot::channel();
        let (done_tx, done) = std::sync::mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || {
                let _done = done_tx; // dropped when `work` ends, however it ends
                work(rx)
            })
            .map_err(|e| Error::process(format!("the {name} thread"), e.to_string()))?;
        Ok(Self {
            stop: Some(tx),
            done,
            thread: Some(thread),
        })
    }
}

impl Drop for ServiceThread {
    fn drop(&mut self) {
        drop(self.stop.take()); // the receiver resolves (cancelled)
        if let Err(std::sync::mpsc::RecvTimeoutError::Disconnected) =
            self.done.recv_timeout(SERVICE_STOP)
        {
            if let Some(t) = self.thread.take() {
                let _ = t.join();
            }
        }
    }
}

/// Ctrl-C or SIGTERM as a stream that yields once per signal (installs the process's one
/// signal handler).
pub fn stop_signal() -> Result<UnboundedReceiver<()>> {
    let (tx, rx) = unbounded();
    ctrlc::set_handler(move || {
        let _ = tx.unbounded_send(());
    })
    .map_err(|e| Error::process("signal handler", e.to_string()))?;
    Ok(rx)
}

/// The samples of `sub` until a stop arrives on `stop`; an undecodable sample is logged (naming
/// `topic`) and skipped. The input loop of a node with one input.
pub fn samples_until_stopped<'a, M: serde::de::DeserializeOwned + 'static>(
    sub: &'a Subscription<M>,
    topic: &'static str,
    stop: UnboundedReceiver<()>,
) -> impl futures::Stream<Item = M> + 'a {
    futures::stream::select(sub.async_stream().map(Some), stop.map(|_| None))
        .take_while(|s| futures::future::ready(s.is_some()))
        .filter_map(move |s| {
            futures::future::ready(match s {
                Some(Ok((m, _))) => Some(m),
                Some(Err(e)) => {
                    tracing::warn!("{topic}: undecodable sample: {e:?}");
                    None
                }
                None => None,
            })
        })
}

/// A stream of instants `start + k·period` (k = 1, 2, …), from a thread that sleeps until each
/// deadline, so ticks do not drift; the thread ends when the receiver is dropped.
pub fn ticker(period: Duration) -> UnboundedReceiver<Instant> {
    let (tx, rx): (UnboundedSender<Instant>, _) = unbounded();
    let start = Instant::now();
    let _ = std::thread::Builder::new()
        .name("ticker".into())
        .spawn(move || {
            tick_loop(start, period, Instant::now, std::thread::sleep, |due| {
                tx.unbounded_send(due).is_ok()
            })
        });
    rx
}

/// The ticker's loop over a clock (`now`, `sleep`): sleeps until `start + k·period`, hands
/// that instant to `send`, and goes on while `send` accepts. Each deadline comes from `start`,
/// not from the last wake-up, so a late wake-up delays one tick and never the ones after it.
fn tick_loop(
    start: Instant,
    period: Duration,
    mut now: impl FnMut() -> Instant,
    mut sleep: impl FnMut(Duration),
    mut send: impl FnMut(Instant) -> bool,
) {
    let mut k: u32 = 1;
    loop {
        let due = start + period * k;
        if let Some(d) = due.checked_duration_since(now()) {
            sleep(d);
        }
        if !send(due) {
            return;
        }
        k = k.saturating_add(1);
    }
}

/// A header stamped with the node's clock ([`crate::ros::framework::ros_time::now`]).
pub fn header(frame_id: &str) -> Header {
    Header {
        stamp: crate::ros::framework::ros_time::now().unwrap_or_default(),
        frame_id: frame_id.to_string(),
    }
}

/// The wall clock, nanoseconds since the epoch (what headers are stamped with).
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX))
}

/// Nanoseconds since the epoch of a header's stamp.
pub fn stamp_ns(h: &Header) -> i64 {
    time_ns(&h.stamp)
}

/// Nanoseconds since the epoch of a builtin_interfaces/Time.
pub fn time_ns(t: &Time) -> i64 {
    t.nanos()
}

/// builtin_interfaces/Time of a ROS time.
pub fn stamp(t: ROSTime) -> Time {
    let ns = t.to_nanos();
    Time {
        sec: ns.div_euclid(1_000_000_000) as i32,
        nanosec: ns.rem_euclid(1_000_000_000) as u32,
    }
}

/// Blocks until `publisher` has at least `n` matched subscriptions (so no sample is lost to
/// discovery), logging every few seconds while it waits: Ok(false) if a stop came first, and
/// [`Error::DiscoveryStalled`] once `give_up`'s limit has passed since its instant (the node's
/// first wait) with fewer (None: it waits on).
pub fn wait_for_readers<M: serde::Serialize>(
    node: &Node,
    publisher: &Publisher<M>,
    topic: &str,
    n: usize,
    give_up: Option<(Instant, Duration)>,
    stop: &mut UnboundedReceiver<()>,
) -> Result<bool> {
    use futures::FutureExt;
    if n == 0 {
        return Ok(true);
    }
    let started = Instant::now();
    let stalled = |have: usize| {
        let (_, limit) = give_up.filter(|(since, limit)| since.elapsed() >= *limit)?;
        Some(Error::DiscoveryStalled {
            topic: topic.to_string(),
            have,
            want: n,
            after_s: limit.as_secs() as u32,
        })
    };
    // The first match, without counting (ros2-client logs an error when a writer that has
    // never matched is counted). A fresh wait checks the match map itself; after that it
    // resolves only on a match event, and ros2-client drops those when its 8-event queue is
    // full (a burst of discovery while this thread was not scheduled): a wait that missed its
    // event would never end. So the wait is made afresh every 200 ms ...
    let first = futures::executor::block_on(async {
        let mut log = ticker(Duration::from_secs(5));
        let mut recheck = ticker(Duration::from_millis(200));
        loop {
            let mut matched = pin!(publisher.wait_for_subscription(node).fuse());
            loop {
                futures::select! {
                    _ = matched => return Ok(true),
                    _ = stop.next() => return Ok(false),
                    _ = recheck.next() => break,
                    _ = log.next() => tracing::warn!("{topic}: waiting for {n} matched reader(s), have 0"),
                }
            }
            if let Some(e) = stalled(0) {
                return Err(e);
            }
        }
    });
    if !first? {
        return Ok(false);
    }
    // ... then the rest, by count.
    let mut next_log = Instant::now() + Duration::from_secs(5);
    loop {
        let have = publisher.get_subscription_count(node);
        if have >= n {
            tracing::info!(
                "{topic}: {have} reader(s) matched after {:.2} s",
                started.elapsed().as_secs_f64()
            );
            return Ok(true);
        }
        if let Ok(()) = stop.try_recv() {
            return Ok(false);
        }
        if let Some(e) = stalled(have) {
            return Err(e);
        }
        if Instant::now() >= next_log {
            tracing::warn!("{topic}: waiting for {n} matched reader(s), have {have}");
            next_log += Duration::from_secs(5);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dropping a service thread ends its work and waits for it (what it owns is gone when
    /// the drop returns); one that ignores its stop delays the drop by at most SERVICE_STOP.
    #[test]
    fn a_dropped_service_thread_has_finished_its_work() {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        let finished = Arc::new(AtomicBool::new(false));
        let f = finished.clone();
        let t = ServiceThread::spawn("test", move |stop| {
            futures::executor::block_on(stop).ok();
            std::thread::sleep(Duration::from_millis(50)); // cleaning up
            f.store(true, Ordering::SeqCst);
        })
        .unwrap();
        std::thread::sleep(Duration::from_millis(20));
        assert!(!finished.load(Ordering::SeqCst), "it ran before its stop");
        drop(t);
        assert!(
            finished.load(Ordering::SeqCst),
            "the drop returned before the work ended"
        );
        let started = Instant::now();
        drop(
            ServiceThread::spawn("deaf", |_stop| std::thread::sleep(Duration::from_secs(5)))
                .unwrap(),
        );
        let waited = started.elapsed();
        assert!(
            (SERVICE_STOP..SERVICE_STOP * 5).contains(&waited),
            "{waited:?}"
        );
    }

    #[test]
    fn stamps_split_nanoseconds() {
        let t = stamp(ROSTime::from_nanos(3_000_000_007));
        assert_eq!((t.sec, t.nanosec), (3, 7));
    }

    /// On a clock whose every sleep oversleeps by 0.7 ms (and one by a whole 45 ms stall), the
    /// wake-ups stay on the grid start + k·20 ms: the ticks the stall overran follow at once and
    /// the next one is on time again. A
    /// ticker that sleeps one period after each wake-up drifts 0.7 ms per tick here and fails.
    #[test]
    fn ticks_do_not_drift() {
        use std::cell::Cell;
        let start = Instant::now();
        let period = Duration::from_millis(20);
        let clock = Cell::new(start);
        let mut wakes = Vec::new();
        let mut sleeps = 0;
        tick_loop(
            start,
            period,
            || clock.get(),
            |d| {
                sleeps += 1;
                let late = if sleeps == 10 { 45_000 } else { 700 };
                clock.set(clock.get() + d + Duration::from_micros(late));
            },
            |due| {
                wakes.push((due, clock.get()));
                wakes.len() < 200
            },
        );
        assert_eq!(wakes.len(), 200);
        for (k, (due, woke)) in wakes.iter().enumerate() {
            assert_eq!(*due, start + period * (k as u32 + 1), "tick {k}");
            assert!(*woke >= *due, "tick {k} came early");
            let late = *woke - *due;
            // The stall (at tick 9) makes ticks 9–11 late; they are sent at once, then the
            // grid holds again.
            if !(9..=11).contains(&k) {
                assert!(late <= Duration::from_micros(700), "tick {k} {late:?} late");
            }
        }
        // And the real thread: never early.
        let rx = ticker(Duration::from_millis(2));
        for due in futures::executor::block_on_stream(rx).take(5) {
            assert!(Instant::now() >= due);
        }
    }
}
