//! The simulator node's clock, without DDS: what each command and each tick does to the
//! episode and to the counts of [`SimSummary`] — lockstep (the answer steps the plant; a tick
//! with no step re-sends the state) or real-time (the answer waits for the tick; a tick without
//! one holds the episode's last command — action 0 before any — and counts a deadline miss, or an overrun when the simulator's
//! own loop ran late; told to, it starts only once the loop first answers). The node ([`crate::ros::nodes::sim_node`]) only wires it to the topics.

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::env::sim::{SimCore, Verdict};
use crate::ros::framework::latency::Histogram;
use crate::ros::framework::log_throttle::Throttle;
use crate::ros::nodes::sim_health::SimHealth;
use crate::wire::msgs::Command;

/// How the simulator advances. Its period (the real-time step, or lockstep's re-send
/// interval) is within [`Clock::PERIOD_MS`]: [`Clock::new`] checks it, and a run plan's clock
/// deserialises through it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(into = "ClockSpec", try_from = "ClockSpec")]
pub enum Clock {
    Lockstep { resend: Duration },
    RealTime { period: Duration },
}

/// A clock as a file writes it: its kind and its period in ms.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ClockSpec {
    real_time: bool,
    period_ms: u64,
}

impl Clock {
    /// The periods a clock may have (ms): 1 ms to 60 s.
    pub const PERIOD_MS: std::ops::RangeInclusive<u64> = 1..=60_000;
    /// Lockstep's re-send interval unless told otherwise (ms).
    pub const DEFAULT_RESEND_MS: u64 = 250;

    /// A real-time clock stepping every `period_ms`, or lockstep re-sending every
    /// `period_ms`; a period outside [`Clock::PERIOD_MS`] is refused, naming `field`.
    pub fn new(real_time: bool, period_ms: u64, field: &str) -> crate::error::Result<Self> {
        if !Self::PERIOD_MS.contains(&period_ms) {
            return Err(crate::error::Error::invalid(
                field,
                format!(
                    "{period_ms} ms is outside {}–{} ms",
                    Self::PERIOD_MS.start(),
                    Self::PERIOD_MS.end()
                ),
            ));
        }
        let ms = Duration::from_millis(period_ms);
        Ok(match real_time {
            true => Self::RealTime { period: ms },
            false => Self::Lockstep { resend: ms },
        })
    }

    /// Its period: the real-time step, or lockstep's re-send interval.
    pub fn period(self) -> Duration {
        match self {
            Self::Lockstep { resend } => resend,
            Self::RealTime { period } => period,
        }
    }
}

impl From<Clock> for ClockSpec {
    fn from(c: Clock) -> Self {
        Self {
            real_time: matches!(c, Clock::RealTime { .. }),
            period_ms: u64::try_from(c.period().as_millis()).unwrap_or(u64::MAX),
        }
    }
}

impl TryFrom<ClockSpec> for Clock {
    type Error = crate::error::Error;
    fn try_from(s: ClockSpec) -> crate::error::Result<Self> {
        Self::new(s.real_time, s.period_ms, "clock.period_ms")
    }
}

