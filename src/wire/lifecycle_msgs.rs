//! lifecycle_msgs (ROS 2 Jazzy), the managed-node interface of REP-2006: `State`, `Transition`,
//! `TransitionDescription`, `TransitionEvent` and the requests and responses of the five
//! lifecycle services, field for field as their .msg/.srv files define them (an empty request
//! carries rosidl's one-byte placeholder field).

use serde::{Deserialize, Serialize};

/// lifecycle_msgs/State.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct State {
    pub id: u8,
    pub label: String,
}

/// lifecycle_msgs/Transition.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Transition {
    pub id: u8,
    pub label: String,
}

/// lifecycle_msgs/TransitionDescription.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TransitionDescription {
    pub transition: Transition,
    pub start_state: State,
    pub goal_state: State,
}

/// lifecycle_msgs/TransitionEvent.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct TransitionEvent {
    pub timestamp: u64,
    pub transition: Transition,
    pub start_state: State,
    pub goal_state: State,
}

/// An empty request (rosidl gives it one byte).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Empty {
    pub structure_needs_at_least_one_member: u8,
}

/// lifecycle_msgs/srv/ChangeState request.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ChangeStateRequest {
    pub transition: Transition,
}

/// lifecycle_msgs/srv/ChangeState response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ChangeStateResponse {
    pub success: bool,
}

/// lifecycle_msgs/srv/GetState response.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GetStateResponse {
    pub current_state: State,
}

/// lifecycle_msgs/srv/GetAvailableStates response.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GetAvailableStatesResponse {
    pub available_states: Vec<State>,
}

/// lifecycle_msgs/srv/GetAvailableTransitions response (also `get_transition_graph`'s).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GetAvailableTransitionsResponse {
    pub available_transitions: Vec<TransitionDescription>,
}

impl ros2_client::Message for State {}
impl ros2_client::Message for Transition {}
impl ros2_client::Message for TransitionDescription {}
impl ros2_client::Message for TransitionEvent {}
impl ros2_client::Message for Empty {}
impl ros2_client::Message for ChangeStateRequest {}
impl ros2_client::Message for ChangeStateResponse {}
impl ros2_client::Message for GetStateResponse {}
impl ros2_client::Message for GetAvailableStatesResponse {}
impl ros2_client::Message for GetAvailableTransitionsResponse {}
