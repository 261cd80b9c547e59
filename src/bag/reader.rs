//! Reading a bag: a rosbag2 directory (which must have its metadata.yaml) or one `.mcap` file.
//! Reading is linear, so a file cut short — a recorder killed with SIGKILL — yields every
//! message up to its last complete chunk, and says where it stopped. Channels must carry one
//! of the recorded types' `ros2msg` schemas and `cdr` messages; anything else is an error naming
//! the file and topic.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::bag::{cdr, schema};
use crate::error::{Error, Result};
use crate::wire::diagnostic_msgs::DiagnosticArray;
use crate::wire::msgs::{CartPoleState, Command, Diagnostics, RosMessage};
use crate::wire::rcl_interfaces::{Log, ParameterEvent};
use crate::wire::robot_msgs::{Float64MultiArray, JointState};

/// The MCAP magic bytes.
const MAGIC: &[u8] = b"\x89MCAP0\r\n";

/// One recorded message, still encoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    pub topic: String,
    pub type_name: String,
    pub sequence: u32,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

/// A decoded message of one of the recorded types ([`schema::known`]); serialises as the
/// message itself.
// Diagnostics is the large variant; values are short-lived, one per message being read.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum Value {
    State(CartPoleState),
    Command(Command),
    Diagnostics(Diagnostics),
    /// `/diagnostics`: the nodes' health.
    Health(DiagnosticArray),
    /// `/rosout`.
    Log(Log),
    /// `/parameter_events`.
    ParameterEvent(ParameterEvent),
    /// A robot's joint states (true or perturbed).
    JointState(JointState),
    /// An effort controller's commands.
    Efforts(Float64MultiArray),
}

