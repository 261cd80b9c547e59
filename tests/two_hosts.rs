//! Two hosts: the simulator on one (the sensor computer), the noise injector and the policy on
//! another (the controller computer), in two network namespaces joined by a veth pair
//! (10.77.0.1 ↔ 10.77.0.2) — real UDP multicast discovery between them with
//! `ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`, nothing on loopback — and the returns are the
//! offline evaluation's, seed for seed.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

mod common;

use common::{in_netns, ipiv, offline_with, wait_exit, Node};

/// Runs `sh -c script` and asserts it succeeded.
fn sh(script: &str) {
    let out = Command::new("sh").arg("-c").arg(script).output().unwrap();
    assert!(
        out.status.success(),
        "{script}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `ipiv ARGS` on the host whose network namespace holds process `host` (None: this one).
fn on_host(host: Option<u32>, args: &[&str], log: &Path) -> Node {
    let mut c = match host {
        Some(pid) => {
            let mut c = Command::new("nsenter");
            c.args(["-t", &pid.to_string(), "-n"]).arg(ipiv());
            c
        }
        None => Command::new(ipiv()),
    };
    let child: Child = c
        .args(args)
        .env("ROS_DOMAIN_ID", "61")
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
        .stdin(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap();
    Node::from(child)
}

#[test]
fn the_simulator_and_the_controller_on_two_hosts_reproduce_the_offline_returns() {
    if !in_netns("the_simulator_and_the_controller_on_two_hosts_reproduce_the_offline_returns") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    // Host B: a second network namespace, held open by a sleeping process.
    let holder = Command::new("unshare")
        .args(["--net", "sleep", "600"])
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    let holder = Node::from(holder);
    let b = holder.id();
    std::thread::sleep(Duration::from_millis(300));
    // The wire between them; multicast (DDS discovery) routed over it, not over loopback.
    sh(&format!(
        "ip link add sensor0 type veth peer name ctrl0 netns {b} && \
         ip addr add 10.77.0.1/24 dev sensor0 && ip link set sensor0 up multicast on && \
         ip route replace 224.0.0.0/4 dev sensor0 && \
         nsenter -t {b} -n sh -c 'ip link set lo up && ip addr add 10.77.0.2/24 dev ctrl0 && \
           ip link set ctrl0 up multicast on && ip route add 224.0.0.0/4 dev ctrl0'"
    ));
    let noisy = concat!(env!("CARGO_MANIFEST_DIR"), "/models/ipiv-noisy");
    let log = |n: &str| dir.path().join(format!("{n}.log"));
    let mut noise = on_host(Some(b), &["noise", "--sigma", "0.2"], &log("noise"));
    let mut policy = on_host(
        Some(b),
        &[
            "policy", "--ipiv", noisy, "--mode", "estimate", "--hold", "10",
        ],
        &log("policy"),
    );
    let summary = dir.path().join("sim.json");
    let summary_arg = summary.display().to_string();
    let mut sim = on_host(
        None,
        &["sim", "--episodes", "5", "--summary", &summary_arg],
        &log("sim"),
    );
    let status = wait_exit(&mut sim, Duration::from_secs(120));
    let logs = || {
        ["sim", "noise", "policy"]
            .map(|n| {
                format!(
                    "{n}: {}",
                    std::fs::read_to_string(log(n)).unwrap_or_default()
                )
            })
            .join("\n")
    };
    assert!(status.success(), "the simulator failed:\n{}", logs());
    assert!(common::interrupt(&mut noise).success(), "{}", logs());
    assert!(common::interrupt(&mut policy).success(), "{}", logs());
    drop(holder);

    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let got: Vec<(u64, f64)> = doc["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e[0].as_u64().unwrap(), e[1].as_f64().unwrap()))
        .collect();
    let want: Vec<(u64, f64)> = offline_with(
        "ipiv-estimate-auto",
        0.2,
        5,
        dir.path(),
        &["--ipiv", noisy, "--hold", "10"],
    )
    .into_iter()
    .map(|(seed, (ret, _))| (seed, ret))
    .collect();
    assert_eq!(
        got, want,
        "returns per episode across the two hosts vs offline"
    );
    assert_eq!(doc["commands_rejected"], 0);
}
