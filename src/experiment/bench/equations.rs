//! The equations plants' benchmark cases of `rpb bench` (without a CONFIG): a training step of the paper's
//! robots written as equations (`configs/corridor_equations.toml`) beside the same step on
//! the built-in robots (`configs/corridor.toml`), and the cart-pole's plant step and VJP
//! (`configs/cartpole_equations.toml`) on a lockstep block of 8 and on one rollout.

use super::Row;
use super::Suite;
use super::cases::training_step;
use super::timing::{Timing, measure};
use crate::core::lanes::{Kernels, Lane};
use crate::core::plant::Plant;
use crate::experiment::config::Experiment;
use std::time::Duration;

const CORRIDOR: &str = include_str!("../../../configs/corridor.toml");
const CORRIDOR_EQUATIONS: &str = include_str!("../../../configs/corridor_equations.toml");
const CARTPOLE: &str = include_str!("../../../configs/cartpole_equations.toml");

fn experiment(text: &str, name: &str) -> Experiment {
    Experiment::from_str(text, &format!("configs/{name}.toml (built in)"), name)
        .expect("a shipped config is valid")
}

/// The rows (one thread each), timed as [`super::run_all`] times its cases.
pub fn rows() -> Vec<Row> {
    let (warm, sample, reps) = (Duration::from_millis(300), Duration::from_millis(100), 15);
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let mut rows = Vec::new();
    let row = |case: String, timing: Timing, rollouts: Option<usize>| Row {
        case,
        threads: 1,
        throughput: rollouts.map(|n| n as f64 / timing.median),
        gflops: None,
        timing,
        kernels: Kernels::active(),
    };
    // The two steps measured in turn, repeat by repeat, so that their ratio is fair on a
    // machine whose speed drifts.
    let names = ["corridor", "corridor_equations"];
    let suites = [CORRIDOR, CORRIDOR_EQUATIONS]
        .into_iter()
        .zip(names)
        .map(|(text, name)| {
            Suite::from_experiment(&experiment(text, name)).expect("a training set")
        })
        .collect::<Vec<_>>();
    let steps = suites
        .iter()
        .map(|s| {
            super::case(
                &one,
                Duration::from_millis(20),
                training_step(&s.problem, 5),
            )
        })
        .collect();
    for ((_, t), name) in super::interleaved(steps, 3 * reps).into_iter().zip(names) {
        rows.push(row(format!("{name}: training step, batch 5"), t, Some(5)));
    }
    let cart = experiment(CARTPOLE, "cartpole_equations").plant;
    let (nx, nv, nr) = (
        cart.state_dim(),
        cart.controller_dim(),
        cart.reference_dim(),
    );
    let fill =
        |n: usize, a: f64| -> Vec<Lane<8>> { (0..n).map(|i| [a + 0.01 * i as f64; 8]).collect() };
    let (x, v, d, r) = (fill(nx, 0.05), fill(nv, 0.1), fill(nr, 0.0), fill(nr, 1.0));
    let (mut xn, mut vn) = (fill(nx, 0.0), fill(nv, 0.0));
    let t = one.install(|| {
        measure(
            || {
                cart.step_lanes::<8>(&x, &v, &d, &r, &mut xn, &mut vn, &mut []);
                std::hint::black_box(&xn);
            },
            warm,
            sample,
            reps,
        )
    });
    rows.push(row(
        "cart-pole (equations, RK4 × 2): plant step, 8 lanes".into(),
        t,
        Some(8),
    ));
    let (gx1, gv1) = (fill(nx, 1.0), fill(nv, 1.0));
    let (mut gx, mut gv, mut gd) = (fill(nx, 0.0), fill(nv, 0.0), fill(nr, 0.0));
    let t = one.install(|| {
        measure(
            || {
                cart.step_vjp_lanes::<8>(
                    &x,
                    &v,
                    &d,
                    &r,
                    &[],
                    &gx1,
                    &gv1,
                    &mut gx,
                    &mut gv,
                    &mut gd,
                );
                std::hint::black_box(&gx);
            },
            warm,
            sample,
            reps,
        )
    });
    rows.push(row(
        "cart-pole (equations, RK4 × 2): step VJP, 8 lanes".into(),
        t,
        Some(8),
    ));
    let (x1, v1, d1, r1) = (vec![0.05; nx], vec![0.1; nv], vec![0.0; nr], vec![1.0; nr]);
    let (mut xo, mut vo) = (vec![0.0; nx], vec![0.0; nv]);
    let t = one.install(|| {
        measure(
            || {
                cart.step(&x1, &v1, &d1, &r1, &mut xo, &mut vo);
                std::hint::black_box(&xo);
            },
            warm,
            sample,
            reps,
        )
    });
    rows.push(row(
        "cart-pole (equations, RK4 × 2): plant step, 1 rollout".into(),
        t,
        Some(1),
    ));
    rows
}
