//! Managed (lifecycle) nodes, REP-2006: unconfigured → inactive → active → finalized, driven
//! through `~/change_state` and reported by `~/get_state`, `~/get_available_states`,
//! `~/get_available_transitions`, `~/get_transition_graph` and `~/transition_event`. A node
//! that is not active publishes nothing (it reads its inputs and drops them); finalizing it
//! stops it. [`activate`] is what `ipiv run` calls on each child it starts managed.

use std::pin::pin;
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::Arc;

use futures::StreamExt;
use ros2_client::service::Server;
use ros2_client::{Name, Node, ServiceMapping, ServiceTypeName};

use crate::error::{Debugged, Error, Result};
use crate::wire::lifecycle_msgs::{
    ChangeStateRequest, ChangeStateResponse, Empty, GetAvailableStatesResponse,
    GetAvailableTransitionsResponse, GetStateResponse, State, Transition, TransitionDescription,
    TransitionEvent,
};

/// The primary states (lifecycle_msgs/State ids).
pub const UNCONFIGURED: u8 = 1;
pub const INACTIVE: u8 = 2;
pub const ACTIVE: u8 = 3;
pub const FINALIZED: u8 = 4;
/// The transition states.
const CONFIGURING: u8 = 10;
const CLEANING_UP: u8 = 11;
const SHUTTING_DOWN: u8 = 12;
const ACTIVATING: u8 = 13;
const DEACTIVATING: u8 = 14;
const ERROR_PROCESSING: u8 = 15;

/// A state's label.
pub fn label(state: u8) -> &'static str {
    match state {
        UNCONFIGURED => "unconfigured",
        INACTIVE => "inactive",
        ACTIVE => "active",
        FINALIZED => "finalized",
        CONFIGURING => "configuring",
        CLEANING_UP => "cleaningup",
        SHUTTING_DOWN => "shuttingdown",
        ACTIVATING => "activating",
        DEACTIVATING => "deactivating",
        ERROR_PROCESSING => "errorprocessing",
        _ => "unknown",
    }
}

fn state(id: u8) -> State {
    State {
        id,
        label: label(id).into(),
    }
}

/// One primary transition: (id, label, from, through, to, the id of its success result).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Step {
    pub id: u8,
    pub label: &'static str,
    pub from: u8,
    pub through: u8,
    pub to: u8,
    pub success: u8,
}

/// REP-2006's primary transitions (lifecycle_msgs/Transition ids).
pub const STEPS: [Step; 7] = [
    Step {
        id: 1,
        label: "configure",
        from: UNCONFIGURED,
        through: CONFIGURING,
        to: INACTIVE,
        success: 10,
    },
    Step {
        id: 2,
        label: "cleanup",
        from: INACTIVE,
        through: CLEANING_UP,
        to: UNCONFIGURED,
        success: 20,
    },
    Step {
        id: 3,
        label: "activate",
        from: INACTIVE,
        through: ACTIVATING,
        to: ACTIVE,
        success: 30,
    },
    Step {
        id: 4,
        label: "deactivate",
        from: ACTIVE,
        through: DEACTIVATING,
        to: INACTIVE,
        success: 40,
    },
    Step {
        id: 5,
        label: "shutdown",
        from: UNCONFIGURED,
        through: SHUTTING_DOWN,
        to: FINALIZED,
        success: 50,
    },
    Step {
        id: 6,
        label: "shutdown",
        from: INACTIVE,
        through: SHUTTING_DOWN,
        to: FINALIZED,
        success: 50,
    },
    Step {
        id: 7,
        label: "shutdown",
        from: ACTIVE,
        through: SHUTTING_DOWN,
        to: FINALIZED,
        success: 50,
    },
];

/// The transition `id` (or, with id 0, the one labelled `label`) from `current`, or why not.
pub fn step(current: u8, id: u8, label_: &str) -> std::result::Result<Step, String> {
    let found = STEPS.iter().find(|s| {
        s.from == current && (s.id == id || (id == 0 && !label_.is_empty() && s.label == label_))
    });
    found.copied().ok_or_else(|| {
        let allowed: Vec<String> = STEPS
            .iter()
            .filter(|s| s.from == current)
            .map(|s| format!("{} ({})", s.label, s.id))
            .collect();
        format!(
            "transition {} is not allowed from {} (allowed: {})",
            if id == 0 {
                format!("{label_:?}")
            } else {
                id.to_string()
            },
            label(current),
            if allowed.is_empty() {
                "none".to_string()
            } else {
                allowed.join(", ")
            }
        )
    })
}

