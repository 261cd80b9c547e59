//! The ROS parameter services every node offers (rcl_interfaces' six: list, get, get types,
//! set, set atomically, describe) in place of ros2-client's, whose descriptors are placeholders:
//! each parameter has a description, a read-only flag and, where numeric, a range, all returned
//! by `describe_parameters` and enforced on every set (then the node's own check); every change
//! is published on `/parameter_events`, as is every declaration when the node starts.

use std::collections::BTreeMap;
use std::pin::pin;
use std::sync::{Arc, Mutex};

use futures::StreamExt;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces as rcl;
use ros2_client::service::Server;
use ros2_client::{Name, Node, ParameterValue, ServiceMapping, ServiceTypeName};

use crate::error::{Debugged, Error, Result};
use crate::wire::topics;

/// A numeric parameter's range (inclusive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Range {
    None,
    Float { from: f64, to: f64 },
    Integer { from: i64, to: i64 },
}

/// One declared parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct Spec {
    pub name: &'static str,
    pub value: ParameterValue,
    pub description: &'static str,
    /// What the range cannot say (allowed names, a format).
    pub constraints: String,
    pub read_only: bool,
    pub range: Range,
    /// It may change type (`kf_sigma`: `auto` or a σ).
    pub dynamic_typing: bool,
}

impl Spec {
    /// A parameter that can be set, of `value`'s type, without range.
    pub fn new(name: &'static str, value: ParameterValue, description: &'static str) -> Self {
        Self {
            name,
            value,
            description,
            constraints: String::new(),
            read_only: false,
            range: Range::None,
            dynamic_typing: false,
        }
    }

    pub fn range(self, range: Range) -> Self {
        Self { range, ..self }
    }

    pub fn constraints(self, constraints: impl Into<String>) -> Self {
        Self {
            constraints: constraints.into(),
            ..self
        }
    }

    pub fn read_only(self) -> Self {
        Self {
            read_only: true,
            ..self
        }
    }

    pub fn dynamic(self) -> Self {
        Self {
            dynamic_typing: true,
            ..self
        }
    }

    /// Its descriptor as `describe_parameters` returns it.
    pub fn descriptor(&self) -> raw::ParameterDescriptor {
        let (floating_point_range, integer_range) = match self.range {
            Range::None => (vec![], vec![]),
            Range::Float { from, to } => (
                vec![raw::FloatingPointRange {
                    from_value: from,
                    to_value: to,
                    step: 0.0,
                }],
                vec![],
            ),
            Range::Integer { from, to } => (
                vec![],
                vec![raw::IntegerRange {
                    from_value: from,
                    to_value: to,
                    step: 1,
                }],
            ),
        };
        raw::ParameterDescriptor {
            name: self.name.to_string(),
            r#type: if self.dynamic_typing {
                raw::ParameterType::NOT_SET
            } else {
                ParameterValue::to_parameter_type_raw(&self.value)
            },
            description: self.description.to_string(),
            additional_constraints: self.constraints.clone(),
            read_only: self.read_only,
            dynamic_typing: self.dynamic_typing,
            floating_point_range,
            integer_range,
        }
    }

    /// `value` as this parameter stores it (an integer given for a double is the double), or
    /// why the descriptor refuses it: read-only, the wrong type, or outside the range.
    pub fn admit(&self, value: &ParameterValue) -> std::result::Result<ParameterValue, Refusal> {
        let name = self.name.to_string();
        if self.read_only {
            return Err(Refusal::ReadOnly { name });
        }
        let value = match (&self.value, value) {
            (ParameterValue::Double(_), ParameterValue::Integer(i)) => {
                ParameterValue::Double(*i as f64)
            }
            (_, v) => v.clone(),
        };
        let same_type = std::mem::discriminant(&value) == std::mem::discriminant(&self.value);
        if !same_type && !self.dynamic_typing {
            return Err(Refusal::WrongType {
                name,
                given: format!("{value:?}"),
                expected: format!("{:?}", ParameterValue::to_parameter_type(&self.value)),
            });
        }
        match (self.range, &value) {
            (Range::Float { from, to }, ParameterValue::Double(v)) if !(from..=to).contains(v) => {
                Err(Refusal::OutOfRange {
                    name,
                    value: crate::error::shown(*v),
                    range: format!("[{from}, {to}]"),
                })
            }
            (Range::Integer { from, to }, ParameterValue::Integer(v))
                if !(from..=to).contains(v) =>
            {
                Err(Refusal::OutOfRange {
                    name,
                    value: v.to_string(),
                    range: format!("[{from}, {to}]"),
                })
            }
            _ => Ok(value),
        }
    }
}

