//! Seeded, serialisable randomness.
//!
//! Every random draw in `rpb` (parameter initialisation, scenario sampling, batch shuffling)
//! comes from an [`Rng`]: ChaCha8 from a `u64` seed, whose state serialises into checkpoints so
//! that a resumed run continues the exact same stream. Normal draws use the Box–Muller
//! transform on two uniforms, so the sequence depends only on the seed, not on the version of
//! a distributions crate.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The random number generator of rpb: seeded, with streams derived by label, so that
/// results depend on the seed only.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// // The same seed and label give the same stream, on every machine and thread count.
/// let mut a = Rng::derived(1, "my/init");
/// let mut b = Rng::derived(1, "my/init");
/// assert_eq!(a.uniform_in(-1.0, 1.0), b.uniform_in(-1.0, 1.0));
/// assert_ne!(Rng::derived(1, "my/init").normal(), Rng::derived(1, "other").normal());
/// # Ok(())
/// # }
/// ```
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Rng {
    inner: ChaCha8Rng,
}

impl Rng {
    pub fn seed_from_u64(seed: u64) -> Self {
        Self {
            inner: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// An independent stream derived from this seed and a label, so that e.g. the training
    /// set, the validation set and the test set do not share draws.
    pub fn derived(seed: u64, label: &str) -> Self {
        // FNV-1a of the label, mixed with the seed by SplitMix64: a fixed, documented map.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in label.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        Self::seed_from_u64(splitmix64(seed ^ h))
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        self.inner.random::<f64>()
    }

    /// Uniform in `[lo, hi]` (`lo` when the interval is empty).
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal (Box–Muller, one of the pair).
    pub fn normal(&mut self) -> f64 {
        // 1 - u is in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Uniform integer in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        self.inner.random_range(0..n)
    }

    /// Fisher–Yates shuffle.
    pub(crate) fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn state_round_trips_through_json() {
        let mut a = Rng::seed_from_u64(7);
        a.normal();
        let mut b: Rng = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
        for _ in 0..10 {
            assert_eq!(a.uniform().to_bits(), b.uniform().to_bits());
        }
    }

    #[test]
    fn normal_draws_have_unit_moments() {
        let mut r = Rng::seed_from_u64(1);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
    }

    #[test]
    fn derived_streams_differ() {
        let a = Rng::derived(5, "train").uniform();
        let b = Rng::derived(5, "test").uniform();
        let c = Rng::derived(5, "train").uniform();
        assert_ne!(a, b);
        assert_eq!(a, c);
    }
}
