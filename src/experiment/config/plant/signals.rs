//! `[plant] state_names`, `state_units`, `output_names`, `output_units`, `input_names`,
//! `input_units`: the names and units of the plant's signals ([`SignalNames`]), for every
//! kind. Each is a list of strings, one per component of x (n), y (p) or u (m), in order;
//! a key not given keeps the kind's default ([`crate::experiment::signals`]). An equations
//! plant names its states and inputs with `states` and `inputs` already, so it has the unit
//! keys and `output_names` (its outputs are expressions; by default their text) but not
//! `state_names` or `input_names`.
//!
//! Refused (exit 2, at the key or the entry): a list of the wrong length, an empty or
//! repeated name. Units may be empty (dimensionless, or not given). The keys are written to
//! the run's `config.toml` only when given: they label outputs and never change a result.

use super::{RawPlant, equations::Strings};
use crate::core::plant::{BuiltinPlant, Plant};
use crate::experiment::config::diagnostics::Checker;
use crate::experiment::signals::{KindSignals, Signal, SignalNames};

/// The keys, in the order of [`SignalNames`]' fields, with the kinds that have each.
pub(super) const KEYS: [(&str, &[&str]); 6] = [
    ("state_names", &["robots", "linear", "pendulum"]),
    (
        "state_units",
        &["robots", "linear", "pendulum", "equations"],
    ),
    (
        "output_names",
        &["robots", "linear", "pendulum", "equations"],
    ),
    (
        "output_units",
        &["robots", "linear", "pendulum", "equations"],
    ),
    ("input_names", &["robots", "linear", "pendulum"]),
    (
        "input_units",
        &["robots", "linear", "pendulum", "equations"],
    ),
];

/// The number of inputs of a built plant.
fn input_count(plant: &BuiltinPlant, raw: &RawPlant) -> usize {
    match plant {
        BuiltinPlant::Robots(r) => 2 * r.agents(),
        BuiltinPlant::Linear(l) => l.dims().1,
        BuiltinPlant::Pendulum(p) => p.reference_dim(),
        BuiltinPlant::Equations(_) => raw.inputs.as_ref().map_or(0, |v| v.get_ref().len()),
    }
}

fn texts(v: &Strings) -> Vec<String> {
    v.as_ref()
        .map(|s| s.get_ref().iter().map(|e| e.get_ref().clone()).collect())
        .unwrap_or_default()
}

/// The kind's default names of a built plant.
fn defaults(plant: &BuiltinPlant, raw: &RawPlant) -> SignalNames {
    let m = input_count(plant, raw);
    match plant {
        BuiltinPlant::Robots(r) => {
            SignalNames::defaults(KindSignals::Robots { agents: r.agents() })
        }
        BuiltinPlant::Pendulum(p) => SignalNames::defaults(KindSignals::Pendulum {
            links: p.reference_dim(),
        }),
        BuiltinPlant::Linear(l) => {
            let (n, _, p) = l.dims();
            SignalNames::defaults(KindSignals::Linear { n, p, m })
        }
        BuiltinPlant::Equations(_) => {
            let (states, outputs, inputs) =
                (texts(&raw.states), texts(&raw.outputs), texts(&raw.inputs));
            SignalNames::defaults(KindSignals::Equations {
                states: &states,
                outputs: &outputs,
                inputs: &inputs,
            })
        }
    }
}

/// One list key: `count` strings; names non-empty and distinct. Replaces the name or unit
/// of each entry of `signals` when the key is given and right.
fn apply(
    checker: &mut Checker,
    v: &Strings,
    key: &str,
    what: &str,
    signals: &mut [Signal],
    names: bool,
) {
    let Some(list) = v.as_ref() else { return };
    let count = signals.len();
    let entries = list.get_ref();
    let key = format!("plant.{key}");
    if entries.len() != count {
        checker.push(
            Some(list.span()),
            &key,
            format!(
                "has {} entries, expected {count}: one per {what}, in order",
                entries.len()
            ),
            Some(&format!(
                "give {count} strings, e.g. [{}]",
                signals
                    .iter()
                    .map(|s| format!("{:?}", if names { &s.name } else { &s.unit }))
                    .collect::<Vec<_>>()
                    .join(", ")
            )),
        );
        return;
    }
    let mut ok = true;
    if names {
        for (i, e) in entries.iter().enumerate() {
            let name = e.get_ref();
            if name.trim().is_empty() {
                checker.push(
                    Some(e.span()),
                    &format!("{key}[{i}]"),
                    "is empty, expected a name",
                    Some("every component needs a name; leave the key out for the defaults"),
                );
                ok = false;
            } else if let Some(j) = entries[..i].iter().position(|f| f.get_ref() == name) {
                checker.push(
                    Some(e.span()),
                    &format!("{key}[{i}]"),
                    format!("is {name:?}, the name of entry {j} too"),
                    Some("give every component its own name"),
                );
                ok = false;
            }
        }
    }
    if ok {
        for (s, e) in signals.iter_mut().zip(entries) {
            if names {
                s.name = e.get_ref().clone();
            } else {
                s.unit = e.get_ref().clone();
            }
        }
    }
}

/// The signal names of a built plant: the kind's defaults with the keys given applied;
/// problems go to `checker`. (A key of a kind that lacks it is refused with the other
/// foreign keys.)
pub(crate) fn validate(checker: &mut Checker, raw: &RawPlant, plant: &BuiltinPlant) -> SignalNames {
    let mut s = defaults(plant, raw);
    let equations = matches!(plant, BuiltinPlant::Equations(_));
    if !equations {
        apply(
            checker,
            &raw.state_names,
            "state_names",
            "state component",
            &mut s.states,
            true,
        );
        apply(
            checker,
            &raw.input_names,
            "input_names",
            "input",
            &mut s.inputs,
            true,
        );
    }
    apply(
        checker,
        &raw.state_units,
        "state_units",
        "state component",
        &mut s.states,
        false,
    );
    apply(
        checker,
        &raw.output_names,
        "output_names",
        "tracked output",
        &mut s.outputs,
        true,
    );
    apply(
        checker,
        &raw.output_units,
        "output_units",
        "tracked output",
        &mut s.outputs,
        false,
    );
    apply(
        checker,
        &raw.input_units,
        "input_units",
        "input",
        &mut s.inputs,
        false,
    );
    s
}