/// Why a change of a node's parameters is refused — what `set_parameters` answers as its
/// reason (the `Display`) and the node logs.
#[derive(Debug, Clone, thiserror::Error)]
pub enum Refusal {
    /// The descriptor is read-only.
    #[error("parameter {name} is read-only (set it on the command line)")]
    ReadOnly { name: String },
    /// The value's type is not the parameter's (and it is not dynamically typed).
    #[error("parameter {name} cannot take {given} (it is {expected})")]
    WrongType {
        name: String,
        given: String,
        expected: String,
    },
    /// A number outside the descriptor's range.
    #[error("{name} = {value} is out of range {range}")]
    OutOfRange {
        name: String,
        value: String,
        range: String,
    },
    /// The node has no parameter of that name.
    #[error("unknown parameter {name:?} (this node has {known})")]
    Unknown { name: String, known: String },
    /// A core type's constructor refused the value (σ out of range, a fault spec that is not
    /// one, …): its error, kept.
    #[error(transparent)]
    Rejected(Arc<crate::error::Error>),
    /// The plant's parameter `name` is not a plant spec.
    #[error("parameter {name}: {cause}")]
    NotASpec {
        name: String,
        cause: Arc<crate::error::Error>,
    },
    /// The node's own check refused the value (the reason in its words: what the value needs
    /// that this node lacks).
    #[error("{0}")]
    Invalid(String),
}

impl From<crate::error::Error> for Refusal {
    fn from(e: crate::error::Error) -> Self {
        Self::Rejected(Arc::new(e))
    }
}

/// Two refusals are the same when they are of one kind and say the same.
impl PartialEq for Refusal {
    fn eq(&self, other: &Self) -> bool {
        std::mem::discriminant(self) == std::mem::discriminant(other)
            && self.to_string() == other.to_string()
    }
}

/// The node's own check and application of changes, after the descriptors admitted them: all
/// of them or (with the reason) none.
pub type Setter =
    Box<dyn FnMut(&[(String, ParameterValue)]) -> std::result::Result<(), Refusal> + Send>;

/// A [`Setter`] over the node's state `shared`: the changes folded one by one by `step` onto a
/// copy, stored only when every one of them took, then `announce`d.
pub fn folding<T: Copy + Send + 'static>(
    shared: Arc<Mutex<T>>,
    step: impl Fn(&T, &str, &ParameterValue) -> std::result::Result<T, Refusal> + Send + 'static,
    announce: impl Fn(&T) + Send + 'static,
) -> Setter {
    Box::new(move |changes| {
        let mut current = (shared.lock()).map_err(|_| {
            Refusal::Invalid("the node's state is poisoned (a thread panicked)".into())
        })?;
        let mut next = *current;
        for (name, value) in changes {
            next = step(&next, name, value)?;
        }
        *current = next;
        announce(&next);
        Ok(())
    })
}

/// The parameters of a node and what setting one does.
struct Store {
    specs: BTreeMap<&'static str, Spec>,
    values: BTreeMap<&'static str, ParameterValue>,
    set: Setter,
}

impl Store {
    /// Changes, all or none: each admitted by its descriptor (an unknown name refused with
    /// what the node has), then the node's check of them together; stored when it took them.
    fn set_all(
        &mut self,
        params: &[(String, ParameterValue)],
    ) -> std::result::Result<Vec<raw::Parameter>, Refusal> {
        let mut admitted = Vec::with_capacity(params.len());
        for (name, value) in params {
            let spec = self
                .specs
                .get(name.as_str())
                .ok_or_else(|| Refusal::Unknown {
                    name: name.clone(),
                    known: self.specs.keys().copied().collect::<Vec<_>>().join(", "),
                })?;
            admitted.push((spec.name, spec.admit(value)?));
        }
        let changes: Vec<(String, ParameterValue)> = admitted
            .iter()
            .map(|(n, v)| (n.to_string(), v.clone()))
            .collect();
        (self.set)(&changes)?;
        Ok(admitted
            .into_iter()
            .map(|(name, value)| {
                self.values.insert(name, value.clone());
                raw::Parameter {
                    name: name.to_string(),
                    value: value.into(),
                }
            })
            .collect())
    }