impl Record {
    /// Decodes the payload by its type; an error names the topic, sequence number and time.
    pub fn decode(&self) -> Result<Value> {
        let named = |e: Error| {
            Error::invalid(
                format!("message {} on {}", self.sequence, self.topic),
                format!(
                    "(log time {} ns) does not decode as {}: {e}",
                    self.log_time, self.type_name
                ),
            )
        };
        Ok(match self.type_name.as_str() {
            CartPoleState::TYPE_NAME => Value::State(cdr::decode(&self.data).map_err(named)?),
            Command::TYPE_NAME => Value::Command(cdr::decode(&self.data).map_err(named)?),
            Diagnostics::TYPE_NAME => Value::Diagnostics(
                cdr::decode(&self.data)
                    .or_else(|e| {
                        // a bag from an earlier ipiv_msgs (see crate::bag::legacy)
                        cdr::decode::<crate::bag::legacy::DiagnosticsV4>(&self.data)
                            .map(Into::into)
                            .or_else(|_| {
                                cdr::decode::<crate::bag::legacy::DiagnosticsV3>(&self.data)
                                    .map(Into::into)
                            })
                            .or_else(|_| {
                                cdr::decode::<crate::bag::legacy::DiagnosticsV2>(&self.data)
                                    .map(Into::into)
                            })
                            .or_else(|_| {
                                cdr::decode::<crate::bag::legacy::DiagnosticsV1>(&self.data)
                                    .map(Into::into)
                            })
                            .map_err(|_| e)
                    })
                    .map_err(named)?,
            ),
            DiagnosticArray::TYPE_NAME => Value::Health(cdr::decode(&self.data).map_err(named)?),
            Log::TYPE_NAME => Value::Log(cdr::decode(&self.data).map_err(named)?),
            ParameterEvent::TYPE_NAME => {
                Value::ParameterEvent(cdr::decode(&self.data).map_err(named)?)
            }
            JointState::TYPE_NAME => Value::JointState(cdr::decode(&self.data).map_err(named)?),
            Float64MultiArray::TYPE_NAME => Value::Efforts(cdr::decode(&self.data).map_err(named)?),
            other => return Err(named(Error::invalid("type", other.to_string()))),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bag::legacy::DiagnosticsV1;

    fn record(data: Vec<u8>) -> Record {
        Record {
            topic: "/ipiv/diagnostics".into(),
            type_name: Diagnostics::TYPE_NAME.into(),
            sequence: 1,
            log_time: 0,
            publish_time: 0,
            data,
        }
    }

    /// Every recorded topic reads back, by its type, and one without a message is listed all
    /// the same (with count 0), as `ros2 bag info` lists it.
    #[test]
    fn every_recorded_topic_reads_back_and_an_empty_one_is_listed() {
        use crate::bag::{cdr, writer::BagWriter};
        use crate::wire::rcl_interfaces::{Log, Parameter, ParameterEvent};
        use crate::wire::topics;
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("bag");
        let mut w = BagWriter::create(&out, false).unwrap();
        for t in topics::RECORDED {
            w.add_topic(t.name, t.type_name).unwrap();
        }
        let log = Log {
            level: Log::WARN,
            name: "ipiv.policy".into(),
            msg: "m".into(),
            ..Log::default()
        };
        let event = ParameterEvent {
            node: "/ipiv/noise".into(),
            changed_parameters: vec![Parameter {
                name: "sigma".into(),
                ..Parameter::default()
            }],
            ..ParameterEvent::default()
        };
        let health = DiagnosticArray::default();
        w.write(topics::ROSOUT.name, 1, 1, &cdr::encode(&log).unwrap())
            .unwrap();
        w.write(
            topics::PARAMETER_EVENTS.name,
            2,
            2,
            &cdr::encode(&event).unwrap(),
        )
        .unwrap();
        w.write(
            topics::ROS_DIAGNOSTICS.name,
            3,
            3,
            &cdr::encode(&health).unwrap(),
        )
        .unwrap();
        w.finish().unwrap();
        let bag = open(&out).unwrap();
        assert_eq!(bag.topics.len(), topics::RECORDED.len());
        assert_eq!(bag.topics[topics::STATE.name].count, 0);
        assert_eq!(bag.topics[topics::ROSOUT.name].count, 1);
        let values: Vec<Value> = bag.records.iter().map(|r| r.decode().unwrap()).collect();
        assert_eq!(
            values,
            [
                Value::Log(log),
                Value::ParameterEvent(event),
                Value::Health(health)
            ]
        );
    }

    /// Eight bytes of 0xFF inside a record of the fixture made the mcap crate index past a
    /// slice (a panic in `bag info`, `replay`, `bag play`); now reading stops there, as at a
    /// truncation, and says so.
    #[test]
    fn a_corrupt_record_stops_reading_with_a_message_not_a_panic() {
        let path = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/bags/fixtures/lockstep-sigma0.3/lockstep-sigma0.3_0.mcap"
        ));
        let mut bytes = std::fs::read(path).unwrap();
        let whole = parse(path, &bytes).unwrap();
        assert!(whole.truncated.is_none());
        bytes[12882..12890].fill(0xFF);
        let bag = parse(path, &bytes).unwrap();
        let why = bag.truncated.as_deref().unwrap_or_default();
        assert!(why.contains("a corrupt record"), "{why}");
        assert!(!bag.records.is_empty() && bag.records.len() < whole.records.len());
        assert_eq!(bag.records[..], whole.records[..bag.records.len()]);
    }

    #[test]
    fn diagnostics_of_the_earlier_layout_still_decode_with_that_versions_settings() {
        let old = DiagnosticsV1 {
            header: Default::default(),
            episode: 2,
            step: 9,
            q: vec![1.0, 2.0],
            lower: vec![0.0, 1.0],
            upper: vec![3.0, 5.5],
            width: vec![3.0, 4.5],
            ais: 4.0,
            flagged: true,
            consecutive: 1,
            mode: "rolling".into(),
            used: "rolling".into(),
            estimate: vec![],
            estimator_reset: false,
            invalid_input: false,
            action: 1,
        };
        let Value::Diagnostics(d) = record(cdr::encode(&old).unwrap()).decode().unwrap() else {
            panic!("not diagnostics")
        };
        assert_eq!((d.episode, d.step, d.action, d.flagged), (2, 9, 1, true));
        assert_eq!((d.detector.as_str(), d.statistic), ("widest", 4.5));
        assert_eq!((d.backup_after, d.window, d.blend, d.hold), (3, 1, 0.5, 0));
        assert_eq!(d.controller, "ipiv");
        // the layout before the filter's noise estimate: today's without its two last fields
        let v2 = crate::bag::legacy::DiagnosticsV2 {
            header: Default::default(),
            episode: 3,
            step: 4,
            q: vec![1.0, 2.0],
            lower: vec![0.0, 1.0],
            upper: vec![3.0, 5.5],
            width: vec![3.0, 4.5],
            ais: 1.5,
            detector: "motion".into(),
            statistic: 0.25,
            flagged: true,
            consecutive: 2,
            mode: "estimate".into(),
            backup_after: 3,
            window: 1,
            blend: 0.5,
            hold: 10,
            controller: "ipiv".into(),
            used: "estimate".into(),
            estimate: vec![0.1, 0.2, 0.3, 0.4],
            estimator_reset: false,
            invalid_input: false,
            action: 0,
        };
        let Value::Diagnostics(d2) = record(cdr::encode(&v2).unwrap()).decode().unwrap() else {
            panic!("not diagnostics")
        };
        assert_eq!((d2.step, d2.hold, d2.statistic), (4, 10, 0.25));
        assert_eq!(
            (d2.estimate.len(), d2.noise_std.len(), d2.skipped),
            (4, 0, 0)
        );
        // the layout before the plant flag: V3, its noise estimate kept
        let v3 = crate::bag::legacy::DiagnosticsV3 {
            header: v2.header.clone(),
            episode: v2.episode,
            step: v2.step,
            q: v2.q.clone(),
            lower: v2.lower.clone(),
            upper: v2.upper.clone(),
            width: v2.width.clone(),
            ais: v2.ais,
            detector: v2.detector.clone(),
            statistic: v2.statistic,
            flagged: v2.flagged,
            consecutive: v2.consecutive,
            mode: v2.mode.clone(),
            backup_after: v2.backup_after,
            window: v2.window,
            blend: v2.blend,
            hold: v2.hold,
            controller: v2.controller.clone(),
            used: v2.used.clone(),
            estimate: v2.estimate.clone(),
            estimator_reset: v2.estimator_reset,
            invalid_input: v2.invalid_input,
            action: v2.action,
            noise_std: vec![0.2; 4],
            skipped: 3,
        };
        let Value::Diagnostics(d3) = record(cdr::encode(&v3).unwrap()).decode().unwrap() else {
            panic!("not diagnostics")
        };
        assert_eq!(
            (
                d3.noise_std.len(),
                d3.skipped,
                d3.plant_flagged,
                d3.plant_model.len()
            ),
            (4, 3, false, 0)
        );
        // the layout before the sensor monitor: V4, its plant flag kept, no monitor
        let v4 = crate::bag::legacy::DiagnosticsV4 {
            header: v3.header.clone(),
            episode: v3.episode,
            step: v3.step,
            q: v3.q.clone(),
            lower: v3.lower.clone(),
            upper: v3.upper.clone(),
            width: v3.width.clone(),
            ais: v3.ais,
            detector: v3.detector.clone(),
            statistic: v3.statistic,
            flagged: v3.flagged,
            consecutive: v3.consecutive,
            mode: v3.mode.clone(),
            backup_after: v3.backup_after,
            window: v3.window,
            blend: v3.blend,
            hold: v3.hold,
            controller: v3.controller.clone(),
            used: v3.used.clone(),
            estimate: v3.estimate.clone(),
            estimator_reset: v3.estimator_reset,
            invalid_input: v3.invalid_input,
            action: v3.action,
            noise_std: v3.noise_std.clone(),
            skipped: v3.skipped,
            plant_flagged: true,
            plant_model: vec![1.0, 2.0, 3.0, 4.0],
        };
        let Value::Diagnostics(d4) = record(cdr::encode(&v4).unwrap()).decode().unwrap() else {
            panic!("not diagnostics")
        };
        assert_eq!((d4.plant_flagged, d4.plant_model.len()), (true, 4));
        assert!(d4.sensor_innovation.is_nan() && d4.sensor_cusum_threshold.is_nan());
        assert!(d4.sensor_fired.is_empty() && !d4.sensor_flagged && !d4.sensor_degraded);
        // today's layout decodes as itself, and garbage is still an error naming the message
        let new = Diagnostics {
            hold: 7,
            noise_std: vec![0.1; 4],
            skipped: 1,
            plant_flagged: true,
            plant_model: vec![1.0, 2.0, 3.0, 4.0],
            sensor_innovation: 7.0,
            sensor_innovation_threshold: 6.5,
            sensor_cusum: 1.0,
            sensor_cusum_threshold: 2.0,
            sensor_intervals: 0.5,
            sensor_intervals_threshold: 2.5,
            sensor_fired: vec!["innovation".into()],
            sensor_flagged: true,
            sensor_degraded: false,
            plant_left_to_sensor: false,
            ..d.clone()
        };
        let Value::Diagnostics(back) = record(cdr::encode(&new).unwrap()).decode().unwrap() else {
            panic!("not diagnostics")
        };
        assert_eq!(back, new);
        let e = record(vec![0, 1, 0, 0, 9])
            .decode()
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("/ipiv/diagnostics") && e.contains("does not decode"),
            "{e}"
        );
    }
}

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    pub type_name: String,
    pub count: u64,
    pub offered_qos: Option<String>,
}

