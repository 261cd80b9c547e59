//! The simulator's ROS parameters: its clock, period and seeds, read-only (`ros2 param
//! get/describe` shows them, a set is refused), and its plant — `physics`, `physics_draw`,
//! `plant_change` — settable, from the next episode on (`ros2 param set /ipiv/sim
//! physics_draw length=0.3..0.8`), each refused with what is wrong. A bag records their
//! declaration and changes on `/parameter_events`, so it says what plant ran.

use std::sync::{Arc, Mutex};

use crate::env::Plant;
use crate::error::Result;
use crate::ros::framework::parameter_services::{self, ParameterServices, Refusal, Spec};
use crate::ros::nodes::sim_clock::Clock;

/// Applies one change of the plant's parameters to `cur`, or says why it is refused.
pub fn set_plant(
    cur: &Plant,
    name: &str,
    value: &ros2_client::ParameterValue,
) -> std::result::Result<Plant, Refusal> {
    use crate::env::plant::{Change, Draw};
    let ros2_client::ParameterValue::String(spec) = value else {
        return Err(Refusal::WrongType {
            name: name.into(),
            given: format!("{value:?}"),
            expected: "a string".into(),
        });
    };
    let refused = |e: crate::error::Error| Refusal::NotASpec {
        name: name.into(),
        cause: std::sync::Arc::new(e),
    };
    let spec = spec.trim();
    Ok(match name {
        "physics" => Plant {
            base: crate::env::Params::parse(spec).map_err(refused)?,
            ..*cur
        },
        "physics_draw" => Plant {
            draw: (!spec.is_empty())
                .then(|| Draw::parse(spec))
                .transpose()
                .map_err(refused)?,
            ..*cur
        },
        "plant_change" => Plant {
            change: (!spec.is_empty())
                .then(|| Change::parse(spec))
                .transpose()
                .map_err(refused)?,
            ..*cur
        },
        _ => return Err(Refusal::ReadOnly { name: name.into() }),
    })
}

/// The simulator's parameters; the plant's, when set, go into `plant` (the node runs them
/// from its next episode on).
pub fn serve(
    node: &mut ros2_client::Node,
    clock: Clock,
    plant: Arc<Mutex<Plant>>,
    seed_base: u64,
) -> Result<ParameterServices> {
    let physics = plant.lock().map(|p| *p).unwrap_or_else(|p| *p.into_inner());
    use ros2_client::ParameterValue::{Integer, String as Text};
    let ms = i64::try_from(clock.period().as_millis()).unwrap_or(i64::MAX);
    let specs =
        vec![
        Spec::new("clock", Text(clock.name().into()), "How the simulator advances").read_only(),
        Spec::new(
            "period_ms",
            Integer(ms),
            "Real time: the step period; lockstep: how often a state nobody answered is re-sent",
        )
        .read_only(),
        Spec::new(
            "physics",
            Text(physics.base.spec()),
            "The plant's constants over Gymnasium's (model mismatch when not empty), from the next episode on",
        )
        .constraints("NAME=VALUE,... over gravity, masscart, masspole, length, force_mag"),
        Spec::new(
            "seed_base",
            // a seed past i64's range shows as its two's complement (ROS integers are i64)
            Integer(seed_base as i64),
            "Episode k starts from seed seed_base + k (its start state, noise and drawn physics)",
        )
        .read_only(),
        Spec::new(
            "physics_draw",
            Text(physics.draw.map(|d| d.spec()).unwrap_or_default()),
            "Physics drawn per episode, NAME=MIN..MAX,... or standard (empty: not drawn), from the next episode on",
        )
        .constraints("NAME=MIN..MAX,... with min <= max, each within a tenth to ten times Gymnasium's value"),
        Spec::new(
            "plant_change",
            Text(physics.change.map(|c| c.spec()).unwrap_or_default()),
            "The plant's change during an episode, step=N,NAME=VALUE,... (empty: none), from the next episode on",
        )
        .constraints("step=N (1 to 499),NAME=VALUE,..."),
    ];
    parameter_services::serve(
        node,
        specs,
        parameter_services::folding(plant, set_plant, |p: &Plant| {
            tracing::info!("plant from the next episode on: {}", p.describe())
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use ros2_client::ParameterValue::{Integer, String as Text};

    /// Each plant parameter takes its spec and changes only itself; a bad one is refused with
    /// the parameter's name and what is wrong, as on the command line; the others are
    /// read-only.
    #[test]
    fn the_plant_parameters_are_checked_and_named() {
        let p = Plant::default();
        let drawn = set_plant(&p, "physics_draw", &Text("length=0.3..0.8".into())).unwrap();
        assert_eq!(drawn.draw.unwrap().spec(), "length=0.3..0.8");
        assert_eq!((drawn.base, drawn.change), (p.base, None));
        let changed = set_plant(&drawn, "plant_change", &Text("step=250,length=0.75".into()));
        assert_eq!(changed.unwrap().draw, drawn.draw);
        let cleared = set_plant(&drawn, "physics_draw", &Text(String::new())).unwrap();
        assert_eq!(cleared.draw, None);
        for (name, spec, says) in [
            ("physics_draw", "length=0.8..0.3", "length"),
            ("physics_draw", "masspole=-0.1..0.1", "masspole"),
            ("physics", "masscart=0", "masscart"),
            ("physics", "length=-1", "length"),
            ("plant_change", "step=500,length=0.75", "step"),
            ("plant_change", "step=250,mass=1", "mass"),
        ] {
            let e = set_plant(&p, name, &Text(spec.into())).unwrap_err();
            // the spec's own error, kept, under the parameter's name
            assert!(
                matches!(&e, Refusal::NotASpec { name: n, cause } if n == name && cause.to_string().contains(says)),
                "{name}={spec}: {e:?}"
            );
            assert!(
                e.to_string().starts_with(&format!("parameter {name}: ")),
                "{e}"
            );
        }
        let e = set_plant(&p, "physics", &Integer(1)).unwrap_err();
        assert!(
            matches!(&e, Refusal::WrongType { expected, .. } if expected == "a string"),
            "{e:?}"
        );
        let e = set_plant(&p, "seed_base", &Text("1".into())).unwrap_err();
        assert_eq!(
            e,
            Refusal::ReadOnly {
                name: "seed_base".into()
            }
        );
    }
}
