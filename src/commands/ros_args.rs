//! A ROS 2 node's `--ros-args` for `ipiv sim|noise|policy`, translated into ipiv's own flags
//! before the command line is parsed (so one parser checks every value and an error names its
//! flag): `-p`/`--param NAME:=VALUE` and `--params-file FILE` (rcl's YAML, the sections for
//! `/**`, the node's name or its full name; a `-p` wins over the file) for any flag of the
//! command, NAME in snake_case; `-r`/`--remap FROM:=TO` for the robot contract's topics;
//! `-r __ns:=NS` and `-r __node:=NAME` (the node's namespace, instead of `/ipiv`, and name);
//! `-p use_sim_time:=true` (the node's time from `/clock`); `-e`/`--enclave`; `--log-level LEVEL`. `--` ends them, as in rcl. Under a namespace the robot
//! contract's topics resolve relative to it, as rclcpp resolves a node's relative names.

use std::collections::BTreeMap;
use std::ffi::OsString;

use anyhow::{bail, Context};

use crate::wire::topics;

/// The node commands' topic flags and their defaults, by subcommand (the robot contract's;
/// the lab's topics are fixed).
fn topic_flags(sub: &str) -> &'static [(&'static str, Option<&'static str>)] {
    match sub {
        "policy" => &[
            ("joint-states", Some(topics::JOINT_STATES)),
            ("commands", Some(topics::EFFORT_COMMANDS)),
            ("effort-topic", None),
            ("diagnostics-topic", Some(topics::DIAGNOSTICS.any.name)),
        ],
        "noise" => &[
            ("joint-states", Some(topics::JOINT_STATES)),
            ("noisy-joint-states", Some(topics::NOISY_JOINT_STATES)),
        ],
        _ => &[],
    }
}

/// A command line with its `--ros-args` translated: the arguments for the parser, and what
/// the process applies itself before its node starts.
#[derive(Debug, Default)]
pub struct Translated {
    pub args: Vec<OsString>,
    /// `__ns` and `__node` ([`crate::ros::framework::context::set_naming`]).
    pub namespace: Option<String>,
    pub node: Option<String>,
    /// `use_sim_time` ([`crate::ros::framework::ros_time::set_use_sim_time`]).
    pub use_sim_time: bool,
    /// `--log-level`, as a RUST_LOG filter.
    pub log_level: Option<String>,
}

impl Translated {
    /// Applies the naming, sim time and log level to this process (RUST_LOG wins if set).
    pub fn apply(&self) {
        if let Some(level) = &self.log_level {
            if std::env::var_os("RUST_LOG").is_none() {
                std::env::set_var("RUST_LOG", format!("{level},rustdds=error"));
            }
        }
        crate::ros::framework::context::set_naming(self.namespace.as_deref(), self.node.as_deref());
        crate::ros::framework::ros_time::set_use_sim_time(self.use_sim_time);
    }
}

/// The command line `args` (the binary first) with its `--ros-args` turned into ipiv's flags;
/// `known`: the long flags the subcommand takes. Without `--ros-args`, `args` unchanged.
pub fn translate(args: Vec<OsString>, known: &[String]) -> anyhow::Result<Translated> {
    let Some(at) = args.iter().position(|a| a == "--ros-args") else {
        return Ok(Translated {
            args,
            ..Translated::default()
        });
    };
    let text: Vec<String> = args
        .iter()
        .map(|a| a.to_str().map(str::to_string))
        .collect::<Option<_>>()
        .context("--ros-args: an argument is not UTF-8")?;
    let sub = text.get(1).cloned().unwrap_or_default();
    if !["sim", "noise", "policy"].contains(&sub.as_str()) || at < 2 {
        bail!("--ros-args is taken by the node commands (ipiv sim, noise, policy), not by {sub:?}");
    }
    let end = text[at..].iter().position(|a| a == "--").map(|i| at + i);
    let ros = &text[at + 1..end.unwrap_or(text.len())];
    let mut out: Vec<String> = text[..at].to_vec();
    out.extend(end.map_or(&[][..], |e| &text[e + 1..]).iter().cloned());
    let r = RosArgs::parse(ros)?;
    let node = r.node.clone().unwrap_or_else(|| sub.clone());
    let ns = r.namespace.clone();
    let mut params = BTreeMap::new();
    for file in &r.params_files {
        params.extend(params_file(file, ns.as_deref().unwrap_or("/ipiv"), &node)?);
    }
    for (name, value) in &r.params {
        // a value is YAML, as rcl reads it (True, [a, b])
        let v = serde_yaml::from_str::<serde_yaml::Value>(value)
            .ok()
            .and_then(|v| scalar(&v).ok())
            .unwrap_or_else(|| value.clone());
        params.insert(name.clone(), v);
    }
    let use_sim_time = match params.remove("use_sim_time").as_deref() {
        None | Some("false") => false,
        Some("true") => true,
        Some(v) => bail!("--ros-args: parameter use_sim_time: {v:?} (true or false)"),
    };
    for (name, value) in params {
        let flag = name.replace('_', "-");
        if !known.contains(&flag) {
            bail!("--ros-args: parameter {name}: `ipiv {sub}` has no such parameter (no --{flag})");
        }
        strip_flag(&mut out, &flag);
        match value.as_str() {
            "true" => out.push(format!("--{flag}")),
            "false" => {}
            v => out.extend([format!("--{flag}"), v.to_string()]),
        }
    }
    if let Some(e) = &r.enclave {
        strip_flag(&mut out, "enclave");
        out.extend(["--enclave".to_string(), e.clone()]);
    }
    apply_topics(&mut out, &sub, ns.as_deref(), &r.remaps)?;
    Ok(Translated {
        args: out.into_iter().map(OsString::from).collect(),
        namespace: r.namespace,
        node: r.node,
        use_sim_time,
        log_level: r.log_level,
    })
}

