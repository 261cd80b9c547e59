//! The plant an episode runs on: CartPole's physics fixed (Gymnasium's, or others), drawn per
//! episode from ranges, and changed at a step of the episode (a payload picked up) — seeded,
//! and hidden from the policy and its filters, which keep what they learnt.

use rand::Rng;

use crate::env::Params;
use crate::error::{shown, Error, Result};
use crate::seeding::{stream, Stream};

/// The names the plant's three specs go by as the simulator's ROS parameters (and in a bag's
/// record of them): the physics, the draw, the change.
pub const PARAMETERS: [&str; 3] = ["physics", "physics_draw", "plant_change"];

/// The ranges for physics drawn per episode: half-length 0.3–0.8 m, cart 0.5–2 kg,
/// pole 0.05–0.2 kg, force 8–12 N (what `--physics-draw standard` means).
pub const STANDARD_DRAW: &str =
    "length=0.3..0.8,masscart=0.5..2,masspole=0.05..0.2,force_mag=8..12";

/// Parameters drawn per episode, each uniformly from its range (None: the base value).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct Draw {
    ranges: [Option<(f64, f64)>; 5],
}

/// A change of the plant at a step: from `step` on, the parameters given take these values.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(into = "String", try_from = "String")]
pub struct Change {
    pub step: u32,
    set: [Option<f64>; 5],
}

/// The plant: base physics, optionally drawn per episode, optionally changed at a step. In a
/// file it is its three specs, read back through [`Plant::from_specs`] (so checked as on the
/// command line).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "PlantSpec", try_from = "PlantSpec")]
pub struct Plant {
    pub base: Params,
    pub draw: Option<Draw>,
    pub change: Option<Change>,
}

/// A [`Plant`] as a file writes it (an empty spec: none).
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PlantSpec {
    physics: String,
    physics_draw: String,
    plant_change: String,
}

impl From<Plant> for PlantSpec {
    fn from(p: Plant) -> Self {
        Self {
            physics: p.base.spec(),
            physics_draw: p.draw.map(|d| d.spec()).unwrap_or_default(),
            plant_change: p.change.map(|c| c.spec()).unwrap_or_default(),
        }
    }
}

impl TryFrom<PlantSpec> for Plant {
    type Error = Error;
    fn try_from(s: PlantSpec) -> Result<Self> {
        Self::from_specs(&s.physics, &s.physics_draw, &s.plant_change)
    }
}

impl From<Params> for Plant {
    fn from(base: Params) -> Self {
        Self {
            base,
            draw: None,
            change: None,
        }
    }
}

/// Both travel (to a launched node) as the spec they were parsed from.
macro_rules! as_spec {
    ($t:ty) => {
        impl From<$t> for String {
            fn from(v: $t) -> String {
                v.spec()
            }
        }
        impl TryFrom<String> for $t {
            type Error = Error;
            fn try_from(s: String) -> Result<Self> {
                Self::parse(&s)
            }
        }
    };
}
as_spec!(Draw);
as_spec!(Change);

fn index(name: &str, what: &str) -> Result<usize> {
    Params::NAMES
        .iter()
        .position(|n| *n == name)
        .ok_or_else(|| {
            Error::invalid(
                what,
                format!(
                    "unknown parameter {name:?} (expected one of {})",
                    Params::NAMES.join(", ")
                ),
            )
        })
}

/// `value` as parameter `name`, refused by name outside [`Params::set`]'s bounds.
fn checked(name: &str, value: f64, what: &str) -> Result<f64> {
    let mut p = Params::GYMNASIUM;
    p.set(name, value).map_err(|e| {
        // the bound as Params::set says it, under this option's name
        let text = e.to_string();
        let bound = text.strip_prefix("invalid physics: ").unwrap_or(&text);
        Error::invalid(what, bound.to_string())
    })?;
    Ok(value)
}

fn number(name: &str, v: &str, what: &str) -> Result<f64> {
    v.trim()
        .parse::<f64>()
        .map_err(|_| Error::invalid(what, format!("{name} = {v:?} is not a number")))
}

/// The items of `NAME=VALUE,…`, each name once (`example`: a list `what` takes).
fn items<'a>(spec: &'a str, what: &str, example: &str) -> Result<Vec<(&'a str, &'a str)>> {
    crate::spec::pairs(spec)
        .map(|pair| {
            pair.map_err(|bad| match bad {
                crate::spec::Bad::NotPair(item) => {
                    Error::invalid(what, format!("{item:?} is not NAME=VALUE (e.g. {example})"))
                }
                crate::spec::Bad::Twice(k) => {
                    Error::invalid(what, format!("{k} is given twice (in {spec:?})"))
                }
            })
        })
        .collect()
}