/// A bag read into memory.
#[derive(Debug, Clone)]
pub struct Bag {
    /// The .mcap file read.
    pub file: PathBuf,
    pub profile: String,
    pub topics: BTreeMap<String, TopicInfo>,
    /// Messages in file order.
    pub records: Vec<Record>,
    /// Why reading stopped before the end of a well-formed file, if it did.
    pub truncated: Option<String>,
}

impl Bag {
    /// Time of the first and last message (log time, ns).
    pub fn span(&self) -> Option<(u64, u64)> {
        let mut it = self.records.iter().map(|r| r.log_time);
        let first = it.next()?;
        Some(it.fold((first, first), |(a, b), t| (a.min(t), b.max(t))))
    }
}

/// Opens a bag directory (with metadata.yaml) or an .mcap file.
pub fn open(path: &Path) -> Result<Bag> {
    let file = if path.is_dir() {
        if !path.join("metadata.yaml").is_file() {
            return Err(Error::bag(
                path,
                "is a directory without metadata.yaml (not a finished rosbag2 bag; read its .mcap \
                 file directly, or run `ros2 bag reindex` on it)",
            ));
        }
        let mut mcaps: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|e| Error::io(path, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        mcaps.sort();
        match mcaps.as_slice() {
            [one] => one.clone(),
            [] => return Err(Error::bag(path, "has metadata.yaml but no .mcap file")),
            _ => {
                return Err(Error::bag(
                    path,
                    "has several .mcap files (split bags are not supported)",
                ))
            }
        }
    } else {
        path.to_path_buf()
    };
    let bytes = std::fs::read(&file).map_err(|e| Error::io(&file, e))?;
    parse(&file, &bytes)
}

/// Reads an MCAP file's bytes.
pub fn parse(file: &Path, bytes: &[u8]) -> Result<Bag> {
    let at = |what: String| Error::bag(file, what);
    if !bytes.starts_with(MAGIC) {
        return Err(at(format!(
            "is not an MCAP file (the first {} bytes are not the MCAP magic)",
            MAGIC.len()
        )));
    }
    let profile = read_profile(bytes).unwrap_or_default();
    let known = schema::known();
    let mut stream = mcap::MessageStream::new_with_options(
        bytes,
        enumset::enum_set!(mcap::read::Options::IgnoreEndMagic),
    )
    .map_err(|e| at(format!("unreadable at the start: {e}")))?;
    let mut bag = Bag {
        file: file.to_path_buf(),
        profile,
        topics: BTreeMap::new(),
        records: Vec::new(),
        truncated: None,
    };
    loop {
        // only the mcap crate's own step is guarded: a panic of ours stays a panic
        let Some(next) = panic_free(|| stream.next()) else {
            bag.truncated = Some(format!(
                "reading stopped after {} complete messages of the {}-byte file: a corrupt record",
                bag.records.len(),
                bytes.len()
            ));
            break;
        };
        let Some(m) = next else { break };
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                bag.truncated = Some(format!(
                    "reading stopped after {} complete messages of the {}-byte file: {e}",
                    bag.records.len(),
                    bytes.len()
                ));
                break;
            }
        };
        let ch = &m.channel;
        if !bag.topics.contains_key(&ch.topic) {
            let info = topic_info(ch, &known).map_err(at)?;
            bag.topics.insert(ch.topic.clone(), info);
        }
        let info = bag.topics.get_mut(&ch.topic).expect("inserted above");
        info.count += 1;
        bag.records.push(Record {
            topic: ch.topic.clone(),
            type_name: info.type_name.clone(),
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: m.data.into_owned(),
        });
    }
    // Topics without a message, as `ros2 bag info` lists them (rosbag2 writes a channel for
    // every topic it subscribed to): from the summary section, which a complete file has. An
    // empty channel of a type this reader does not know is left out, as it always was: it has
    // nothing to misread.
    if let Some(Ok(Some(summary))) = panic_free(|| mcap::Summary::read(bytes)) {
        let mut channels: Vec<_> = summary.channels.values().collect();
        channels.sort_by_key(|c| c.id);
        for ch in channels {
            if !bag.topics.contains_key(&ch.topic) {
                if let Ok(info) = topic_info(ch, &known) {
                    bag.topics.insert(ch.topic.clone(), info);
                }
            }
        }
    }
    // A message-free truncation still has to say so: a complete file ends with the magic.
    if bag.truncated.is_none() && !bytes.ends_with(MAGIC) {
        bag.truncated = Some(format!(
            "the file ({} bytes) does not end with the MCAP magic: the recording was not finished",
            bytes.len()
        ));
    }
    Ok(bag)
}

