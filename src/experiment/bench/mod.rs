//! `rpb bench` and `cargo bench`: the benchmark suite on a config's problem (or the paper's
//! sizes), as a table and `bench.csv`. The timing primitive is [`timing`], the cases are
//! [`cases`].

pub mod cases;
pub mod equations;
pub mod host;
pub mod probe;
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
use timing::{Timing, measure, measure_interleaved, timed_on};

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

/// Thread pools of 1, 2, …, `max` threads: the thread counts the bench compares.
fn pools(max: usize) -> Vec<rayon::ThreadPool> {
    (1..=max.max(1)).map(pools_of).collect()
}

/// One epoch: training steps over all scenarios in chunks of `batch`.
pub fn one_epoch(p: &Problem, batch: usize) -> impl FnMut() + Send + '_ {
    let mut t = trainer(p);
    move || {
        for chunk in p.scenarios.chunks(batch) {
            train_step(&mut t, p, chunk);
        }
    }
}

/// Two independent one-thread workers side by side (`pair`: two one-thread pools), each
/// running an epoch on its own trainer from a common start: the seconds until both are done,
/// the time two threads take for an epoch each when nothing is shared but the hardware (this
/// machine's own limit for two threads: vCPUs may share execution units).
fn independent_workers<'a>(
    p: &'a Problem,
    batch: usize,
    pair: &'a [rayon::ThreadPool; 2],
) -> impl FnMut() -> timing::Seconds + 'a {
    let mut epochs = [one_epoch(p, batch), one_epoch(p, batch)];
    move || {
        let barrier = std::sync::Barrier::new(2);
        let run = |pool: &rayon::ThreadPool, epoch: &mut (dyn FnMut() + Send)| {
            pool.install(|| {
                barrier.wait();
                let t = std::time::Instant::now();
                epoch();
                t.elapsed().as_secs_f64()
            })
        };
        let [a, b] = &mut epochs;
        std::thread::scope(|scope| {
            let other = scope.spawn(|| run(&pair[1], b));
            let mine = run(&pair[0], a);
            mine.max(other.join().expect("an independent worker panicked"))
        })
    }
}

/// The row of the multiply-add probe ([`probe`]).
const PROBE_CASE: &str = "multiply-add probe (12 chains of full vectors)";

/// The case name of the epoch with a disturbance at every step.
fn disturbed_case(s: &Suite) -> String {
    format!("{}, a disturbance every step", epoch_case(s, ""))
}

/// An epoch's case name, with a prefix naming the config when it is not the suite's own.
fn epoch_case(s: &Suite, prefix: &str) -> String {
    format!(
        "{prefix}epoch: {} rollouts, batch {}",
        s.problem.scenarios.len(),
        s.batch_size
    )
}