/// What the simulator saw, written when it stops.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct SimSummary {
    /// Episode index and return of every finished episode.
    pub episodes: Vec<(u32, f64)>,
    pub steps: u64,
    pub states_published: u64,
    pub wall_s: f64,
    pub steps_per_s: f64,
    /// Commands with a bad action or force, or for a step not yet reached.
    pub commands_rejected: u64,
    /// Commands for an earlier step than the current one (or while between steps).
    pub commands_stale: u64,
    /// Lockstep: states re-sent while waiting. Real-time: steps that held the episode's last
    /// command (action 0 before any).
    pub resends: u64,
    pub deadline_misses: u64,
    /// Real-time: ticks skipped because the simulator itself ran late (its state had gone out
    /// less than half a period before the tick).
    pub overruns: u64,
    /// State published → its command received, microseconds (median, 99th percentile, max).
    pub latency_us_p50: f64,
    pub latency_us_p99: f64,
    pub latency_us_max: f64,
    /// Real-time: how late the latest-arriving missed command was (0: none arrived late).
    pub late_us_max: f64,
    /// Real-time, told to await the loop: how long its first state waited for an answer
    /// (re-sent every period meanwhile) before the clock started, seconds.
    #[serde(default)]
    pub start_wait_s: f64,
    /// How often it was paused (deactivated: the launcher pauses it while a dead node is
    /// restarted), and the longest time from a pause to its next step, seconds — for a
    /// respawn, the restart and the re-admission together.
    #[serde(default)]
    pub pauses: u64,
    #[serde(default)]
    pub pause_s_max: f64,
    /// Real-time, told to await the loop: how often, resumed after a pause, it stepped on
    /// once the loop answered steadily again (a restarted node re-admitted), and how often it
    /// gave up waiting after [`READMIT_LIMIT`] and stepped on with the held action, counted as
    /// a miss (the held state's reading is one the noise injector drops, say).
    #[serde(default)]
    pub readmissions: u64,
    #[serde(default)]
    pub readmit_gave_up: u64,
    /// The longest the simulator went without a step (a stalled or restarting graph), seconds.
    pub max_hold_s: f64,
    /// Real-time: the platform's floor, a bare timer beside the simulator at its period
    /// ([`crate::ros::framework::floor`]): ticks, how many woke more than 10 ms late, the 99th percentile
    /// and maximum lateness (µs).
    pub floor_ticks: u64,
    pub floor_stalls: u64,
    pub floor_late_us_p99: f64,
    pub floor_late_us_max: f64,
    /// Real-time: deadline misses that overlap a stall of the bare timer (the platform's), and
    /// the rest (attributable to the node set).
    pub misses_platform: u64,
    pub misses_node_set: u64,
}

impl SimSummary {
    /// The platform's floor beside a real-time run, and which of its deadline `misses` (each
    /// from the deadline to the command) coincide with a stall of the bare timer.
    pub fn add_floor(
        &mut self,
        floor: &crate::ros::framework::floor::Floor,
        misses: &[(Instant, Instant)],
    ) {
        self.floor_ticks = floor.ticks;
        self.floor_stalls = floor.stalls.len() as u64;
        self.floor_late_us_p99 = floor.late_quantile_us(0.99);
        self.floor_late_us_max = floor.late_quantile_us(1.0);
        self.misses_platform = floor.platform_misses(misses) as u64;
        self.misses_node_set = self.deadline_misses - self.misses_platform;
    }

    /// Writes it as JSON to `path` (atomically: a reader never sees half of it).
    pub fn write(&self, path: &std::path::Path) -> crate::error::Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| crate::error::Error::invalid("summary", e.to_string()))?;
        crate::agent::checkpoint::write_atomic(path, &text)
    }
}

pub use crate::ros::framework::node::Flow;

impl Clock {
    /// Its name, as `--clock` takes it.
    pub fn name(self) -> &'static str {
        match self {
            Clock::Lockstep { .. } => "lockstep",
            Clock::RealTime { .. } => "real-time",
        }
    }
}

