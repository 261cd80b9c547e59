//! `ros2msg` schemas as rosbag2 writes them: the type's .msg text, then every dependency once,
//! depth first, each after a line of 80 `=` and `MSG: pkg/Type` (REFERENCE.md §5).

use crate::wire::msgs::{CartPoleState, Command, Diagnostics, Header, RosMessage, Time};

/// The schema encoding rosbag2 uses for .msg definitions.
pub const ENCODING: &str = "ros2msg";

/// The type names this product records, with their full schema text.
pub fn known() -> [(&'static str, String); 3] {
    [
        (CartPoleState::TYPE_NAME, text::<CartPoleState>()),
        (Command::TYPE_NAME, text::<Command>()),
        (Diagnostics::TYPE_NAME, text::<Diagnostics>()),
    ]
}

/// The schema text of a type whose only dependency is std_msgs/Header (and through it
/// builtin_interfaces/Time), as every ipiv_msgs type is.
pub fn text<M: RosMessage>() -> String {
    let mut s = M::MSG_TEXT.to_string();
    for (name, body) in [
        ("std_msgs/Header", Header::MSG_TEXT),
        ("builtin_interfaces/Time", Time::MSG_TEXT),
    ] {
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
}