/// The epoch of another config (`rpb bench` without a config adds the built-in mountain
/// range): its rows at one and at all threads of the current pool, named
/// `"{label} epoch: …"`, measured in turn.
pub fn run_epochs(s: &Suite, label: &str) -> Vec<Row> {
    let all = rayon::current_num_threads();
    // The pools of one and of all threads only (not every count between).
    let pools = if all > 1 {
        vec![pools_of(1), pools_of(all)]
    } else {
        vec![pools_of(1)]
    };
    let flops = counted_flops(&s.problem);
    let n = s.problem.scenarios.len();
    let cases = ends(&pools)
        .into_iter()
        .map(|pool| case(pool, Duration::ZERO, one_epoch(&s.problem, s.batch_size)))
        .collect();
    interleaved(cases, 5)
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

/// The pools of one and of all threads (the one pool when all is one).
fn ends(pools: &[rayon::ThreadPool]) -> Vec<&rayon::ThreadPool> {
    match pools {
        [one] => vec![one],
        [one, .., all] => vec![one, all],
        [] => Vec::new(),
    }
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

/// The case name of a training step timed beside its serial parts.
fn step_case(batch: usize) -> String {
    format!("training step, batch {batch}, beside its serial parts")
}

/// The case name of a training step's serial parts alone.
fn serial_case(batch: usize) -> String {
    format!("serial parts of a training step, batch {batch}")
}

/// What a training step on `batch` rollouts does outside its blocks (on the thread that runs
/// it): compile the controller, sum the blocks' gradients in order, pull the sum back to the
/// free parameters, take the Adam update.
fn serial_parts(p: &Problem, batch: usize) -> impl FnMut() + Send + '_ {
    use crate::core::controller::ControllerGrads;
    let units = crate::core::rollout::block_widths(batch).len();
    let per_block: Vec<ControllerGrads> = (0..units)
        .map(|_| ControllerGrads::zeros(&p.controller))
        .collect();
    let mut params = p.controller.flat_params();
    let mut adam =
        crate::core::optim::Adam::new(crate::core::optim::AdamConfig::default(), params.len());
    move || {
        let compiled = p.controller.compile();
        let mut total = ControllerGrads::zeros(&p.controller);
        for g in &per_block {
            total.add(g);
        }
        let grad = total.to_flat(&p.controller, &compiled);
        adam.update(&mut params, &grad, 1e-9);
        std::hint::black_box((&params, &compiled));
    }
}

/// Runs every case: single-thread latencies; the training steps at one and at all threads;
/// the epoch at every thread count from 1 to the current pool's, beside two independent
/// one-thread workers; the disturbed epoch at one and all threads; the step's blocks alone
/// (for its serial part); the other choice of M1's inputs. Cases compared with each other
/// are measured in turn, repeat by repeat.
pub fn run_all(s: &Suite) -> Vec<Row> {
    let p = &s.problem;
    let all_threads = rayon::current_num_threads();
    let pools = pools(all_threads);
    let one = &pools[0];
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
    let sample_of_steps = Duration::from_millis(20);
    for b in [5usize, 64] {
        if b <= p.scenarios.len() {
            let cases = ends(&pools)
                .into_iter()
                .map(|pool| case(pool, sample_of_steps, training_step(p, b)))
                .collect();
            for (threads, t) in interleaved(cases, 3 * reps) {
                push(format!("training step, batch {b}"), threads, t, Some(b));
            }
        }
    }
    let (epochs, workers) = epoch_scaling(s, &pools, 15);
    for (threads, t) in epochs {
        push(epoch_case(s, ""), threads, t, Some(p.scenarios.len()));
    }
    if let Some(t) = workers {
        push(
            "2 independent workers, an epoch each".to_string(),
            2,
            t,
            Some(2 * p.scenarios.len()),
        );
    }
    // The same epoch with a disturbance at every step: M2's input never repeats, so every
    // step evaluates it (what the lockstep kernels alone give); and the multiply-add probe in
    // turn with them, the roof their counted GFLOP/s is read against ([`probe`]).
    let disturbed = p.with_disturbances(0.01, 2);
    let n = disturbed.scenarios.len();
    let mut cases: Vec<Case<'_>> = ends(&pools)
        .into_iter()
        .map(|pool| case(pool, Duration::ZERO, one_epoch(&disturbed, s.batch_size)))
        .collect();
    let build = Kernels::active();
    cases.push(case(one, Duration::from_millis(20), move || {
        build.scope_unchecked(probe::run)
    }));
    let mut timings = interleaved(cases, 15);
    let (_, probe_timing) = timings.pop().expect("the probe's case");
    for (threads, t) in timings {
        rows.push(Row {
            case: disturbed_case(s),
            threads,
            throughput: Some(n as f64 / t.median),
            gflops: Some(n as f64 * counted_flops(&disturbed) / t.median / 1e9),
            timing: t,
            kernels: Kernels::active(),
        });
    }
    rows.push(Row {
        case: PROBE_CASE.to_string(),
        threads: 1,
        throughput: None,
        gflops: Some(probe::flops_per_run(build) / probe_timing.median / 1e9),
        timing: probe_timing,
        kernels: build,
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
                5,
            )
        });
        push(
            format!("{}, {label}", epoch_case(s, "")),
            t,
            q.scenarios.len(),
        );
    }
    // A training step at the epoch's batch size beside its serial parts alone, on one thread:
    // what the scaling model of [`table`] starts from.
    let b = s.batch_size.min(p.scenarios.len());
    let pair = vec![
        case(one, sample_of_steps, training_step(p, b)),
        case(one, sample_of_steps, serial_parts(p, b)),
    ];
    for ((_, timing), name) in interleaved(pair, 3 * reps)
        .into_iter()
        .zip([step_case(b), serial_case(b)])
    {
        rows.push(Row {
            case: name,
            threads: 1,
            throughput: None,
            gflops: None,
            kernels: Kernels::active(),
            timing,
        });
    }
    rows
}

