//! Timing: warm-up, then the median of repeated measurements. The machine is shared and
//! noisy, so only medians (and the spread as min/max) are reported, never single runs.

use std::time::{Duration, Instant};

pub type Seconds = f64;

/// Median, minimum and maximum over the repeats, in seconds per call.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    pub median: Seconds,
    pub min: Seconds,
    pub max: Seconds,
    pub repeats: usize,
}

/// Times `f`: warm-up for about `warmup`, then `repeats` samples, each of as many calls as
/// fit in about `sample` (at least one). Returns seconds per call.
pub fn measure(mut f: impl FnMut(), warmup: Duration, sample: Duration, repeats: usize) -> Timing {
    let start = Instant::now();
    let mut calls = 0u64;
    while start.elapsed() < warmup || calls == 0 {
        f();
        calls += 1;
    }
    let per_call = start.elapsed().as_secs_f64() / calls as f64;
    let batch = ((sample.as_secs_f64() / per_call).ceil() as u64).max(1);
    let samples: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..batch {
                f();
            }
            t.elapsed().as_secs_f64() / batch as f64
        })
        .collect();
    summarise(samples)
}

/// Times several cases repeat by repeat in turn — case 0, case 1, …, then again — so that a
/// drift of the machine's speed (other load, frequency) falls on all of them alike and their
/// ratios are fair. Each case runs once and returns the seconds it measured itself (so that a
/// case run on another thread pool can leave the hand-over out, see [`timed_on`]); each is
/// called once to warm up, then `repeats` times. Returns each case's timing, in order.
pub fn measure_interleaved(
    cases: &mut [&mut dyn FnMut() -> Seconds],
    repeats: usize,
) -> Vec<Timing> {
    for f in cases.iter_mut() {
        f();
    }
    let mut samples = vec![Vec::with_capacity(repeats); cases.len()];
    for _ in 0..repeats.max(1) {
        for (f, s) in cases.iter_mut().zip(&mut samples) {
            s.push(f());
        }
    }
    samples.into_iter().map(summarise).collect()
}

/// A case of [`measure_interleaved`]: `f` on `pool`, timed on the pool's thread (without the
/// hand-over to the pool and back), as the mean of as many calls as fill about `sample` (found
/// on the first call, the warm-up; at least one).
pub fn timed_on<'a>(
    pool: &'a rayon::ThreadPool,
    sample: Duration,
    mut f: impl FnMut() + Send + 'a,
) -> impl FnMut() -> Seconds + 'a {
    let mut calls = 0u64;
    move || {
        pool.install(|| {
            let n = calls.max(1);
            let t = Instant::now();
            for _ in 0..n {
                f();
            }
            let per_call = t.elapsed().as_secs_f64() / n as f64;
            if calls == 0 {
                calls = ((sample.as_secs_f64() / per_call).ceil() as u64).max(1);
            }
            per_call
        })
    }
}

/// Median, min and max of samples (seconds per call).
pub(crate) fn summarise(mut samples: Vec<Seconds>) -> Timing {
    samples.sort_by(f64::total_cmp);
    Timing {
        median: samples[samples.len() / 2],
        min: samples[0],
        max: samples[samples.len() - 1],
        repeats: samples.len(),
    }
}
