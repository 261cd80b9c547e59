//! Wire types mirroring `msg/msg/*.msg` field for field (serde structs for CDR, fields in .msg
//! order, no enums or options), their identity, and checked conversions at the boundary.
//! `tests/msg_drift.rs` fails when a struct and its .msg file disagree.

use serde::{Deserialize, Serialize};

use crate::agent::selection::Decision;
use crate::env::{Physics, N_ACTIONS};
use crate::error::{Error, Result};

/// A ROS message type: its package, name and the .msg text (the single source of truth).
pub trait RosMessage {
    /// `pkg/msg/Name`, as rosbag2 and `ros2 topic` spell it.
    const TYPE_NAME: &'static str;
    /// The .msg definition.
    const MSG_TEXT: &'static str;
}

/// builtin_interfaces/Time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch (negative before it).
    pub fn nanos(&self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec)
    }
}

impl RosMessage for Time {
    const TYPE_NAME: &'static str = "builtin_interfaces/msg/Time";
    const MSG_TEXT: &'static str = "int32 sec\nuint32 nanosec\n";
}

/// std_msgs/Header.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl RosMessage for Header {
    const TYPE_NAME: &'static str = "std_msgs/msg/Header";
    const MSG_TEXT: &'static str = "builtin_interfaces/Time stamp\nstring frame_id\n";
}

/// ipiv_msgs/CartPoleState.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CartPoleState {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub x: f64,
    pub x_dot: f64,
    pub theta: f64,
    pub theta_dot: f64,
    pub terminated: bool,
    pub truncated: bool,
}

impl RosMessage for CartPoleState {
    const TYPE_NAME: &'static str = "ipiv_msgs/msg/CartPoleState";
    const MSG_TEXT: &'static str = include_str!("../../msg/msg/CartPoleState.msg");
}

/// ipiv_msgs/Command.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Command {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub action: u8,
    pub force: f64,
}

impl RosMessage for Command {
    const TYPE_NAME: &'static str = "ipiv_msgs/msg/Command";
    const MSG_TEXT: &'static str = include_str!("../../msg/msg/Command.msg");
}

/// ipiv_msgs/Diagnostics.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Diagnostics {
    pub header: Header,
    pub episode: u32,
    pub step: u32,
    pub q: Vec<f64>,
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub width: Vec<f64>,
    pub ais: f64,
    pub detector: String,
    pub statistic: f64,
    pub flagged: bool,
    pub consecutive: u32,
    pub mode: String,
    pub backup_after: u32,
    pub window: u32,
    pub blend: f64,
    pub hold: u32,
    pub controller: String,
    pub used: String,
    pub estimate: Vec<f64>,
    pub estimator_reset: bool,
    pub invalid_input: bool,
    pub action: u8,
    pub noise_std: Vec<f64>,
    pub skipped: u8,
    pub plant_flagged: bool,
    pub plant_model: Vec<f64>,
    pub sensor_innovation: f64,
    pub sensor_innovation_threshold: f64,
    pub sensor_cusum: f64,
    pub sensor_cusum_threshold: f64,
    pub sensor_intervals: f64,
    pub sensor_intervals_threshold: f64,
    pub sensor_fired: Vec<String>,
    pub sensor_flagged: bool,
    pub sensor_degraded: bool,
    pub plant_left_to_sensor: bool,
}

impl RosMessage for Diagnostics {
    const TYPE_NAME: &'static str = "ipiv_msgs/msg/Diagnostics";
    const MSG_TEXT: &'static str = include_str!("../../msg/msg/Diagnostics.msg");
}

impl CartPoleState {
    /// The wire form of a simulator (or noise-injector) state.
    pub fn from_sim(header: Header, s: &crate::env::sim::SimState) -> Self {
        let [x, x_dot, theta, theta_dot] = s.state;
        Self {
            header,
            episode: s.episode,
            step: s.step,
            x,
            x_dot,
            theta,
            theta_dot,
            terminated: s.terminated,
            truncated: s.truncated,
        }
    }

    /// The core form, checked (see [`Self::state`]).
    pub fn to_sim(&self) -> Result<crate::env::sim::SimState> {
        // CartPole-v1 truncates at step 500: a larger step is no state of any episode (and
        // would make a joining noise injector replay billions of draws).
        if self.step > crate::env::MAX_EPISODE_STEPS {
            return Err(Error::invalid(
                "CartPoleState.step",
                format!(
                    "{} at episode {} (CartPole-v1 episodes end by step {})",
                    self.step,
                    self.episode,
                    crate::env::MAX_EPISODE_STEPS
                ),
            ));
        }
        Ok(crate::env::sim::SimState {
            episode: self.episode,
            step: self.step,
            state: self.state()?,
            terminated: self.terminated,
            truncated: self.truncated,
        })
    }

