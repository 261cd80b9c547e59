//! diagnostic_msgs (ROS 2 Jazzy), the robot-monitoring types every ROS tool reads from
//! `/diagnostics`: `DiagnosticArray`, `DiagnosticStatus` and `KeyValue`, field for field as
//! their .msg files define them (serde structs for CDR).

use serde::{Deserialize, Serialize};

use crate::wire::msgs::{Header, RosMessage};

/// diagnostic_msgs/KeyValue.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

impl RosMessage for KeyValue {
    const TYPE_NAME: &'static str = "diagnostic_msgs/msg/KeyValue";
    const MSG_TEXT: &'static str = "string key\nstring value\n";
}

/// The levels of [`DiagnosticStatus::level`] (the .msg's `byte` constants).
pub const OK: u8 = 0;
pub const WARN: u8 = 1;
pub const ERROR: u8 = 2;
pub const STALE: u8 = 3;

/// diagnostic_msgs/DiagnosticStatus.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

impl RosMessage for DiagnosticStatus {
    const TYPE_NAME: &'static str = "diagnostic_msgs/msg/DiagnosticStatus";
    const MSG_TEXT: &'static str = "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n";
}

/// diagnostic_msgs/DiagnosticArray.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

impl RosMessage for DiagnosticArray {
    const TYPE_NAME: &'static str = "diagnostic_msgs/msg/DiagnosticArray";
    const MSG_TEXT: &'static str = "std_msgs/Header header\nDiagnosticStatus[] status\n";
}
