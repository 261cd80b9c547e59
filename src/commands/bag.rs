//! The bag subcommands — `ipiv bag info`, `bag play`, `bag bench` and `ipiv replay` — their
//! arguments and output.

use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::{bail, Context as _};

use crate::agent::selection::{Mode, SelectionParts};
use crate::agent::PiController;
use crate::bag::reader::{self, Bag, Value};
use crate::bag::replay;
use crate::commands::args::load_agent;
use crate::commands::reports::{self, EpisodeReport, Redecided, ReplayReport};
use crate::config::Algo;

#[derive(Debug, Clone, clap::Subcommand)]
pub enum BagCommand {
    /// Topics, types, message counts, duration and episodes of a bag (like `ros2 bag info`).
    Info {
        /// A bag directory (with metadata.yaml) or an .mcap file.
        path: PathBuf,
    },
    /// Republish a bag's messages on their topics at the recorded timing (like `ros2 bag play`).
    Play {
        /// A bag directory (with metadata.yaml) or an .mcap file.
        path: PathBuf,
        /// Speed factor on the recorded timing.
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        /// As fast as possible, ignoring the recorded timing.
        #[arg(long)]
        fast: bool,
        /// Matched readers to wait for on each data topic (/cartpole/*, /ipiv/diagnostics) before the
        /// first message (at most 64).
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u8).range(0..=64))]
        readers: u8,
        /// Discovery and traffic on 127.0.0.1 only.
        #[arg(long)]
        localhost_only: bool,
        /// Play the complete messages of a truncated bag (a recording that was killed).
        #[arg(long)]
        allow_truncated: bool,
    },
    /// Bag-writer throughput: messages/s to disk (the node set's four topics in turn, the
    /// encoding included), median of 5 runs, in a temporary directory.
    Bench {
        /// Messages per run (1 to 2 million).
        #[arg(long, default_value_t = 200_000,
              value_parser = clap::value_parser!(u64).range(1..=2_000_000))]
        messages: u64,
        #[arg(long)]
        zstd: bool,
    },
}

#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// A bag directory (with metadata.yaml) or an .mcap file.
    pub path: PathBuf,
    /// Read what a truncated file holds instead of failing on it.
    #[arg(long)]
    pub allow_truncated: bool,
    /// Also write the episodes as CSV here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Also write everything as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Run a policy again on the recorded observations and report where it acts differently.
    #[arg(long)]
    pub redecide: bool,
    /// IPIV checkpoint for --redecide (default: the shipped noise-aware one, as `ipiv run`).
    #[arg(long, requires = "redecide")]
    pub ipiv: Option<PathBuf>,
    /// Vanilla checkpoint for the backup modes (default: the shipped one).
    #[arg(long, requires = "redecide")]
    pub vanilla: Option<PathBuf>,
    /// Selection mode for --redecide (default: the one the diagnostics recorded).
    #[arg(long, requires = "redecide")]
    pub mode: Option<Mode>,
    /// The detector rule and AIS for --redecide (see `ipiv eval --help`); default: what the
    /// diagnostics recorded (statistic and AIS), else the checkpoint's calibrated detector.
    #[command(flatten)]
    pub detector: crate::commands::args::DetectorArgs,
    /// The state estimator for --redecide (the modes estimate and filtered need one).
    #[command(flatten)]
    pub estimator: crate::commands::args::EstimatorArgs,
    /// A robot run's bag: the plant's own JointState topic (the truth).
    #[arg(long, default_value = crate::wire::topics::JOINT_STATES, value_name = "TOPIC")]
    pub truth: String,
    /// A robot run's bag: the JointState topic the policy read (the noise injector's copy).
    #[arg(long, default_value = crate::wire::topics::NOISY_JOINT_STATES, value_name = "TOPIC")]
    pub read: String,
    #[command(flatten)]
    pub joints: crate::commands::node_args::JointArgs,
}

fn open(path: &std::path::Path, allow_truncated: bool) -> anyhow::Result<Bag> {
    let bag = reader::open(path)?;
    if let Some(why) = &bag.truncated {
        if !allow_truncated {
            bail!(
                "{}: truncated — {why} ({} complete messages before it; --allow-truncated reads them)",
                bag.file.display(),
                bag.records.len()
            );
        }
        eprintln!("warning: {}: truncated — {why}", bag.file.display());
    }
    Ok(bag)
}

