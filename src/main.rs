//! The `ipiv` binary: parse the command line, run it, print the error chain once.

use std::process::ExitCode;

fn main() -> ExitCode {
    // candle's CPU kernels read RAYON_NUM_THREADS on every call; for these tiny networks one
    // thread is several times faster than a pool (REFERENCE.md §3). Set before any thread starts.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    match ipiv::cli::run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
