//! rosbag2's bag metadata (version 9, as Jazzy writes it): the `metadata.yaml` of a bag
//! directory, the same document in the MCAP `rosbag2` metadata record, and the
//! `offered_qos_profiles` text each MCAP channel carries.
//!
//! rosbag2 Jazzy (rosbag2_storage yaml.hpp, `convert<TopicMetadata>::decode`) reads a v9
//! topic's `offered_qos_profiles` as a YAML *sequence* of QoS maps and refuses a string; v4–8
//! stored the same list as a YAML string. The MCAP channel metadata stays a string (mcap_storage
//! decodes it with `to_rclcpp_qos_vector`), and must describe the same QoS, or `rosbags`
//! returns no messages for the topic (rosbag2_storage_mcap, mcap_storage.cpp).

use std::fmt::Write as _;

use crate::wire::topics;

/// The metadata version written (Jazzy's; Humble reads ≤ 8 and is not a target).
pub const VERSION: u32 = 9;

/// Name of the MCAP metadata record that carries the bag metadata (mcap_storage.cpp).
pub const MCAP_RECORD: &str = "rosbag2";

/// Key of the serialized metadata inside that record.
pub const MCAP_RECORD_KEY: &str = "serialized_metadata";

/// One recorded topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicEntry {
    pub name: String,
    pub type_name: String,
    pub count: u64,
}

/// The offered QoS of `topic` ([`topics::offered_qos`]) as a YAML block sequence with v9
/// policy names (`keep_last`, `reliable`, …) — the channel metadata's string, and, indented,
/// the `offered_qos_profiles` list of metadata.yaml.
pub fn offered_qos_profiles(topic: &str) -> String {
    qos_yaml(&topics::offered_qos(topic))
}

/// One QoS profile as rosbag2 Jazzy writes it (rosbag2_storage qos.cpp: the policy names of
/// rclcpp's `qos_policy_name_from_kind`, infinite durations as 2147483647 s 4294967295 ns).
fn qos_yaml(q: &ros2_client::QosProfile) -> String {
    use ros2_client::qos::{Durability, History, Liveliness, Reliability};
    let time = |d: Option<std::time::Duration>| match d {
        None => "    sec: 2147483647\n    nsec: 4294967295\n".to_string(),
        Some(d) => format!("    sec: {}\n    nsec: {}\n", d.as_secs(), d.subsec_nanos()),
    };
    let (history, depth) = match q.history {
        History::KeepLast { depth } => ("keep_last", depth),
        History::KeepAll => ("keep_all", 0),
    };
    let reliability = match q.reliability {
        Reliability::BestEffort => "best_effort",
        Reliability::Reliable { .. } => "reliable",
    };
    let durability = match q.durability {
        Durability::Volatile => "volatile",
        Durability::TransientLocal => "transient_local",
    };
    let liveliness = match q.liveliness {
        Liveliness::Automatic => "automatic",
        Liveliness::ManualByTopic => "manual_by_topic",
    };
    format!(
        "- history: {history}\n  depth: {depth}\n  reliability: {reliability}\n  durability: {durability}\n  deadline:\n{}  lifespan:\n{}  liveliness: {liveliness}\n  liveliness_lease_duration:\n{}  avoid_ros_namespace_conventions: false",
        time(q.deadline),
        time(q.lifespan),
        time(q.liveliness_lease)
    )
}

/// `text` with every line indented by `n` spaces.
fn indented(text: &str, n: usize) -> String {
    let pad = " ".repeat(n);
    text.lines().map(|l| format!("{pad}{l}\n")).collect()
}

/// The bag metadata of a one-file bag as rosbag2 encodes a `BagMetadata` (top-level keys, no
/// wrapper): the `serialized_metadata` of the MCAP `rosbag2` record.
pub fn bag_metadata(file: &str, start_ns: u64, end_ns: u64, topics: &[TopicEntry]) -> String {
    let total: u64 = topics.iter().map(|t| t.count).sum();
    let duration = end_ns.saturating_sub(start_ns);
    let mut s = format!("version: {VERSION}\nstorage_identifier: mcap\n");
    let _ = write!(
        s,
        "duration:\n  nanoseconds: {duration}\nstarting_time:\n  nanoseconds_since_epoch: {start_ns}\nmessage_count: {total}\ntopics_with_message_count:\n"
    );
    for t in topics {
        let qos = indented(&offered_qos_profiles(&t.name), 8);
        let _ = write!(
            s,
            "  - topic_metadata:\n      name: {}\n      type: {}\n      serialization_format: cdr\n      offered_qos_profiles:\n{qos}      type_description_hash: \"\"\n    message_count: {}\n",
            t.name, t.type_name, t.count
        );
    }
    let _ = write!(
        s,
        "compression_format: \"\"\ncompression_mode: \"\"\nrelative_file_paths:\n  - {file}\nfiles:\n  - path: {file}\n    starting_time:\n      nanoseconds_since_epoch: {start_ns}\n    duration:\n      nanoseconds: {duration}\n    message_count: {total}\ncustom_data: ~\nros_distro: jazzy\n"
    );
    s
}

/// The metadata.yaml text of a one-file bag.
pub fn render(file: &str, start_ns: u64, end_ns: u64, topics: &[TopicEntry]) -> String {
    format!(
        "rosbag2_bagfile_information:\n{}",
        indented(&bag_metadata(file, start_ns, end_ns, topics), 2)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_lists_every_topic_with_the_channel_qos_as_a_sequence() {
        let t = [TopicEntry {
            name: "/ipiv/diagnostics".into(),
            type_name: "ipiv_msgs/msg/Diagnostics".into(),
            count: 7,
        }];
        let m = render("b_0.mcap", 10, 25, &t);
        assert!(m.contains("\n  message_count: 7\n"));
        assert!(m.contains("nanoseconds_since_epoch: 10"));
        assert!(m.contains("nanoseconds: 15"));
        assert!(m.contains("\n    - b_0.mcap\n"));
        // v9: a block sequence under the key, not a quoted string
        assert!(m.contains("        offered_qos_profiles:\n          - history: keep_last\n"));
        // The text follows the writers' QoS, not a copy of it.
        let streams = offered_qos_profiles(topics::DIAGNOSTICS.name);
        assert!(streams.contains("durability: volatile") && !streams.contains("transient"));
        let tl = qos_yaml(&topics::qos().durability(ros2_client::qos::Durability::TransientLocal));
        assert!(tl.contains("durability: transient_local"), "{tl}");
        let rosout = offered_qos_profiles(topics::ROSOUT.name);
        assert!(
            rosout.contains("depth: 1\n")
                && rosout.contains("durability: transient_local")
                && rosout.contains("lifespan:\n    sec: 10\n    nsec: 0\n"),
            "{rosout}"
        );
        let finite = qos_yaml(&topics::qos().deadline(Some(std::time::Duration::new(2, 5))));
        assert!(
            finite.contains("deadline:\n    sec: 2\n    nsec: 5\n"),
            "{finite}"
        );
        assert!(m.contains(&indented(&offered_qos_profiles(topics::STATE.name), 10)));
        assert!(!m.contains("offered_qos_profiles: \""));
    }
}
