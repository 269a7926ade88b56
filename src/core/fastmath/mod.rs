//! `exp`, logistic and `tanh` for the hot path, accurate to a few ulp.
//!
//! The branch-free [`exp`], [`sigmoid`] and [`tanh`] share one table-free kernel, so that a
//! loop over a layer's units vectorises (no table gather, no branch) and the dependency chain
//! is short: with Cody–Waite reduction
//! x = k·ln2 + r, |r| ≤ ln2/2, e^x = 2ᵏ·(1 + q) where q = eʳ − 1 is the degree-13 Taylor
//! polynomial (truncation error < 5·10⁻¹⁸ relative) r + r²·P(r), P evaluated by Estrin's
//! scheme with explicit fused multiply-adds (`mul_add`; LLVM never contracts a·b + c
//! by itself). Arguments are clamped to [−708, 709] (NaN propagates).
//!
//! tanh|x| = (e^{2|x|} − 1)/(e^{2|x|} + 1) is evaluated as (2ᵏq + (2ᵏ − 1))/(2ᵏq + (2ᵏ + 1)):
//! 2ᵏ ± 1 are exact (k ≥ 0 here), so numerator and denominator are each one rounding away
//! from q, and near 0 the numerator is q itself — no cancellation, no branch at |x| = 0.625
//! as in the classical split (which mispredicts when inputs straddle it). For |x| ≥ 19.1
//! the quotient rounds to 1 exactly.
//!
//! Worst errors against glibc over the tests below: exp 1.0, logistic 2.2, tanh 2.5 (in units
//! of ε·|f(x)|, glibc's own error included).
//!
//! The `*_slice` functions apply a function in place in blocks of 8 and 4 lanes (the last
//! block padded), each block one straight-line kernel that LLVM turns into vector
//! operations; a plain loop over a short slice would instead run most of it in the scalar
//! remainder of an unrolled vector loop. They and [`exp_lanes`] are compiled once per build
//! of [`Kernels`] (with AVX-512, a block of 8 is one 512-bit kernel, `avx512`) and run the
//! build [`Kernels::active`] names, with the same bits in every build.

const INV_LN2: f64 = std::f64::consts::LOG2_E;
/// ln 2 split as in fdlibm: LN2_HI has 32 significant bits, so n·LN2_HI is exact for the
/// |n| ≤ 1023 that occur.
#[allow(clippy::excessive_precision)]
const LN2_HI: f64 = 6.931_471_803_691_238_164_90e-1;
#[allow(clippy::excessive_precision)]
const LN2_LO: f64 = 1.908_214_929_270_587_700_02e-10;
/// 1.5·2⁵²: adding it rounds to an integer held in the low mantissa bits.
const SHIFT: f64 = 6_755_399_441_055_744.0;
/// 1/k!, k = 2..=13 (correctly rounded).
#[allow(clippy::excessive_precision)]
const INV_FACT: [f64; 12] = [
    0.5,
    0.166_666_666_666_666_66,
    0.041_666_666_666_666_664,
    0.008_333_333_333_333_333,
    0.001_388_888_888_888_889,
    0.000_198_412_698_412_698_4,
    2.480_158_730_158_730_2e-5,
    2.755_731_922_398_589_3e-6,
    2.755_731_922_398_589e-7,
    2.505_210_838_544_172e-8,
    2.087_675_698_786_81e-9,
    1.605_904_383_682_161_3e-10,
];

/// x = k·ln2 + r with |r| ≤ ln2/2 (x clamped to [−708, 709]): returns (2ᵏ, eʳ − 1).
#[inline(always)]
fn exp_parts(x: f64) -> (f64, f64) {
    let x = x.clamp(-708.0, 709.0);
    let t = x.mul_add(INV_LN2, SHIFT);
    let n = t - SHIFT;
    let k = (t.to_bits() as i64).wrapping_sub(SHIFT.to_bits() as i64);
    let r = (-n).mul_add(LN2_HI, x);
    let r = (-n).mul_add(LN2_LO, r);
    let c = &INV_FACT;
    let r2 = r * r;
    let r4 = r2 * r2;
    let p0 = r.mul_add(c[1], c[0]);
    let p1 = r.mul_add(c[3], c[2]);
    let p2 = r.mul_add(c[5], c[4]);
    let p3 = r.mul_add(c[7], c[6]);
    let p4 = r.mul_add(c[9], c[8]);
    let p5 = r.mul_add(c[11], c[10]);
    let q0 = r2.mul_add(p1, p0);
    let q1 = r2.mul_add(p3, p2);
    let q2 = r2.mul_add(p5, p4);
    let p = r4.mul_add(r4.mul_add(q2, q1), q0);
    let q = r2.mul_add(p, r);
    // k + 1023 ∈ [2, 2046]: a normal power of two.
    let scale = f64::from_bits(((k + 1023) as u64) << 52);
    (scale, q)
}

