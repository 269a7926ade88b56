//! `rpb bench` and `cargo bench`: the benchmark suite on a config's problem (or the paper's
//! sizes), as a table and `bench.csv`. The timing primitive is [`timing`], the cases are
//! [`cases`].

pub mod cases;
pub mod equations;
pub mod timing;

use crate::core::controller::{Controller, ControllerSpec, Variant};
use crate::core::lanes::Kernels;
use crate::core::rng::Rng;
use crate::experiment::config::Experiment;
use crate::experiment::scenario::{SetKind, scenario_set};
use cases::{
    Problem, counted_flops, forward_rollout, gradient_block8, gradient_rollout, m1_counterpart,
    train_step, trainer, training_step,
};
use std::time::Duration;
use timing::{Timing, measure};

/// A problem plus the batch size of a training epoch.
pub struct Suite {
    pub problem: Problem,
    pub batch_size: usize,
    pub label: String,
    /// The config's number of epochs (for the training-time estimate of a config's epoch).
    pub epochs: usize,
    /// The problem's controller with the other choice of M1's inputs (the reference-aware M1
    /// next to the default), from the same seed, and its label: the training step and the
    /// one-thread epoch run on it too. `None` for the base controller alone.
    pub m1_counterpart: Option<(String, Controller)>,
}

/// `configs/mountain.toml`, built into rpb: `rpb bench` times its epoch too.
pub(crate) const MOUNTAIN_TOML: &str = include_str!("../../../configs/mountain.toml");

impl Suite {
    /// The paper's sizes (REN n = l = 8, MLP 12→15→20→14→4, T = 100) on 256 corridor
    /// scenarios, epochs in batches of 64.
    pub fn paper_default() -> Self {
        Suite {
            problem: Problem::paper(Variant::Rpb, 100, 256, 1),
            batch_size: 64,
            label: "paper sizes".into(),
            epochs: 1,
            // Problem::paper draws its controller first from the seed's generator.
            m1_counterpart: m1_counterpart(
                &ControllerSpec::paper(Variant::Rpb),
                8,
                4,
                &mut Rng::seed_from_u64(1),
            ),
        }
    }

    /// The mountain range config (the paper's second experiment: 2000 training rollouts,
    /// batch 50, 600 epochs), as built into rpb.
    pub fn mountain() -> Self {
        let exp = Experiment::from_str(
            MOUNTAIN_TOML,
            "configs/mountain.toml (built in)",
            "mountain",
        )
        .expect("the built-in mountain config is valid");
        Self::from_experiment(&exp).expect("the built-in mountain config has a training set")
    }

    /// A config's plant, loss, controller architecture, horizon, training set and batch size.
    pub(crate) fn from_experiment(exp: &Experiment) -> Result<Self, String> {
        let scenarios = scenario_set(&exp.data, exp.seed, SetKind::Train)?;
        let spec: ControllerSpec = exp.controller.clone();
        let controller = Controller::random(
            &spec,
            exp.state_dim(),
            exp.reference_dim(),
            &mut Rng::derived(exp.seed, "init"),
        );
        Ok(Suite {
            problem: Problem {
                plant: exp.plant.clone(),
                loss: exp.loss.clone(),
                controller,
                scenarios,
                horizon: exp.data.horizon,
            },
            batch_size: exp.training.batch_size,
            label: exp.name.clone(),
            epochs: exp.training.epochs,
            m1_counterpart: m1_counterpart(
                &spec,
                exp.state_dim(),
                exp.reference_dim(),
                &mut Rng::derived(exp.seed, "init"),
            ),
        })
    }
}

/// One row of the report.
pub struct Row {
    pub case: String,
    pub threads: usize,
    pub timing: Timing,
    /// Rollouts per second where it applies.
    pub throughput: Option<f64>,
    /// Counted GFLOP/s ([`cases::counted_flops`]) where the case computes gradients.
    pub gflops: Option<f64>,
    /// The build of the kernels that ran ([`Kernels::active`]).
    pub kernels: Kernels,
}

/// Two independent one-thread workers side by side, each running `reps` epochs on its own
/// trainer: the throughput two threads could reach on this machine if nothing were shared
/// but the hardware. Returns (seconds for both to finish, rollouts done).
fn two_independent_workers(p: &Problem, batch: usize, reps: usize) -> (f64, usize) {
    let start = std::time::Instant::now();
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .build()
                    .expect("thread pool");
                pool.install(|| {
                    let mut epoch = one_epoch(p, batch);
                    for _ in 0..reps {
                        epoch();
                    }
                });
            });
        }
    });
    (start.elapsed().as_secs_f64(), 2 * reps * p.scenarios.len())
}

