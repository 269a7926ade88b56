//! What a command would allocate, checked before it allocates: a config or a command line
//! asking for more memory than the machine has is bad input (exit 2, "would need N GiB"),
//! never an allocation abort.
//!
//! The estimates count the large buffers — parameters with their Adam state and gradient
//! copies, one rollout tape per worker thread, the scenario sets, the trajectories kept —
//! in u128 arithmetic (no overflow for absurd sizes), each named after the keys it comes
//! from so that the refusal says what to lower.

use crate::core::controller::{ControllerSpec, M1Kind, Variant};
use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};

/// Bytes per f64.
const F64: u128 = 8;

/// Named estimates of the large allocations of one command.
#[derive(Clone, Debug, Default)]
pub(crate) struct Budget {
    items: Vec<(String, u128)>,
}

impl Budget {
    fn add(&mut self, what: impl Into<String>, bytes: u128) {
        self.items.push((what.into(), bytes));
    }

    pub fn total(&self) -> u128 {
        self.items.iter().map(|(_, b)| b).sum()
    }

    /// Refused (exit 2) if the total exceeds `limit` bytes; the message names the largest
    /// items.
    pub fn check(&self, limit: u128, command: &str) -> Result<()> {
        let total = self.total();
        if total <= limit {
            return Ok(());
        }
        let mut items = self.items.clone();
        items.sort_by_key(|(_, b)| std::cmp::Reverse(*b));
        let largest: Vec<String> = items
            .iter()
            .take(3)
            .map(|(w, b)| format!("{w}: {}", gib(*b)))
            .collect();
        Err(Error::input(
            format!(
                "{command} would need {} of memory, more than this machine's {} ({})",
                gib(total),
                gib(limit),
                largest.join("; ")
            ),
            "lower the sizes named above",
        ))
    }
}

/// "12.3 GiB".
pub(crate) fn gib(bytes: u128) -> String {
    let g = bytes as f64 / (1u128 << 30) as f64;
    if g >= 1e6 {
        format!("{g:.2e} GiB")
    } else {
        format!("{g:.1} GiB")
    }
}

/// The number of free parameters of a controller of this architecture.
pub(crate) fn controller_params(
    spec: &ControllerSpec,
    state_dim: usize,
    reference_dim: usize,
) -> u128 {
    if spec.variant == Variant::Base {
        return 0;
    }
    let (n, l) = (spec.ren_state as u128, spec.ren_nl as u128);
    let (m, p) = (state_dim as u128, reference_dim as u128);
    let mut ren = (2 * n + l).pow(2) + n * n + n * m + p * n + p * l + l * m;
    ren += match spec.m1 {
        M1Kind::Contractive => p * m,
        M1Kind::Lipschitz => {
            let k = m.min(p);
            2 * k * k + m.abs_diff(p) * k
        }
    };
    let mlp = if spec.variant == Variant::Rpb {
        let mut widths = vec![m + p];
        widths.extend(spec.mlp_hidden.iter().map(|&w| w as u128));
        widths.push(p);
        widths.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    } else {
        0
    };
    ren + mlp
}

/// Per-step size of a rollout's tape (f64s): states, offsets, the REN and MLP records and
/// their cotangents.
fn tape_step(spec: &ControllerSpec, state_dim: usize, reference_dim: usize) -> u128 {
    let (nx, nr) = (state_dim as u128, reference_dim as u128);
    let (n, l) = (spec.ren_state as u128, spec.ren_nl as u128);
    let ren = (n + nx + l) + 2 * n + 2 * nr + l;
    let mlp: u128 = if spec.variant == Variant::Rpb {
        2 * (nx + nr + spec.mlp_hidden.iter().map(|&w| w as u128).sum::<u128>() + nr)
    } else {
        0
    };
    // x, v, δ, the plant's record, the loss gradients, ŵ.
    4 * nx + 4 * nr + ren + mlp
}

/// The memory a training run of `exp` would take with `threads` workers.
pub fn training(exp: &Experiment, threads: usize) -> Budget {
    let mut b = Budget::default();
    let (nx, nr) = (exp.state_dim(), exp.reference_dim());
    let params = controller_params(&exp.controller, nx, nr);
    let threads = threads.max(1) as u128;
    let c = &exp.controller;
    // Parameters, best copy, Adam's two moments, the gradient, and per worker a gradient
    // and the compiled copies (row- and column-major), plus the REN's H and its LU.
    b.add(
        "the controller's parameters (controller.ren_state, ren_nl, mlp_hidden)",
        params * F64 * (6 + 3 * threads)
            + (2 * c.ren_state as u128 + c.ren_nl as u128).pow(2) * F64 * 4,
    );
    b.add(
        "rollout tapes (data.horizon × the controller's sizes, per thread)",
        tape_step(c, nx, nr) * exp.data.horizon as u128 * F64 * threads,
    );
    let per_scenario = (nx + nr) as u128 * F64 + 64;
    let sets = exp.data.n_train as u128 + exp.data.n_validation as u128;
    b.add(
        "the training and validation sets (data.train, data.validation)",
        sets * per_scenario,
    );
    b
}

/// The memory an evaluation of `scenarios` test scenarios over `eval_horizon` steps would
/// take, keeping `keep` trajectories, with `threads` workers.
pub fn evaluation(
    exp: &Experiment,
    scenarios: usize,
    eval_horizon: usize,
    keep: usize,
    threads: usize,
) -> Budget {
    let mut b = Budget::default();
    let (nx, nr) = (exp.state_dim() as u128, exp.reference_dim() as u128);
    let nv = nr;
    // A trajectory records x, v, δ, r, ŵ and the loss terms per step; its vectors grow by
    // doubling, so up to twice that is allocated.
    let per_step = 2 * (2 * nx + nv + 2 * nr + 5) * F64;
    let recorded = (threads.max(1) + keep.min(scenarios)) as u128;
    b.add(
        "trajectories (--horizon / data.eval_horizon × --trajectories and threads)",
        recorded * eval_horizon as u128 * per_step,
    );
    b.add(
        "the test set (--scenarios / data.test)",
        scenarios as u128 * ((nx + nr) * F64 + 64 + 256),
    );
    b
}