pub fn bag(c: BagCommand) -> anyhow::Result<()> {
    match c {
        BagCommand::Info { path } => info(path),
        BagCommand::Bench { messages, zstd } => bench(messages, zstd),
        BagCommand::Play {
            path,
            rate,
            fast,
            readers,
            localhost_only,
            allow_truncated,
        } => {
            let bag = open(&path, allow_truncated)?;
            let n = crate::ros::tools::player::play(
                &bag,
                &crate::ros::tools::player::PlayConfig {
                    dds: crate::ros::framework::context::DdsOptions::from_env(localhost_only)?,
                    rate: (!fast).then_some(rate),
                    readers: usize::from(readers),
                },
            )?;
            eprintln!("played {n} messages from {}", bag.file.display());
            Ok(())
        }
    }
}

fn bench(messages: u64, zstd: bool) -> anyhow::Result<()> {
    use crate::bag::{cdr, writer::BagWriter};
    use crate::wire::msgs::{CartPoleState, Command, Diagnostics, Header};
    use crate::wire::topics;
    use std::sync::atomic::Ordering;
    // Removed when this returns, on an error or Ctrl-C/SIGTERM too (checked between batches).
    let dir = tempfile::Builder::new()
        .prefix("ipiv-bag-bench-")
        .tempdir()
        .context("creating the benchmark's temporary directory")?;
    let stop = crate::commands::args::stop_flag()?;
    let mut rates = Vec::new();
    for run in 0..5 {
        let out = dir.path().join(format!("run{run}"));
        let started = std::time::Instant::now();
        let mut w = BagWriter::create(&out, zstd)?;
        for t in topics::ALL {
            w.add_topic(t.name, t.type_name)?;
        }
        let header = Header {
            frame_id: "cartpole".into(),
            ..Header::default()
        };
        for i in 0..messages {
            if i % 4096 == 0 && stop.load(Ordering::Relaxed) {
                // Exits 130, as an interrupted shell command does.
                return Err(
                    anyhow::Error::from(crate::Error::Interrupted).context(format!(
                        "bag bench: run {run} stopped after {i} of {messages} messages (its \
                     temporary directory {} is removed)",
                        dir.path().display()
                    )),
                );
            }
            let (ep, step) = ((i / 2000) as u32, (i % 2000 / 4) as u32);
            let (topic, bytes) = match i % 4 {
                0 | 1 => (
                    if i % 4 == 0 {
                        topics::STATE.name
                    } else {
                        topics::OBSERVATION.name
                    },
                    cdr::encode(&CartPoleState {
                        header: header.clone(),
                        episode: ep,
                        step,
                        x: i as f64 * 1e-6,
                        ..CartPoleState::default()
                    })?,
                ),
                2 => (
                    topics::COMMAND.name,
                    cdr::encode(&Command::new(header.clone(), ep, step, 1))?,
                ),
                _ => (
                    topics::DIAGNOSTICS.name,
                    cdr::encode(&Diagnostics {
                        header: header.clone(),
                        episode: ep,
                        step,
                        q: vec![90.0, 91.0],
                        lower: vec![88.0, 89.0],
                        upper: vec![93.0, 94.0],
                        width: vec![5.0, 5.0],
                        mode: "none".into(),
                        used: "ipiv".into(),
                        ..Diagnostics::default()
                    })?,
                ),
            };
            w.write(
                topic,
                1_000_000_000 + i * 1000,
                1_000_000_000 + i * 1000,
                &bytes,
            )?;
        }
        let summary = w.finish()?;
        let secs = started.elapsed().as_secs_f64();
        rates.push(messages as f64 / secs);
        let size = std::fs::metadata(&summary.file)
            .map(|m| m.len())
            .unwrap_or(0);
        eprintln!(
            "run {run}: {:.0} messages/s, {size} bytes",
            messages as f64 / secs
        );
    }
    rates.sort_by(f64::total_cmp);
    println!(
        "bag writer{}: median {:.0} messages/s over 5 runs of {messages} messages (min {:.0}, max {:.0})",
        if zstd { " (zstd)" } else { "" },
        rates[2],
        rates[0],
        rates[4]
    );
    Ok(())
}