/// The simulator's state between events: the plant, the clock's bookkeeping and the counts.
pub struct SimClock {
    pub sim: SimCore,
    clock: Clock,
    /// Stop after this many episodes (None: never).
    episodes: Option<u32>,
    pub summary: SimSummary,
    latencies: Histogram,
    /// When the current state went out.
    published_at: Instant,
    last_step_at: Instant,
    /// Real-time: the answer to the current step, applied at the next tick.
    pending: Option<usize>,
    /// Real-time: the last step that missed its deadline, and when its state went out.
    missed: Option<(u32, u32, Instant)>,
    /// Real-time: every miss, (state out, tick), for the platform floor.
    pub misses: Vec<(Instant, Instant)>,
    /// The last applied action in this episode (held on a miss; 0 at an episode's start).
    held: usize,
    steps_at_last_tick: u64,
    finished: u32,
    /// Late commands' warnings, throttled.
    late_log: Throttle,
    /// Rejected commands' warnings, throttled (ten a second: a few bad ones are each logged).
    rejected_log: Throttle,
    /// Real-time: the clock has not started yet — it waits for a steady loop (re-sending the
    /// first state every period), since when.
    awaiting: Option<Instant>,
    /// Consecutive periods whose re-sent first state must be answered before the clock starts.
    steady_needed: u32,
    /// Consecutive periods answered so far.
    steady: u32,
    /// The action of an answer to the first state that came since the last tick.
    answered: Option<usize>,
    /// The clock has started once: a later wait (after a pause) is a re-admission.
    started_once: bool,
    /// When it was paused, until its next step.
    paused_at: Option<Instant>,
    /// [`READMIT_LIMIT`] (shorter in the tests).
    readmit_limit: Duration,
}

/// How long a real-time clock resumed after a pause waits for a steady loop before it steps
/// on with the held action: a state whose reading never gets through (the noise injector's
/// lost-observation fault drops every copy of it) is not answered however often it is sent.
pub const READMIT_LIMIT: Duration = Duration::from_secs(5);

impl SimClock {
    /// `sim` on `clock`, for `episodes` episodes; the node publishes the first state with
    /// [`SimClock::publish`] before the first event.
    pub fn new(sim: SimCore, clock: Clock, episodes: Option<u32>) -> Self {
        let now = Instant::now();
        Self {
            sim,
            clock,
            episodes,
            summary: SimSummary::default(),
            latencies: Histogram::default(),
            published_at: now,
            last_step_at: now,
            pending: None,
            missed: None,
            misses: Vec::new(),
            held: 0,
            steps_at_last_tick: 0,
            finished: 0,
            late_log: Throttle::default(),
            rejected_log: Throttle::with_burst(Throttle::PERIOD, 10),
            awaiting: None,
            steady_needed: 0,
            steady: 0,
            answered: None,
            started_once: false,
            paused_at: None,
            readmit_limit: READMIT_LIMIT,
        }
    }

    /// A real-time clock that starts only once `periods` consecutive periods have each seen
    /// a command answer its first state, re-sending that state every period until then (0:
    /// it starts at once). One answer proves the loop's paths are up; a secured node set asks
    /// for a second of them, so that the key exchanges still under way after its endpoints
    /// matched (its recorder's and live view's too) are over before a step can be missed.
    /// Lockstep waits for every answer anyway. It waits the same way each time it resumes
    /// after a pause ([`SimClock::resume`]), with the state it holds.
    pub fn awaiting_steady_answers(mut self, periods: u32) -> Self {
        if let (true, Clock::RealTime { .. }) = (periods > 0, self.clock) {
            self.awaiting = Some(Instant::now());
            self.steady_needed = periods;
        }
        self
    }

    /// The clock's period: the re-send interval in lockstep, the step period in real time.
    pub fn period(&self) -> Duration {
        self.clock.period()
    }

    /// Sends the current state through `out` and notes when.
    pub fn publish(&mut self, out: &mut dyn FnMut(&SimCore)) {
        out(&self.sim);
        self.summary.states_published += 1;
        self.published_at = Instant::now();
    }

    /// The node stops stepping (deactivated): an answer it held and a miss it was timing are
    /// forgotten, so nothing from before carries over when it steps again.
    pub fn pause(&mut self) {
        self.pending = None;
        self.missed = None;
        self.summary.pauses += 1;
        self.paused_at.get_or_insert_with(Instant::now);
    }

    /// The node (re)starts stepping now: the hold it reports counts from here (the pause has
    /// its own figure). A clock told to await a steady loop waits for it again, re-sending the
    /// state it holds: a node that was restarted meanwhile (its secured paths new) is counted
    /// on only once it answers. Before the clock first started, a pause does not restart the
    /// start's wait, which counts from the first state.
    pub fn resume(&mut self) {
        let now = Instant::now();
        self.last_step_at = now;
        if self.steady_needed > 0 {
            if self.started_once || self.paused_at.is_none() {
                self.awaiting = Some(now);
            }
            (self.steady, self.answered) = (0, None);
        }
    }