    fn get(&self, name: &str) -> ParameterValue {
        self.values
            .get(name)
            .cloned()
            .unwrap_or(ParameterValue::NotSet)
    }
}

type S<Q, R> = Server<Q, R>;

/// The six services and the event writer; the thread serving them is stopped and joined
/// when this is dropped (before the node: declare it after).
pub struct ParameterServices {
    _serving: crate::ros::framework::runtime::ServiceThread,
}

/// The six rcl_interfaces services of a node's parameters.
struct Servers {
    get: S<rcl::GetParametersRequest, rcl::GetParametersResponse>,
    types: S<rcl::GetParameterTypesRequest, rcl::GetParameterTypesResponse>,
    setp: S<rcl::SetParametersRequest, rcl::SetParametersResponse>,
    atomic: S<rcl::SetParametersRequest, rcl::SetParametersAtomicallyResponse>,
    list: S<rcl::ListParametersRequest, rcl::ListParametersResponse>,
    describe: S<rcl::DescribeParametersRequest, rcl::DescribeParametersResponse>,
}

impl Servers {
    /// The services `~/get_parameters` … `~/describe_parameters` on `node`.
    fn create(node: &mut Node) -> Result<Self> {
        Ok(Self {
            get: server(node, "get_parameters", "GetParameters")?,
            types: server(node, "get_parameter_types", "GetParameterTypes")?,
            setp: server(node, "set_parameters", "SetParameters")?,
            atomic: server(node, "set_parameters_atomically", "SetParametersAtomically")?,
            list: server(node, "list_parameters", "ListParameters")?,
            describe: server(node, "describe_parameters", "DescribeParameters")?,
        })
    }
}

/// The service `~/<base>` of rcl_interfaces' type `ty` on `node`.
fn server<Q, R>(node: &mut Node, base: &str, ty: &str) -> Result<S<Q, R>>
where
    Q: ros2_client::Message + Clone + 'static,
    R: ros2_client::Message + 'static,
{
    let fq = node.fully_qualified_name();
    let qos = ros2_client::QosProfile::publisher_default()
        .history(ros2_client::qos::History::KeepLast { depth: 1 });
    let name = Name::new(&fq, base)
        .map_err(|e| Error::dds(format!("{fq}/{base}"), "naming it", Debugged::of(&e)))?;
    node.create_server(
        ServiceMapping::Enhanced,
        &name,
        &ServiceTypeName::new("rcl_interfaces", ty),
        qos.clone(),
        qos,
    )
    .map_err(|e| Error::dds(fq.clone(), "creating its parameter services", e))
}

/// The node's `/parameter_events` writer (ros2-client's own type: the same wire layout as
/// crate::wire::rcl_interfaces's mirror).
fn events_writer(node: &mut Node) -> Result<ros2_client::Publisher<raw::ParameterEvent>> {
    let t = topics::PARAMETER_EVENTS;
    let (ns, base) = t.namespace_and_base();
    let events_qos = topics::offered_qos(t.name);
    let events_topic = node
        .create_topic(
            &Name::new(ns, base)
                .map_err(|e| Error::dds(t.name, "naming the topic", Debugged::of(&e)))?,
            ros2_client::MessageTypeName::new(t.package(), t.type_short()),
            &events_qos,
        )
        .map_err(|e| Error::dds(t.name, "creating it", e))?;
    node.create_publisher::<raw::ParameterEvent>(&events_topic, Some(events_qos))
        .map_err(|e| Error::dds(t.name, "creating it", e))
}

