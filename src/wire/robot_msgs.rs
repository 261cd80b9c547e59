//! The standard ROS 2 interfaces of the robot contract — `sensor_msgs/JointState` in (what
//! ros2_control's joint_state_broadcaster publishes), `std_msgs/Float64MultiArray` and
//! `std_msgs/Float64` out (what a JointGroupEffortController and a single-effort topic take) —
//! `rosgraph_msgs/Clock` (a simulator's `/clock`) and `std_srvs/Trigger`'s answer (the policy's `~/reset`), mirrored field for field for CDR, with their .msg texts as the ROS 2 Jazzy packages define
//! them, and the checked reading of a cart-pole's two joints out of a JointState.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::wire::msgs::{Header, RosMessage};

/// sensor_msgs/JointState.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

impl RosMessage for JointState {
    const TYPE_NAME: &'static str = "sensor_msgs/msg/JointState";
    const MSG_TEXT: &'static str =
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n";
}

/// std_msgs/MultiArrayDimension.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

impl RosMessage for MultiArrayDimension {
    const TYPE_NAME: &'static str = "std_msgs/msg/MultiArrayDimension";
    const MSG_TEXT: &'static str = "string label\nuint32 size\nuint32 stride\n";
}

/// std_msgs/MultiArrayLayout.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
}

impl RosMessage for MultiArrayLayout {
    const TYPE_NAME: &'static str = "std_msgs/msg/MultiArrayLayout";
    const MSG_TEXT: &'static str = "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n";
}

/// std_msgs/Float64MultiArray.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Float64MultiArray {
    pub layout: MultiArrayLayout,
    pub data: Vec<f64>,
}

impl RosMessage for Float64MultiArray {
    const TYPE_NAME: &'static str = "std_msgs/msg/Float64MultiArray";
    const MSG_TEXT: &'static str = "std_msgs/MultiArrayLayout layout\nfloat64[] data\n";
}

/// std_msgs/Float64.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Float64 {
    pub data: f64,
}

impl RosMessage for Float64 {
    const TYPE_NAME: &'static str = "std_msgs/msg/Float64";
    const MSG_TEXT: &'static str = "float64 data\n";
}

/// rosgraph_msgs/Clock: a simulator's time on `/clock`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Clock {
    pub clock: crate::wire::msgs::Time,
}

impl RosMessage for Clock {
    const TYPE_NAME: &'static str = "rosgraph_msgs/msg/Clock";
    const MSG_TEXT: &'static str = "builtin_interfaces/Time clock\n";
}

/// std_srvs/srv/Trigger response (its request is empty: [`crate::wire::lifecycle_msgs::Empty`]).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TriggerResponse {
    pub success: bool,
    pub message: String,
}

impl ros2_client::Message for TriggerResponse {}

/// The largest magnitude of a position (m, rad) or velocity (m/s, rad/s) taken for a cart-pole's
/// reading: beyond it a value is no reading of a cart on a rail (and beyond f32's range the
/// networks could not take it).
pub const PLAUSIBLE: f64 = 1e4;

/// The two joints of a cart-pole in a JointState, by name.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct CartPoleJoints {
    /// The cart's prismatic joint (metres, m/s).
    pub cart: String,
    /// The pole's revolute joint (radians from upright, rad/s).
    pub pole: String,
}

