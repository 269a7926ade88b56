//! `[experiment]`: the run's name (its folder under results/) and the seed every random
//! stream is derived from.
//!
//! | key | default | |
//! |---|---|---|
//! | `name` | the config file's stem | letters, digits, `-`, `_`; names the run folder |
//! | `seed` | 5 | the paper code's seed |

use super::diagnostics::{Checker, S, dflt};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RawExperiment {
    pub name: S<String>,
    pub seed: S<u64>,
}

impl RawExperiment {
    pub(super) fn resolve(&mut self, stem: &str) {
        dflt(&mut self.name, stem.to_string());
        dflt(&mut self.seed, 5);
    }

    /// (name, seed).
    pub(super) fn validate(&self, checker: &mut Checker) -> (String, u64) {
        let name = checker
            .get(&self.name, "experiment.name")
            .map(|s| s.get_ref().clone())
            .unwrap_or_default();
        if let Some(s) = &self.name
            && (name.is_empty() || name.contains(['/', '\\']) || name == "." || name == "..")
        {
            checker.push(
                Some(s.span()),
                "experiment.name",
                format!("{name:?} cannot name a folder"),
                Some("use letters, digits, '-' and '_'"),
            );
        }
        let seed = checker
            .get(&self.seed, "experiment.seed")
            .map_or(0, |s| *s.get_ref());
        (name, seed)
    }
}