    /// A sample on the command topic that could not be decoded.
    pub fn undecodable(&mut self) {
        self.summary.commands_rejected += 1;
    }

    /// One command: rejected (bad action, or a step not yet reached), stale (an earlier step,
    /// an ended episode, a second answer), or the answer — which steps the plant now
    /// (lockstep) or at the next tick (real time).
    pub fn on_command(&mut self, cmd: &Command, out: &mut dyn FnMut(&SimCore)) -> Flow {
        let a = match cmd.checked_action() {
            Ok(a) => a,
            Err(e) => {
                // A peer can send thousands a second: throttled (the summary counts them all).
                if let Some(held) = self.rejected_log.admit(Instant::now()) {
                    tracing::warn!("rejected command: {e}{}", Throttle::suffix(held));
                }
                self.summary.commands_rejected += 1;
                return Flow::Continue;
            }
        };
        let now = self.sim.current();
        let verdict = self.sim.classify(cmd.episode, cmd.step);
        if verdict == Verdict::Future {
            if let Some(held) = self.rejected_log.admit(Instant::now()) {
                tracing::warn!(
                    "rejected command: Command.step {} of episode {} answers no state yet published (at episode {} step {}){}",
                    cmd.step,
                    cmd.episode,
                    now.episode,
                    now.step,
                    Throttle::suffix(held)
                );
            }
            self.summary.commands_rejected += 1;
            return Flow::Continue;
        }
        if verdict != Verdict::Apply || self.pending.is_some() {
            tracing::debug!(
                "stale command for episode {} step {} (at episode {} step {})",
                cmd.episode,
                cmd.step,
                now.episode,
                now.step
            );
            self.summary.commands_stale += 1;
            if let Some((ep, st, at)) = self.missed {
                if (cmd.episode, cmd.step) == (ep, st) {
                    let late = at.elapsed().as_secs_f64() * 1e6;
                    // A loaded machine misses many: throttled (the summary counts them all).
                    if let Some(held) = self.late_log.admit(Instant::now()) {
                        tracing::warn!(
                            "command for episode {ep} step {st} came {:.1} ms after its state, past the {:.0} ms deadline{}",
                            late / 1e3,
                            self.period().as_secs_f64() * 1e3,
                            Throttle::suffix(held)
                        );
                    }
                    self.summary.late_us_max = self.summary.late_us_max.max(late);
                    self.missed = None;
                }
            }
            return Flow::Continue;
        }
        self.latencies
            .record(self.published_at.elapsed().as_secs_f64() * 1e6);
        match self.clock {
            Clock::Lockstep { .. } => self.step(a, out),
            // Not started: counted at the next tick.
            Clock::RealTime { .. } if self.awaiting.is_some() => {
                self.answered = Some(a);
                Flow::Continue
            }
            Clock::RealTime { .. } => {
                self.pending = Some(a);
                Flow::Continue
            }
        }
    }