impl Draw {
    /// `NAME=MIN..MAX,…` (e.g. `length=0.3..0.8`), or `standard` ([`STANDARD_DRAW`]); each
    /// bound within [`Params::set`]'s range, MIN ≤ MAX.
    pub fn parse(spec: &str) -> Result<Self> {
        const WHAT: &str = "physics-draw";
        let spec = if spec.trim() == "standard" {
            STANDARD_DRAW
        } else {
            spec
        };
        let mut d = Self::default();
        for (name, range) in items(spec, WHAT, "length=0.3..0.8")? {
            let i = index(name, WHAT)?;
            let (lo, hi) = range.split_once("..").ok_or_else(|| {
                Error::invalid(
                    WHAT,
                    format!("{name} = {range:?} is not a range MIN..MAX (e.g. 0.3..0.8)"),
                )
            })?;
            let (lo, hi) = (
                checked(name, number(name, lo, WHAT)?, WHAT)?,
                checked(name, number(name, hi, WHAT)?, WHAT)?,
            );
            if lo > hi {
                return Err(Error::invalid(
                    WHAT,
                    format!(
                        "{name}: the range's minimum {} is above its maximum {}",
                        shown(lo),
                        shown(hi)
                    ),
                ));
            }
            d.ranges[i] = Some((lo, hi));
        }
        if d.ranges.iter().all(Option::is_none) {
            return Err(Error::invalid(
                WHAT,
                format!("{spec:?} draws nothing (e.g. standard, or length=0.3..0.8)"),
            ));
        }
        Ok(d)
    }

    /// As [`Draw::parse`] reads it.
    pub fn spec(&self) -> String {
        let mut out = Vec::new();
        for (name, r) in Params::NAMES.iter().zip(self.ranges) {
            if let Some((lo, hi)) = r {
                out.push(format!("{name}={}..{}", shown(lo), shown(hi)));
            }
        }
        out.join(",")
    }

    /// `base` with each drawn parameter drawn from `rng` (in [`Params::NAMES`]' order).
    fn apply(&self, mut base: Params, rng: &mut impl Rng) -> Params {
        for (name, r) in Params::NAMES.iter().zip(self.ranges) {
            if let Some((lo, hi)) = r {
                let v = if hi > lo {
                    rng.random_range(lo..=hi)
                } else {
                    lo
                };
                // within the bounds parse checked, so set cannot refuse it
                let _ = base.set(name, v);
            }
        }
        base
    }
}

impl Change {
    /// `step=N,NAME=VALUE,…` (e.g. `step=250,length=0.75`): N in 1..500, each value within
    /// [`Params::set`]'s range.
    pub fn parse(spec: &str) -> Result<Self> {
        const WHAT: &str = "plant-change";
        let mut step = None;
        let mut set = [None; 5];
        for (name, v) in items(spec, WHAT, "step=250,length=0.75")? {
            if name == "step" {
                let n: u32 = v.parse().map_err(|_| {
                    Error::invalid(WHAT, format!("step = {v:?} is not a whole number of steps"))
                })?;
                if !(1..crate::env::MAX_EPISODE_STEPS).contains(&n) {
                    return Err(Error::invalid(
                        WHAT,
                        format!(
                            "step = {n} is outside 1..{} (an episode's steps)",
                            crate::env::MAX_EPISODE_STEPS - 1
                        ),
                    ));
                }
                step = Some(n);
            } else {
                set[index(name, WHAT)?] = Some(checked(name, number(name, v, WHAT)?, WHAT)?);
            }
        }
        let step = step.ok_or_else(|| {
            Error::invalid(
                WHAT,
                format!("{spec:?} has no step= (e.g. step=250,length=0.75)"),
            )
        })?;
        if set.iter().all(Option::is_none) {
            return Err(Error::invalid(
                WHAT,
                format!("{spec:?} changes no parameter (e.g. step=250,length=0.75)"),
            ));
        }
        Ok(Self { step, set })
    }

    /// As [`Change::parse`] reads it.
    pub fn spec(&self) -> String {
        let mut out = vec![format!("step={}", self.step)];
        for (name, v) in Params::NAMES.iter().zip(self.set) {
            if let Some(v) = v {
                out.push(format!("{name}={}", shown(v)));
            }
        }
        out.join(",")
    }

    fn apply(&self, mut p: Params) -> Params {
        for (name, v) in Params::NAMES.iter().zip(self.set) {
            if let Some(v) = v {
                let _ = p.set(name, v);
            }
        }
        p
    }
}

