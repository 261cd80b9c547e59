//! The robot contract a node speaks instead of the lab's: what it reads — a
//! `sensor_msgs/JointState` topic and the names of the cart's and the pole's joints in it — and
//! what it writes — a ros2_control effort controller's `std_msgs/Float64MultiArray` commands,
//! one effort per joint the controller owns, the cart's force on its joint and 0 on the others,
//! and optionally the cart's force alone as a `std_msgs/Float64` — and the cart's rail, whose end
//! the policy keeps it off ([`crate::agent::rail_guard`]). Checked as a run plan is read and as
//! a user gives it.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::wire::robot_msgs::CartPoleJoints;
use crate::wire::topics;

/// The policy's side of the robot contract.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotContract {
    /// The JointState topic the policy reads.
    pub joint_states: String,
    pub joints: CartPoleJoints,
    /// The effort controller's commands topic.
    pub commands: String,
    /// The joints that controller owns, in its order (the cart's among them).
    pub controller_joints: Vec<String>,
    /// The force magnitude of an action, newtons (CartPole's is 10).
    pub force: f64,
    /// A `std_msgs/Float64` topic for the cart's force alone, besides the commands.
    pub effort: Option<String>,
    /// Where its diagnostics go (two robots' policies side by side: one each).
    #[serde(default = "default_diagnostics")]
    pub diagnostics: String,
    /// The cart's travel either side of its 0, metres (0: no rail guard).
    #[serde(default = "default_rail")]
    pub rail: f64,
}

fn default_rail() -> f64 {
    crate::agent::rail_guard::CARTPOLE_HALF_TRAVEL_M
}

fn default_diagnostics() -> String {
    topics::DIAGNOSTICS.any.name.to_string()
}

impl RobotContract {
    /// The contract with the defaults ros2_control users meet: `/joint_states`, the joints
    /// of dm_control's cart-pole (`slider`, `hinge_1`), `/effort_controller/commands` for a
    /// controller owning the slider, 10 N.
    pub fn defaults() -> Self {
        Self {
            joint_states: topics::JOINT_STATES.to_string(),
            joints: CartPoleJoints {
                cart: "slider".into(),
                pole: "hinge_1".into(),
            },
            commands: topics::EFFORT_COMMANDS.to_string(),
            controller_joints: vec!["slider".into()],
            force: crate::env::Params::default().force_mag,
            effort: None,
            diagnostics: default_diagnostics(),
            rail: default_rail(),
        }
    }

    /// Checks the names and the force, naming what is wrong.
    pub fn validate(&self) -> Result<()> {
        for t in [&self.joint_states, &self.commands, &self.diagnostics]
            .into_iter()
            .chain(self.effort.as_ref())
        {
            topics::check_name(t)?;
        }
        if self.joints.cart.is_empty() || self.joints.pole.is_empty() {
            return Err(Error::invalid("joint names", "a joint name is empty"));
        }
        if self.joints.cart == self.joints.pole {
            return Err(Error::invalid(
                "joint names",
                format!("the cart and the pole are both {:?}", self.joints.cart),
            ));
        }
        if !self.controller_joints.contains(&self.joints.cart) {
            return Err(Error::invalid(
                "controller joints",
                format!(
                    "{:?} does not hold the cart's joint {:?}: its force would go nowhere",
                    self.controller_joints, self.joints.cart
                ),
            ));
        }
        if !(self.force.is_finite() && self.force > 0.0 && self.force <= 1e4) {
            return Err(Error::invalid(
                "force",
                format!("{} N (must be in (0, 10000])", self.force),
            ));
        }
        self.rail_guard()?;
        Ok(())
    }

    /// The rail guard this robot's rail asks for (none for a rail of 0).
    pub fn rail_guard(&self) -> Result<Option<crate::agent::rail_guard::RailGuard>> {
        crate::agent::rail_guard::RailGuard::optional(self.rail)
    }

    /// The efforts for `action` (0 pushes left, 1 right), one per controller joint.
    pub fn efforts(&self, action: usize) -> Vec<f64> {
        let f = self.cart_force(action);
        (self.controller_joints.iter())
            .map(|j| if *j == self.joints.cart { f } else { 0.0 })
            .collect()
    }

    /// The cart's force for `action`.
    pub fn cart_force(&self, action: usize) -> f64 {
        if action == 1 {
            self.force
        } else {
            -self.force
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn efforts_go_to_the_carts_joint_and_bad_contracts_are_named() {
        let mut c = RobotContract::defaults();
        c.validate().unwrap();
        c.controller_joints = vec!["wheel".into(), "slider".into()];
        assert_eq!(c.efforts(1), [0.0, 10.0]);
        assert_eq!(c.efforts(0), [0.0, -10.0]);
        type Breaks = fn(&mut RobotContract);
        let cases: [(Breaks, &str); 6] = [
            (|c| c.rail = -1.0, "rail"),
            (
                |c| c.controller_joints = vec!["wheel".into()],
                "does not hold",
            ),
            (|c| c.force = f64::NAN, "force"),
            (|c| c.joints.pole = "slider".into(), "both"),
            (|c| c.commands = "commands".into(), "\"commands\""),
            (|c| c.effort = Some("/a//b".into()), "\"/a//b\""),
        ];
        for (break_it, want) in cases {
            let mut bad = RobotContract::defaults();
            break_it(&mut bad);
            let e = bad.validate().unwrap_err().to_string();
            assert!(e.contains(want), "{e} (wanted {want:?})");
        }
    }
}
