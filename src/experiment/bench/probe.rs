//! The rate of multiply-adds this core reaches in the build of the kernels that runs: the roof
//! that a counted GFLOP/s of `rpb bench` is read against.
//!
//! The probe runs `CHAINS` independent chains `x ← x·a + b`, each a vector of the build's
//! widest registers (2 lanes for the baseline's SSE2, 4 for AVX2, 8 for AVX-512), with fused
//! multiply-adds where the build has them (AVX2, AVX-512) and a multiply then an add where it
//! has not. Twelve chains are more than two multiply-add units with a latency of 4 cycles
//! need in flight (8), and few enough to stay in registers (16 on AVX2, 32 on AVX-512;
//! objdump shows 12 `vfmadd213pd` on zmm registers per round in the AVX-512 build). Every
//! operation counts as 2 floating-point operations (an FMA) or 1 (the separate multiply and
//! add).

use crate::core::lanes::Kernels;

/// Independent chains per vector width.
const CHAINS: usize = 12;

/// `rounds` rounds of one operation per lane of every chain; returns the sum of the chains
/// (so that nothing is dead code).
#[inline(always)]
fn chains<const W: usize, const FMA: bool>(rounds: u64, a: f64, b: f64) -> f64 {
    let mut acc = [[1.0f64; W]; CHAINS];
    for _ in 0..rounds {
        for c in acc.iter_mut() {
            for x in c.iter_mut() {
                *x = if FMA { x.mul_add(a, b) } else { *x * a + b };
            }
        }
    }
    acc.iter().flatten().sum()
}

fn generic(rounds: u64, a: f64, b: f64) -> f64 {
    chains::<2, false>(rounds, a, b)
}

#[cfg(target_arch = "x86_64")]
crate::core::lanes::kernels::avx2_build! {
    unsafe fn avx2(rounds: u64, a: f64, b: f64) -> f64 {
        chains::<4, true>(rounds, a, b)
    }
}

#[cfg(target_arch = "x86_64")]
crate::core::lanes::kernels::avx512_build! {
    unsafe fn avx512(rounds: u64, a: f64, b: f64) -> f64 {
        chains::<8, true>(rounds, a, b)
    }
}

/// Rounds of one probe run: about a quarter of a millisecond with AVX-512.
pub const ROUNDS: u64 = 1 << 16;

/// Lanes per chain in `build` (each lane takes 2 floating-point operations per round: one
/// fused multiply-add, or a multiply and an add).
fn lanes(build: Kernels) -> usize {
    match build {
        Kernels::Generic => 2,
        Kernels::Avx2 => 4,
        Kernels::Avx512 => 8,
    }
}

/// `rounds` rounds of the chains with `a` and `b` in the build active on this thread.
fn run_with(rounds: u64, a: f64, b: f64) -> f64 {
    match Kernels::active() {
        // SAFETY: `Kernels::active` names only builds whose instructions the CPU has.
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx512 => unsafe { avx512(rounds, a, b) },
        // SAFETY: as above.
        #[cfg(target_arch = "x86_64")]
        Kernels::Avx2 => unsafe { avx2(rounds, a, b) },
        _ => generic(rounds, a, b),
    }
}

/// One probe run ([`ROUNDS`] rounds) in the build active on this thread.
pub fn run() {
    // Values the compiler cannot see: the chains converge to b / (1 − a) = 1000, far from
    // overflow and from subnormal numbers.
    let (a, b) = std::hint::black_box((1.0 - 1e-6, 1e-3));
    std::hint::black_box(run_with(ROUNDS, a, b));
}

/// Floating-point operations of one probe run ([`run`]) in `build`.
pub fn flops_per_run(build: Kernels) -> f64 {
    (ROUNDS as usize * CHAINS * lanes(build) * 2) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every build computes every chain and lane: with a = 1/2 and b = 1 each lane runs
    /// x ← x/2 + 1 from 1, exactly 2 − 2⁻ⁿ after n rounds, fused or not (and the sum of at
    /// most 96 such values is exact for n ≤ 40); a build that dropped or repeated a chain or a
    /// lane, or a round, would be off.
    #[test]
    fn every_build_runs_every_chain_and_lane() {
        for build in Kernels::ALL.into_iter().filter(|k| k.available()) {
            let lanes = lanes(build);
            for n in [0u64, 1, 5, 40] {
                let sum = build
                    .scope(|| run_with(n, 0.5, 1.0))
                    .expect("an available build");
                let each = 2.0 - 0.5f64.powi(n as i32);
                assert_eq!(
                    sum,
                    (CHAINS * lanes) as f64 * each,
                    "{build} after {n} rounds"
                );
            }
        }
    }

    #[test]
    fn a_run_counts_rounds_times_chains_times_lanes_times_two() {
        assert_eq!(
            flops_per_run(Kernels::Generic),
            (ROUNDS * 12 * 2 * 2) as f64
        );
        assert_eq!(flops_per_run(Kernels::Avx2), (ROUNDS * 12 * 4 * 2) as f64);
        assert_eq!(flops_per_run(Kernels::Avx512), (ROUNDS * 12 * 8 * 2) as f64);
    }
}