    /// The four state values, checked: a NaN or infinite component is an error naming it.
    pub fn state(&self) -> Result<[f64; 4]> {
        let values = [self.x, self.x_dot, self.theta, self.theta_dot];
        let names = ["x", "x_dot", "theta", "theta_dot"];
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                format!("CartPoleState.{}", names[i]),
                format!(
                    "{} at episode {} step {} (must be finite)",
                    values[i], self.episode, self.step
                ),
            ));
        }
        Ok(values)
    }
}

impl Command {
    /// The command for `action` answering `(episode, step)`.
    pub fn new(header: Header, episode: u32, step: u32, action: usize) -> Self {
        Self {
            header,
            episode,
            step,
            action: action as u8,
            force: Physics::force(action),
        }
    }

    /// The action, checked: it must be 0 or 1 and its force must be the action's ±10 N.
    pub fn checked_action(&self) -> Result<usize> {
        let a = usize::from(self.action);
        if a >= N_ACTIONS {
            return Err(Error::invalid(
                "Command.action",
                format!(
                    "{} at episode {} step {} (expected 0 or 1)",
                    self.action, self.episode, self.step
                ),
            ));
        }
        if self.force != Physics::force(a) {
            return Err(Error::invalid(
                "Command.force",
                format!(
                    "{} at episode {} step {} (action {a} applies {} N)",
                    self.force,
                    self.episode,
                    self.step,
                    Physics::force(a)
                ),
            ));
        }
        Ok(a)
    }
}

impl Diagnostics {
    /// A message whose sensor monitor fields say there is none (NaN statistics and thresholds,
    /// nothing fired), the rest default: what a bag of an earlier layout reads as.
    pub fn without_monitor() -> Self {
        Self {
            sensor_innovation: f64::NAN,
            sensor_innovation_threshold: f64::NAN,
            sensor_cusum: f64::NAN,
            sensor_cusum_threshold: f64::NAN,
            sensor_intervals: f64::NAN,
            sensor_intervals_threshold: f64::NAN,
            ..Self::default()
        }
    }

