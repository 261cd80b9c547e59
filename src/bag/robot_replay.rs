//! Replay evaluation of a robot run's bag (the robot contract's: `ipiv record --robot`, or
//! `ipiv run --plant`): the policy's decisions (`/ipiv/diagnostics`, each stamped with the
//! reading it used) matched by stamp to the true `/joint_states` and to the perturbed copy the
//! policy read, and split into segments at the policy's restarts (its `episode`: the plant's
//! resets, `~/reset`, a jump, a gap). A robot has no episodes; a segment's return is its
//! decisions up to CartPole-v1's 500, as an episode's is its steps, so an evaluation plant that
//! resets the policy at each episode (the MuJoCo plant does) gets its returns back. The noise flag is scored against
//! the noise the bag shows (a perturbed reading that differs from the true one), and the
//! filter's error against the truth.

use std::collections::{BTreeMap, HashMap};

use crate::bag::reader::{Bag, Value};
use crate::error::{Error, Result};
use crate::wire::robot_msgs::CartPoleJoints;
use crate::wire::topics;

/// Where a robot bag's truth and its policy's input are.
#[derive(Debug, Clone)]
pub struct RobotTopicsRead {
    /// The plant's own joint states (the truth).
    pub truth: String,
    /// What the policy read (the noise injector's copy; the truth when there is none).
    pub read: String,
    pub joints: CartPoleJoints,
}

/// One segment: the decisions between two restarts of the policy's controllers.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Segment {
    /// The policy's `episode` (restarts since its power-on).
    pub episode: u32,
    /// Decisions in the segment.
    pub decisions: u32,
    /// Its return: the decisions, at most CartPole-v1's 500 steps. (The MuJoCo plant shows the
    /// policy the state a run ended in once, at its very end, and the policy decides on it too:
    /// a last episode that fell scores one step more than the plant says.)
    pub ret: u32,
    /// Decisions whose true reading is in the bag.
    pub with_truth: u32,
    /// Decisions on a reading the noise changed, and of them flagged; and on clean ones (a
    /// reading the policy read exactly as the plant published it; on a sensor with its own
    /// noise σ₀ every reading differs, so there are none).
    pub noisy: u32,
    pub noisy_flagged: u32,
    pub clean: u32,
    pub clean_flagged: u32,
    pub plant_flagged: u32,
    /// The largest |θ| of the true readings decided on (radians), and whether it passed
    /// CartPole-v1's 12°. Only what was published is seen: the MuJoCo plant ends an episode
    /// at a fall without publishing the fallen state (but for the run's last), so there a fall
    /// shows as a segment shorter than 500, not as `fell`.
    pub max_abs_theta: f64,
    pub fell: bool,
    /// The filter's estimate against the truth: root mean square of the pole's angle error
    /// (radians; NaN without estimates).
    pub theta_error_rms: f64,
}

/// Whether `bag` is a robot run's: it has a JointState topic.
pub fn is_robot_bag(bag: &Bag) -> bool {
    use crate::wire::msgs::RosMessage;
    (bag.topics.values()).any(|t| t.type_name == crate::wire::robot_msgs::JointState::TYPE_NAME)
}

/// The cart-pole states of `topic` by stamp; a message without the joints is an error naming
/// it.
fn states(bag: &Bag, topic: &str, joints: &CartPoleJoints) -> Result<HashMap<i64, [f64; 4]>> {
    let mut out = HashMap::new();
    for r in bag.records.iter().filter(|r| r.topic == topic) {
        if let Value::JointState(m) = r.decode()? {
            let s = m.cart_pole(joints).map_err(|e| {
                Error::bag(&bag.file, format!("message {} on {topic}: {e}", r.sequence))
            })?;
            out.insert(m.header.stamp.nanos(), s);
        }
    }
    Ok(out)
}