/// One epoch: training steps over all scenarios in chunks of `batch`.
fn one_epoch(p: &Problem, batch: usize) -> impl FnMut() + '_ {
    let mut t = trainer(p);
    move || {
        for chunk in p.scenarios.chunks(batch) {
            train_step(&mut t, p, chunk);
        }
    }
}

/// An epoch's case name, with a prefix naming the config when it is not the suite's own.
fn epoch_case(s: &Suite, prefix: &str) -> String {
    format!(
        "{prefix}epoch: {} rollouts, batch {}",
        s.problem.scenarios.len(),
        s.batch_size
    )
}

/// Median epoch times over `reps` epochs on one thread, then on all threads (the current
/// rayon pool) when that is more than one (`--threads 1` gives the one row, not a repeat).
fn epoch_timings(s: &Suite, reps: usize, one: &rayon::ThreadPool) -> Vec<(usize, Timing)> {
    let epoch = || one_epoch(&s.problem, s.batch_size);
    let t1 = one.install(|| measure(epoch(), Duration::ZERO, Duration::ZERO, reps));
    let all = rayon::current_num_threads();
    if all == 1 {
        return vec![(1, t1)];
    }
    let tn = measure(epoch(), Duration::ZERO, Duration::ZERO, reps);
    vec![(1, t1), (all, tn)]
}

/// The epoch of another config (`rpb bench` without a config adds the built-in mountain
/// range): its rows at one and at all threads, named `"{label} epoch: …"`.
pub fn run_epochs(s: &Suite, label: &str) -> Vec<Row> {
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let flops = counted_flops(&s.problem);
    let n = s.problem.scenarios.len();
    epoch_timings(s, 3, &one)
        .into_iter()
        .map(|(threads, timing)| Row {
            case: epoch_case(s, &format!("{label} ")),
            threads,
            throughput: Some(n as f64 / timing.median),
            gflops: Some(n as f64 * flops / timing.median / 1e9),
            timing,
            kernels: Kernels::active(),
        })
        .collect()
}

/// What the epoch rows of [`run_epochs`] say about training the whole config: its epochs at
/// the all-threads median (an estimate: the epochs alone, no validation or checkpoints).
pub fn epochs_summary(s: &Suite, label: &str, rows: &[Row]) -> String {
    let Some(r) = rows.iter().rev().find(|r| r.case.starts_with(label)) else {
        return String::new();
    };
    format!(
        "{label}: {} epochs at the {}-thread median ≈ {:.1} s of training (an estimate: \
         epochs only, without validation and checkpoints)\n",
        s.epochs,
        r.threads,
        s.epochs as f64 * r.timing.median
    )
}

/// Runs every case: single-thread latencies, then epoch throughput at 1 and at all threads.
pub fn run_all(s: &Suite) -> Vec<Row> {
    let p = &s.problem;
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("thread pool");
    let all_threads = rayon::current_num_threads();
    let (warm, sample, reps) = (Duration::from_millis(300), Duration::from_millis(100), 15);
    let mut rows = Vec::new();
    let flops = counted_flops(p);
    let mut push = |case: String, threads: usize, timing: Timing, rollouts: Option<usize>| {
        let grad = !case.starts_with("forward");
        rows.push(Row {
            case,
            threads,
            timing,
            throughput: rollouts.map(|n| n as f64 / timing.median),
            gflops: rollouts
                .filter(|_| grad)
                .map(|n| n as f64 * flops / timing.median / 1e9),
            kernels: Kernels::active(),
        });
    };
    let t = one.install(|| measure(forward_rollout(p), warm, sample, reps));
    push(
        format!("forward rollout (T = {})", p.horizon),
        1,
        t,
        Some(1),
    );
    let t = one.install(|| measure(gradient_rollout(p), warm, sample, reps));
    push(
        format!("rollout + gradient (T = {})", p.horizon),
        1,
        t,
        Some(1),
    );
    let t = one.install(|| measure(gradient_block8(p), warm, sample, reps));
    push(
        format!("lockstep 8 + gradients (T = {})", p.horizon),
        1,
        t,
        Some(8),
    );
    for b in [5usize, 64] {
        if b <= p.scenarios.len() {
            let t = one.install(|| measure(training_step(p, b), warm, sample, reps));
            push(format!("training step, batch {b}"), 1, t, Some(b));
        }
    }
    let epoch_reps = 5;
    for (threads, timing) in epoch_timings(s, epoch_reps, &one) {
        push(epoch_case(s, ""), threads, timing, Some(p.scenarios.len()));
    }
    if all_threads >= 2 {
        // The same epochs as two independent one-thread workers: the machine's own limit for
        // two threads (vCPUs may share execution units).
        let (secs, rollouts) = two_independent_workers(p, s.batch_size, epoch_reps);
        let per = secs / (rollouts / p.scenarios.len()) as f64 * 2.0;
        let timing = Timing {
            median: per,
            min: per,
            max: per,
            repeats: epoch_reps,
        };
        push(
            "2 independent workers, an epoch each".to_string(),
            2,
            timing,
            Some(2 * p.scenarios.len()),
        );
    }
    // The same epoch with a disturbance at every step: M2's input never repeats, so every
    // step evaluates it (what the lockstep kernels alone give).
    let disturbed = p.with_disturbances(0.01, 2);
    let t = one.install(|| {
        measure(
            one_epoch(&disturbed, s.batch_size),
            Duration::ZERO,
            Duration::ZERO,
            epoch_reps,
        )
    });
    let n = disturbed.scenarios.len();
    rows.push(Row {
        case: format!("{}, a disturbance every step", epoch_case(s, "")),
        threads: 1,
        throughput: Some(n as f64 / t.median),
        gflops: Some(n as f64 * counted_flops(&disturbed) / t.median / 1e9),
        timing: t,
        kernels: Kernels::active(),
    });
    // The same training steps and one-thread epoch with the other choice of M1's inputs
    // (the reference-aware M1 next to the default): the same plant, loss and scenarios.
    if let Some((label, controller)) = &s.m1_counterpart {
        let q = p.with_controller(controller.clone());
        let flops = counted_flops(&q);
        let mut push = |case: String, timing: Timing, rollouts: usize| {
            rows.push(Row {
                case,
                threads: 1,
                throughput: Some(rollouts as f64 / timing.median),
                gflops: Some(rollouts as f64 * flops / timing.median / 1e9),
                kernels: Kernels::active(),
                timing,
            })
        };
        for b in [5usize, 64] {
            if b <= q.scenarios.len() {
                let t = one.install(|| measure(training_step(&q, b), warm, sample, reps));
                push(format!("training step, batch {b}, {label}"), t, b);
            }
        }
        let t = one.install(|| {
            measure(
                one_epoch(&q, s.batch_size),
                Duration::ZERO,
                Duration::ZERO,
                epoch_reps,
            )
        });
        push(
            format!("{}, {label}", epoch_case(s, "")),
            t,
            q.scenarios.len(),
        );
    }
    rows
}