impl JointState {
    /// The cart-pole state `[x, x_dot, theta, theta_dot]` from the joints named by `joints`,
    /// whatever the order of the message's joints; its effort may be absent. Refused, naming
    /// what is wrong: a joint missing, a name given twice, position or velocity arrays of
    /// another length than the names, a non-finite value.
    pub fn cart_pole(&self, joints: &CartPoleJoints) -> Result<[f64; 4]> {
        let n = self.name.len();
        for (field, len) in [
            ("position", self.position.len()),
            ("velocity", self.velocity.len()),
        ] {
            if len != n {
                return Err(Error::invalid(
                    format!("JointState.{field}"),
                    format!("{len} values for {n} joint names (must be one per name)"),
                ));
            }
        }
        let index = |joint: &str| -> Result<usize> {
            let mut at = self.name.iter().enumerate().filter(|(_, j)| *j == joint);
            match (at.next(), at.next()) {
                (Some((i, _)), None) => Ok(i),
                (None, _) => Err(Error::invalid(
                    "JointState.name",
                    format!("no joint {joint:?} among {:?}", self.name),
                )),
                (Some(_), Some(_)) => Err(Error::invalid(
                    "JointState.name",
                    format!("joint {joint:?} given more than once"),
                )),
            }
        };
        let (c, p) = (index(&joints.cart)?, index(&joints.pole)?);
        let state = [
            self.position[c],
            self.velocity[c],
            self.position[p],
            self.velocity[p],
        ];
        let what = [
            ("position", &joints.cart),
            ("velocity", &joints.cart),
            ("position", &joints.pole),
            ("velocity", &joints.pole),
        ];
        if let Some(i) = state.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(
                format!("JointState.{}", what[i].0),
                format!("{} for joint {:?} (must be finite)", state[i], what[i].1),
            ));
        }
        if let Some(i) = state.iter().position(|v| v.abs() > PLAUSIBLE) {
            return Err(Error::invalid(
                format!("JointState.{}", what[i].0),
                format!(
                    "{:e} for joint {:?} (beyond ±{PLAUSIBLE:e}: no cart-pole's reading)",
                    state[i], what[i].1
                ),
            ));
        }
        Ok(state)
    }

    /// A copy with the two joints' positions and velocities replaced by `state`
    /// (`[x, x_dot, theta, theta_dot]`); the caller has read them with [`Self::cart_pole`].
    pub fn with_cart_pole(&self, joints: &CartPoleJoints, state: [f64; 4]) -> Self {
        let mut out = self.clone();
        for (i, name) in self.name.iter().enumerate() {
            let at = if *name == joints.cart {
                0
            } else if *name == joints.pole {
                2
            } else {
                continue;
            };
            out.position[i] = state[at];
            out.velocity[i] = state[at + 1];
        }
        out
    }
}

impl Float64MultiArray {
    /// One value per joint of a controller, as ros2_control's forward command controllers
    /// take them: a flat array labelled by nothing (their own layout is empty too).
    pub fn flat(data: Vec<f64>) -> Self {
        Self {
            layout: MultiArrayLayout::default(),
            data,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn joints() -> CartPoleJoints {
        CartPoleJoints {
            cart: "slider".into(),
            pole: "hinge_1".into(),
        }
    }

    fn msg(names: &[&str], pos: &[f64], vel: &[f64]) -> JointState {
        JointState {
            header: Header::default(),
            name: names.iter().map(|s| s.to_string()).collect(),
            position: pos.to_vec(),
            velocity: vel.to_vec(),
            effort: Vec::new(),
        }
    }

    #[test]
    fn joints_are_read_by_name_in_any_order_without_efforts() {
        let m = msg(
            &["hinge_1", "wheel", "slider"],
            &[0.1, 9.0, -0.5],
            &[0.2, 9.0, 0.3],
        );
        assert_eq!(m.cart_pole(&joints()).unwrap(), [-0.5, 0.3, 0.1, 0.2]);
        let copy = m.with_cart_pole(&joints(), [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(copy.position, [3.0, 9.0, 1.0]);
        assert_eq!(copy.velocity, [4.0, 9.0, 2.0]);
        assert_eq!(copy.name, m.name);
    }

    #[test]
    fn bad_joint_states_are_refused_by_name() {
        let cases = [
            (msg(&["slider"], &[0.0], &[0.0]), "no joint \"hinge_1\""),
            (
                msg(&["slider", "hinge_1"], &[0.0], &[0.0, 0.0]),
                "JointState.position",
            ),
            (
                msg(&["slider", "hinge_1"], &[0.0, 0.0], &[]),
                "JointState.velocity",
            ),
            (
                msg(&["slider", "hinge_1", "slider"], &[0.0; 3], &[0.0; 3]),
                "more than once",
            ),
            (
                msg(&["slider", "hinge_1"], &[0.0, f64::NAN], &[0.0, 0.0]),
                "for joint \"hinge_1\" (must be finite)",
            ),
            (
                msg(&["slider", "hinge_1"], &[0.0, 0.0], &[1e300, 0.0]),
                "JointState.velocity: 1e300 for joint \"slider\" (beyond",
            ),
        ];
        for (m, want) in cases {
            let e = m.cart_pole(&joints()).unwrap_err().to_string();
            assert!(e.contains(want), "{e} (wanted {want:?})");
        }
    }
}
