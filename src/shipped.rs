//! The trained agents shipped in `models/`, embedded in the binary so `ipiv` works anywhere.

use crate::agent::Checkpoint;
use crate::config::Algo;
use crate::error::Result;

macro_rules! embedded {
    ($dir:literal) => {
        (
            include_str!(concat!("../models/", $dir, "/config.toml")),
            include_bytes!(concat!("../models/", $dir, "/model.safetensors")).as_slice(),
            include_str!(concat!("../models/", $dir, "/summary.json")),
        )
    };
}

/// The shipped agent for `algo` (trained with `ipiv train --config models/<algo>/config.toml`).
pub fn load(algo: Algo) -> Result<Checkpoint> {
    let (config, model, summary) = match algo {
        Algo::Vanilla => embedded!("vanilla"),
        Algo::Ipiv => embedded!("ipiv"),
        Algo::SaDqn => embedded!("sa-dqn"),
    };
    let mut ckpt = Checkpoint::from_bytes(algo.name(), config, model, summary)?;
    if algo == Algo::Ipiv {
        let text = include_str!("../models/ipiv/calibration.json");
        ckpt.calibration = Some(serde_json::from_str(text).map_err(|e| {
            crate::error::Error::checkpoint("<embedded:ipiv>/calibration.json", e.to_string())
        })?);
    }
    Ok(ckpt)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_shipped_agent_loads_with_its_own_algo() {
        for algo in [Algo::Vanilla, Algo::Ipiv, Algo::SaDqn] {
            let c = load(algo).unwrap();
            assert_eq!(c.config.algo, algo);
            assert!(c.summary.is_some(), "{algo}: summary.json unreadable");
            assert_eq!(c.calibration.is_some(), algo == Algo::Ipiv, "{algo}");
        }
    }

    #[test]
    fn shipped_agents_meet_their_noiseless_targets_on_held_out_seeds() {
        // Seeds 0..20 are never used during training (its evaluations start at 1 000 000).
        let noise = crate::noise::NoiseModel::none();
        for (algo, target) in [
            (Algo::Vanilla, 495.0),
            (Algo::Ipiv, 475.0),
            (Algo::SaDqn, 475.0),
        ] {
            let r = crate::eval::returns(&load(algo).unwrap().policy(), &noise, 0..20).unwrap();
            let mean = r.iter().sum::<f64>() / r.len() as f64;
            assert!(mean >= target, "{algo}: mean {mean} < {target}");
        }
    }
}
