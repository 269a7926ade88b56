//! `cargo bench`: the numerical core on the paper's sizes (REN n = l = 8, MLP 12→15→20→14→4,
//! T = 100), one thread. Prints the median (and min–max) time per call.

use rpb::core::controller::{ControllerGrads, Variant};
use rpb::core::optim::{Adam, AdamConfig};
use rpb::experiment::bench::cases::{Problem, forward_rollout, gradient_rollout, training_step};
use rpb::experiment::bench::timing::measure;
use std::time::Duration;

fn main() {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build_global()
        .expect("thread pool");
    let p = Problem::paper(Variant::Rpb, 100, 64, 1);
    print!("{}", rpb::experiment::bench::kernels_line());
    let (warm, sample, reps) = (Duration::from_millis(300), Duration::from_millis(100), 21);
    println!(
        "{:<38} {:>12} {:>12} {:>12}",
        "case (1 thread, T = 100)", "median", "min", "max"
    );
    let row = |name: &str, f: &mut dyn FnMut()| {
        let t = measure(f, warm, sample, reps);
        println!(
            "{name:<38} {:>9.1} µs {:>9.1} µs {:>9.1} µs",
            t.median * 1e6,
            t.min * 1e6,
            t.max * 1e6
        );
    };
    row("forward rollout", &mut forward_rollout(&p));
    row("rollout + gradient", &mut gradient_rollout(&p));
    row("training step, batch 5", &mut training_step(&p, 5));
    row("training step, batch 64", &mut training_step(&p, 64));
    // The serial parts of a step (what two threads cannot share), one by one: the 8 block
    // gradients of a batch of 64 are summed, pulled back and applied.
    let c = &p.controller;
    let compiled = c.compile();
    let blocks: Vec<ControllerGrads> = (0..8).map(|_| ControllerGrads::zeros(c)).collect();
    let mut total = ControllerGrads::zeros(c);
    let mut params = c.flat_params();
    let grad = vec![1e-3; params.len()];
    let mut adam = Adam::new(AdamConfig::default(), params.len());
    row("serial: compile the controller", &mut || {
        std::hint::black_box(c.compile());
    });
    row("serial: sum 8 block gradients", &mut || {
        total.fill_zero();
        for g in &blocks {
            total.add(g);
        }
        std::hint::black_box(&total);
    });
    row("serial: pull back to the parameters", &mut || {
        std::hint::black_box(total.to_flat(c, &compiled));
    });
    row("serial: Adam update", &mut || {
        adam.update(&mut params, &grad, 1e-9);
        std::hint::black_box(&params);
    });
}
