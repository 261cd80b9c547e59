//! The DDS context a node joins, chosen as ROS 2 does: `ROS_DOMAIN_ID` (0–232, default 0),
//! `ROS_AUTOMATIC_DISCOVERY_RANGE` (`LOCALHOST` keeps discovery and traffic on 127.0.0.1;
//! `SUBNET`, `SYSTEM_DEFAULT` or unset use every interface; `OFF` is refused, since this node
//! set has no static peers to fall back on), the deprecated `ROS_LOCALHOST_ONLY=1`, and the
//! `--localhost-only` flag, which wins over the environment; DDS Security as the `ROS_SECURITY_*`
//! variables and `--enclave` ask ([`crate::ros::framework::security`]).

use std::net::{IpAddr, Ipv4Addr};

use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::{Context, Node, NodeName, NodeOptions};

use crate::error::{Debugged, Error, Result};

/// The highest domain id ROS 2 accepts on Linux (ports must stay below 65 535).
pub const MAX_DOMAIN_ID: u16 = 232;

/// Which DDS domain to join and over which interfaces (a run plan's deserialise through the
/// same domain check as the environment's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "DdsSpec")]
pub struct DdsOptions {
    pub domain_id: u16,
    /// Discovery and traffic on loopback only.
    pub localhost_only: bool,
    /// A node whose writers have not met all the readers they wait for after this many
    /// seconds gives up with [`Error::DiscoveryStalled`] (exit status
    /// [`crate::error::DISCOVERY_STALLED_EXIT`]), for its launcher to start it afresh; None
    /// (a node run alone): it waits, warning every 5 s.
    pub discovery_timeout_s: Option<u32>,
}

/// [`DdsOptions`] as a file writes them, checked on the way in.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct DdsSpec {
    domain_id: u16,
    localhost_only: bool,
    #[serde(default)]
    discovery_timeout_s: Option<u32>,
}

impl TryFrom<DdsSpec> for DdsOptions {
    type Error = Error;
    fn try_from(s: DdsSpec) -> Result<Self> {
        if s.domain_id > MAX_DOMAIN_ID {
            return Err(Error::invalid(
                "dds.domain_id",
                format!("{} (must be from 0 to {MAX_DOMAIN_ID})", s.domain_id),
            ));
        }
        Ok(Self {
            domain_id: s.domain_id,
            localhost_only: s.localhost_only,
            discovery_timeout_s: s.discovery_timeout_s.filter(|t| *t > 0),
        })
    }
}

impl DdsOptions {
    /// Reads the ROS 2 environment; `localhost_flag` (from `--localhost-only`) forces loopback.
    pub fn from_env(localhost_flag: bool) -> Result<Self> {
        let var = |k: &str| std::env::var(k).ok().filter(|v| !v.trim().is_empty());
        Self::from_vars(
            var("ROS_DOMAIN_ID").as_deref(),
            var("ROS_AUTOMATIC_DISCOVERY_RANGE").as_deref(),
            var("ROS_LOCALHOST_ONLY").as_deref(),
            localhost_flag,
        )
    }

    /// The same, from the variables' values (unset = None).
    pub fn from_vars(
        domain_id: Option<&str>,
        discovery_range: Option<&str>,
        localhost_only: Option<&str>,
        localhost_flag: bool,
    ) -> Result<Self> {
        let domain_id = match domain_id {
            None => 0,
            Some(v) => match v.trim().parse::<u16>() {
                Ok(d) if d <= MAX_DOMAIN_ID => d,
                _ => {
                    return Err(Error::invalid(
                        "ROS_DOMAIN_ID",
                        format!("{v:?} (must be an integer from 0 to {MAX_DOMAIN_ID})"),
                    ))
                }
            },
        };
        let by_range = match discovery_range.map(str::trim) {
            None | Some("SUBNET") | Some("SYSTEM_DEFAULT") => false,
            Some("LOCALHOST") => true,
            Some("OFF") => {
                return Err(Error::invalid(
                    "ROS_AUTOMATIC_DISCOVERY_RANGE",
                    "OFF (these nodes need discovery; use LOCALHOST to stay on this machine)",
                ))
            }
            Some(other) => {
                return Err(Error::invalid(
                    "ROS_AUTOMATIC_DISCOVERY_RANGE",
                    format!("{other:?} (expected SUBNET, LOCALHOST, OFF or SYSTEM_DEFAULT)"),
                ))
            }
        };
        let legacy = localhost_only.map(str::trim) == Some("1");
        Ok(Self {
            domain_id,
            localhost_only: localhost_flag || by_range || legacy,
            discovery_timeout_s: None,
        })
    }

