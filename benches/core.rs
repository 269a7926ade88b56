//! `cargo bench`: the numerical core on the paper's sizes (REN n = l = 8, MLP 12→15→20→14→4,
//! T = 100), one thread. Prints the median (and min–max) time per call.

use rpb::core::controller::Variant;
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
        "{:<34} {:>12} {:>12} {:>12}",
        "case (1 thread, T = 100)", "median", "min", "max"
    );
    let row = |name: &str, f: &mut dyn FnMut()| {
        let t = measure(f, warm, sample, reps);
        println!(
            "{name:<34} {:>9.1} µs {:>9.1} µs {:>9.1} µs",
            t.median * 1e6,
            t.min * 1e6,
            t.max * 1e6
        );
    };
    row("forward rollout", &mut forward_rollout(&p));
    row("rollout + gradient", &mut gradient_rollout(&p));
    row("training step, batch 5", &mut training_step(&p, 5));
    row("training step, batch 64", &mut training_step(&p, 64));
}