fn info(path: PathBuf) -> anyhow::Result<()> {
    let bag = reader::open(&path)?;
    let (start, end) = bag.span().unwrap_or((0, 0));
    let mut episodes = BTreeSet::new();
    let mut undecodable = 0u64;
    for r in &bag.records {
        match r.decode() {
            Ok(Value::State(s)) => {
                episodes.insert(s.episode);
            }
            Ok(_) => {}
            Err(_) => undecodable += 1,
        }
    }
    let mut s = String::new();
    let _ = writeln!(s, "Files:             {}", bag.file.display());
    let _ = writeln!(
        s,
        "Bag size:          {} B",
        std::fs::metadata(&bag.file).map(|m| m.len()).unwrap_or(0)
    );
    let _ = writeln!(s, "Storage id:        mcap (profile {:?})", bag.profile);
    let _ = writeln!(s, "Duration:          {:.3} s", (end - start) as f64 / 1e9);
    let _ = writeln!(s, "Start:             {start} ns");
    let _ = writeln!(s, "End:               {end} ns");
    let _ = writeln!(s, "Messages:          {}", bag.records.len());
    let _ = writeln!(
        s,
        "Episodes:          {}{}",
        episodes.len(),
        match (episodes.first(), episodes.last()) {
            (Some(a), Some(b)) => format!(" ({a}–{b})"),
            _ => String::new(),
        }
    );
    let _ = write!(s, "Topic information: ");
    for (i, (name, t)) in bag.topics.iter().enumerate() {
        if i > 0 {
            s += "                   ";
        }
        let _ = writeln!(
            s,
            "Topic: {name} | Type: {} | Count: {} | Serialization Format: cdr",
            t.type_name, t.count
        );
    }
    if bag.topics.is_empty() {
        s += "(none)\n";
    }
    print!("{s}");
    if undecodable > 0 {
        println!("Undecodable:       {undecodable} messages");
    }
    if let Some(why) = &bag.truncated {
        println!("Truncated:         {why}");
    }
    Ok(())
}