/// The rows of [`table`] alone, aligned with its header.
pub(crate) fn table_rows(rows: &[Row]) -> String {
    let unit = |x: f64| {
        if x < 1e-3 {
            format!("{:.1} µs", x * 1e6)
        } else {
            format!("{:.2} ms", x * 1e3)
        }
    };
    let mut out = String::new();
    for r in rows {
        out.push_str(&format!(
            "{:<56} {:>7} {:>12} {:>26} {:>12} {:>9}\n",
            r.case,
            r.threads,
            unit(r.timing.median),
            format!("[{} – {}]", unit(r.timing.min), unit(r.timing.max)),
            r.throughput.map_or(String::new(), |t| format!("{t:.0}")),
            r.gflops.map_or(String::new(), |g| format!("{g:.1}"))
        ));
    }
    out
}

/// The report as an aligned text table, with the parallel speed-up.
pub fn table(s: &Suite, rows: &[Row]) -> String {
    let mut out = format!(
        "rpb bench — {} (median of repeats; min–max in brackets)\n",
        s.label
    );
    out.push_str(&kernels_line());
    out.push_str(&format!(
        "{:<56} {:>7} {:>12} {:>26} {:>12} {:>9}\n",
        "case", "threads", "median", "[min – max]", "rollouts/s", "GFLOP/s"
    ));
    out.push_str(&table_rows(rows));
    let epoch = |threads: usize| {
        rows.iter()
            .find(|r| r.case.starts_with("epoch") && r.threads == threads)
            .and_then(|r| r.throughput)
    };
    let limit = rows
        .iter()
        .find(|r| r.case.starts_with("2 independent"))
        .and_then(|r| r.throughput);
    if let Some(one) = epoch(1)
        && let Some(t) = rows
            .iter()
            .rev()
            .find(|r| r.case.starts_with("epoch") && r.threads > 1)
    {
        let many = t.throughput.unwrap_or(0.0);
        out.push_str(&format!(
            "epoch throughput, {} threads vs 1: {:.2}×",
            t.threads,
            many / one
        ));
        if let Some(lim) = limit {
            out.push_str(&format!(
                "; two independent 1-thread workers reach {:.2}× (this machine's limit), so the \
                 epoch gets {:.0} % of it",
                lim / one,
                100.0 * (many / one) / (lim / one)
            ));
        }
        out.push('\n');
    }
    out.push_str(&format!(
        "counted FLOPs per rollout with gradient: {:.3} M (the controller's multiply-adds: forward, \
         VJP, gradient sums)\n",
        counted_flops(&s.problem) / 1e6
    ));
    out
}