/// What `--ros-args` said.
#[derive(Debug, Default)]
struct RosArgs {
    params: Vec<(String, String)>,
    params_files: Vec<String>,
    remaps: Vec<(String, String)>,
    namespace: Option<String>,
    node: Option<String>,
    enclave: Option<String>,
    log_level: Option<String>,
}

impl RosArgs {
    fn parse(ros: &[String]) -> anyhow::Result<Self> {
        let mut r = Self::default();
        let mut it = ros.iter();
        while let Some(a) = it.next() {
            let mut value = |what: &str| {
                it.next()
                    .cloned()
                    .with_context(|| format!("--ros-args: {a} needs {what}"))
            };
            match a.as_str() {
                "-p" | "--param" => r.params.push(assignment(a, &value("NAME:=VALUE")?)?),
                "-r" | "--remap" => {
                    let (from, to) = assignment(a, &value("FROM:=TO")?)?;
                    match from.as_str() {
                        "__ns" => r.namespace = Some(namespace(&to)?),
                        "__node" | "__name" => r.node = Some(to),
                        _ => r.remaps.push((from, to)),
                    }
                }
                "--params-file" => r.params_files.push(value("FILE")?),
                "-e" | "--enclave" => r.enclave = Some(value("ENCLAVE")?),
                "--log-level" => r.log_level = Some(log_level(&value("LEVEL")?)?),
                other => bail!(
                    "--ros-args: {other:?} is not taken here (-p, -r, --params-file, --enclave, --log-level)"
                ),
            }
        }
        Ok(r)
    }
}

/// `NAME:=VALUE`, split.
fn assignment(flag: &str, s: &str) -> anyhow::Result<(String, String)> {
    match s.split_once(":=") {
        Some((n, v)) if !n.is_empty() => Ok((n.to_string(), v.to_string())),
        _ => bail!("--ros-args {flag} {s:?}: expected NAME:=VALUE"),
    }
}

fn namespace(ns: &str) -> anyhow::Result<String> {
    if ns.trim_end_matches('/').is_empty() {
        return Ok("/".to_string()); // the root namespace
    }
    let ns = ns.trim_end_matches('/');
    let ns = if ns.starts_with('/') {
        ns.to_string()
    } else {
        format!("/{ns}")
    };
    topics::check_name(&ns).with_context(|| format!("--ros-args -r __ns:={ns}"))?;
    Ok(ns)
}

fn log_level(l: &str) -> anyhow::Result<String> {
    Ok(match l.to_ascii_lowercase().as_str() {
        "debug" => "debug",
        "info" => "info",
        "warn" => "warn",
        "error" | "fatal" => "error",
        other => {
            bail!("--ros-args --log-level {other:?}: expected debug, info, warn, error or fatal")
        }
    }
    .to_string())
}

/// Removes every `--flag V`, `--flag=V` and bare `--flag` from `args` (after the subcommand).
fn strip_flag(args: &mut Vec<String>, flag: &str) {
    let long = format!("--{flag}");
    let mut i = 2;
    while i < args.len() {
        if args[i] == long {
            let takes_value = args.get(i + 1).is_some_and(|v| !v.starts_with("--"));
            args.drain(i..(i + 1 + usize::from(takes_value)).min(args.len()));
        } else if args[i].starts_with(&format!("{long}=")) {
            args.remove(i);
        } else {
            i += 1;
        }
    }
}