/// Offers `specs` on `node` (which must have been made with ros2-client's own parameter
/// services off) and publishes their declaration on `/parameter_events`.
pub fn serve(node: &mut Node, specs: Vec<Spec>, set: Setter) -> Result<ParameterServices> {
    let fq = node.fully_qualified_name();
    let servers = Servers::create(node)?;
    let events = events_writer(node)?;
    let store = Arc::new(Mutex::new(Store {
        values: specs.iter().map(|s| (s.name, s.value.clone())).collect(),
        specs: specs.into_iter().map(|s| (s.name, s)).collect(),
        set,
    }));
    let event = move |new: Vec<raw::Parameter>, changed: Vec<raw::Parameter>| {
        if new.is_empty() && changed.is_empty() {
            return;
        }
        let ns = crate::ros::framework::runtime::now_ns();
        let msg = raw::ParameterEvent {
            stamp: ros2_client::ROSTime::from_nanos(ns).into(),
            node: fq.clone(),
            new_parameters: new,
            changed_parameters: changed,
            deleted_parameters: vec![],
        };
        if let Err(e) = events.publish(msg) {
            tracing::debug!("publishing /parameter_events: {e:?}");
        }
    };
    let declared: Vec<raw::Parameter> = store
        .lock()
        .map(|s| {
            s.values
                .iter()
                .map(|(n, v)| raw::Parameter {
                    name: n.to_string(),
                    value: v.clone().into(),
                })
                .collect()
        })
        .unwrap_or_default();
    event(declared, vec![]);
    let serving =
        crate::ros::framework::runtime::ServiceThread::spawn("parameters", move |stop| {
            futures::executor::block_on(answer(store, servers, event, stop))
        })?;
    Ok(ParameterServices { _serving: serving })
}

enum Request {
    Get(ros2_client::RmwRequestId, rcl::GetParametersRequest),
    Types(ros2_client::RmwRequestId, rcl::GetParameterTypesRequest),
    Set(ros2_client::RmwRequestId, rcl::SetParametersRequest),
    Atomic(ros2_client::RmwRequestId, rcl::SetParametersRequest),
    List(ros2_client::RmwRequestId, rcl::ListParametersRequest),
    Describe(ros2_client::RmwRequestId, rcl::DescribeParametersRequest),
}

/// `set_parameters`: each parameter on its own, as rclcpp's; the changes that took are
/// announced.
fn set_each(
    s: &mut Store,
    q: rcl::SetParametersRequest,
    event: &impl Fn(Vec<raw::Parameter>, Vec<raw::Parameter>),
) -> rcl::SetParametersResponse {
    let mut changed = Vec::new();
    let results = q
        .parameter
        .into_iter()
        .map(|p| {
            let p = ros2_client::parameters::Parameter::from(p);
            match s.set_all(&[(p.name, p.value)]) {
                Ok(c) => {
                    changed.extend(c);
                    ok()
                }
                Err(why) => refused(why),
            }
        })
        .collect();
    event(vec![], changed);
    rcl::SetParametersResponse { results }
}

/// `set_parameters_atomically`: all or none.
fn set_together(
    s: &mut Store,
    q: rcl::SetParametersRequest,
    event: &impl Fn(Vec<raw::Parameter>, Vec<raw::Parameter>),
) -> rcl::SetParametersAtomicallyResponse {
    let params: Vec<(String, ParameterValue)> = q
        .parameter
        .into_iter()
        .map(ros2_client::parameters::Parameter::from)
        .map(|p| (p.name, p.value))
        .collect();
    let result = match s.set_all(&params) {
        Ok(changed) => {
            event(vec![], changed);
            ok()
        }
        Err(why) => refused(why),
    };
    rcl::SetParametersAtomicallyResponse { result }
}

/// `list_parameters`: the names under the request's prefixes (all without one).
fn listed(s: &Store, q: &rcl::ListParametersRequest) -> rcl::ListParametersResponse {
    let names: Vec<String> = s
        .specs
        .keys()
        .filter(|n| {
            q.prefixes.is_empty()
                || q.prefixes
                    .iter()
                    .any(|p| *n == p || n.starts_with(&format!("{p}.")))
        })
        .map(|n| n.to_string())
        .collect();
    rcl::ListParametersResponse {
        result: rcl::ListParametersResult {
            names,
            prefixes: vec![],
        },
    }
}