/// A node's lifecycle state, shared by its loop and its lifecycle services, and how often it
/// was activated (so that a loop that saw no event between a deactivation and the next
/// activation still pauses and resumes).
#[derive(Debug, Clone)]
pub struct Lifecycle(Arc<AtomicU8>, Arc<AtomicU64>);

impl Lifecycle {
    /// Managed: unconfigured until told otherwise; unmanaged: active from the start (it still
    /// offers the services, so it can be deactivated).
    pub fn new(managed: bool) -> Self {
        let state = if managed { UNCONFIGURED } else { ACTIVE };
        Self(Arc::new(AtomicU8::new(state)), Arc::new(AtomicU64::new(0)))
    }

    pub fn current(&self) -> u8 {
        self.0.load(Ordering::Acquire)
    }

    /// How many activations it has taken (an unmanaged node's start is none).
    pub fn activations(&self) -> u64 {
        self.1.load(Ordering::Acquire)
    }

    /// Whether the node may publish.
    pub fn is_active(&self) -> bool {
        self.current() == ACTIVE
    }

    /// Takes the transition, or says why not.
    pub fn change(&self, id: u8, label_: &str) -> std::result::Result<Step, String> {
        let s = step(self.current(), id, label_)?;
        if s.to == ACTIVE {
            self.1.fetch_add(1, Ordering::AcqRel);
        }
        self.0.store(s.to, Ordering::Release);
        Ok(s)
    }
}

fn description(id: u8, label_: &str, from: u8, to: u8) -> TransitionDescription {
    TransitionDescription {
        transition: Transition {
            id,
            label: label_.into(),
        },
        start_state: state(from),
        goal_state: state(to),
    }
}

/// Every transition of the state machine: the primary ones (to their transition states) and
/// the results of each transition state (success, failure, error), as rcl_lifecycle lists them.
fn graph() -> Vec<TransitionDescription> {
    let mut all: Vec<TransitionDescription> = STEPS
        .iter()
        .map(|s| description(s.id, s.label, s.from, s.through))
        .collect();
    let mut seen = Vec::new();
    for s in STEPS {
        if seen.contains(&s.through) {
            continue;
        }
        seen.push(s.through);
        // A failed transition returns where it started; a failed shutdown still finalizes.
        let back = if s.through == SHUTTING_DOWN {
            FINALIZED
        } else {
            s.from
        };
        all.push(description(
            s.success,
            "transition_success",
            s.through,
            s.to,
        ));
        all.push(description(
            s.success + 1,
            "transition_failure",
            s.through,
            back,
        ));
        all.push(description(
            s.success + 2,
            "transition_error",
            s.through,
            ERROR_PROCESSING,
        ));
    }
    all.push(description(
        60,
        "transition_success",
        ERROR_PROCESSING,
        UNCONFIGURED,
    ));
    all.push(description(
        61,
        "transition_failure",
        ERROR_PROCESSING,
        FINALIZED,
    ));
    all.push(description(
        62,
        "transition_error",
        ERROR_PROCESSING,
        FINALIZED,
    ));
    all
}

type S<Q, R> = Server<Q, R>;

/// The lifecycle services' thread.
pub struct LifecycleServices {
    _serving: crate::ros::framework::runtime::ServiceThread,
}