    /// Opens a DDS participant and the ROS context over it, secured if this process runs in
    /// an enclave ([`crate::ros::framework::security`]: its files checked before any traffic).
    pub fn context(&self) -> Result<Participant> {
        let mut builder = DomainParticipantBuilder::new(self.domain_id);
        if self.localhost_only {
            builder = builder.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
        }
        if let Some(enclave) = crate::ros::framework::security::enclave()? {
            crate::ros::framework::security::check_domain(&enclave.dir, self.domain_id)?;
            tracing::info!(
                "DDS Security: enclave {} ({})",
                enclave.name,
                enclave.dir.display()
            );
            crate::ros::framework::key_exchange_log::started();
            builder = builder.builtin_security(
                rustdds::DomainParticipantSecurityConfigFiles::with_ros_default_names(
                    &enclave.dir,
                    String::new(),
                ),
            );
        }
        let participant = builder
            .build()
            .map_err(|e| Error::dds("participant", "creating it", Debugged::of(&e)))?;
        Context::from_domain_participant(participant)
            .map(|c| Participant(Some(c)))
            .map_err(|e| Error::dds("ROS context", "creating it", Debugged::of(&e)))
    }
}

/// How long a participant may take to close before its process goes on without it.
pub const CLOSE_WITHIN: std::time::Duration = std::time::Duration::from_secs(3);

/// The ROS context over one DDS participant, which never holds up its process when dropped:
/// the drop runs on a thread of its own, and after [`CLOSE_WITHIN`] the process goes on (and
/// can exit) without it, with a warning. Seen in a test run (a secured launcher after a
/// finished run, hanging until killed): RustDDS 0.15.1's discovery thread, holding its
/// discovery database, blocked sending to a full channel of the participant's event loop,
/// which was blocked waiting for that database; the participant's drop joins the discovery
/// thread, so it would wait forever.
pub struct Participant(Option<Context>);

impl std::ops::Deref for Participant {
    type Target = Context;
    fn deref(&self) -> &Context {
        // (Some until the drop)
        self.0
            .as_ref()
            .expect("a participant is used only before its drop")
    }
}

impl Drop for Participant {
    fn drop(&mut self) {
        if let Some(ctx) = self.0.take() {
            if !drop_within(ctx, CLOSE_WITHIN) {
                tracing::warn!(
                    "the DDS participant did not close within {} s (RustDDS's discovery thread \
                     is stuck); going on without it",
                    CLOSE_WITHIN.as_secs()
                );
            }
        }
    }
}

/// Drops `value` on a thread of its own and waits for it at most `within`: false if the drop
/// was still running then (it goes on, and ends with the process). A thread that cannot
/// start drops it here.
fn drop_within<T: Send + 'static>(value: T, within: std::time::Duration) -> bool {
    let (done, dropped) = std::sync::mpsc::channel();
    let closing = std::thread::Builder::new()
        .name("closing DDS".into())
        .spawn(move || {
            drop(value);
            let _ = done.send(());
        });
    closing.is_err() || dropped.recv_timeout(within).is_ok()
}