/// A case of [`interleaved`]: its thread count and its timed run ([`timed_on`]).
type Case<'a> = (usize, Box<dyn FnMut() -> timing::Seconds + 'a>);

/// `f` on `pool` as a [`Case`], each sample about `sample` long.
fn case<'a>(
    pool: &'a rayon::ThreadPool,
    sample: Duration,
    f: impl FnMut() + Send + 'a,
) -> Case<'a> {
    (
        pool.current_num_threads(),
        Box::new(timed_on(pool, sample, f)),
    )
}

/// Cases measured in turn, repeat by repeat ([`measure_interleaved`]): each one's thread
/// count and timing, in order.
fn interleaved(mut cases: Vec<Case<'_>>, repeats: usize) -> Vec<(usize, Timing)> {
    let mut runs: Vec<&mut dyn FnMut() -> timing::Seconds> =
        cases.iter_mut().map(|(_, f)| f.as_mut() as _).collect();
    let timings = measure_interleaved(&mut runs, repeats);
    cases.iter().map(|(k, _)| *k).zip(timings).collect()
}

/// The epoch at every thread count of `pools` and, with two or more threads, as two
/// independent one-thread workers ([`independent_workers`]; its timing is the time for an
/// epoch each): all measured in turn, repeat by repeat, so that the ratios are fair on a
/// machine whose speed drifts.
fn epoch_scaling(
    s: &Suite,
    pools: &[rayon::ThreadPool],
    repeats: usize,
) -> (Vec<(usize, Timing)>, Option<Timing>) {
    let p = &s.problem;
    let pair = (pools.len() >= 2).then(|| [pools_of(1), pools_of(1)]);
    let mut cases: Vec<Case<'_>> = pools
        .iter()
        .map(|pool| case(pool, Duration::ZERO, one_epoch(p, s.batch_size)))
        .collect();
    if let Some(pair) = &pair {
        cases.push((2, Box::new(independent_workers(p, s.batch_size, pair))));
    }
    let mut timings = interleaved(cases, repeats);
    let workers = pair.map(|_| timings.pop().expect("the workers' case").1);
    (timings, workers)
}

/// A pool of `threads` threads.
fn pools_of(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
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
    out.push_str(&scaling_lines(s, rows));
    out.push_str(&format!(
        "counted FLOPs per rollout with gradient: {:.3} M (the controller's multiply-adds: forward, \
         VJP, gradient sums)\n",
        counted_flops(&s.problem) / 1e6
    ));
    out
}

/// The speed-up of a step on `p` threads by the scaling model: a step whose serial part is
/// the fraction `serial` of its one-thread time, the rest `units` equal units of which each
/// thread runs ⌈units/p⌉, on cores that do not slow each other. A model, not a measurement.
pub fn modelled_speedup(serial: f64, units: usize, p: usize) -> f64 {
    let units = units.max(1);
    let rounds = units.div_ceil(p.max(1)) as f64;
    1.0 / (serial + (1.0 - serial) * rounds / units as f64)
}