/// Offers the lifecycle services of `lifecycle` on `node`; finalizing the node raises SIGINT in
/// this process, so the node stops as on Ctrl-C.
pub fn serve(node: &mut Node, lifecycle: Lifecycle) -> Result<LifecycleServices> {
    let fq = node.fully_qualified_name();
    let qos = ros2_client::QosProfile::publisher_default()
        .history(ros2_client::qos::History::KeepLast { depth: 1 });
    let name = |base: &str| {
        Name::new(&fq, base)
            .map_err(|e| Error::dds(format!("{fq}/{base}"), "naming it", Debugged::of(&e)))
    };
    let ty = |t: &str| ServiceTypeName::new("lifecycle_msgs", t);
    let dds =
        |e: ros2_client::CreateError| Error::dds(fq.clone(), "creating its lifecycle services", e);
    let m = ServiceMapping::Enhanced;
    let change: S<ChangeStateRequest, ChangeStateResponse> = node
        .create_server(
            m,
            &name("change_state")?,
            &ty("ChangeState"),
            qos.clone(),
            qos.clone(),
        )
        .map_err(dds)?;
    let get: S<Empty, GetStateResponse> = node
        .create_server(
            m,
            &name("get_state")?,
            &ty("GetState"),
            qos.clone(),
            qos.clone(),
        )
        .map_err(dds)?;
    let states: S<Empty, GetAvailableStatesResponse> = node
        .create_server(
            m,
            &name("get_available_states")?,
            &ty("GetAvailableStates"),
            qos.clone(),
            qos.clone(),
        )
        .map_err(dds)?;
    let transitions: S<Empty, GetAvailableTransitionsResponse> = node
        .create_server(
            m,
            &name("get_available_transitions")?,
            &ty("GetAvailableTransitions"),
            qos.clone(),
            qos.clone(),
        )
        .map_err(dds)?;
    let graph_server: S<Empty, GetAvailableTransitionsResponse> = node
        .create_server(
            m,
            &name("get_transition_graph")?,
            &ty("GetAvailableTransitions"),
            qos.clone(),
            qos,
        )
        .map_err(dds)?;
    let topic = node
        .create_topic(
            &name("transition_event")?,
            ros2_client::MessageTypeName::new("lifecycle_msgs", "TransitionEvent"),
            &ros2_client::QosProfile::publisher_default(),
        )
        .map_err(|e| Error::dds(format!("{fq}/transition_event"), "creating it", e))?;
    let events = node
        .create_publisher::<TransitionEvent>(&topic, None)
        .map_err(|e| Error::dds(format!("{fq}/transition_event"), "creating it", e))?;
    let serving = crate::ros::framework::runtime::ServiceThread::spawn("lifecycle", move |stop| {
        futures::executor::block_on(answer(
            lifecycle,
            change,
            get,
            states,
            transitions,
            graph_server,
            events,
            stop,
        ))
    })?;
    Ok(LifecycleServices { _serving: serving })
}

enum Request {
    Change(ros2_client::RmwRequestId, ChangeStateRequest),
    Get(ros2_client::RmwRequestId),
    States(ros2_client::RmwRequestId),
    Transitions(ros2_client::RmwRequestId),
    Graph(ros2_client::RmwRequestId),
}

