//! rcl_interfaces (ROS 2 Jazzy), the two messages every ROS 2 node publishes besides its data:
//! `Log` on `/rosout` and `ParameterEvent` (with `Parameter` and `ParameterValue`) on
//! `/parameter_events`, field for field as their .msg files define them (serde structs for CDR;
//! the .msg texts without their comments, as the bag schemas carry them).

use serde::{Deserialize, Serialize};

use crate::wire::msgs::{RosMessage, Time};

/// rcl_interfaces/Log: one log event of a node (what rqt_console and `ros2 topic echo
/// /rosout` show).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Log {
    pub stamp: Time,
    /// One of [`Log::DEBUG`] … [`Log::FATAL`].
    pub level: u8,
    /// The logger's name: the node's namespace and name joined by dots (`ipiv.policy`).
    pub name: String,
    pub msg: String,
    pub file: String,
    pub function: String,
    pub line: u32,
}

impl Log {
    pub const DEBUG: u8 = 10;
    pub const INFO: u8 = 20;
    pub const WARN: u8 = 30;
    pub const ERROR: u8 = 40;
    pub const FATAL: u8 = 50;
}

impl RosMessage for Log {
    const TYPE_NAME: &'static str = "rcl_interfaces/msg/Log";
    const MSG_TEXT: &'static str = "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\nbuiltin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\nstring function\nuint32 line\n";
}

/// rcl_interfaces/ParameterValue: one value, its type in `type` (1 bool … 9 string array).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ParameterValue {
    #[serde(rename = "type")]
    pub kind: u8,
    pub bool_value: bool,
    pub integer_value: i64,
    pub double_value: f64,
    pub string_value: String,
    pub byte_array_value: Vec<u8>,
    pub bool_array_value: Vec<bool>,
    pub integer_array_value: Vec<i64>,
    pub double_array_value: Vec<f64>,
    pub string_array_value: Vec<String>,
}

impl RosMessage for ParameterValue {
    const TYPE_NAME: &'static str = "rcl_interfaces/msg/ParameterValue";
    const MSG_TEXT: &'static str = "uint8 type\nbool bool_value\nint64 integer_value\nfloat64 double_value\nstring string_value\nbyte[] byte_array_value\nbool[] bool_array_value\nint64[] integer_array_value\nfloat64[] double_array_value\nstring[] string_array_value\n";
}

/// rcl_interfaces/Parameter: a name and its value.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Parameter {
    pub name: String,
    pub value: ParameterValue,
}

impl RosMessage for Parameter {
    const TYPE_NAME: &'static str = "rcl_interfaces/msg/Parameter";
    const MSG_TEXT: &'static str = "string name\nParameterValue value\n";
}

/// rcl_interfaces/ParameterEvent: the parameters a node declared, changed or deleted.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ParameterEvent {
    pub stamp: Time,
    /// The node's fully qualified name (`/ipiv/noise`).
    pub node: String,
    pub new_parameters: Vec<Parameter>,
    pub changed_parameters: Vec<Parameter>,
    pub deleted_parameters: Vec<Parameter>,
}

impl RosMessage for ParameterEvent {
    const TYPE_NAME: &'static str = "rcl_interfaces/msg/ParameterEvent";
    const MSG_TEXT: &'static str = "builtin_interfaces/Time stamp\nstring node\nParameter[] new_parameters\nParameter[] changed_parameters\nParameter[] deleted_parameters\n";
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The CDR layout is ros2-client's own (what our nodes publish on `/parameter_events` and
    /// `/rosout`): the mirror reads its bytes back field for field.
    #[test]
    fn the_mirrors_read_what_ros2_client_writes() {
        use ros2_client::parameters::raw;
        let theirs = raw::ParameterEvent {
            stamp: ros2_client::ROSTime::from_nanos(7_000_000_009).into(),
            node: "/ipiv/noise".into(),
            new_parameters: vec![],
            changed_parameters: vec![raw::Parameter {
                name: "sigma".into(),
                value: raw::ParameterValue {
                    ptype: 3,
                    boolean_value: false,
                    int_value: -4,
                    double_value: 0.4,
                    string_value: "s".into(),
                    byte_array: vec![1, 2],
                    bool_array: vec![true],
                    int_array: vec![5],
                    double_array: vec![0.5],
                    string_array: vec!["a".into()],
                },
            }],
            deleted_parameters: vec![],
        };
        let bytes = crate::bag::cdr::encode(&theirs).unwrap();
        let ours: ParameterEvent = crate::bag::cdr::decode(&bytes).unwrap();
        assert_eq!((ours.stamp.sec, ours.stamp.nanosec), (7, 9));
        assert_eq!(ours.node, "/ipiv/noise");
        let v = &ours.changed_parameters[0].value;
        assert_eq!((v.kind, v.integer_value, v.double_value), (3, -4, 0.4));
        assert_eq!(v.byte_array_value, [1, 2]);
        assert_eq!(v.string_array_value, ["a"]);
        assert_eq!(crate::bag::cdr::encode(&ours).unwrap(), bytes);

        let log = ros2_client::log::Log {
            stamp: ros2_client::ROSTime::from_nanos(1_000_000_002).into(),
            level: 30,
            name: "ipiv.policy".into(),
            msg: "m".into(),
            file: "f.rs".into(),
            function: "ipiv::x".into(),
            line: 12,
        };
        let bytes = crate::bag::cdr::encode(&log).unwrap();
        let ours: Log = crate::bag::cdr::decode(&bytes).unwrap();
        assert_eq!(
            (ours.level, ours.line, ours.name.as_str()),
            (Log::WARN, 12, "ipiv.policy")
        );
        assert_eq!(crate::bag::cdr::encode(&ours).unwrap(), bytes);
    }
}