/// What the rows say about threads: the epoch's speed-up at each thread count against two
/// independent workers, every case's speed-up at all threads, the parallel units per step and
/// the measured serial part, and the model's speed-up on 16 and 64 cores (labelled as one).
fn scaling_lines(s: &Suite, rows: &[Row]) -> String {
    let mut out = String::new();
    let median = |case: &str, threads: usize| {
        rows.iter()
            .find(|r| r.case == case && r.threads == threads)
            .map(|r| r.timing.median)
    };
    let epoch = epoch_case(s, "");
    let Some(one) = median(&epoch, 1) else {
        return out;
    };
    let most = rows
        .iter()
        .filter(|r| r.case == epoch)
        .map(|r| r.threads)
        .max()
        .unwrap_or(1);
    if most > 1 {
        let speedups: Vec<String> = (2..=most)
            .filter_map(|k| median(&epoch, k).map(|t| format!("{k} threads {:.2}×", one / t)))
            .collect();
        out.push_str(&format!(
            "epoch speed-up over 1 thread: {}",
            speedups.join(", ")
        ));
        if let (Some(two), Some(workers)) = (
            median(&epoch, 2),
            median("2 independent workers, an epoch each", 2),
        ) {
            let limit = 2.0 * one / workers;
            out.push_str(&format!(
                "; two independent 1-thread workers reach {limit:.2}× (this machine's limit), so \
                 the epoch on 2 threads gets {:.0} % of it",
                100.0 * (one / two) / limit
            ));
        }
        out.push('\n');
        let mut compared: Vec<(String, f64)> = Vec::new();
        for r in rows.iter().filter(|r| r.threads == most) {
            if compared.iter().any(|(c, _)| *c == r.case) {
                continue;
            }
            if let Some(t1) = median(&r.case, 1) {
                compared.push((r.case.clone(), t1 / r.timing.median));
            }
        }
        if let Some((case, worst)) = compared.iter().min_by(|a, b| a.1.total_cmp(&b.1)) {
            out.push_str(&format!(
                "every case measured on {most} threads and on 1: {} ({} slower on {most} threads \
                 than on 1; the slowest gain: {case}, {worst:.2}×); the one-rollout and one-block \
                 cases are one unit of work, run on one thread whatever the pool\n",
                compared
                    .iter()
                    .map(|(c, x)| format!("{c} {x:.2}×"))
                    .collect::<Vec<_>>()
                    .join(", "),
                match compared.iter().filter(|(_, x)| *x < 1.0).count() {
                    0 => "none".to_string(),
                    k => format!("{k}"),
                }
            ));
        }
    }
    out.push_str(&roof_lines(s, rows));
    let b = s.batch_size.min(s.problem.scenarios.len());
    let widths = crate::core::rollout::block_widths(b);
    if let (Some(step), Some(serial)) = (median(&step_case(b), 1), median(&serial_case(b), 1)) {
        let serial = (serial / step).clamp(0.0, 1.0);
        let units = widths.len();
        out.push_str(&format!(
            "parallel units per step: {units} (the lockstep blocks of a batch of {b}: widths {}); \
             serial part of a 1-thread step: {:.1} % (compile, the sum over blocks, its pull-back, Adam; timed beside the step)\n",
            widths
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            100.0 * serial
        ));
        out.push_str(&format!(
            "scaling model (an estimate, not a measurement): a step's serial part plus its \
             {units} units, ⌈{units}/p⌉ per thread, on cores that do not slow each other, gives a \
             step speed-up of {:.2}× on 2 cores, {:.2}× on 16 and {:.2}× on 64 (at most {units} \
             units run at once, so cores beyond {units} add nothing; a larger batch adds units)\n",
            modelled_speedup(serial, units, 2),
            modelled_speedup(serial, units, 16),
            modelled_speedup(serial, units, 64),
        ));
    }
    out
}