/// Which build of the kernels runs, how it was chosen, and how to force another.
pub fn kernels_line() -> String {
    let k = Kernels::active();
    let how = match std::env::var(crate::core::lanes::kernels::ENV) {
        Ok(v) if !v.trim().is_empty() && v.trim() != "auto" => {
            format!(
                "forced by {}={}",
                crate::core::lanes::kernels::ENV,
                v.trim()
            )
        }
        _ => format!(
            "the widest this CPU runs; {}=generic|avx2|avx512 forces one",
            crate::core::lanes::kernels::ENV
        ),
    };
    format!("kernels: {k} ({how})\n")
}

/// The columns of bench.csv.
pub const BENCH_COLUMNS: [&str; 9] = [
    "case",
    "threads",
    "median_s",
    "min_s",
    "max_s",
    "repeats",
    "rollouts_per_s",
    "counted_gflop_per_s",
    "kernels",
];

/// Whether `bytes` are a bench.csv rpb wrote (so that it may replace them): today's header,
/// or that of earlier versions (without the kernels column, or also without the GFLOP/s
/// column; each a prefix of today's).
pub fn is_bench_csv(bytes: &[u8]) -> bool {
    bytes.starts_with(BENCH_COLUMNS[..7].join(",").as_bytes())
}

/// bench.csv: one row per case.
pub fn csv_bytes(rows: &[Row]) -> anyhow::Result<Vec<u8>> {
    use crate::experiment::text::num;
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(BENCH_COLUMNS)?;
    for r in rows {
        w.write_record([
            r.case.clone(),
            r.threads.to_string(),
            num(r.timing.median),
            num(r.timing.min),
            num(r.timing.max),
            r.timing.repeats.to_string(),
            r.throughput.map_or(String::new(), num),
            r.gflops.map_or(String::new(), num),
            r.kernels.name().to_string(),
        ])?;
    }
    w.into_inner().map_err(|e| anyhow::anyhow!("csv: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bench's second controller is the suite's own with the other choice of M1's inputs:
    /// reference-aware next to the paper's default (M1's input grows by the reference's
    /// dimension, nothing else changes), ŵ alone next to a reference-aware config, none for
    /// the base controller.
    #[test]
    fn the_m1_counterpart_flips_the_reference_change_and_nothing_else() {
        let s = Suite::paper_default();
        let own = &s.problem.controller;
        let (label, other) = s.m1_counterpart.as_ref().expect("rPB has an M1");
        assert_eq!(label, "reference-aware M1");
        assert!(!own.m1_inputs.reference_change && other.m1_inputs.reference_change);
        let dims = |c: &Controller| c.compile().ren.as_ref().unwrap().dims();
        let (a, b) = (dims(own), dims(other));
        assert_eq!(
            (a.input + 4, a.output, a.state, a.nl),
            (b.input, b.output, b.state, b.nl)
        );
        assert_eq!(
            own.mlp.as_ref().unwrap().widths(),
            other.mlp.as_ref().unwrap().widths()
        );
        let mut aware = ControllerSpec::paper(Variant::Bpb);
        aware.m1_inputs.reference_change = true;
        let mut rng = Rng::seed_from_u64(3);
        let (label, back) = m1_counterpart(&aware, 8, 4, &mut rng).unwrap();
        assert_eq!(label, "M1 on ŵ alone");
        assert!(!back.m1_inputs.reference_change);
        let base = ControllerSpec::paper(Variant::Base);
        assert!(m1_counterpart(&base, 8, 4, &mut rng).is_none());
    }

    /// The built-in mountain config is the paper's second experiment at its sizes, and the
    /// training-time estimate is its epochs times the all-threads epoch median.
    #[test]
    fn the_mountain_epoch_is_the_configs_and_its_estimate_counts_every_epoch() {
        let m = Suite::mountain();
        assert_eq!(m.problem.scenarios.len(), 2000);
        assert_eq!((m.batch_size, m.epochs, m.problem.horizon), (50, 600, 100));
        assert_eq!(m.label, "mountain");
        let row = |threads, median| Row {
            case: "mountain config epoch: 2000 rollouts, batch 50".into(),
            threads,
            timing: Timing {
                median,
                min: median,
                max: median,
                repeats: 3,
            },
            throughput: None,
            gflops: None,
            kernels: Kernels::Generic,
        };
        let rows = [row(1, 0.2), row(2, 0.125)];
        let s = epochs_summary(&m, "mountain config", &rows);
        assert!(
            s.starts_with("mountain config: 600 epochs at the 2-thread median ≈ 75.0 s"),
            "{s}"
        );
        assert!(s.contains("an estimate"), "{s}");
        assert_eq!(epochs_summary(&m, "corridor", &rows), "");
    }
}