/// Answers the services' requests until `stop`.
async fn answer(
    store: Arc<Mutex<Store>>,
    sv: Servers,
    event: impl Fn(Vec<raw::Parameter>, Vec<raw::Parameter>),
    stop: crate::ros::framework::runtime::Stop,
) {
    let requests = futures::stream::select_all([
        (sv.get.receive_request_stream())
            .filter_map(|r| async { r.ok().map(|(i, q)| Request::Get(i, q)) })
            .boxed(),
        (sv.types.receive_request_stream())
            .filter_map(|r| async { r.ok().map(|(i, q)| Request::Types(i, q)) })
            .boxed(),
        (sv.setp.receive_request_stream())
            .filter_map(|r| async { r.ok().map(|(i, q)| Request::Set(i, q)) })
            .boxed(),
        (sv.atomic.receive_request_stream())
            .filter_map(|r| async { r.ok().map(|(i, q)| Request::Atomic(i, q)) })
            .boxed(),
        (sv.list.receive_request_stream())
            .filter_map(|r| async { r.ok().map(|(i, q)| Request::List(i, q)) })
            .boxed(),
        (sv.describe.receive_request_stream())
            .filter_map(|r| async { r.ok().map(|(i, q)| Request::Describe(i, q)) })
            .boxed(),
    ])
    .take_until(stop);
    let mut requests = pin!(requests);
    while let Some(req) = requests.next().await {
        let Ok(mut s) = store.lock() else { return };
        let sent = match req {
            Request::Get(id, q) => sv.get.send_response(
                id,
                rcl::GetParametersResponse {
                    values: q.names.iter().map(|n| s.get(n).into()).collect(),
                },
            ),
            Request::Types(id, q) => sv.types.send_response(
                id,
                rcl::GetParameterTypesResponse {
                    values: (q.names.iter())
                        .map(|n| ParameterValue::to_parameter_type_raw(&s.get(n)))
                        .collect(),
                },
            ),
            Request::Set(id, q) => sv.setp.send_response(id, set_each(&mut s, q, &event)),
            Request::Atomic(id, q) => sv.atomic.send_response(id, set_together(&mut s, q, &event)),
            Request::List(id, q) => sv.list.send_response(id, listed(&s, &q)),
            Request::Describe(id, q) => sv.describe.send_response(
                id,
                rcl::DescribeParametersResponse {
                    values: (q.names.iter())
                        .map(|n| match s.specs.get(n.as_str()) {
                            Some(spec) => spec.descriptor(),
                            None => unknown(n),
                        })
                        .collect(),
                },
            ),
        };
        drop(s);
        if let Err(e) = sent {
            tracing::debug!("answering a parameter request: {e:?}");
        }
    }
}

fn ok() -> raw::SetParametersResult {
    raw::SetParametersResult {
        successful: true,
        reason: String::new(),
    }
}

fn refused(why: Refusal) -> raw::SetParametersResult {
    tracing::warn!("rejected parameter change: {why}");
    raw::SetParametersResult {
        successful: false,
        reason: why.to_string(),
    }
}