#[allow(clippy::too_many_arguments)]
async fn answer(
    lifecycle: Lifecycle,
    change: S<ChangeStateRequest, ChangeStateResponse>,
    get: S<Empty, GetStateResponse>,
    states: S<Empty, GetAvailableStatesResponse>,
    transitions: S<Empty, GetAvailableTransitionsResponse>,
    graph_server: S<Empty, GetAvailableTransitionsResponse>,
    events: ros2_client::Publisher<TransitionEvent>,
    stop: crate::ros::framework::runtime::Stop,
) {
    let requests = futures::stream::select_all([
        change
            .receive_request_stream()
            .filter_map(|r| async { r.ok().map(|(i, q)| Request::Change(i, q)) })
            .boxed(),
        get.receive_request_stream()
            .filter_map(|r| async { r.ok().map(|(i, _)| Request::Get(i)) })
            .boxed(),
        states
            .receive_request_stream()
            .filter_map(|r| async { r.ok().map(|(i, _)| Request::States(i)) })
            .boxed(),
        transitions
            .receive_request_stream()
            .filter_map(|r| async { r.ok().map(|(i, _)| Request::Transitions(i)) })
            .boxed(),
        graph_server
            .receive_request_stream()
            .filter_map(|r| async { r.ok().map(|(i, _)| Request::Graph(i)) })
            .boxed(),
    ])
    .take_until(stop);
    let mut requests = pin!(requests);
    let event = |id: u8, label_: &str, from: u8, to: u8| {
        let msg = TransitionEvent {
            timestamp: u64::try_from(crate::ros::framework::runtime::now_ns()).unwrap_or(0),
            transition: Transition {
                id,
                label: label_.into(),
            },
            start_state: state(from),
            goal_state: state(to),
        };
        if let Err(e) = events.publish(msg) {
            tracing::debug!("publishing transition_event: {e:?}");
        }
    };
    while let Some(req) = requests.next().await {
        let sent = match req {
            Request::Change(id, q) => {
                let success = match lifecycle.change(q.transition.id, &q.transition.label) {
                    Ok(s) => {
                        tracing::info!("lifecycle: {} → {}", label(s.from), label(s.to));
                        event(s.id, s.label, s.from, s.through);
                        event(s.success, "transition_success", s.through, s.to);
                        true
                    }
                    Err(why) => {
                        tracing::warn!("lifecycle: refused: {why}");
                        false
                    }
                };
                let r = change.send_response(id, ChangeStateResponse { success });
                if lifecycle.current() == FINALIZED {
                    let _ = r;
                    // Stop as on Ctrl-C (the node's loop ends, then this thread with it).
                    let _ = nix::sys::signal::raise(nix::sys::signal::Signal::SIGINT);
                    return;
                }
                r
            }
            Request::Get(id) => get.send_response(
                id,
                GetStateResponse {
                    current_state: state(lifecycle.current()),
                },
            ),
            Request::States(id) => states.send_response(
                id,
                GetAvailableStatesResponse {
                    available_states: [
                        UNCONFIGURED,
                        INACTIVE,
                        ACTIVE,
                        FINALIZED,
                        CONFIGURING,
                        CLEANING_UP,
                        SHUTTING_DOWN,
                        ACTIVATING,
                        DEACTIVATING,
                        ERROR_PROCESSING,
                    ]
                    .map(state)
                    .to_vec(),
                },
            ),
            Request::Transitions(id) => transitions.send_response(
                id,
                GetAvailableTransitionsResponse {
                    available_transitions: STEPS
                        .iter()
                        .filter(|s| s.from == lifecycle.current())
                        .map(|s| description(s.id, s.label, s.from, s.through))
                        .collect(),
                },
            ),
            Request::Graph(id) => graph_server.send_response(
                id,
                GetAvailableTransitionsResponse {
                    available_transitions: graph(),
                },
            ),
        };
        if let Err(e) = sent {
            tracing::debug!("answering a lifecycle request: {e:?}");
        }
    }
}

/// Configures and activates the managed node behind `client`: what `ipiv run` does for each
/// child it starts. A request that gets no answer within a second is sent again: the service
/// may not have matched yet (a node just started or restarted), and ros2-client's
/// `wait_for_service` can miss the match event under discovery load, so it is not used. A
/// refusal to configure means it is configured already, a refusal of both that it is active
/// already; configured but refused activation is a process that was replaced between the two
/// requests (a node started afresh): tried again. At most `tries` tries (`ipiv run` allows its
/// whole time limit: a node whose service never answers has writers that never meet the
/// monitor's readers, and is started afresh until it does).
pub async fn activate(
    client: &ros2_client::service::Client<ChangeStateRequest, ChangeStateResponse>,
    tries: u32,
) -> std::result::Result<(), String> {
    for _attempt in 0..tries {
        let mut answered = Vec::new();
        for id in [1u8, 3] {
            let call = client.async_call_service(ChangeStateRequest {
                transition: Transition {
                    id,
                    label: String::new(),
                },
            });
            match within(call, std::time::Duration::from_secs(1)).await {
                Some(Ok(r)) => answered.push(r.success),
                Some(Err(e)) => return Err(format!("transition {id}: {e:?}")),
                None => break, // no answer: try again
            }
        }
        match answered.as_slice() {
            [_, true] => return Ok(()),
            [false, false] => return Ok(()), // neither unconfigured nor inactive: active
            _ => continue,
        }
    }
    Err(format!(
        "no answer from its change_state service, or no activation, after {tries} tries"
    ))
}

/// Deactivates the managed node behind `client`: its loop stops until it is activated again
/// (`ipiv run` pauses the simulator while a dead node is restarted). A refusal means it
/// was not active (not configured yet, or inactive already): nothing to pause. A request that
/// gets no answer within a second is sent again, as [`activate`]'s are.
pub async fn deactivate(
    client: &ros2_client::service::Client<ChangeStateRequest, ChangeStateResponse>,
) -> std::result::Result<(), String> {
    for _attempt in 0..10 {
        let call = client.async_call_service(ChangeStateRequest {
            transition: Transition {
                id: 4,
                label: String::new(),
            },
        });
        match within(call, std::time::Duration::from_secs(1)).await {
            Some(Ok(_)) => return Ok(()),
            Some(Err(e)) => return Err(format!("transition 4: {e:?}")),
            None => continue,
        }
    }
    Err("no answer from its change_state service after 10 tries of a second each".into())
}