    /// One tick of the clock's period.
    pub fn on_tick(&mut self, out: &mut dyn FnMut(&SimCore)) -> Flow {
        match self.clock {
            Clock::Lockstep { .. } => {
                if self.summary.steps == self.steps_at_last_tick {
                    self.summary.resends += 1;
                    self.publish(out);
                }
                self.steps_at_last_tick = self.summary.steps;
                Flow::Continue
            }
            // Not started: the clock starts with the answer once enough periods in a row were
            // answered, or sends the first state again, for a path that was not up yet.
            Clock::RealTime { .. } if self.awaiting.is_some() => {
                let answer = self.answered.take();
                self.steady = if answer.is_some() { self.steady + 1 } else { 0 };
                match answer {
                    Some(a) if self.steady >= self.steady_needed => {
                        self.start_clock();
                        self.step(a, out)
                    }
                    _ if self.started_once
                        && self
                            .awaiting
                            .is_some_and(|t| t.elapsed() >= self.readmit_limit) =>
                    {
                        self.give_up_readmission(out)
                    }
                    _ => {
                        self.publish(out);
                        Flow::Continue
                    }
                }
            }
            Clock::RealTime { period } => match self.pending.take() {
                Some(a) => self.step(a, out),
                // A tick that was queued while the loop stalled fires right after the state
                // went out: the command still has its period, so this is the simulator's
                // overrun, not the policy's miss. Step at the next tick.
                None if self.published_at.elapsed() < period / 2 => {
                    self.summary.overruns += 1;
                    Flow::Continue
                }
                None => {
                    let now = self.sim.current();
                    self.missed = Some((now.episode, now.step, self.published_at));
                    self.miss(out)
                }
            },
        }
    }

    /// Resumed after a pause, the loop did not answer steadily within [`READMIT_LIMIT`]: the
    /// clock steps on with the held action, as at a missed deadline.
    fn give_up_readmission(&mut self, out: &mut dyn FnMut(&SimCore)) -> Flow {
        tracing::warn!(
            "the loop did not answer the held state {} period(s) in a row within {} s of resuming (is its reading one the noise injector drops?): the real-time clock steps on with the held action",
            self.steady_needed,
            self.readmit_limit.as_secs_f64()
        );
        self.awaiting = None;
        self.summary.readmit_gave_up += 1;
        self.last_step_at = Instant::now();
        self.miss(out)
    }

    /// The current state went unanswered past its deadline: counted as a miss, and the plant
    /// steps with the held action.
    fn miss(&mut self, out: &mut dyn FnMut(&SimCore)) -> Flow {
        self.summary.deadline_misses += 1;
        self.misses.push((self.published_at, Instant::now()));
        self.summary.resends += 1;
        self.step(self.held, out)
    }

    /// The real-time clock starts now: the wait is over (a start, not a stall).
    fn start_clock(&mut self) {
        if let Some(since) = self.awaiting.take() {
            let waited = since.elapsed().as_secs_f64();
            let (what, whence) = if self.started_once {
                self.summary.readmissions += 1;
                ("resumes", "it was resumed")
            } else {
                self.summary.start_wait_s = waited;
                ("starts", "the first state")
            };
            self.started_once = true;
            tracing::info!(
                "the loop answered {} period(s) in a row {waited:.2} s after {whence}: the real-time clock {what}",
                self.steady,
            );
        }
        self.last_step_at = Instant::now();
    }

    /// Steps the plant with `action` and publishes the new state (and, when the episode ended,
    /// the next episode's first).
    fn step(&mut self, action: usize, out: &mut dyn FnMut(&SimCore)) -> Flow {
        if let Some(at) = self.paused_at.take() {
            let paused = at.elapsed().as_secs_f64();
            self.summary.pause_s_max = self.summary.pause_s_max.max(paused);
        }
        self.held = action;
        let now = self.sim.current();
        let step = match self.sim.apply(now.episode, now.step, action) {
            Ok(s) => s,
            Err(e) => {
                tracing::error!("simulator refused its own step: {e}");
                return Flow::Continue;
            }
        };
        self.summary.steps += 1;
        self.summary.max_hold_s = self
            .summary
            .max_hold_s
            .max(self.last_step_at.elapsed().as_secs_f64());
        self.last_step_at = Instant::now();
        self.publish(out);
        if step.terminated || step.truncated {
            let done = self.sim.current();
            self.summary
                .episodes
                .push((done.episode, f64::from(done.step)));
            tracing::info!("episode {} return {}", done.episode, done.step);
            self.finished += 1;
            if self.episodes == Some(self.finished) {
                return Flow::Done;
            }
            self.sim.next_episode();
            // A new episode holds no command of the last one's: a miss on its first step
            // holds action 0, as the offline evaluation's episodes do.
            self.held = 0;
            self.publish(out);
        }
        Flow::Continue
    }