/// What the multiply-add probe says of the epochs on one thread: the share of its rate that
/// the disturbed epoch's counted FLOPs reach, and the most rollouts per second that epoch could
/// reach with the rest of today's epoch as it is (a model, labelled as one): the epoch without
/// disturbances plus M2's further counted multiply-adds at the probe's rate.
fn roof_lines(s: &Suite, rows: &[Row]) -> String {
    let one = |case: &str| rows.iter().find(|r| r.case == case && r.threads == 1);
    let (Some(probe), Some(disturbed)) = (one(PROBE_CASE), one(&disturbed_case(s))) else {
        return String::new();
    };
    let (Some(peak), Some(counted), Some(rate)) =
        (probe.gflops, disturbed.gflops, disturbed.throughput)
    else {
        return String::new();
    };
    let mut out = format!(
        "multiply-add roof: the probe reaches {peak:.1} GFLOP/s on one core ({} build); the epoch \
         with a disturbance every step reaches {:.0} % of it on 1 thread in counted FLOPs (which \
         leave out the activations, the plant and the loss)\n",
        probe.kernels,
        100.0 * counted / peak
    );
    let plain = one(&epoch_case(s, ""));
    if let Some((Some(g), Some(r))) = plain.map(|p| (p.gflops, p.throughput))
        && let Some((further, ceiling)) = disturbed_ceiling((r, g), (rate, counted), peak)
    {
        out.push_str(&format!(
            "ceiling of that epoch (a model, not a measurement): the epoch without \
             disturbances as measured ({r:.0} rollouts/s) plus M2's further {:.3} M counted \
             FLOPs per rollout at the probe's rate gives at most {ceiling:.0} rollouts/s on 1 \
             thread; it measured {rate:.0}\n",
            further / 1e6
        ));
    }
    out
}