/// The segments of a robot run's bag, in order.
pub fn segments(bag: &Bag, t: &RobotTopicsRead) -> Result<Vec<Segment>> {
    for name in [&t.truth, &t.read] {
        if !bag.topics.contains_key(name.as_str()) {
            return Err(Error::bag(
                &bag.file,
                format!(
                    "has no {name} (its topics: {})",
                    bag.topics.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            ));
        }
    }
    let truth = states(bag, &t.truth, &t.joints)?;
    let read = states(bag, &t.read, &t.joints)?;
    let mut by_episode: BTreeMap<u32, Segment> = BTreeMap::new();
    let mut seen = std::collections::HashSet::new();
    let mut sq_err: BTreeMap<u32, (f64, u32)> = BTreeMap::new();
    for r in bag
        .records
        .iter()
        .filter(|r| r.topic == topics::DIAGNOSTICS.name)
    {
        let Value::Diagnostics(d) = r.decode()? else {
            continue;
        };
        if !seen.insert((d.episode, d.step)) {
            continue; // the same decision sent again
        }
        let seg = by_episode.entry(d.episode).or_insert(Segment {
            episode: d.episode,
            theta_error_rms: f64::NAN,
            ..Segment::default()
        });
        seg.decisions += 1;
        seg.plant_flagged += u32::from(d.plant_flagged);
        let at = d.header.stamp.nanos();
        let Some(true_state) = truth.get(&at) else {
            continue;
        };
        seg.with_truth += 1;
        seg.max_abs_theta = seg.max_abs_theta.max(true_state[2].abs());
        seg.fell |= true_state[2].abs() > crate::env::THETA_THRESHOLD_RADIANS;
        let noisy = read
            .get(&at)
            .is_some_and(|s| s.iter().zip(true_state).any(|(a, b)| a != b));
        if noisy {
            seg.noisy += 1;
            seg.noisy_flagged += u32::from(d.flagged);
        } else {
            seg.clean += 1;
            seg.clean_flagged += u32::from(d.flagged);
        }
        if let Some(&theta) = d.estimate.get(2) {
            let e = sq_err.entry(d.episode).or_default();
            e.0 += (theta - true_state[2]).powi(2);
            e.1 += 1;
        }
    }
    for seg in by_episode.values_mut() {
        seg.ret = seg.decisions.min(crate::env::MAX_EPISODE_STEPS);
    }
    for (episode, (sum, n)) in sq_err {
        if let Some(seg) = by_episode.get_mut(&episode) {
            seg.theta_error_rms = (sum / f64::from(n.max(1))).sqrt();
        }
    }
    if by_episode.is_empty() {
        return Err(Error::bag(
            &bag.file,
            format!("has no decisions on {}", topics::DIAGNOSTICS.name),
        ));
    }
    Ok(by_episode.into_values().collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::{cdr, writer::BagWriter};
    use crate::wire::msgs::{Diagnostics, Header, RosMessage, Time};
    use crate::wire::robot_msgs::JointState;

    fn joint_state(ms: u32, theta: f64) -> JointState {
        JointState {
            header: Header {
                stamp: Time {
                    sec: 7,
                    nanosec: ms * 1_000_000,
                },
                frame_id: String::new(),
            },
            name: vec!["hinge_1".into(), "slider".into()],
            position: vec![theta, 0.0],
            velocity: vec![0.0, 0.0],
            effort: vec![],
        }
    }

    /// Decisions are matched to their readings by stamp and split at the policy's restarts;
    /// a decision sent again counts once, a perturbed reading is noisy and a clean one clean,
    /// and a true angle past 12° is a fall.
    #[test]
    fn decisions_are_scored_against_the_truth_by_stamp_and_split_at_restarts() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("bag");
        let mut w = BagWriter::create(&out, false).unwrap();
        let (truth, read) = ("/joint_states", "/joint_states/noisy");
        for t in [truth, read] {
            w.add_topic(t, JointState::TYPE_NAME).unwrap();
        }
        w.add_topic(topics::DIAGNOSTICS.name, Diagnostics::TYPE_NAME)
            .unwrap();
        // episode 0: two decisions, the second on a perturbed reading and flagged (and sent
        // again); episode 1: one decision, the pole past 12°
        let cases = [
            (0, 0, 0.01, 0.01, false),
            (20, 0, 0.02, 0.07, true),
            (40, 1, 0.3, 0.3, false),
        ];
        let mut ns = 1u64;
        for (ms, episode, theta, read_theta, flagged) in cases {
            let put = |w: &mut BagWriter, topic: &str, data: Vec<u8>, ns: u64| {
                w.write(topic, ns, ns, &data).unwrap();
            };
            put(
                &mut w,
                truth,
                cdr::encode(&joint_state(ms, theta)).unwrap(),
                ns,
            );
            put(
                &mut w,
                read,
                cdr::encode(&joint_state(ms, read_theta)).unwrap(),
                ns + 1,
            );
            let d = Diagnostics {
                header: joint_state(ms, 0.0).header,
                episode,
                step: ms / 20,
                flagged,
                estimate: vec![0.0, 0.0, theta + 0.01, 0.0],
                ..Diagnostics::default()
            };
            for k in 0..(1 + u64::from(flagged)) {
                put(
                    &mut w,
                    topics::DIAGNOSTICS.name,
                    cdr::encode(&d).unwrap(),
                    ns + 2 + k,
                );
            }
            ns += 10;
        }
        w.finish().unwrap();
        let bag = crate::bag::reader::open(&out).unwrap();
        assert!(is_robot_bag(&bag));
        let topics_read = RobotTopicsRead {
            truth: truth.into(),
            read: read.into(),
            joints: CartPoleJoints {
                cart: "slider".into(),
                pole: "hinge_1".into(),
            },
        };
        let segs = segments(&bag, &topics_read).unwrap();
        assert_eq!(segs.len(), 2, "{segs:?}");
        let (a, b) = (segs[0], segs[1]);
        assert_eq!((a.decisions, a.ret, a.with_truth), (2, 2, 2));
        assert_eq!(
            (a.noisy, a.noisy_flagged, a.clean, a.clean_flagged),
            (1, 1, 1, 0)
        );
        assert!(!a.fell && (a.theta_error_rms - 0.01).abs() < 1e-9, "{a:?}");
        assert_eq!((b.episode, b.decisions, b.clean), (1, 1, 1));
        assert!(b.fell, "{b:?}");
        // a topic the bag lacks is named
        let missing = RobotTopicsRead {
            truth: "/robot_1/joint_states".into(),
            ..topics_read
        };
        let e = segments(&bag, &missing).unwrap_err().to_string();
        assert!(e.contains("has no /robot_1/joint_states"), "{e}");
    }
}
