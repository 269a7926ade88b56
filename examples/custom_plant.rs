//! A plant that is not one of rpb's built-in kinds, trained through the library into a run
//! folder the command line reads: a cart with viscous and (smoothed) Coulomb friction under
//! PI-D position control, whose speed must stay below a limit.
//!
//!   p⁺ = p + h q,   q⁺ = q + (h/m)(F − b q − F_c tanh(q/ε)),
//!   v⁺ = v + (r + δ − p),   F = −k_p p − k_d q − k_i v⁺.
//!
//! Only the dynamics are written, once, over any scalar type ([`GenericPlant`]); [`Derived`]
//! traces them into a tape that gives the exact vector–Jacobian product (no derivative is
//! written by hand) and runs the lockstep blocks. At rest the friction vanishes, so the
//! integrator holds p = r for any constant r: the base controller tracks, and rPB keeps that
//! for any parameters.
//!
//! The data, loss and training settings are examples/custom_plant.toml's, which also
//! describes the same cart as equations: the command line cannot run this program's Rust,
//! so `rpb eval`, `rpb compare` and `rpb plot` rebuild the plant from that description, and
//! [`train_plant`] checks that it agrees with the Rust plant before training. Run with
//! `cargo run --release --example custom_plant`; it writes the run folder
//! `runs/custom_plant` (replacing an earlier one of that name, which only rpb writes), then
//!
//! ```text
//! rpb eval custom_plant && rpb compare base custom_plant && rpb plot runs/compare_custom_plant
//! ```
//!
//! evaluates it, compares it with the base controller and draws the two.

use rpb::core::plant::{Derived, GenericPlant, Scalar};
use rpb::experiment::io::layout::runs_root;
use rpb::prelude::*;

struct Cart {
    h: f64,
    mass: f64,
    b: f64,
    coulomb: f64,
    eps: f64,
    gains: [f64; 3], // k_p, k_d, k_i
}

impl GenericPlant for Cart {
    fn state_dim(&self) -> usize {
        2
    }
    fn controller_dim(&self) -> usize {
        1
    }
    fn reference_dim(&self) -> usize {
        1
    }
    fn tracked(&self) -> Vec<usize> {
        vec![0]
    }
    fn velocities(&self) -> Vec<usize> {
        vec![1]
    }
    fn step<S: Scalar>(&self, x: &[S], v: &[S], d: &[S], r: &[S], xn: &mut [S], vn: &mut [S]) {
        let [kp, kd, ki] = self.gains;
        vn[0] = v[0] + (r[0] + d[0] - x[0]);
        let force = -(x[0] * kp) - x[1] * kd - vn[0] * ki;
        let friction = x[1] * self.b + (x[1] / self.eps).tanh() * self.coulomb;
        xn[0] = x[0] + x[1] * self.h;
        xn[1] = x[1] + (force - friction) * (self.h / self.mass);
    }
}

fn main() -> anyhow::Result<()> {
    let cart = Derived::new(&Cart {
        h: 0.02,
        mass: 1.0,
        b: 0.5,
        coulomb: 0.3,
        eps: 0.05,
        gains: [49.0, 10.5, -1.5],
    });
    let report = check_vjp(&cart, &VjpCheck::default())?;
    println!(
        "VJP vs central differences: worst relative error {:.1e}",
        report.worst_relative_error
    );

    // The settings, and the cart as equations for the command line.
    let exp = Experiment::from_str(
        include_str!("custom_plant.toml"),
        "examples/custom_plant.toml",
        "custom_plant",
    )?;
    let opts = TrainOptions {
        out: runs_root().join(&exp.name),
        resume: false,
        force: true,
        quiet: true,
    };
    let run = train_plant(&exp, &cart, &opts)?;
    println!(
        "trained {} epochs in {:.1} s into {}: best validation loss {:.4} at epoch {}",
        run.epochs,
        run.wall_seconds,
        run.out.display(),
        run.best_val_loss,
        run.best_epoch
    );

    // The base controller and the best trained one on the test set, on the Rust plant.
    let best = Checkpoint::load(&run.out.join("best.json"))?;
    let test_set = scenario_set(&exp.data, exp.seed, SetKind::Test).map_err(anyhow::Error::msg)?;
    let settings = EvalSettings {
        target_tolerance: exp.data.target_tolerance,
        time_step: exp.plant.time_step(),
    };
    for (name, controller) in [("base", Controller::base()), ("rpb", best.controller)] {
        let (m, _) = evaluate_plant(
            &cart,
            &cart,
            &controller,
            &exp.loss,
            &test_set,
            exp.data.horizon,
            exp.data.eval_horizon,
            0,
            &settings,
        );
        // A diverged rollout leaves the statistics undefined: an error, never a number.
        if m.non_finite_rollouts > 0 {
            anyhow::bail!("{name}: {} rollouts diverged", m.non_finite_rollouts);
        }
        let defined = |v: Option<f64>| v.expect("every rollout is finite");
        println!(
            "{name:>4}: loss {:.4}, speed-limit violations {} steps in {} of {} rollouts (max excess {:.3} m/s), tracking error after {} steps {:.1e}, |δ| {:.1e}",
            defined(m.mean_loss),
            m.limit_violations.unwrap_or(0),
            m.rollouts_with_violation.unwrap_or(0),
            m.scenarios,
            m.max_limit_violation.unwrap_or(0.0),
            m.eval_horizon,
            defined(m.max_extended_tracking_error),
            defined(m.extended_max_abs_delta)
        );
    }
    println!(
        "next: rpb eval {0} && rpb compare base {0} && rpb plot {1}",
        exp.name,
        runs_root().join(format!("compare_{}", exp.name)).display()
    );
    Ok(())
}