/// The model of [`roof_lines`]: from the plain and the disturbed epoch's (rollouts/s, counted
/// GFLOP/s) and the probe's GFLOP/s, the disturbed epoch's further counted FLOPs per rollout
/// and the rollouts per second of a rollout that takes the plain epoch's time plus those FLOPs
/// at the probe's rate. `None` unless the disturbed epoch counts more FLOPs per rollout and
/// every figure is positive and finite.
pub fn disturbed_ceiling(
    plain: (f64, f64),
    disturbed: (f64, f64),
    peak: f64,
) -> Option<(f64, f64)> {
    let figures = [plain.0, plain.1, disturbed.0, disturbed.1, peak];
    if !figures.iter().all(|x| x.is_finite() && *x > 0.0) {
        return None;
    }
    let per_rollout = |(rate, gflops): (f64, f64)| gflops * 1e9 / rate;
    let further = per_rollout(disturbed) - per_rollout(plain);
    (further > 0.0).then(|| (further, 1.0 / (1.0 / plain.0 + further / (peak * 1e9))))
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

    /// Every case the bench times trains to the same bits at 1, 2, 3 and 7 threads: two
    /// Adam steps (each a batch gradient of several lockstep blocks, summed in block order)
    /// and a batch loss, on the paper's sizes (batches of 64 and of 5), with a disturbance at
    /// every step, with the reference-aware M1, on the mountain config (batches of 50) and on
    /// the robots written as equations.
    #[test]
    fn every_case_has_the_same_bits_at_1_2_3_and_7_threads() {
        let paper = Suite::paper_default();
        let p = &paper.problem;
        let disturbed = p.with_disturbances(0.01, 2);
        let aware = p.with_controller(paper.m1_counterpart.clone().unwrap().1);
        let mountain = Suite::mountain();
        let equations = Suite::from_experiment(
            &Experiment::from_str(
                include_str!("../../../configs/corridor_equations.toml"),
                "corridor_equations.toml",
                "corridor_equations",
            )
            .unwrap(),
        )
        .unwrap();
        let cases: [(&str, &Problem, usize, usize); 6] = [
            ("paper sizes, batch 64", p, 64, 128),
            ("paper sizes, batch 5", p, 5, 10),
            ("a disturbance every step", &disturbed, 64, 128),
            ("reference-aware M1", &aware, 64, 128),
            ("mountain", &mountain.problem, 50, 100),
            ("robots as equations", &equations.problem, 5, 13),
        ];
        for (what, problem, batch, n) in cases {
            let set = &problem.scenarios[..n];
            let run = |threads: usize| {
                pools_of(threads).install(|| {
                    let mut t = trainer(problem);
                    let mut bits = Vec::new();
                    for chunk in set.chunks(batch).take(2) {
                        let s = t
                            .step(
                                &problem.plant,
                                &problem.plant,
                                &problem.loss,
                                chunk,
                                problem.horizon,
                                1e-3,
                            )
                            .unwrap();
                        bits.push(s.terms.total().to_bits());
                        bits.push(s.collisions as u64);
                    }
                    bits.extend(t.controller.flat_params().iter().map(|x| x.to_bits()));
                    let compiled = t.controller.compile();
                    let l = problem
                        .closed_loop(&compiled)
                        .batch_loss(set, problem.horizon);
                    bits.push(l.terms.total().to_bits());
                    bits.push(l.collisions as u64);
                    bits
                })
            };
            let one = run(1);
            assert!(one.len() > 100, "{what}: {} values", one.len());
            for threads in [2, 3, 7] {
                assert!(
                    run(threads) == one,
                    "{what}: {threads} threads differ from 1"
                );
            }
        }
    }

    /// The scaling model: no serial part and units enough gives p×; at most `units` units
    /// run at once; a serial part caps the speed-up at its inverse.
    #[test]
    fn the_scaling_model_is_amdahl_over_whole_units() {
        assert!((modelled_speedup(0.0, 8, 2) - 2.0).abs() < 1e-12);
        assert!((modelled_speedup(0.0, 8, 16) - 8.0).abs() < 1e-12);
        assert!((modelled_speedup(0.0, 8, 3) - 8.0 / 3.0).abs() < 1e-12);
        assert!((modelled_speedup(0.0, 7, 2) - 7.0 / 4.0).abs() < 1e-12);
        assert!((modelled_speedup(0.1, 8, 64) - 1.0 / (0.1 + 0.9 / 8.0)).abs() < 1e-12);
        assert!((modelled_speedup(0.2, 1, 64) - 1.0).abs() < 1e-12);
        assert!((modelled_speedup(0.5, 1000, 1000) - 1.0 / (0.5 + 0.5 / 1000.0)).abs() < 1e-12);
    }

    /// The disturbed epoch's ceiling: 40 000 rollouts/s at 10 GFLOP/s counted is 0.25 MFLOP per
    /// rollout and 25 µs; 20 000 at 14 GFLOP/s is 0.7 MFLOP, so 0.45 MFLOP further, which at
    /// 45 GFLOP/s takes 10 µs: 35 µs, 28 571 rollouts/s. No ceiling where the disturbed epoch
    /// counts no more, or a figure is missing or not finite.
    #[test]
    fn the_disturbed_ceiling_adds_m2s_further_flops_at_the_probes_rate() {
        let (further, ceiling) = disturbed_ceiling((40e3, 10.0), (20e3, 14.0), 45.0).unwrap();
        assert!((further - 0.45e6).abs() < 1e-6, "{further}");
        assert!((ceiling - 1.0 / 35e-6).abs() < 1e-6, "{ceiling}");
        assert_eq!(disturbed_ceiling((40e3, 10.0), (40e3, 10.0), 45.0), None);
        assert_eq!(disturbed_ceiling((40e3, 10.0), (20e3, 14.0), 0.0), None);
        assert_eq!(
            disturbed_ceiling((40e3, f64::NAN), (20e3, 14.0), 45.0),
            None
        );
        assert_eq!(
            disturbed_ceiling((f64::INFINITY, 10.0), (20e3, 14.0), 45.0),
            None
        );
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