/// e^x (2^{±1022}-ish at the clamps instead of 0 and ∞).
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    let (s, q) = exp_parts(x);
    s.mul_add(q, s)
}

/// The logistic function 1/(1 + e⁻ᶻ).
#[inline(always)]
pub fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + exp(-z))
}

/// tanh x, branch-free (see the module notes).
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    let (s, q) = exp_parts(2.0 * x.abs());
    let num = s.mul_add(q, s - 1.0);
    let den = s.mul_add(q, s + 1.0);
    // tanh is odd: copysign keeps the sign of −0.
    (num / den).copysign(x)
}

#[cfg(target_arch = "x86_64")]
mod avx512;

use crate::core::lanes::kernels;

/// `v ← 1/(1 + e⁻ᵛ)` elementwise; the same values as [`sigmoid`].
#[inline]
pub(crate) fn sigmoid_slice(v: &mut [f64]) {
    dispatch!(sigmoid_slice(v))
}

/// `v ← tanh v` elementwise; the same values as [`tanh`].
#[inline]
pub(crate) fn tanh_slice(v: &mut [f64]) {
    dispatch!(tanh_slice(v))
}

/// `v ← eᵛ` elementwise; the same values as [`exp`].
#[inline]
pub(crate) fn exp_slice(v: &mut [f64]) {
    dispatch!(exp_slice(v))
}

/// `v ← eᵛ` for the L lanes of one element ([`crate::core::lanes`]); the same values as
/// [`exp`]. Eight lanes are one block kernel.
#[inline]
pub(crate) fn exp_lanes<const L: usize>(v: &mut [f64; L]) {
    dispatch!(exp_lanes::<L>(v))
}

use kernels::dispatch;

/// Applies the block kernels `$f8` and `$f4` to every element of `$v`, in straight-line
/// blocks of 8 and 4 (the last block padded; see the module notes).
macro_rules! map_slice {
    ($v:expr, $f8:ident, $f4:ident) => {{
        let v: &mut [f64] = $v;
        let mut blocks = v.chunks_exact_mut(8);
        for b in &mut blocks {
            $f8(b.try_into().expect("block of 8"));
        }
        let rest = blocks.into_remainder();
        if rest.len() > 4 {
            let mut a = [0.0; 8];
            a[..rest.len()].copy_from_slice(rest);
            $f8(&mut a);
            rest.copy_from_slice(&a[..rest.len()]);
        } else if !rest.is_empty() {
            let mut a = [0.0; 4];
            a[..rest.len()].copy_from_slice(rest);
            $f4(&mut a);
            rest.copy_from_slice(&a[..rest.len()]);
        }
    }};
}