pub fn replay(a: ReplayArgs) -> anyhow::Result<()> {
    check_replay_flags(&a)?;
    let bag = open(&a.path, a.allow_truncated)?;
    if crate::bag::robot_replay::is_robot_bag(&bag) {
        if a.redecide {
            bail!("--redecide re-runs the lab contract's observations; a robot run's bag is replayed without it");
        }
        return replay_robot(&a, &bag);
    }
    let m = replay::metrics(&bag)?;
    println!(
        "{}: {} episodes, {} decisions (mode {})\n",
        bag.file.display(),
        m.episodes.len(),
        m.widths.decisions,
        m.mode.as_deref().unwrap_or("–")
    );
    let mut table = String::from(
        "| episode | return | steps | flagged steps | first flag | alternative steps | invalid inputs | plant-flagged steps |\n|---|---|---|---|---|---|---|---|\n",
    );
    let mut csv = format!(
        "episode,return,steps,decided,flagged_steps,first_flag,alternative_steps,invalid_inputs,plant_flagged_steps,{}\n",
        crate::experiments::protocol::PLANT_CSV_COLUMNS
    );
    for (k, o) in &m.episodes {
        let first = o.first_flag.map_or(String::new(), |f| f.to_string());
        let _ = writeln!(
            table,
            "| {k} | {} | {} | {} | {} | {} | {} | {} |",
            o.ret,
            o.steps,
            o.flagged_steps,
            if first.is_empty() { "–" } else { &first },
            o.alternative_steps,
            o.invalid_inputs,
            o.plant_flagged_steps
        );
        let _ = writeln!(
            csv,
            "{k},{},{},{},{},{first},{},{},{},{}",
            o.ret,
            o.steps,
            o.decided,
            o.flagged_steps,
            o.alternative_steps,
            o.invalid_inputs,
            o.plant_flagged_steps,
            crate::experiments::protocol::plant_csv(o.plant.as_ref())
        );
    }
    let rets: Vec<f64> = m.episodes.iter().map(|(_, o)| o.ret).collect();
    let stats = crate::agent::ReturnStats::of(&rets);
    // Of the decided steps: a lost observation got no decision to flag.
    let steps: u64 = m.episodes.iter().map(|(_, o)| u64::from(o.decided)).sum();
    let flagged: u64 = m
        .episodes
        .iter()
        .map(|(_, o)| u64::from(o.flagged_steps))
        .sum();
    let with_flag = m
        .episodes
        .iter()
        .filter(|(_, o)| o.first_flag.is_some())
        .count();
    println!("{table}");
    println!(
        "return {:.2} ± {:.2} (95 % CI ± {:.2}); episodes flagged {:.0} %; flagged steps {:.1} %\ninterval width over {} decisions: mean {:.3}, p50 {:.3}, p99 {:.3}, max {:.3} (AIS {:.3})",
        stats.mean,
        stats.std,
        stats.ci95(),
        100.0 * with_flag as f64 / m.episodes.len().max(1) as f64,
        100.0 * flagged as f64 / steps.max(1) as f64,
        m.widths.decisions,
        m.widths.mean,
        m.widths.p50,
        m.widths.p99,
        m.widths.max,
        m.widths.ais
    );
    print_plant_flag(&m);
    let redecided = if a.redecide {
        Some(redecide(&a, &bag, &m)?)
    } else {
        None
    };
    if let Some(p) = &a.csv {
        std::fs::write(p, &csv).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &a.json {
        reports::write(
            p,
            &ReplayReport {
                episodes: m
                    .episodes
                    .iter()
                    .map(|(k, o)| EpisodeReport::replayed(*k, o))
                    .collect(),
                widths: m.widths,
                mode: m.mode.clone(),
                redecide: redecided,
            },
        )?;
    }
    Ok(())
}

/// Refuses the flags that do not go together in `ipiv replay`.
fn check_replay_flags(a: &ReplayArgs) -> anyhow::Result<()> {
    for (flag, p) in [("--csv", &a.csv), ("--json", &a.json)] {
        if let Some(p) = p {
            crate::commands::args::check_output(flag, p)?;
        }
    }
    let d = &a.detector;
    if !a.redecide
        && (d.ais.is_some()
            || d.ais_rule.is_some()
            || d.hold.is_some()
            || a.estimator.kf_sigma != crate::control::KfSigma::Auto
            || a.estimator.kf_noise != crate::env::noise::NoiseKind::Uniform
            || a.estimator.kf_model != crate::control::Model::Learned
            || a.estimator.kf_warmup != crate::env::noise::DEFAULT_WARMUP)
    {
        bail!(
            "--ais, --ais-rule, --hold and --kf-sigma/--kf-noise/--kf-model/--kf-warmup apply with \
             --redecide only (without it, replay reports what the bag recorded)"
        );
    }
    Ok(())
}

/// `ipiv replay` of a robot run's bag: its segments' returns, the noise flag against the noise
/// the bag shows, and the filter's error against the truth.
fn replay_robot(a: &ReplayArgs, bag: &Bag) -> anyhow::Result<()> {
    use crate::bag::robot_replay::{segments, RobotTopicsRead};
    let segs = segments(
        bag,
        &RobotTopicsRead {
            truth: a.truth.clone(),
            read: a.read.clone(),
            joints: a.joints.joints(),
        },
    )?;
    println!(
        "{}: a robot run, {} segment(s) between the policy's restarts (a return: the segment's decisions, at most CartPole-v1's 500)\n",
        bag.file.display(),
        segs.len()
    );
    let mut table = String::from(
        "| segment | return | decisions | with truth | noisy | flagged | clean | false alarms | plant-flagged | max abs θ | θ error rms | fell |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut csv = String::from("segment,return,decisions,with_truth,noisy,noisy_flagged,clean,clean_flagged,plant_flagged,max_abs_theta,theta_error_rms,fell\n");
    for g in &segs {
        // the CSV keeps full precision, the table four places
        let cells = [
            g.episode.to_string(),
            g.ret.to_string(),
            g.decisions.to_string(),
            g.with_truth.to_string(),
            g.noisy.to_string(),
            g.noisy_flagged.to_string(),
            g.clean.to_string(),
            g.clean_flagged.to_string(),
            g.plant_flagged.to_string(),
        ];
        let (theta, err) = (g.max_abs_theta, g.theta_error_rms);
        let _ = writeln!(
            table,
            "| {} | {theta:.4} | {err:.4} | {} |",
            cells.join(" | "),
            g.fell
        );
        let _ = writeln!(csv, "{},{theta},{err},{}", cells.join(","), g.fell);
    }
    println!("{table}");
    let rets: Vec<f64> = segs.iter().map(|g| f64::from(g.ret)).collect();
    let st = crate::agent::ReturnStats::of(&rets);
    let sum = |f: fn(&crate::bag::robot_replay::Segment) -> u32| -> u64 {
        segs.iter().map(|g| u64::from(f(g))).sum()
    };
    let pct = |n: u64, of: u64| 100.0 * n as f64 / of.max(1) as f64;
    let (noisy, hits) = (sum(|g| g.noisy), sum(|g| g.noisy_flagged));
    let (clean, alarms) = (sum(|g| g.clean), sum(|g| g.clean_flagged));
    println!(
        "return {:.2} ± {:.2} (95 % CI ± {:.2}, min {}) over {} segment(s); {} fell\nnoise flag: {hits} of {noisy} decisions on a perturbed reading ({:.1} %); {alarms} of {clean} on a clean one ({:.1} %)",
        st.mean,
        st.std,
        st.ci95(),
        st.min,
        segs.len(),
        segs.iter().filter(|g| g.fell).count(),
        pct(hits, noisy),
        pct(alarms, clean)
    );
    if let Some(p) = &a.csv {
        std::fs::write(p, &csv).with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(p) = &a.json {
        reports::write(p, &serde_json::json!({ "segments": segs }))?;
    }
    Ok(())
}

/// The plant flag against the plant the bag's simulator parameters say, over every episode it
/// was scored in (nothing when none was).
fn print_plant_flag(m: &replay::Metrics) {
    let scored: Vec<&crate::experiments::eval::FlagCounts> = m
        .episodes
        .iter()
        .filter_map(|(_, o)| o.plant.as_ref())
        .collect();
    if !scored.is_empty() {
        let sum = |f: fn(&crate::experiments::eval::FlagCounts) -> u32| -> u64 {
            scored.iter().map(|c| u64::from(f(c))).sum()
        };
        let (other, other_flagged) = (sum(|c| c.noisy_steps), sum(|c| c.noisy_flagged));
        let (training, alarms) = (sum(|c| c.clean_steps), sum(|c| c.clean_flagged));
        let mut delays: Vec<u32> = scored.iter().filter_map(|c| c.delay).collect();
        delays.sort_unstable();
        let changed = scored.iter().filter(|c| c.noisy_steps > 0).count();
        let pct = |n: u64, of: u64| 100.0 * n as f64 / of.max(1) as f64;
        println!(
            "plant flag (against the plant the simulator's recorded parameters say): {other_flagged} of {other} steps on another plant ({:.1} %), detected in {} of {changed} episodes{}; {alarms} of {training} steps on the training plant ({:.1} %)",
            pct(other_flagged, other),
            delays.len(),
            delays
                .get(delays.len() / 2)
                .map_or(String::new(), |d| format!(" (median delay {d} steps)")),
            pct(alarms, training),
        );
    }
}

/// `--redecide`: the policy run again on the recorded observations, with the recorded mode,
/// detector, K, W, w and hold unless given; the steps where it acts differently.
fn redecide(a: &ReplayArgs, bag: &Bag, m: &replay::Metrics) -> anyhow::Result<Redecided> {
    let ipiv = crate::commands::args::load_policy_agent(&a.ipiv)?;
    let vanilla = load_agent(&a.vanilla, Algo::Vanilla)?;
    if let Some(c) = m.last.as_ref().map(|d| d.controller.as_str()) {
        if !c.is_empty() && c != "ipiv" {
            bail!(
                "{}: recorded with --controller {c}; --redecide re-runs the IPIV selection only",
                bag.file.display()
            );
        }
    }
    let recorded_mode = m.mode.as_deref().map(str::parse::<Mode>).transpose()?;
    let mode = a.mode.or(recorded_mode).unwrap_or(Mode::None);
    let (statistic, ais) = match (&m.detector, a.detector.ais, a.detector.ais_rule) {
        (Some(recorded), None, None) if m.widths.ais.is_finite() => {
            (recorded.parse()?, m.widths.ais)
        }
        _ => a.detector.detector(Some(&ipiv))?,
    };
    let controller = PiController::new(
        ipiv.policy(),
        Some(vanilla.policy()),
        {
            // K, W, w and the hold as recorded (unless --hold is given).
            let mut sel = SelectionParts {
                statistic,
                ..SelectionParts::thesis(mode, ais)
            };
            if let Some(d) = &m.last {
                sel.backup_after = d.backup_after;
                sel.window = d.window as usize;
                sel.blend = d.blend;
                sel.hold = d.hold;
            }
            if let Some(h) = a.detector.hold {
                sel.hold = h;
            }
            sel.build()?
        },
        Some(a.estimator.filter()?),
    )?
    .with_estimate_net(ipiv.estimate_policy());
    let (decided, diffs) = replay::redecide(bag, controller)?;
    println!(
        "\nre-decided {decided} steps with {} (mode {mode}, AIS {ais:.3} on the {statistic} statistic): {} differ from the recorded commands",
        ipiv.source.display(),
        diffs.len()
    );
    for d in diffs.iter().take(10) {
        println!(
            "  episode {} step {}: recorded {}, now {}",
            d.episode, d.step, d.recorded, d.redecided
        );
    }
    Ok(Redecided {
        decided,
        differences: diffs,
    })
}