    /// The counters `/diagnostics` reports ([`crate::ros::framework::health`]), the latency quantile
    /// recomputed only when `with_latency` (it scans a histogram).
    pub fn health(&self, h: &mut SimHealth, with_latency: bool) {
        let s = &self.summary;
        h.clock = self.clock.name();
        h.steps = s.steps;
        h.episodes = s.episodes.len() as u64;
        h.deadline_misses = s.deadline_misses;
        h.overruns = s.overruns;
        h.commands_rejected = s.commands_rejected;
        h.commands_stale = s.commands_stale;
        h.resends = s.resends;
        if with_latency {
            h.latency_us_p99 = self.latencies.quantile_us(0.99);
        }
    }

    /// The summary, with the rates and latency quantiles over `wall_s` seconds.
    pub fn finish(mut self, wall_s: f64) -> SimSummary {
        let s = &mut self.summary;
        s.wall_s = wall_s;
        s.steps_per_s = s.steps as f64 / wall_s.max(1e-9);
        s.latency_us_p50 = self.latencies.quantile_us(0.5);
        s.latency_us_p99 = self.latencies.quantile_us(0.99);
        s.latency_us_max = self.latencies.quantile_us(1.0);
        self.summary
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::msgs::Header;

    fn command(episode: u32, step: u32, action: usize) -> Command {
        Command::new(Header::default(), episode, step, action)
    }

    /// A state's sink, as the node's publisher.
    type Out<'a> = dyn FnMut(&SimCore) + 'a;

    /// (episode, step) of every state sent through `out`.
    fn run(
        clock: Clock,
        episodes: Option<u32>,
        events: &mut dyn FnMut(&mut SimClock, &mut Out),
    ) -> (SimClock, Vec<(u32, u32)>) {
        let mut sent = Vec::new();
        let mut c = SimClock::new(SimCore::new(0), clock, episodes);
        let mut out = |s: &SimCore| {
            let now = s.current();
            sent.push((now.episode, now.step));
        };
        c.publish(&mut out);
        events(&mut c, &mut out);
        (c, sent)
    }

    #[test]
    fn lockstep_steps_on_the_answer_and_resends_while_none_comes() {
        let lockstep = Clock::Lockstep {
            resend: Duration::from_secs(1),
        };
        let (c, sent) = run(lockstep, None, &mut |c, out| {
            assert_eq!(c.on_command(&command(0, 0, 1), out), Flow::Continue);
            c.on_command(&command(0, 0, 1), out); // a duplicate answer: stale
            c.on_command(&command(0, 5, 1), out); // no state yet: rejected
            c.on_command(&command(0, 1, 7), out); // a bad action: rejected
            c.on_tick(out); // a step since the last tick: no re-send
            c.on_tick(out); // none since: re-send
        });
        assert_eq!(sent, vec![(0, 0), (0, 1), (0, 1)]);
        let s = &c.summary;
        assert_eq!(
            (s.steps, s.commands_stale, s.commands_rejected, s.resends),
            (1, 1, 2, 1)
        );
    }

    #[test]
    fn real_time_applies_the_answer_at_the_tick_and_holds_the_last_on_a_miss() {
        // A period so short that every tick finds the state older than half of it.
        let real_time = Clock::RealTime {
            period: Duration::from_nanos(1),
        };
        let (c, sent) = run(real_time, None, &mut |c, out| {
            c.on_command(&command(0, 0, 1), out);
            c.on_command(&command(0, 0, 0), out); // a second answer to this tick's state
            std::thread::sleep(Duration::from_millis(1));
            c.on_tick(out); // steps with 1
            std::thread::sleep(Duration::from_millis(1));
            c.on_tick(out); // no answer: a miss, action 1 held
            c.on_command(&command(0, 1, 0), out); // the missed step's late answer: stale
        });
        assert_eq!(sent, vec![(0, 0), (0, 1), (0, 2)]);
        let s = &c.summary;
        assert_eq!(
            (s.steps, s.deadline_misses, s.commands_stale, s.resends),
            (2, 1, 2, 1)
        );
        assert!(s.late_us_max > 0.0, "the late answer is measured");
        assert_eq!(c.misses.len(), 1);
        // The miss held action 1: the plant is where two pushes right take it.
        let mut twice_right = SimCore::new(0);
        twice_right.apply(0, 0, 1).unwrap();
        twice_right.apply(0, 1, 1).unwrap();
        assert_eq!(c.sim.current(), twice_right.current());
    }

    #[test]
    fn a_miss_on_an_episodes_first_step_holds_action_0_not_the_last_episodes_command() {
        let real_time = Clock::RealTime {
            period: Duration::from_nanos(1),
        };
        let (c, sent) = run(real_time, None, &mut |c, out| {
            // Push right until the pole falls, each answer applied at its tick.
            for step in 0..500 {
                if c.sim.current().episode == 1 {
                    break;
                }
                c.on_command(&command(0, step, 1), out);
                std::thread::sleep(Duration::from_millis(1));
                c.on_tick(out);
            }
            std::thread::sleep(Duration::from_millis(1));
            c.on_tick(out); // no answer to episode 1's first state: a miss
        });
        assert_eq!(sent.last(), Some(&(1, 1)), "{sent:?}");
        assert_eq!(c.summary.deadline_misses, 1);
        let mut left = SimCore::starting_at(0, 1);
        left.apply(1, 0, 0).unwrap();
        assert_eq!(
            c.sim.current(),
            left.current(),
            "episode 1's step 0 held action 0"
        );
    }

    #[test]
    fn a_clock_awaiting_the_loop_resends_its_first_state_and_counts_no_miss_until_answered() {
        let real_time = Clock::RealTime {
            period: Duration::from_nanos(1),
        };
        let mut sent = Vec::new();
        let mut out = |s: &SimCore| sent.push((s.current().episode, s.current().step));
        let mut c = SimClock::new(SimCore::new(0), real_time, None).awaiting_steady_answers(1);
        c.publish(&mut out);
        for _ in 0..3 {
            std::thread::sleep(Duration::from_millis(1));
            c.on_tick(&mut out); // no answer yet: the first state again, no miss
        }
        c.on_command(&command(0, 0, 1), &mut out);
        std::thread::sleep(Duration::from_millis(1));
        c.on_tick(&mut out); // steps with it
        std::thread::sleep(Duration::from_millis(1));
        c.on_tick(&mut out); // started: no answer is a miss now
        assert_eq!(sent, vec![(0, 0), (0, 0), (0, 0), (0, 0), (0, 1), (0, 2)]);
        let s = &c.summary;
        assert_eq!((s.steps, s.deadline_misses), (2, 1));
        assert!(s.start_wait_s > 0.0, "the wait is measured");
        // A lockstep clock is not changed by it.
        let lockstep = Clock::Lockstep {
            resend: Duration::from_secs(1),
        };
        let c = SimClock::new(SimCore::new(0), lockstep, None).awaiting_steady_answers(1);
        assert!(c.awaiting.is_none());
    }

    #[test]
    fn a_clock_awaiting_a_steady_loop_starts_only_after_that_many_answered_periods_in_a_row() {
        let real_time = Clock::RealTime {
            period: Duration::from_nanos(1),
        };
        let sent = std::cell::RefCell::new(Vec::new());
        let mut out = |s: &SimCore| {
            sent.borrow_mut()
                .push((s.current().episode, s.current().step))
        };
        let mut c = SimClock::new(SimCore::new(0), real_time, None).awaiting_steady_answers(3);
        c.publish(&mut out);
        // answered, answered, not answered: the count starts again
        for answered in [true, true, false, true, true] {
            if answered {
                c.on_command(&command(0, 0, 1), &mut out);
            }
            std::thread::sleep(Duration::from_millis(1));
            c.on_tick(&mut out);
        }
        assert_eq!(
            *sent.borrow(),
            vec![(0, 0); 6],
            "not started: the first state again"
        );
        assert_eq!((c.summary.steps, c.summary.deadline_misses), (0, 0));
        // the third period in a row answered: it steps with the answer
        c.on_command(&command(0, 0, 1), &mut out);
        std::thread::sleep(Duration::from_millis(1));
        c.on_tick(&mut out);
        assert_eq!(sent.borrow().last(), Some(&(0, 1)));
        assert_eq!(c.summary.steps, 1);
        let mut want = SimCore::new(0);
        want.apply(0, 0, 1).unwrap();
        assert_eq!(
            c.sim.current(),
            want.current(),
            "stepped with the answer's action"
        );
        assert!(c.summary.start_wait_s > 0.0);
        // Paused mid-episode (a node restarted) and resumed: it waits again with the state it
        // holds, counting no miss, and steps on once the loop is steady again.
        c.pause();
        c.resume();
        for answered in [true, false, true, true] {
            if answered {
                c.on_command(&command(0, 1, 0), &mut out);
            }
            std::thread::sleep(Duration::from_millis(1));
            c.on_tick(&mut out);
        }
        assert_eq!(
            sent.borrow()[7..],
            vec![(0, 1); 4],
            "the held state again, not resumed"
        );
        c.on_command(&command(0, 1, 0), &mut out);
        std::thread::sleep(Duration::from_millis(1));
        c.on_tick(&mut out);
        assert_eq!(sent.borrow().last(), Some(&(0, 2)));
        let s = &c.summary;
        assert_eq!((s.steps, s.deadline_misses, s.readmissions), (2, 0, 1));
        assert_eq!((s.pauses, s.readmit_gave_up), (1, 0));
        assert!(s.pause_s_max > 0.0);
        // Paused again, and the held state is never answered (its reading dropped): past the
        // limit the clock steps on with the held action, counting one miss.
        c.readmit_limit = Duration::from_millis(20);
        c.pause();
        c.resume();
        c.on_tick(&mut out);
        assert_eq!(sent.borrow().last(), Some(&(0, 2)), "re-sent while waiting");
        std::thread::sleep(Duration::from_millis(25));
        c.on_tick(&mut out);
        assert_eq!(sent.borrow().last(), Some(&(0, 3)), "stepped on");
        let s = &c.summary;
        assert_eq!((s.steps, s.deadline_misses, s.readmissions), (3, 1, 1));
        assert_eq!((s.pauses, s.readmit_gave_up), (2, 1));
        // 0 periods: no wait at all
        let c = SimClock::new(SimCore::new(0), real_time, None).awaiting_steady_answers(0);
        assert!(c.awaiting.is_none());
    }

    #[test]
    fn a_tick_right_after_the_state_went_out_is_an_overrun_not_a_miss() {
        let real_time = Clock::RealTime {
            period: Duration::from_secs(3600),
        };
        let (c, sent) = run(real_time, None, &mut |c, out| {
            c.on_tick(out);
        });
        assert_eq!(sent, vec![(0, 0)]);
        assert_eq!((c.summary.overruns, c.summary.deadline_misses), (1, 0));
    }

    #[test]
    fn the_episodes_asked_for_end_the_run() {
        let lockstep = Clock::Lockstep {
            resend: Duration::from_secs(1),
        };
        let (c, _) = run(lockstep, Some(1), &mut |c, out| {
            // Always push right: the pole falls within a few dozen steps.
            for step in 0..500 {
                if c.on_command(&command(0, step, 1), out) == Flow::Done {
                    return;
                }
            }
            panic!("the episode never ended");
        });
        let s = c.finish(1.0);
        assert_eq!(s.episodes.len(), 1);
        assert_eq!(s.episodes[0].1, s.steps as f64);
    }
}