// The slice and lane functions, once per build of the kernels (as the lane kernels are).
kernels::builds! {
    // Not inlined: a separate small function keeps LLVM from vectorising across blocks
    // (with shuffles and spills) instead of within one.
    #[inline(never)]
    fn sigmoid8(a: &mut [f64; 8]) {
        #[cfg(target_arch = "x86_64")]
        if AVX512 {
            // SAFETY: this is the AVX-512 build: the CPU has avx512f.
            return unsafe { avx512::sigmoid8(a) };
        }
        a.iter_mut().for_each(|z| *z = sigmoid(*z));
    }

    #[inline(never)]
    fn sigmoid4(a: &mut [f64; 4]) {
        a.iter_mut().for_each(|z| *z = sigmoid(*z));
    }

    #[inline(never)]
    fn tanh8(a: &mut [f64; 8]) {
        #[cfg(target_arch = "x86_64")]
        if AVX512 {
            // SAFETY: as in `sigmoid8`.
            return unsafe { avx512::tanh8(a) };
        }
        a.iter_mut().for_each(|z| *z = tanh(*z));
    }

    #[inline(never)]
    fn tanh4(a: &mut [f64; 4]) {
        a.iter_mut().for_each(|z| *z = tanh(*z));
    }

    #[inline]
    pub(super) fn sigmoid_slice(v: &mut [f64]) {
        map_slice!(v, sigmoid8, sigmoid4);
    }

    #[inline]
    pub(super) fn tanh_slice(v: &mut [f64]) {
        map_slice!(v, tanh8, tanh4);
    }

    #[inline(never)]
    fn exp8(a: &mut [f64; 8]) {
        #[cfg(target_arch = "x86_64")]
        if AVX512 {
            // SAFETY: as in `sigmoid8`.
            return unsafe { avx512::exp8(a) };
        }
        a.iter_mut().for_each(|z| *z = exp(*z));
    }

    #[inline(never)]
    fn exp4(a: &mut [f64; 4]) {
        a.iter_mut().for_each(|z| *z = exp(*z));
    }

    #[inline]
    pub(super) fn exp_slice(v: &mut [f64]) {
        map_slice!(v, exp8, exp4);
    }

    #[inline]
    pub(super) fn exp_lanes<const L: usize>(v: &mut [f64; L]) {
        #[cfg(target_arch = "x86_64")]
        if AVX512 && L == 8 {
            let v8: &mut [f64; 8] = v.as_mut_slice().try_into().expect("8 lanes");
            // SAFETY: as in `sigmoid8`.
            return unsafe { avx512::exp8(v8) };
        }
        v.iter_mut().for_each(|z| *z = exp(*z));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::lanes::Kernels;
    use crate::core::rng::Rng;

    #[test]
    fn exp_and_sigmoid_are_accurate_to_a_few_ulp() {
        let mut rng = Rng::seed_from_u64(1);
        let ulps = |got: f64, want: f64| (got - want).abs() / (want.abs() * f64::EPSILON);
        let mut worst: f64 = 0.0;
        for i in 0..400_000 {
            let x = if i % 2 == 0 {
                rng.uniform_in(-700.0, 700.0)
            } else {
                rng.uniform_in(-30.0, 30.0)
            };
            worst = worst.max(ulps(exp(x), x.exp()));
            let s = sigmoid(x);
            worst = worst.max(ulps(s, 1.0 / (1.0 + (-x).exp())));
        }
        for x in [0.0, 1e-300, -1e-300, 0.0108, -0.0108, 1.0, 709.0, -708.0] {
            worst = worst.max(ulps(exp(x), x.exp()));
        }
        assert!(worst <= 3.0, "worst error {worst} ulp");
        assert_eq!(exp(0.0), 1.0);
        assert!(exp(f64::NAN).is_nan() && sigmoid(f64::NAN).is_nan());
        assert!(exp(1e5).is_finite() && exp(-1e5) >= 0.0);
        assert_eq!(sigmoid(800.0), 1.0);
    }

    #[test]
    fn tanh_is_accurate_to_a_few_ulp() {
        let mut rng = Rng::seed_from_u64(3);
        let mut worst: f64 = 0.0;
        let mut check = |x: f64| {
            let want = x.tanh();
            let got = tanh(x);
            let ulps = if want == 0.0 {
                (got - want).abs() / f64::MIN_POSITIVE
            } else {
                (got - want).abs() / (want.abs() * f64::EPSILON)
            };
            worst = worst.max(ulps);
        };
        for i in 0..400_000 {
            let x = match i % 4 {
                0 => rng.uniform_in(-1.0, 1.0),
                1 => rng.uniform_in(-25.0, 25.0),
                2 => rng.normal() * 1e-6,
                _ => rng.uniform_in(0.6, 0.65) * if i % 8 == 3 { 1.0 } else { -1.0 },
            };
            check(x);
        }
        for x in [
            0.0,
            -0.0,
            1e-300,
            0.625,
            -0.625,
            0.62499999999,
            20.0,
            400.0,
            -1e10,
        ] {
            check(x);
        }
        assert!(worst <= 3.0, "worst error {worst} ulp");
        assert_eq!(tanh(1e300), 1.0);
        assert_eq!(tanh(-1e300), -1.0);
        assert!(tanh(-0.0).is_sign_negative());
        assert!(tanh(f64::NAN).is_nan());
        assert_eq!(tanh(f64::INFINITY), 1.0);
    }

    /// Every build's block kernels against the generic build, bit for bit: every slice
    /// length up to 40 (the blocks of 8 and 4 and the padded rest) over the special values of
    /// every kernel (both clamps, NaN, ±0, ±∞, tiny and huge magnitudes) and random ones, and
    /// the lane exponential for L = 1, 2, 4, 8.
    #[test]
    fn every_build_gives_the_generic_bits() {
        let builds =
            crate::core::lanes::tests::other_builds("fastmath::every_build_gives_the_generic_bits");
        let mut rng = Rng::seed_from_u64(11);
        let special = [
            f64::NAN,
            0.0,
            -0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            800.0,
            -800.0,
            709.5,
            -708.5,
            709.0,
            -708.0,
            1e-300,
            -1e-300,
            5e-324,
            19.1,
            -19.1,
            0.625,
            -0.625,
            1e300,
        ];
        let same = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
        };
        fn lanes_exp<const L: usize>(x: &[f64]) -> Vec<f64> {
            let mut out = x.to_vec();
            for c in out.as_chunks_mut::<L>().0 {
                exp_lanes(c);
            }
            out
        }
        for len in 0..=40 {
            let x: Vec<f64> = (0..len)
                .map(|i| {
                    if i % 3 == 0 {
                        special[(i / 3 + len) % special.len()]
                    } else {
                        30.0 * rng.normal()
                    }
                })
                .collect();
            let run = |k: Kernels| {
                k.scope(|| {
                    let (mut s, mut t, mut es) = (x.clone(), x.clone(), x.clone());
                    sigmoid_slice(&mut s);
                    tanh_slice(&mut t);
                    exp_slice(&mut es);
                    let e = [
                        lanes_exp::<1>(&x),
                        lanes_exp::<2>(&x),
                        lanes_exp::<4>(&x),
                        es,
                    ];
                    (s, t, e, lanes_exp::<8>(&x))
                })
                .unwrap()
            };
            let want = run(Kernels::Generic);
            for &k in &builds {
                let got = run(k);
                assert!(same(&got.0, &want.0), "{k}: sigmoid, length {len}");
                assert!(same(&got.1, &want.1), "{k}: tanh, length {len}");
                for (g, w) in got.2.iter().zip(&want.2) {
                    assert!(same(g, w), "{k}: exp lanes, length {len}");
                }
                assert!(same(&got.3, &want.3), "{k}: exp 8 lanes, length {len}");
            }
        }
    }

    #[test]
    fn slices_give_the_scalar_values() {
        let mut rng = Rng::seed_from_u64(5);
        // Every kernel's edge cases: both clamps, NaN, ±0, ±∞, tiny and huge magnitudes.
        let special = [
            f64::NAN,
            0.0,
            -0.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            800.0,
            -800.0,
            709.5,
            -708.5,
            1e-300,
            -1e-300,
            19.1,
            -19.1,
            1e300,
        ];
        for len in 0..30 {
            let x: Vec<f64> = (0..len)
                .map(|i| {
                    if rng.uniform_in(0.0, 1.0) < 0.3 {
                        special[i % special.len()]
                    } else {
                        4.0 * rng.normal()
                    }
                })
                .collect();
            let mut s = x.clone();
            sigmoid_slice(&mut s);
            let mut t = x.clone();
            tanh_slice(&mut t);
            let mut e = x.clone();
            exp_slice(&mut e);
            for (got, &xi) in e.iter().zip(&x) {
                assert!(
                    got.to_bits() == exp(xi).to_bits() || (got.is_nan() && xi.is_nan()),
                    "exp_slice, exp({xi}): {got}"
                );
            }
            for chunk in x.chunks_exact(8) {
                let mut e: [f64; 8] = chunk.try_into().unwrap();
                exp_lanes(&mut e);
                for (got, &xi) in e.iter().zip(chunk) {
                    assert!(
                        got.to_bits() == exp(xi).to_bits() || (got.is_nan() && xi.is_nan()),
                        "exp({xi}): {got}"
                    );
                }
            }
            // The same bits, or NaN for NaN (a NaN's sign and payload are not specified).
            let same = |a: f64, b: f64| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan());
            for i in 0..len {
                assert!(same(s[i], sigmoid(x[i])), "sigmoid({}): {}", x[i], s[i]);
                assert!(same(t[i], tanh(x[i])), "tanh({}): {}", x[i], t[i]);
            }
        }
    }
}
