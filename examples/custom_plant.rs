//! A plant that is not one of rpb's built-in kinds, trained and evaluated through the
//! library: a cart with viscous and (smoothed) Coulomb friction under PI-D position control,
//! whose speed must stay below a limit.
//!
//!   p⁺ = p + h q,   q⁺ = q + (h/m)(F − b q − F_c tanh(q/ε)),
//!   v⁺ = v + (r + δ − p),   F = −k_p p − k_d q − k_i v⁺.
//!
//! Only the dynamics are written, once, over any scalar type ([`GenericPlant`]); [`Derived`]
//! traces them into a tape that gives the exact vector–Jacobian product (no derivative is
//! written by hand) and runs the lockstep blocks. At rest the friction vanishes, so the
//! integrator holds p = r for any constant r: the base controller tracks, and rPB keeps that
//! for any parameters. Run with `cargo run --release --example custom_plant`; it writes
//! metrics and trajectories to `target/custom_plant/` (`rpb plot target/custom_plant` draws
//! them).

use rpb::core::controller::{Controller, ControllerSpec, Variant};
use rpb::core::loss::{LossConfig, StateLimit};
use rpb::core::plant::check::{VjpCheck, check_vjp};
use rpb::core::plant::{Derived, GenericPlant, Plant, Scalar};
use rpb::core::rng::Rng;
use rpb::core::rollout::Scenario;
use rpb::experiment::eval::{EvalSettings, evaluate_plant};
use rpb::experiment::io::schema::{write_metrics, write_signal_rollouts};
use rpb::experiment::train::{FitOptions, fit};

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
    let h = 0.02;
    let cart = Derived::new(&Cart {
        h,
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

    // Start somewhere in [−1, 1], go to a set-point in [0.5, 1.5], never faster than 2 m/s.
    let mut rng = Rng::seed_from_u64(7);
    let mut draw = |n: usize| -> Vec<Scenario> {
        (0..n)
            .map(|_| {
                Scenario::constant(
                    vec![rng.uniform_in(-1.0, 1.0), 0.0],
                    vec![rng.uniform_in(0.5, 1.5)],
                )
            })
            .collect()
    };
    let (train_set, test_set) = (draw(64), draw(200));
    let mut loss = LossConfig::quadratic(10.0, 0.1, 1e-3);
    loss.limits.push(StateLimit {
        state: 1,
        min: Some(-2.0),
        max: Some(2.0),
        weight: 1000.0,
        margin: 0.0,
    });

    let spec = ControllerSpec::paper(Variant::Rpb);
    let untrained = Controller::random(
        &spec,
        cart.state_dim(),
        cart.reference_dim(),
        &mut Rng::seed_from_u64(1),
    );
    let horizon = 150;
    let options = FitOptions {
        epochs: 100,
        batch_size: 8,
        ..FitOptions::default()
    };
    let (trained, curve) = fit(
        &cart, &cart, &loss, untrained, &train_set, horizon, &options,
    )
    .map_err(|d| anyhow::anyhow!("training diverged: {}", d.what))?;
    println!(
        "training loss {:.4} → {:.4}",
        curve[0].total(),
        curve[curve.len() - 1].total()
    );

    let settings = EvalSettings {
        target_tolerance: 0.01,
        time_step: h,
    };
    let out = std::path::Path::new("target/custom_plant");
    std::fs::create_dir_all(out)?;
    for (name, controller) in [("base", Controller::base()), ("rpb", trained)] {
        let (m, trs) = evaluate_plant(
            &cart,
            &cart,
            &controller,
            &loss,
            &test_set,
            horizon,
            4 * horizon,
            5,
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
        let dir = out.join(name);
        std::fs::create_dir_all(&dir)?;
        write_metrics(&dir, &m)?;
        write_signal_rollouts(&dir, "", &cart, h, &loss, &trs, 8)?;
    }
    println!("wrote {}/base and {}/rpb", out.display(), out.display());
    Ok(())
}