/// The value `--flag` has in `args` (its last occurrence), if given.
fn given(args: &[String], flag: &str) -> Option<String> {
    let long = format!("--{flag}");
    let mut found = None;
    for (i, a) in args.iter().enumerate().skip(2) {
        if *a == long {
            found = args.get(i + 1).cloned();
        } else if let Some(v) = a.strip_prefix(&format!("{long}=")) {
            found = Some(v.to_string());
        }
    }
    found
}

/// `name` resolved against the namespace `ns` (a relative name is under it).
fn resolve(name: &str, ns: Option<&str>) -> String {
    if name.starts_with('/') {
        return name.to_string();
    }
    format!("{}/{name}", ns.unwrap_or("").trim_end_matches('/'))
}

/// Every topic flag given its resolved value: a given relative one under the namespace; under
/// a namespace a default too (it is relative in rclcpp's sense); then each remap applied to
/// the flags that name its FROM.
fn apply_topics(
    args: &mut Vec<String>,
    sub: &str,
    ns: Option<&str>,
    remaps: &[(String, String)],
) -> anyhow::Result<()> {
    let mut values: Vec<(&str, Option<String>)> = Vec::new();
    for &(flag, default) in topic_flags(sub) {
        let v = match given(args, flag) {
            Some(v) => Some(resolve(&v, ns)),
            None => default.map(|d| match ns {
                Some(_) => resolve(d.trim_start_matches('/'), ns),
                None => d.to_string(),
            }),
        };
        values.push((flag, v));
    }
    for (from, to) in remaps {
        let (from, to) = (resolve(from, ns), resolve(to, ns));
        let mut hit = false;
        for (_, v) in values.iter_mut() {
            if v.as_deref() == Some(from.as_str()) {
                *v = Some(to.clone());
                hit = true;
            }
        }
        if !hit {
            let names: Vec<String> = values.iter().filter_map(|(_, v)| v.clone()).collect();
            bail!(
                "--ros-args -r {from}:={to}: `ipiv {sub}` has no topic {from} to remap (its remappable topics: {})",
                if names.is_empty() { "none: the lab contract's are fixed".to_string() } else { names.join(", ") }
            );
        }
    }
    for (flag, v) in values {
        strip_flag(args, flag);
        if let Some(v) = v {
            args.extend([format!("--{flag}"), v]);
        }
    }
    Ok(())
}

/// The parameters `file` (rcl's YAML) gives node `name` in namespace `ns`: its `/**` section,
/// then `/**/name`, `name` and `ns/name` (the later, more exact, win), each under
/// `ros__parameters`.
fn params_file(file: &str, ns: &str, name: &str) -> anyhow::Result<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(file).with_context(|| format!("--params-file {file}"))?;
    let doc: serde_yaml::Value =
        serde_yaml::from_str(&text).with_context(|| format!("--params-file {file}: not YAML"))?;
    let Some(map) = doc.as_mapping() else {
        bail!("--params-file {file}: expected a map of node names to ros__parameters");
    };
    let full = format!("{}/{name}", ns.trim_end_matches('/'));
    let mut out = BTreeMap::new();
    for key in [
        "/**".to_string(),
        format!("/**/{name}"),
        name.to_string(),
        full.clone(),
    ] {
        let Some(section) = map.get(key.as_str()) else {
            continue;
        };
        let params = section.get("ros__parameters").with_context(|| {
            format!("--params-file {file}: section {key:?} has no ros__parameters")
        })?;
        let Some(params) = params.as_mapping() else {
            bail!("--params-file {file}: {key:?}'s ros__parameters is not a map");
        };
        for (k, v) in params {
            let k = k.as_str().with_context(|| {
                format!("--params-file {file}: a parameter name is not a string")
            })?;
            out.insert(
                k.to_string(),
                scalar(v).with_context(|| format!("--params-file {file}: {key} {k}"))?,
            );
        }
    }
    Ok(out)
}

