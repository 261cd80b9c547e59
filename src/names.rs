//! Enums that are named on the command line, in files and on the wire: each variant's name is
//! written once (strum's `IntoStaticStr`, with `VariantArray` listing them), and [`named_enum!`]
//! derives the rest from it — `name()`, `Display`, a `FromStr` whose error lists the choices,
//! and serde by the same names.

/// For an enum deriving `strum::IntoStaticStr` and `strum::VariantArray`: `name()`, `Display`,
/// `FromStr` (an unknown name is an [`crate::Error::Invalid`] naming `$field` and listing the
/// choices) and serde through the name.
macro_rules! named_enum {
    ($t:ty, $field:literal, $what:literal) => {
        impl $t {
            /// Its name on the command line, in files and on the wire.
            pub fn name(self) -> &'static str {
                self.into()
            }
        }

        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $t {
            type Err = $crate::error::Error;
            fn from_str(s: &str) -> $crate::error::Result<Self> {
                $crate::error::by_name(
                    <$t as strum::VariantArray>::VARIANTS,
                    <$t>::name,
                    s,
                    $field,
                    $what,
                )
            }
        }

        impl serde::Serialize for $t {
            fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }

        impl<'de> serde::Deserialize<'de> for $t {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let s = <String as serde::Deserialize>::deserialize(d)?;
                s.parse().map_err(serde::de::Error::custom)
            }
        }
    };
}

pub(crate) use named_enum;

#[cfg(test)]
mod tests {
    use crate::agent::selection::{Mode, Used};

    /// The names are a contract (command lines, checkpoints, bags, diagnostics): they read
    /// back through `FromStr` and serde, and an unknown one lists the choices.
    #[test]
    fn names_are_the_published_ones_and_read_back() {
        let modes: Vec<&str> = Mode::ALL.iter().map(|m| m.name()).collect();
        assert_eq!(
            modes,
            [
                "none",
                "rolling",
                "backup",
                "rolling+backup",
                "estimate",
                "filtered",
                "hybrid",
                "model-backup"
            ]
        );
        for &m in Mode::ALL {
            assert_eq!(m.name().parse::<Mode>().unwrap(), m);
            let json = serde_json::to_string(&m).unwrap();
            assert_eq!(json, format!("\"{m}\""));
            assert_eq!(serde_json::from_str::<Mode>(&json).unwrap(), m);
        }
        let used: Vec<&str> = <Used as strum::VariantArray>::VARIANTS
            .iter()
            .map(|u| u.name())
            .collect();
        assert_eq!(
            used,
            ["ipiv", "rolling", "backup", "vanilla", "estimate", "lqr", "rail"]
        );
        let e = "argmax".parse::<Mode>().unwrap_err().to_string();
        assert!(e.contains("mode") && e.contains("rolling+backup"), "{e}");
        assert!(serde_json::from_str::<Mode>("\"rolling_backup\"").is_err());
    }
}