/// A channel's topic, if it carries one of the `known` schemas as CDR; else what is wrong.
fn topic_info(
    ch: &mcap::Channel<'_>,
    known: &[(&'static str, String)],
) -> std::result::Result<TopicInfo, String> {
    let Some(s) = ch.schema.as_ref() else {
        return Err(format!("topic {}: channel has no schema", ch.topic));
    };
    if s.encoding != schema::ENCODING {
        return Err(format!(
            "topic {}: schema encoding {:?} (expected ros2msg)",
            ch.topic, s.encoding
        ));
    }
    if !known.iter().any(|(n, _)| *n == s.name) {
        return Err(format!(
            "topic {}: unknown schema {:?} (this bag reader knows {})",
            ch.topic,
            s.name,
            known.iter().map(|k| k.0).collect::<Vec<_>>().join(", ")
        ));
    }
    if ch.message_encoding != "cdr" {
        return Err(format!(
            "topic {}: message encoding {:?} (expected cdr)",
            ch.topic, ch.message_encoding
        ));
    }
    Ok(TopicInfo {
        type_name: s.name.clone(),
        count: 0,
        offered_qos: ch.metadata.get("offered_qos_profiles").cloned(),
    })
}

thread_local! {
    /// How many [`panic_free`] calls this thread is inside.
    static QUIET: std::cell::Cell<u32> = const { std::cell::Cell::new(0) };
}

/// Runs `f`, turning a panic into `None` without printing it: the mcap crate (0.26) indexes past
/// a slice on some corrupt records instead of returning an error. One hook, installed once,
/// stays silent only for a thread inside such a call (nested or concurrent calls are fine);
/// every other panic reaches the hook that was there before.
fn panic_free<T>(f: impl FnOnce() -> T) -> Option<T> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if QUIET.with(|q| q.get()) == 0 {
                previous(info);
            }
        }));
    });
    struct Inside;
    impl Drop for Inside {
        fn drop(&mut self) {
            QUIET.with(|q| q.set(q.get().saturating_sub(1)));
        }
    }
    QUIET.with(|q| q.set(q.get() + 1));
    let _inside = Inside;
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).ok()
}

/// The header's profile (`ros2` for rosbag2 bags).
fn read_profile(bytes: &[u8]) -> Option<String> {
    // Header record right after the magic: opcode 0x01, u64 length, then string profile.
    let rest = bytes.get(MAGIC.len()..)?;
    if *rest.first()? != 0x01 {
        return None;
    }
    let len = u32::from_le_bytes(rest.get(9..13)?.try_into().ok()?) as usize;
    String::from_utf8(rest.get(13..13 + len)?.to_vec()).ok()
}