/// A parameter's value as its flag takes it (a list comma-separated).
fn scalar(v: &serde_yaml::Value) -> anyhow::Result<String> {
    use serde_yaml::Value;
    Ok(match v {
        Value::Bool(b) => b.to_string(),
        Value::Number(n) => n.to_string(),
        Value::String(s) => s.clone(),
        Value::Sequence(items) => items
            .iter()
            .map(scalar)
            .collect::<anyhow::Result<Vec<_>>>()?
            .join(","),
        other => bail!("{other:?} is not a parameter value (a bool, number, string or list)"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn known() -> Vec<String> {
        [
            "joint-states",
            "commands",
            "cart-joint",
            "robot",
            "force",
            "controller-joints",
            "mode",
            "enclave",
            "effort-topic",
            "diagnostics-topic",
        ]
        .map(String::from)
        .to_vec()
    }

    fn run(args: &[&str]) -> anyhow::Result<Vec<String>> {
        let args = args.iter().map(OsString::from).collect();
        Ok(translate(args, &known())?
            .args
            .into_iter()
            .map(|a| a.into_string().unwrap())
            .collect())
    }

    #[test]
    fn parameters_and_remaps_become_flags() {
        let out = run(&[
            "ipiv",
            "policy",
            "--robot",
            "--ros-args",
            "-p",
            "cart_joint:=cart",
            "-p",
            "force:=7.5",
            "-r",
            "/joint_states:=/robot_1/joint_states",
            "-p",
            "controller_joints:=cart,wheel",
        ])
        .unwrap();
        let s = out.join(" ");
        assert!(
            s.contains("--cart-joint cart") && s.contains("--force 7.5"),
            "{s}"
        );
        assert!(s.contains("--joint-states /robot_1/joint_states"), "{s}");
        assert!(s.contains("--commands /effort_controller/commands"), "{s}");
        assert!(s.contains("--controller-joints cart,wheel"), "{s}");
        // a given flag is replaced, not repeated
        let out = run(&[
            "ipiv",
            "policy",
            "--force",
            "3",
            "--ros-args",
            "-p",
            "force:=4",
        ])
        .unwrap();
        assert_eq!(out.iter().filter(|a| *a == "--force").count(), 1, "{out:?}");
        assert!(
            out.ends_with(&["--force".into(), "4".into()]) || out.join(" ").contains("--force 4")
        );
    }

    #[test]
    fn a_namespace_puts_the_topics_under_it() {
        let out = run(&[
            "ipiv",
            "policy",
            "--robot",
            "--ros-args",
            "-r",
            "__ns:=/robot_2",
        ])
        .unwrap();
        let s = out.join(" ");
        assert!(s.contains("--joint-states /robot_2/joint_states"), "{s}");
        assert!(
            s.contains("--commands /robot_2/effort_controller/commands"),
            "{s}"
        );
        assert!(
            s.contains("--diagnostics-topic /robot_2/ipiv/diagnostics"),
            "{s}"
        );
    }

    #[test]
    fn what_is_not_taken_is_named() {
        for (args, want) in [
            (
                vec!["ipiv", "policy", "--ros-args", "-p", "nope:=1"],
                "no --nope",
            ),
            (
                vec!["ipiv", "policy", "--ros-args", "-p", "force"],
                "NAME:=VALUE",
            ),
            (
                vec!["ipiv", "policy", "--ros-args", "-r", "/x:=/y"],
                "no topic /x",
            ),
            (
                vec!["ipiv", "policy", "--ros-args", "--bogus"],
                "\"--bogus\"",
            ),
            (vec!["ipiv", "eval", "--ros-args"], "node commands"),
            (
                vec!["ipiv", "policy", "--ros-args", "--log-level", "loud"],
                "loud",
            ),
        ] {
            let e = run(&args).unwrap_err().to_string();
            assert!(e.contains(want), "{e} (wanted {want:?})");
        }
    }

    #[test]
    fn a_params_file_is_read_as_rcl_reads_it() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("p.yaml");
        std::fs::write(
            &f,
            "/ipiv/policy:\n  ros__parameters:\n    force: 8.0\n/**:\n  ros__parameters:\n    force: 9.0\n    mode: estimate\n/**/policy:\n  ros__parameters:\n    force: 7.0\n    robot: true\n    controller_joints: [slider, wheel]\nother:\n  ros__parameters:\n    force: 1.0\n",
        )
        .unwrap();
        let out = run(&[
            "ipiv",
            "policy",
            "--ros-args",
            "--params-file",
            f.to_str().unwrap(),
            "-p",
            "mode:=none",
        ])
        .unwrap();
        let s = out.join(" ");
        assert!(
            s.contains("--force 8.0") && !s.contains("--force 1.0"),
            "{s}"
        );
        assert!(
            s.contains("--robot") && s.contains("--controller-joints slider,wheel"),
            "{s}"
        );
        assert!(
            s.contains("--mode none") && !s.contains("--mode estimate"),
            "{s}"
        );
    }
}