/// The namespace and name `--ros-args -r __ns:=… -r __node:=…` gave this process's node.
static NAMING: std::sync::OnceLock<(Option<String>, Option<String>)> = std::sync::OnceLock::new();

/// Names this process's node as `--ros-args` asked: in namespace `ns` (instead of `/ipiv`)
/// and as `name` (instead of its own); the first call wins.
pub fn set_naming(ns: Option<&str>, name: Option<&str>) {
    let _ = NAMING.set((ns.map(str::to_string), name.map(str::to_string)));
}

/// A node named `name` in namespace `/ipiv` (or as `--ros-args` renamed it: [`set_naming`]),
/// with ROS parameter services; the process's log events go to its `/rosout` writer
/// ([`crate::ros::framework::rosout`]).
pub fn node(ctx: &Context, name: &str, options: NodeOptions) -> Result<Node> {
    let (ns, renamed) = NAMING.get().cloned().unwrap_or_default();
    let name = renamed.as_deref().unwrap_or(name);
    let node_name = NodeName::new(ns.as_deref().unwrap_or("/ipiv"), name)
        .map_err(|e| Error::dds(format!("node {name}"), "naming it", Debugged::of(&e)))?;
    let node = ctx
        .new_node(node_name, options.enable_rosout(true))
        .map_err(|e| Error::dds(format!("node {name}"), "creating it", e))?;
    crate::ros::framework::rosout::attach(&node);
    Ok(node)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A drop that never ends holds its caller for the limit only; a quick one is waited for.
    #[test]
    fn a_stuck_drop_is_left_behind_after_its_limit() {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        use std::time::{Duration, Instant};
        struct Stuck(Arc<AtomicBool>, Duration);
        impl Drop for Stuck {
            fn drop(&mut self) {
                std::thread::sleep(self.1);
                self.0.store(true, Ordering::SeqCst);
            }
        }
        let flag = Arc::new(AtomicBool::new(false));
        let t = Instant::now();
        let stuck = Stuck(flag.clone(), Duration::from_secs(30));
        assert!(!drop_within(stuck, Duration::from_millis(200)));
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
        assert!(!flag.load(Ordering::SeqCst));
        let quick = Arc::new(AtomicBool::new(false));
        assert!(drop_within(
            Stuck(quick.clone(), Duration::from_millis(10)),
            Duration::from_secs(5)
        ));
        assert!(
            quick.load(Ordering::SeqCst),
            "waited for, done when it returns"
        );
    }

    #[test]
    fn defaults_are_domain_0_on_every_interface() {
        let o = DdsOptions::from_vars(None, None, None, false).unwrap();
        assert_eq!((o.domain_id, o.localhost_only), (0, false));
    }

    #[test]
    fn the_environment_is_read_as_ros_2_reads_it() {
        let o = DdsOptions::from_vars(Some("42"), Some("LOCALHOST"), None, false).unwrap();
        assert_eq!((o.domain_id, o.localhost_only), (42, true));
        assert!(DdsOptions::from_vars(None, Some("SUBNET"), None, false)
            .map(|o| !o.localhost_only)
            .unwrap());
        assert!(
            DdsOptions::from_vars(None, None, Some("1"), false)
                .unwrap()
                .localhost_only
        );
        assert!(
            DdsOptions::from_vars(None, Some("SUBNET"), None, true)
                .unwrap()
                .localhost_only
        );
    }

    #[test]
    fn bad_values_are_named() {
        for bad in ["233", "-1", "x"] {
            let e = DdsOptions::from_vars(Some(bad), None, None, false)
                .unwrap_err()
                .to_string();
            assert!(e.contains("ROS_DOMAIN_ID"), "{e}");
        }
        for bad in ["OFF", "lan"] {
            let e = DdsOptions::from_vars(None, Some(bad), None, false)
                .unwrap_err()
                .to_string();
            assert!(e.contains("ROS_AUTOMATIC_DISCOVERY_RANGE"), "{e}");
        }
    }
}
