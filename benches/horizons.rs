//! `cargo bench --bench horizons`: what a step costs as the horizon T grows, on one thread.
//! The paper's sizes (REN n = l = 8, MLP 12→15→20→14→4, 256 rollouts in batches of 64), at
//! T = 25 … 200, without and with a disturbance at every step (M2 then evaluated at every
//! step). A block of 8 rollouts keeps every step on its tape for the backward sweep, so the
//! tape grows with T; the table gives its size next to the time per rollout and step, to show
//! what a tape larger than a core's L2 cache costs. All cases are timed in turn, repeat by
//! repeat, so that a drift of the machine's speed falls on all alike.

use rpb::core::controller::Variant;
use rpb::core::rollout::Tape;
use rpb::experiment::bench::cases::Problem;
use rpb::experiment::bench::one_epoch;
use rpb::experiment::bench::timing::{Seconds, measure_interleaved, timed_on};
use std::time::Duration;

const HORIZONS: [usize; 6] = [25, 50, 75, 100, 150, 200];
const LANES: usize = 8;
const BATCH: usize = 64;

fn main() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    print!("{}", rpb::experiment::bench::kernels_line());
    let problems: Vec<(usize, &str, Problem)> = HORIZONS
        .iter()
        .flat_map(|&t| {
            let plain = Problem::paper(Variant::Rpb, t, 256, 1);
            let disturbed = plain.with_disturbances(0.01, 2);
            [(t, "plain", plain), (t, "disturbed", disturbed)]
        })
        .collect();
    let mut cases: Vec<Box<dyn FnMut() -> Seconds + '_>> = problems
        .iter()
        .map(|(_, _, p)| Box::new(timed_on(&pool, Duration::ZERO, one_epoch(p, BATCH))) as Box<_>)
        .collect();
    let mut refs: Vec<&mut dyn FnMut() -> Seconds> =
        cases.iter_mut().map(|c| c.as_mut() as _).collect();
    let timings = measure_interleaved(&mut refs, 31);
    println!(
        "{:>5} {:>10} {:>16} {:>22} {:>22}",
        "T", "case", "tape of 8 (MiB)", "ns per rollout-step", "[min – max]"
    );
    for ((t, name, p), timing) in problems.iter().zip(&timings) {
        let tape = Tape::new(&p.plant, &p.controller.compile(), *t, true, LANES);
        let per = |s: Seconds| s / (p.scenarios.len() * t) as f64 * 1e9;
        println!(
            "{t:>5} {name:>10} {:>16.2} {:>22.1} {:>13.1} – {:>6.1}",
            tape.step_bytes() as f64 / (1 << 20) as f64,
            per(timing.median),
            per(timing.min),
            per(timing.max)
        );
    }
}
