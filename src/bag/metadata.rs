//! rosbag2's `metadata.yaml` (version 9, as Jazzy writes it) and the `offered_qos_profiles`
//! text that both it and each MCAP channel carry — the two must be equal, or `rosbags` returns
//! no messages for the topic (REFERENCE.md §5).

use std::fmt::Write as _;

use crate::ros::topics;

/// One recorded topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicEntry {
    pub name: String,
    pub type_name: String,
    pub count: u64,
}

/// The offered QoS of every topic of the node set, as rosbag2 serialises a QoS list (YAML).
pub fn offered_qos_profiles() -> String {
    let inf = "    sec: 2147483647\n    nsec: 4294967295\n";
    format!(
        "- history: keep_last\n  depth: {}\n  reliability: reliable\n  durability: transient_local\n  deadline:\n{inf}  lifespan:\n{inf}  liveliness: automatic\n  liveliness_lease_duration:\n{inf}  avoid_ros_namespace_conventions: false",
        topics::DEPTH
    )
}

/// A YAML double-quoted scalar (JSON escaping is valid YAML).
fn quoted(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// The metadata.yaml text of a one-file bag.
pub fn render(file: &str, start_ns: u64, end_ns: u64, topics: &[TopicEntry]) -> String {
    let total: u64 = topics.iter().map(|t| t.count).sum();
    let duration = end_ns.saturating_sub(start_ns);
    let qos = quoted(&offered_qos_profiles());
    let mut s =
        String::from("rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n");
    let _ = write!(
        s,
        "  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {start_ns}\n  message_count: {total}\n  topics_with_message_count:\n"
    );
    for t in topics {
        let _ = write!(
            s,
            "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles: {qos}\n        type_description_hash: \"\"\n      message_count: {}\n",
            t.name, t.type_name, t.count
        );
    }
    let _ = write!(
        s,
        "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - {file}\n  files:\n    - path: {file}\n      starting_time:\n        nanoseconds_since_epoch: {start_ns}\n      duration:\n        nanoseconds: {duration}\n      message_count: {total}\n  custom_data: ~\n  ros_distro: jazzy\n"
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_lists_every_topic_with_the_channel_qos() {
        let t = [TopicEntry {
            name: "/ipiv/diagnostics".into(),
            type_name: "ipiv_msgs/msg/Diagnostics".into(),
            count: 7,
        }];
        let m = render("b_0.mcap", 10, 25, &t);
        assert!(m.contains("  message_count: 7\n"));
        assert!(m.contains("nanoseconds_since_epoch: 10"));
        assert!(m.contains("nanoseconds: 15"));
        assert!(m.contains(&quoted(&offered_qos_profiles())));
        assert!(m.contains("    - b_0.mcap\n"));
    }
}
