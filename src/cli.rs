//! The `ipiv` command line (clap derive): its subcommands, dispatched to the `commands`
//! modules that implement them.

use clap::{Parser, Subcommand};

use crate::commands::{bag, keystore, node_args, offline, ros, run};

/// IPIV-DQN: a Double DQN whose prediction intervals say when to distrust the sensors.
#[derive(Debug, Parser)]
#[command(name = "ipiv", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train an agent and write a checkpoint directory.
    Train(offline::TrainArgs),
    /// The thesis's protocol: methods × σ × seeds; prints Tables 5.2 and 5.3 (shipped agents
    /// by default).
    Eval(offline::EvalArgs),
    /// Calibrate an IPIV checkpoint's acceptable interval size (AIS) on noiseless rollouts.
    Calibrate(offline::CalibrateArgs),
    /// Regenerate docs/RESULTS.md: the protocol on the shipped agents beside the thesis's
    /// tables, plus vanilla vs IPIV over several training seeds (trained, or reused, here).
    Report(offline::ReportArgs),
    /// Measure environment steps/s, updates/s and policy latency.
    Bench(offline::BenchArgs),
    /// Score the told-nothing filter's adaptation constants on the tuning seeds (the shipped
    /// ones, and each varied alone), by the LQR on its estimate in every scenario.
    TuneFilter(offline::TuneFilterArgs),
    /// The node set over DDS: simulator, noise injector and IPIV policy as three processes,
    /// for a few episodes; prints each episode's return and detection statistics.
    Run(run::RunArgs),
    /// The simulator node (publishes /cartpole/state, applies /cartpole/command).
    Sim(node_args::SimArgs),
    /// The noise-injector node (/cartpole/state → /cartpole/observation).
    Noise(node_args::NoiseArgs),
    /// The IPIV-DQN policy node (/cartpole/observation → /cartpole/command, /ipiv/diagnostics).
    Policy(node_args::PolicyArgs),
    /// Record every topic of the node set into a rosbag2-compatible MCAP bag.
    Record(node_args::RecordArgs),
    /// Serve the node set's topics live over the Foxglove WebSocket protocol.
    View(node_args::ViewArgs),
    /// Inspect bags.
    #[command(subcommand)]
    Bag(bag::BagCommand),
    /// Evaluate from a bag: returns, detection and width statistics; --redecide re-runs a policy.
    Replay(bag::ReplayArgs),
    /// DDS Security: make an SROS2 keystore for the node set, check an enclave.
    #[command(subcommand)]
    Keystore(keystore::KeystoreCommand),
    /// The seed register: every range of seeds, its one use, and whether it has been looked at.
    Seeds,
}

/// Parses the command line and runs it.
pub fn run() -> anyhow::Result<()> {
    use clap::CommandFactory;
    // A node command's `--ros-args`, as ipiv's own flags (before logging starts: --log-level).
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let sub = args
        .get(1)
        .and_then(|a| a.to_str())
        .unwrap_or_default()
        .to_string();
    let known: Vec<String> = (Cli::command().find_subcommand(&sub))
        .map(|c| {
            c.get_arguments()
                .filter_map(|a| a.get_long().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    let translated = crate::commands::ros_args::translate(args, &known)?;
    translated.apply();
    let args = translated.args;
    use tracing_subscriber::filter::FilterExt;
    use tracing_subscriber::prelude::*;
    // (unless RUST_LOG says otherwise, RustDDS's errors of a secured start are held back)
    let quiet = crate::ros::framework::key_exchange_log::KeyExchangeQuiet::new(
        std::env::var_os("RUST_LOG").is_none(),
    );
    let stderr_filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
            "warn,rustdds=error,usvg=error,ros2_client::service::wrappers=error".into()
        });
    // Events go to stderr (RUST_LOG picks which) and, in a process with a ROS node, this
    // crate's at INFO and above to /rosout too.
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::fmt::layer()
                .with_writer(std::io::stderr)
                .with_filter(stderr_filter.and(quiet)),
        )
        .with(
            crate::ros::framework::rosout::RosoutLayer
                .with_filter(crate::ros::framework::rosout::filter()),
        )
        .init();
    match Cli::parse_from(args).command {
        Command::Train(a) => offline::train(a),
        Command::Eval(a) => offline::eval(a),
        Command::Calibrate(a) => offline::calibrate(a),
        Command::Report(a) => offline::report(a),
        Command::Bench(a) => offline::bench(a),
        Command::TuneFilter(a) => offline::tune_filter(a),
        Command::Run(a) if a.mujoco.is_some() => crate::commands::robot_run::command(a),
        Command::Run(a) => run::run(a),
        Command::Sim(a) => ros::sim(a),
        Command::Noise(a) => ros::noise(a),
        Command::Policy(a) => ros::policy(a),
        Command::Record(a) => ros::record(a),
        Command::View(a) => ros::view(a),
        Command::Bag(c) => bag::bag(c),
        Command::Replay(a) => bag::replay(a),
        Command::Keystore(c) => keystore::keystore(c),
        Command::Seeds => {
            print!("{}", crate::seed_register::markdown());
            Ok(())
        }
    }
}
