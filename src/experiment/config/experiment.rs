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
pub(crate) struct RawExperiment {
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
        if let (Some(s), Err(why)) = (&self.name, check_name(&name)) {
            // A zero span: the name was not written, it is the file's stem.
            let from_file = s.span() == (0..0);
            checker.push(
                (!from_file).then(|| s.span()),
                "experiment.name",
                if from_file {
                    format!("{name:?} (taken from the file name) cannot name a folder: {why}")
                } else {
                    format!("{name:?} cannot name a folder: {why}")
                },
                Some(if from_file {
                    "set [experiment] name = \"…\" in the config, or rename the file"
                } else {
                    "use letters, digits, '-', '_', '.' and '+' (not first), at most 100"
                }),
            );
        }
        let seed = checker
            .get(&self.seed, "experiment.seed")
            .map_or(0, |s| *s.get_ref());
        (name, seed)
    }
}

/// Whether `name` can be a single path component rpb creates (an experiment's run folder, a
/// compare label, a sweep point): ASCII letters, digits, `-`, `_`, `.`, `+`, not starting
/// with `.`, 1 to 100 characters. Names from configs and checkpoints pass this before they
/// become paths.
pub(crate) fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("it is empty".into());
    }
    if name.len() > 100 {
        return Err(format!("it has {} characters (at most 100)", name.len()));
    }
    if name.starts_with('.') {
        return Err("it starts with '.'".into());
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || "-_.+".contains(*c)))
    {
        return Err(format!("it contains {c:?}"));
    }
    Ok(())
}
