//! The names and units of a plant's signals — the components of its state x, of its
//! tracked output y (and so of the reference r and the offset δ, which have y's units) and of
//! its input u — as `[plant] state_names`, `state_units`, `output_names`, `output_units`,
//! `input_names`, `input_units` give them, or the defaults of the plant's kind
//! ([`SignalNames::defaults`]). They label figures, tables and the long-format CSVs; they
//! never enter a computation.
//!
//! | kind | states | outputs | inputs |
//! |---|---|---|---|
//! | robots | `px<i>`, `py<i>` [m], `vx<i>`, `vy<i>` [m/s] per robot i | `px<i>`, `py<i>` [m] | `Fx<i>`, `Fy<i>` [N] |
//! | pendulum | `θ<i>` [rad], `ω<i>` [rad/s] per link i | `θ<i>` [rad] | `τ<i>` [N·m] |
//! | linear | `x0`, `x1`, … | `y0`, … | `u0`, … (no units) |
//! | equations | the `states` | the `outputs` as written | the `inputs` (no units) |

use serde::{Deserialize, Serialize};

/// One signal component: its name and unit (empty: none given, or dimensionless).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Signal {
    pub name: String,
    pub unit: String,
}

impl Signal {
    pub fn new(name: impl Into<String>, unit: impl Into<String>) -> Self {
        Signal {
            name: name.into(),
            unit: unit.into(),
        }
    }

    /// `name [unit]`, or the name alone without a unit.
    pub fn label(&self) -> String {
        with_unit(&self.name, &self.unit)
    }
}

/// `text [unit]`, or `text` alone for an empty unit.
pub fn with_unit(text: &str, unit: &str) -> String {
    if unit.is_empty() {
        text.to_string()
    } else {
        format!("{text} [{unit}]")
    }
}

/// The names and units of every component of x, y and u, in order.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SignalNames {
    pub states: Vec<Signal>,
    pub outputs: Vec<Signal>,
    pub inputs: Vec<Signal>,
}

/// The plant kinds' own names, before a config's keys replace them.
pub(crate) enum KindSignals<'a> {
    Robots {
        agents: usize,
    },
    Pendulum {
        links: usize,
    },
    Linear {
        n: usize,
        p: usize,
        m: usize,
    },
    Equations {
        states: &'a [String],
        outputs: &'a [String],
        inputs: &'a [String],
    },
}

impl SignalNames {
    /// `x0…`, `y0…`, `u0…` without units: a plant rpb knows nothing of (a user's own
    /// [`crate::core::plant::Plant`]).
    pub fn numbered(states: usize, outputs: usize, inputs: usize) -> Self {
        let list = |prefix: &str, n: usize| {
            (0..n)
                .map(|i| Signal::new(format!("{prefix}{i}"), ""))
                .collect()
        };
        SignalNames {
            states: list("x", states),
            outputs: list("y", outputs),
            inputs: list("u", inputs),
        }
    }

    /// The defaults of a kind (the module's table).
    pub(crate) fn defaults(kind: KindSignals) -> Self {
        // Each part (name, unit) once per agent or link: px0, py0, vx0, vy0, px1, …
        let repeated = |count: usize, parts: &[(&str, &str)]| -> Vec<Signal> {
            (0..count)
                .flat_map(|i| {
                    parts
                        .iter()
                        .map(move |(n, u)| Signal::new(format!("{n}{i}"), *u))
                })
                .collect()
        };
        match kind {
            KindSignals::Robots { agents } => SignalNames {
                states: repeated(
                    agents,
                    &[("px", "m"), ("py", "m"), ("vx", "m/s"), ("vy", "m/s")],
                ),
                outputs: repeated(agents, &[("px", "m"), ("py", "m")]),
                inputs: repeated(agents, &[("Fx", "N"), ("Fy", "N")]),
            },
            KindSignals::Pendulum { links } => SignalNames {
                states: repeated(links, &[("θ", "rad"), ("ω", "rad/s")]),
                outputs: repeated(links, &[("θ", "rad")]),
                inputs: repeated(links, &[("τ", "N·m")]),
            },
            KindSignals::Linear { n, p, m } => Self::numbered(n, p, m),
            KindSignals::Equations {
                states,
                outputs,
                inputs,
            } => {
                let plain = |names: &[String]| names.iter().map(|n| Signal::new(n, "")).collect();
                SignalNames {
                    states: plain(states),
                    outputs: plain(outputs),
                    inputs: plain(inputs),
                }
            }
        }
    }

    /// The unit every output shares (that of r, δ and the tracking error), or `None` when
    /// they differ.
    pub fn output_unit(&self) -> Option<&str> {
        let first = self.outputs.first()?.unit.as_str();
        self.outputs
            .iter()
            .all(|s| s.unit == first)
            .then_some(first)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kinds_name_their_signals_in_state_order() {
        let r = SignalNames::defaults(KindSignals::Robots { agents: 2 });
        let names: Vec<String> = r.states.iter().map(Signal::label).collect();
        assert_eq!(
            names,
            [
                "px0 [m]",
                "py0 [m]",
                "vx0 [m/s]",
                "vy0 [m/s]",
                "px1 [m]",
                "py1 [m]",
                "vx1 [m/s]",
                "vy1 [m/s]"
            ]
        );
        assert_eq!(r.outputs.len(), 4);
        assert_eq!(r.inputs[3], Signal::new("Fy1", "N"));
        assert_eq!(r.output_unit(), Some("m"));
        let p = SignalNames::defaults(KindSignals::Pendulum { links: 1 });
        assert_eq!(
            p.states,
            [Signal::new("θ0", "rad"), Signal::new("ω0", "rad/s")]
        );
        assert_eq!(p.inputs, [Signal::new("τ0", "N·m")]);
        let l = SignalNames::defaults(KindSignals::Linear { n: 2, p: 1, m: 1 });
        assert_eq!(l, SignalNames::numbered(2, 1, 1));
        assert_eq!(l.outputs[0].label(), "y0");
        let mixed = SignalNames {
            outputs: vec![Signal::new("p", "m"), Signal::new("θ", "rad")],
            ..SignalNames::default()
        };
        assert_eq!(mixed.output_unit(), None);
    }
}
