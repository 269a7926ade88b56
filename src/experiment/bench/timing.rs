//! Timing: warm-up, then the median of repeated measurements. The machine is shared and
//! noisy, so only medians (and the spread as min/max) are reported, never single runs.

use std::time::{Duration, Instant};

pub(crate) type Seconds = f64;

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
    let mut samples: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t = Instant::now();
            for _ in 0..batch {
                f();
            }
            t.elapsed().as_secs_f64() / batch as f64
        })
        .collect();
    samples.sort_by(f64::total_cmp);
    Timing {
        median: samples[samples.len() / 2],
        min: samples[0],
        max: samples[samples.len() - 1],
        repeats: samples.len(),
    }
}