/// What `describe_parameters` says of a name the node does not have.
fn unknown(name: &str) -> raw::ParameterDescriptor {
    raw::ParameterDescriptor {
        name: name.to_string(),
        r#type: raw::ParameterType::NOT_SET,
        description: "unknown parameter".into(),
        additional_constraints: String::new(),
        read_only: true,
        dynamic_typing: false,
        floating_point_range: vec![],
        integer_range: vec![],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A store over one double `a` and one string `b`, whose node refuses `b = "no"` and
    /// records what it applied.
    fn store(applied: Arc<Mutex<Vec<String>>>) -> Store {
        let specs = vec![
            Spec::new("a", ParameterValue::Double(1.0), "a")
                .range(Range::Float { from: 0.0, to: 5.0 }),
            Spec::new("b", ParameterValue::String("x".into()), "b"),
        ];
        Store {
            values: specs.iter().map(|s| (s.name, s.value.clone())).collect(),
            specs: specs.into_iter().map(|s| (s.name, s)).collect(),
            set: Box::new(move |changes| {
                if changes
                    .iter()
                    .any(|(_, v)| *v == ParameterValue::String("no".into()))
                {
                    return Err(Refusal::Invalid("b cannot be no".into()));
                }
                applied
                    .lock()
                    .unwrap()
                    .extend(changes.iter().map(|(n, _)| n.clone()));
                Ok(())
            }),
        }
    }

    #[test]
    fn an_atomic_set_applies_all_or_nothing() {
        let applied = Arc::new(Mutex::new(Vec::new()));
        let mut s = store(applied.clone());
        let both = |a: f64, b: &str| {
            vec![
                ("a".to_string(), ParameterValue::Double(a)),
                ("b".to_string(), ParameterValue::String(b.into())),
            ]
        };
        // The node refuses the second: neither is stored or applied.
        assert_eq!(
            s.set_all(&both(2.0, "no")).unwrap_err(),
            Refusal::Invalid("b cannot be no".into())
        );
        // The descriptor refuses the first: neither either.
        let e = s.set_all(&both(9.0, "y")).unwrap_err();
        assert!(
            matches!(&e, Refusal::OutOfRange { name, .. } if name == "a"),
            "{e:?}"
        );
        assert!(e.to_string().contains("a = 9 is out of range"), "{e}");
        // An unknown name: refused with what the node has.
        let e = s
            .set_all(&[("c".into(), ParameterValue::Integer(1))])
            .unwrap_err();
        assert_eq!(
            e,
            Refusal::Unknown {
                name: "c".into(),
                known: "a, b".into()
            }
        );
        assert!(e.to_string().contains("unknown parameter \"c\""), "{e}");
        assert!(applied.lock().unwrap().is_empty());
        assert_eq!(s.get("a"), ParameterValue::Double(1.0));
        // Both fine: both stored, applied together.
        let changed = s.set_all(&both(2.0, "y")).unwrap();
        assert_eq!(changed.len(), 2);
        assert_eq!(
            (s.get("a"), s.get("b")),
            (
                ParameterValue::Double(2.0),
                ParameterValue::String("y".into())
            )
        );
        assert_eq!(*applied.lock().unwrap(), ["a", "b"]);
    }

    #[test]
    fn the_descriptor_refuses_read_only_wrong_types_and_values_outside_its_range() {
        let sigma =
            Spec::new("sigma", ParameterValue::Double(0.0), "noise scale").range(Range::Float {
                from: 0.0,
                to: 10.0,
            });
        assert_eq!(
            sigma.admit(&ParameterValue::Integer(2)),
            Ok(ParameterValue::Double(2.0))
        );
        assert_eq!(
            sigma.admit(&ParameterValue::Double(0.3)),
            Ok(ParameterValue::Double(0.3))
        );
        for (v, says) in [
            (
                ParameterValue::Double(-1.0),
                "sigma = -1 is out of range [0, 10]",
            ),
            (
                ParameterValue::Double(f64::NAN),
                "sigma = NaN is out of range",
            ),
            (ParameterValue::Double(11.0), "out of range"),
            (
                ParameterValue::Double(1e308),
                "sigma = 1e308 is out of range [0, 10]",
            ),
            (ParameterValue::String("x".into()), "cannot take String"),
        ] {
            let e = sigma.admit(&v).unwrap_err().to_string();
            assert!(e.contains(says), "{v:?}: {e}");
        }
        let warmup = Spec::new("warmup", ParameterValue::Integer(50), "clean steps")
            .range(Range::Integer { from: 0, to: 500 });
        assert!(warmup
            .admit(&ParameterValue::Integer(-1))
            .unwrap_err()
            .to_string()
            .contains("out of range [0, 500]"));
        let clock = Spec::new(
            "clock",
            ParameterValue::String("lockstep".into()),
            "the clock",
        )
        .read_only();
        assert_eq!(
            clock.admit(&ParameterValue::String("real-time".into())),
            Err(Refusal::ReadOnly {
                name: "clock".into()
            })
        );
        let kf = Spec::new("kf_sigma", ParameterValue::String("auto".into()), "σ").dynamic();
        assert_eq!(
            kf.admit(&ParameterValue::Double(0.2)),
            Ok(ParameterValue::Double(0.2))
        );
        let d = sigma.descriptor();
        assert_eq!(
            (d.r#type, d.floating_point_range.len(), d.read_only),
            (3, 1, false)
        );
        assert_eq!(d.floating_point_range[0].to_value, 10.0);
        assert_eq!(kf.descriptor().r#type, raw::ParameterType::NOT_SET);
    }
}
