//! The trained agents shipped in `models/`, embedded in the binary so `ipiv` works anywhere.

use crate::agent::Checkpoint;
use crate::config::Algo;
use crate::error::{Error, Result};

/// The shipped agent for `algo`.
pub fn load(algo: Algo) -> Result<Checkpoint> {
    Err(Error::invalid(
        "model",
        format!("no shipped {algo} agent yet"),
    ))
}