    /// The wire form of one selection decision.
    pub fn from_decision(
        header: Header,
        episode: u32,
        step: u32,
        d: &Decision,
        invalid_input: bool,
        selection: &crate::agent::selection::SelectionConfig,
        controller: &str,
    ) -> Self {
        let wide = |v: &[f32; N_ACTIONS]| v.iter().map(|&x| f64::from(x)).collect();
        let nan = crate::agent::sensor_monitor::Parts {
            innovation: f64::NAN,
            cusum: f64::NAN,
            intervals: f64::NAN,
        };
        let (st, th) = d
            .sensor
            .map_or((nan, nan), |s| (s.statistics, s.thresholds));
        let fired = d.sensor.map_or(Vec::new(), |s| {
            (crate::agent::sensor_monitor::PART_NAMES.iter())
                .zip(s.fired.each())
                .filter(|(_, f)| *f)
                .map(|(n, _)| n.to_string())
                .collect()
        });
        Self {
            header,
            episode,
            step,
            q: wide(&d.q),
            lower: wide(&d.lower),
            upper: wide(&d.upper),
            width: wide(&d.width),
            ais: d.ais,
            detector: d.detector.name().to_string(),
            statistic: d.statistic,
            flagged: d.flagged,
            consecutive: d.consecutive,
            mode: d.mode.name().to_string(),
            backup_after: selection.backup_after(),
            window: u32::try_from(selection.window()).unwrap_or(u32::MAX),
            blend: selection.blend(),
            hold: selection.hold(),
            controller: controller.to_string(),
            used: d.used.name().to_string(),
            estimate: d.estimate.map(|e| e.to_vec()).unwrap_or_default(),
            estimator_reset: d.estimator_reset,
            invalid_input,
            action: d.action as u8,
            noise_std: d.noise_std.map(|e| e.to_vec()).unwrap_or_default(),
            skipped: d.skipped,
            plant_flagged: d.plant.is_some_and(|b| b.departs()),
            plant_model: d.plant.map(|b| b.coef.to_vec()).unwrap_or_default(),
            sensor_innovation: st.innovation,
            sensor_innovation_threshold: th.innovation,
            sensor_cusum: st.cusum,
            sensor_cusum_threshold: th.cusum,
            sensor_intervals: st.intervals,
            sensor_intervals_threshold: th.intervals,
            sensor_fired: fired,
            sensor_flagged: d.sensor.is_some_and(|s| s.flagged),
            sensor_degraded: d.sensor.is_some_and(|s| s.degraded),
            plant_left_to_sensor: d.sensor.is_some_and(|s| s.plant_left_to_sensor),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::selection::{Mode, Used};

    #[test]
    fn a_non_finite_state_is_named() {
        let s = CartPoleState {
            theta: f64::NAN,
            step: 7,
            ..CartPoleState::default()
        };
        let e = s.state().unwrap_err().to_string();
        assert!(
            e.contains("CartPoleState.theta") && e.contains("step 7"),
            "{e}"
        );
        assert_eq!(CartPoleState::default().state().unwrap(), [0.0; 4]);
    }

    #[test]
    fn a_step_past_the_episode_limit_is_named() {
        let at = |step| CartPoleState {
            step,
            ..CartPoleState::default()
        };
        assert!(at(500).to_sim().is_ok());
        let e = at(501).to_sim().unwrap_err().to_string();
        assert!(e.contains("CartPoleState.step") && e.contains("501"), "{e}");
        assert!(at(u32::MAX).to_sim().is_err());
    }

    #[test]
    fn commands_check_their_action_and_force() {
        let ok = Command::new(Header::default(), 0, 3, 1);
        assert_eq!((ok.checked_action().unwrap(), ok.force), (1, 10.0));
        let bad_action = Command {
            action: 2,
            ..ok.clone()
        };
        assert!(bad_action
            .checked_action()
            .unwrap_err()
            .to_string()
            .contains("Command.action"));
        for force in [f64::NAN, 5.0, -10.0] {
            let bad = Command {
                force,
                ..ok.clone()
            };
            assert!(bad
                .checked_action()
                .unwrap_err()
                .to_string()
                .contains("Command.force"));
        }
    }

    #[test]
    fn diagnostics_carry_every_decision_field() {
        let d = Decision {
            action: 1,
            q: [1.0, 2.0],
            lower: [0.5, 1.5],
            upper: [1.5, 3.5],
            width: [1.0, 2.0],
            ais: 1.5,
            detector: crate::agent::detector::Statistic::Widest,
            statistic: 2.0,
            fired: true,
            flagged: true,
            consecutive: 4,
            mode: Mode::RollingBackup,
            used: Used::Backup,
            estimate: Some([0.1, 0.2, 0.3, 0.4]),
            estimator_reset: true,
            skipped: 2,
            noise_std: Some([0.01, 0.02, 0.03, 0.04]),
            innovation: None, // (not on the wire: an offline detector's score)
            residual: None,
            sensor: None,
            plant: Some(crate::control::PlantBelief {
                coef: [-0.7, 1.0, 20.0, -2.0],
                std: [0.1; 4],
                prior: [-0.7, 1.0, 15.8, -1.46],
            }),
        };
        let sel = crate::agent::selection::SelectionConfig::thesis(Mode::RollingBackup, 1.5)
            .unwrap()
            .with_hold(7);
        let w = Diagnostics::from_decision(Header::default(), 2, 9, &d, false, &sel, "ipiv");
        assert_eq!((w.backup_after, w.window, w.blend, w.hold), (3, 1, 0.5, 7));
        assert_eq!(w.controller, "ipiv");
        assert_eq!(w.estimate, vec![0.1, 0.2, 0.3, 0.4]);
        assert_eq!(w.noise_std, vec![0.01, 0.02, 0.03, 0.04]);
        assert_eq!(w.skipped, 2);
        assert!(w.plant_flagged, "θ̈'s coefficients moved by a third");
        assert_eq!(w.plant_model, vec![-0.7, 1.0, 20.0, -2.0]);
        assert!(w.estimator_reset);
        let none = Decision {
            estimate: None,
            ..d
        };
        assert!(
            Diagnostics::from_decision(Header::default(), 2, 9, &none, false, &sel, "ipiv")
                .estimate
                .is_empty()
        );
        assert_eq!((w.episode, w.step, w.action, w.consecutive), (2, 9, 1, 4));
        assert_eq!((w.q, w.width), (vec![1.0, 2.0], vec![1.0, 2.0]));
        assert_eq!(
            (w.mode.as_str(), w.used.as_str(), w.flagged),
            ("rolling+backup", "backup", true)
        );
    }
}
