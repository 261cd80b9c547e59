//! `ros2msg` schemas as rosbag2 writes them: the type's .msg text, then every dependency once,
//! depth first, each after a line of 80 `=` and `MSG: pkg/Type` (rosbag2_storage_mcap,
//! mcap_storage.cpp).

use crate::wire::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use crate::wire::msgs::{CartPoleState, Command, Diagnostics, Header, RosMessage, Time};
use crate::wire::rcl_interfaces::{Log, Parameter, ParameterEvent, ParameterValue};
use crate::wire::robot_msgs::{
    Float64MultiArray, JointState, MultiArrayDimension, MultiArrayLayout,
};

/// The schema encoding rosbag2 uses for .msg definitions.
pub const ENCODING: &str = "ros2msg";

/// The type names this product records ([`crate::wire::topics::RECORDED`], and a robot's
/// joint states and effort commands), with their full schema text.
pub fn known() -> [(&'static str, String); 8] {
    [
        (CartPoleState::TYPE_NAME, text::<CartPoleState>()),
        (Command::TYPE_NAME, text::<Command>()),
        (Diagnostics::TYPE_NAME, text::<Diagnostics>()),
        (DiagnosticArray::TYPE_NAME, diagnostic_array()),
        (Log::TYPE_NAME, log()),
        (ParameterEvent::TYPE_NAME, parameter_event()),
        // the robot contract's (a robot run's bag: `ipiv record --robot`)
        (JointState::TYPE_NAME, text::<JointState>()),
        (Float64MultiArray::TYPE_NAME, float64_multi_array()),
    ]
}

/// The schema text of std_msgs/Float64MultiArray (an effort controller's commands).
pub fn float64_multi_array() -> String {
    compose(
        Float64MultiArray::MSG_TEXT,
        &[
            ("std_msgs/MultiArrayLayout", MultiArrayLayout::MSG_TEXT),
            (
                "std_msgs/MultiArrayDimension",
                MultiArrayDimension::MSG_TEXT,
            ),
        ],
    )
}

/// The schema text of `type_name`, if it is one of the types this product records.
pub fn of(type_name: &str) -> Option<String> {
    known()
        .into_iter()
        .find(|(n, _)| *n == type_name)
        .map(|(_, t)| t)
}

/// The schema text of a type whose only dependency is std_msgs/Header (and through it
/// builtin_interfaces/Time), as every ipiv_msgs type is.
pub fn text<M: RosMessage>() -> String {
    compose(M::MSG_TEXT, &HEADER_DEPENDENCIES)
}

/// The schema text of diagnostic_msgs/DiagnosticArray (`/diagnostics`).
pub fn diagnostic_array() -> String {
    let [header, time] = HEADER_DEPENDENCIES;
    compose(
        DiagnosticArray::MSG_TEXT,
        &[
            header,
            time,
            (
                "diagnostic_msgs/DiagnosticStatus",
                DiagnosticStatus::MSG_TEXT,
            ),
            ("diagnostic_msgs/KeyValue", KeyValue::MSG_TEXT),
        ],
    )
}

/// The schema text of rcl_interfaces/Log (`/rosout`).
pub fn log() -> String {
    compose(Log::MSG_TEXT, &[HEADER_DEPENDENCIES[1]])
}

/// The schema text of rcl_interfaces/ParameterEvent (`/parameter_events`).
pub fn parameter_event() -> String {
    compose(
        ParameterEvent::MSG_TEXT,
        &[
            HEADER_DEPENDENCIES[1],
            ("rcl_interfaces/Parameter", Parameter::MSG_TEXT),
            ("rcl_interfaces/ParameterValue", ParameterValue::MSG_TEXT),
        ],
    )
}

const HEADER_DEPENDENCIES: [(&str, &str); 2] = [
    ("std_msgs/Header", Header::MSG_TEXT),
    ("builtin_interfaces/Time", Time::MSG_TEXT),
];

/// A type's .msg text, then each dependency (its `pkg/Type` name and .msg text) in order.
fn compose(msg: &str, dependencies: &[(&str, &str)]) -> String {
    let mut s = msg.to_string();
    for (name, body) in dependencies {
        s.push('\n');
        s.push_str(&"=".repeat(80));
        s.push_str("\nMSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(body);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemas_embed_their_dependencies_once() {
        let s = text::<Diagnostics>();
        assert!(s.starts_with(Diagnostics::MSG_TEXT));
        assert_eq!(s.matches("\nMSG: std_msgs/Header\n").count(), 1);
        assert_eq!(s.matches("\nMSG: builtin_interfaces/Time\n").count(), 1);
        assert!(s.contains(&format!("\n{}\nMSG: ", "=".repeat(80))));
    }

    #[test]
    fn the_diagnostic_array_schema_names_each_nested_type_once() {
        let s = diagnostic_array();
        for t in [
            "std_msgs/Header",
            "builtin_interfaces/Time",
            "diagnostic_msgs/DiagnosticStatus",
            "diagnostic_msgs/KeyValue",
        ] {
            assert_eq!(s.matches(&format!("\nMSG: {t}\n")).count(), 1, "{t}");
        }
        assert!(s.contains("KeyValue[] values\n"));
    }

    #[test]
    fn the_rcl_interfaces_schemas_name_each_nested_type_once() {
        let s = parameter_event();
        for t in [
            "builtin_interfaces/Time",
            "rcl_interfaces/Parameter",
            "rcl_interfaces/ParameterValue",
        ] {
            assert_eq!(s.matches(&format!("\nMSG: {t}\n")).count(), 1, "{t}");
        }
        let l = log();
        assert!(l.starts_with("byte DEBUG=10\n"));
        assert_eq!(l.matches("\nMSG: ").count(), 1);
        // two of the recorded topics share a type; a robot run adds JointState and the commands
        assert_eq!(known().len(), crate::wire::topics::RECORDED.len() - 1 + 2);
    }

    #[test]
    fn the_robot_schemas_carry_their_dependencies() {
        let j = of(JointState::TYPE_NAME).unwrap();
        for t in ["std_msgs/Header", "builtin_interfaces/Time"] {
            assert_eq!(j.matches(&format!("\nMSG: {t}\n")).count(), 1, "{t}");
        }
        let f = float64_multi_array();
        assert!(
            f.starts_with("std_msgs/MultiArrayLayout layout\nfloat64[] data\n"),
            "{f}"
        );
        for t in ["std_msgs/MultiArrayLayout", "std_msgs/MultiArrayDimension"] {
            assert_eq!(f.matches(&format!("\nMSG: {t}\n")).count(), 1, "{t}");
        }
    }
}
