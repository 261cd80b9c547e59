//! The `ipiv` binary: parse the command line, run it, print the error chain once.

use std::process::ExitCode;

fn main() -> ExitCode {
    // A process a launcher started dies with it (before any thread starts: it edits the
    // environment).
    if let Err(e) = ipiv::ros::launch::orphans::follow_parent() {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    // candle's CPU kernels read RAYON_NUM_THREADS on every call; for these tiny networks one
    // thread is several times faster than a pool (a pool's per-operation overhead dominates tensors
    // this small; `ipiv bench` measures the policy latency). Set before any thread starts.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    // ros2-client warns at every node start when ROS_DISTRO is unset (no ROS installation is
    // needed here); say which distribution the wire format follows instead.
    if std::env::var_os("ROS_DISTRO").is_none() {
        std::env::set_var("ROS_DISTRO", "jazzy");
    }
    match ipiv::cli::run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // a run stopped by Ctrl-C exits as an interrupted shell command does (128 + SIGINT)
            match e.downcast_ref::<ipiv::Error>() {
                Some(ipiv::Error::Interrupted) => ExitCode::from(130),
                Some(ipiv::Error::DiscoveryStalled { .. }) => {
                    ExitCode::from(ipiv::error::DISCOVERY_STALLED_EXIT)
                }
                _ => ExitCode::FAILURE,
            }
        }
    }
}