impl Plant {
    /// The physics of the episode with seed `seed` at its start (drawn from the seed's plant
    /// stream when drawn).
    pub fn episode(&self, seed: u64) -> Params {
        match &self.draw {
            Some(d) => d.apply(self.base, &mut stream(seed, Stream::Plant)),
            None => self.base,
        }
    }

    /// The physics at step `step` of an episode that started with `start`.
    pub fn at(&self, start: Params, step: u32) -> Params {
        match &self.change {
            Some(c) if step >= c.step => c.apply(start),
            _ => start,
        }
    }

    /// The plant of three specs as the command line, the simulator's parameters and a bag
    /// write them: the physics over Gymnasium's ([`Params::parse`]), the draw and the change
    /// (each empty: none).
    pub fn from_specs(physics: &str, draw: &str, change: &str) -> Result<Self> {
        let (draw, change) = (draw.trim(), change.trim());
        Ok(Self {
            base: Params::parse(physics)?,
            draw: (!draw.is_empty()).then(|| Draw::parse(draw)).transpose()?,
            change: (!change.is_empty())
                .then(|| Change::parse(change))
                .transpose()?,
        })
    }

    /// Whether every episode runs on CartPole-v1's own physics.
    pub fn is_gymnasium(&self) -> bool {
        self.draw.is_none() && self.change.is_none() && self.base == Params::GYMNASIUM
    }

    /// What differs from CartPole-v1, for a heading (empty: nothing).
    pub fn describe(&self) -> String {
        let mut out = Vec::new();
        if self.base != Params::GYMNASIUM {
            out.push(format!("physics {}", self.base.spec()));
        }
        if let Some(d) = &self.draw {
            out.push(format!("physics drawn per episode from {}", d.spec()));
        }
        if let Some(c) = &self.change {
            out.push(format!("plant change {}", c.spec()));
        }
        out.join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drawn_physics_stay_in_their_ranges_and_differ_per_episode() {
        let plant = Plant {
            draw: Some(Draw::parse("standard").unwrap()),
            ..Plant::default()
        };
        let ps: Vec<Params> = (0..200).map(|s| plant.episode(s)).collect();
        for p in &ps {
            assert!((0.3..=0.8).contains(&p.length), "{p:?}");
            assert!((0.5..=2.0).contains(&p.masscart), "{p:?}");
            assert!((0.05..=0.2).contains(&p.masspole), "{p:?}");
            assert!((8.0..=12.0).contains(&p.force_mag), "{p:?}");
            assert_eq!(p.gravity, 9.8);
        }
        assert_ne!(ps[0], ps[1]);
        assert_eq!(plant.episode(7), ps[7], "seeded");
        let short = ps.iter().filter(|p| p.length < 0.4).count();
        assert!((20..80).contains(&short), "{short} of 200 below 0.4 m");
        let standard = Draw::parse(STANDARD_DRAW).unwrap();
        assert_eq!(Draw::parse(&standard.spec()).unwrap(), standard);
    }

    #[test]
    fn a_change_takes_effect_at_its_step() {
        let c = Change::parse("step=250,length=0.75").unwrap();
        let plant = Plant {
            change: Some(c),
            ..Plant::default()
        };
        let start = plant.episode(3);
        assert_eq!(plant.at(start, 249), Params::GYMNASIUM);
        assert_eq!(plant.at(start, 250).length, 0.75);
        assert_eq!(c.spec(), "step=250,length=0.75");
    }

    #[test]
    fn bad_ranges_and_changes_are_refused_by_name() {
        for (bad, says) in [
            ("length=0.8..0.3", "minimum 0.8 is above its maximum 0.3"),
            ("length=-1..0.5", "length = -1 is outside"),
            ("masscart=0..2", "masscart = 0 is outside"),
            ("length=0.3", "not a range"),
            ("mass=1..2", "unknown parameter \"mass\""),
            ("length=a..1", "is not a number"),
            ("", "draws nothing"),
            ("length=0.3..0.4,length=0.5..0.6", "given twice"),
        ] {
            let e = Draw::parse(bad).unwrap_err().to_string();
            assert!(e.contains("physics-draw") && e.contains(says), "{bad}: {e}");
            assert!(!e.contains("invalid physics:"), "named once: {e}");
        }
        for (bad, says) in [
            ("length=0.75", "no step="),
            ("step=250", "changes no parameter"),
            ("step=0,length=0.75", "outside 1..499"),
            ("step=600,length=0.75", "outside 1..499"),
            ("step=-3,length=0.75", "not a whole number"),
            ("step=250,masspole=0", "masspole = 0 is outside"),
            ("step=250,length=inf", "outside"),
        ] {
            let e = Change::parse(bad).unwrap_err().to_string();
            assert!(e.contains("plant-change") && e.contains(says), "{bad}: {e}");
        }
    }
}