/// `fut`'s output, or None after `limit`.
async fn within<F: std::future::Future>(fut: F, limit: std::time::Duration) -> Option<F::Output> {
    let (tx, rx) = futures::channel::oneshot::channel::<()>();
    std::thread::spawn(move || {
        std::thread::sleep(limit);
        let _ = tx.send(());
    });
    match futures::future::select(pin!(fut), rx).await {
        futures::future::Either::Left((out, _)) => Some(out),
        futures::future::Either::Right(_) => None,
    }
}

/// A client of a node's `~/change_state`.
pub type ChangeStateClient = ros2_client::service::Client<ChangeStateRequest, ChangeStateResponse>;

/// A `~/change_state` client for node `/ipiv/NAME`.
pub fn change_state_client(node: &mut Node, name: &str) -> Result<ChangeStateClient> {
    let qos = ros2_client::QosProfile::publisher_default()
        .history(ros2_client::qos::History::KeepLast { depth: 1 });
    let service = Name::new(&format!("/ipiv/{name}"), "change_state").map_err(|e| {
        Error::dds(
            format!("/ipiv/{name}/change_state"),
            "naming it",
            Debugged::of(&e),
        )
    })?;
    node.create_client(
        ServiceMapping::Enhanced,
        &service,
        &ServiceTypeName::new("lifecycle_msgs", "ChangeState"),
        qos.clone(),
        qos,
    )
    .map_err(|e| Error::dds(format!("/ipiv/{name}/change_state"), "creating a client", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_transition_goes_where_rep_2006_says_and_others_are_refused_by_name() {
        let l = Lifecycle::new(true);
        assert_eq!(l.current(), UNCONFIGURED);
        assert!(!l.is_active());
        let e = l.change(3, "").unwrap_err();
        assert!(
            e.contains("not allowed from unconfigured") && e.contains("configure (1)"),
            "{e}"
        );
        assert_eq!(l.change(1, "").unwrap().to, INACTIVE);
        assert_eq!(l.change(0, "activate").unwrap().to, ACTIVE);
        assert!(l.is_active());
        assert!(l.change(2, "").unwrap_err().contains("from active"));
        assert_eq!(l.change(4, "").unwrap().to, INACTIVE);
        assert_eq!(l.change(2, "cleanup").unwrap().to, UNCONFIGURED);
        assert_eq!(l.change(0, "shutdown").unwrap().id, 5);
        assert_eq!(l.current(), FINALIZED);
        assert!(l.change(1, "").unwrap_err().contains("allowed: none"));
        assert!(l.change(0, "bogus").is_err());
        assert!(Lifecycle::new(false).is_active());
        // Shut down from inactive and from active: each by its own transition.
        let l = Lifecycle::new(true);
        l.change(1, "").unwrap();
        assert_eq!(l.change(0, "shutdown").unwrap().id, 6);
        let l = Lifecycle::new(false);
        assert_eq!(l.change(0, "shutdown").unwrap().id, 7);
        assert_eq!(l.current(), FINALIZED);
    }

    #[test]
    fn the_graph_has_every_primary_transition_and_each_result() {
        let g = graph();
        assert_eq!(g.len(), 7 + 5 * 3 + 3);
        let ids: Vec<u8> = g.iter().map(|d| d.transition.id).collect();
        for id in [1, 2, 3, 4, 5, 6, 7, 10, 11, 12, 20, 30, 40, 50, 60, 61, 62] {
            assert!(ids.contains(&id), "{id}");
        }
        let goal = |id: u8| {
            g.iter()
                .find(|d| d.transition.id == id)
                .map(|d| d.goal_state.label.clone())
                .unwrap()
        };
        // Failures return where they started, except a shutdown's; errors go to processing.
        assert_eq!(goal(11), "unconfigured");
        assert_eq!(goal(41), "active");
        assert_eq!(goal(51), "finalized");
        assert_eq!(goal(32), "errorprocessing");
    }
}
