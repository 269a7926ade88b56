//! [`super::exp`], [`super::sigmoid`] and [`super::tanh`] on 8 values at once in 512-bit registers: the same
//! operations in the same order as the scalar kernel (fused multiply-adds where it has
//! `mul_add`, the same clamps, the same integer arithmetic on the exponent), so every value
//! is the scalar function's bits. One 8-value block is a single chain of vector
//! instructions, half as many as with 256-bit ones.

use super::{INV_FACT, INV_LN2, LN2_HI, LN2_LO, SHIFT};
use std::arch::x86_64::{
    __m512d, _mm512_add_epi64, _mm512_add_pd, _mm512_and_si512, _mm512_castpd_si512,
    _mm512_castsi512_pd, _mm512_div_pd, _mm512_fmadd_pd, _mm512_fnmadd_pd, _mm512_loadu_pd,
    _mm512_max_pd, _mm512_min_pd, _mm512_mul_pd, _mm512_or_si512, _mm512_set1_epi64,
    _mm512_set1_pd, _mm512_slli_epi64, _mm512_storeu_pd, _mm512_sub_epi64, _mm512_sub_pd,
    _mm512_xor_si512,
};

// Every function has `#[target_feature(enable = "avx512f")]`; the public ones are `unsafe`
// for that reason alone, and are called only by the AVX-512 build of the parent module's
// block kernels, which runs only where the CPU has avx512f
// ([`crate::core::lanes::Kernels::active`]).
//
// SAFETY (every `unsafe` block below): the loads and stores go through references to
// exactly 8 f64.

#[target_feature(enable = "avx512f")]
#[inline]
fn splat(x: f64) -> __m512d {
    _mm512_set1_pd(x)
}

/// a · b + c, rounded once (f64::mul_add).
#[target_feature(enable = "avx512f")]
#[inline]
fn fma(a: __m512d, b: __m512d, c: __m512d) -> __m512d {
    _mm512_fmadd_pd(a, b, c)
}

/// x = k·ln2 + r, as [`super::exp_parts`]: returns (2ᵏ, eʳ − 1).
#[target_feature(enable = "avx512f")]
#[inline]
fn exp_parts(x: __m512d) -> (__m512d, __m512d) {
    // x.clamp(−708, 709): the second operand of max/min is returned when one is NaN, so
    // a NaN x passes through, as with f64::clamp.
    let x = _mm512_min_pd(splat(709.0), _mm512_max_pd(splat(-708.0), x));
    let t = fma(x, splat(INV_LN2), splat(SHIFT));
    let n = _mm512_sub_pd(t, splat(SHIFT));
    let k = _mm512_sub_epi64(
        _mm512_castpd_si512(t),
        _mm512_set1_epi64(SHIFT.to_bits() as i64),
    );
    // (−n)·c + x = −(n·c) + x exactly: one rounding either way.
    let r = _mm512_fnmadd_pd(n, splat(LN2_HI), x);
    let r = _mm512_fnmadd_pd(n, splat(LN2_LO), r);
    let c = &INV_FACT;
    let r2 = _mm512_mul_pd(r, r);
    let r4 = _mm512_mul_pd(r2, r2);
    let p0 = fma(r, splat(c[1]), splat(c[0]));
    let p1 = fma(r, splat(c[3]), splat(c[2]));
    let p2 = fma(r, splat(c[5]), splat(c[4]));
    let p3 = fma(r, splat(c[7]), splat(c[6]));
    let p4 = fma(r, splat(c[9]), splat(c[8]));
    let p5 = fma(r, splat(c[11]), splat(c[10]));
    let q0 = fma(r2, p1, p0);
    let q1 = fma(r2, p3, p2);
    let q2 = fma(r2, p5, p4);
    let p = fma(r4, fma(r4, q2, q1), q0);
    let q = fma(r2, p, r);
    let scale = _mm512_castsi512_pd(_mm512_slli_epi64::<52>(_mm512_add_epi64(
        k,
        _mm512_set1_epi64(1023),
    )));
    (scale, q)
}

/// [`super::exp`] of each of 8 values.
///
/// # Safety
/// The CPU must have avx512f.
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn exp8(a: &mut [f64; 8]) {
    unsafe {
        let (s, q) = exp_parts(_mm512_loadu_pd(a.as_ptr()));
        _mm512_storeu_pd(a.as_mut_ptr(), fma(s, q, s));
    }
}

/// [`super::sigmoid`] of each of 8 values.
///
/// # Safety
/// The CPU must have avx512f.
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn sigmoid8(a: &mut [f64; 8]) {
    unsafe {
        let z = _mm512_loadu_pd(a.as_ptr());
        // −z: the sign bit flipped, as f64's negation.
        let minus_z = _mm512_castsi512_pd(_mm512_xor_si512(
            _mm512_castpd_si512(z),
            _mm512_set1_epi64(i64::MIN),
        ));
        let (s, q) = exp_parts(minus_z);
        let e = fma(s, q, s);
        let y = _mm512_div_pd(splat(1.0), _mm512_add_pd(splat(1.0), e));
        _mm512_storeu_pd(a.as_mut_ptr(), y);
    }
}

/// [`super::tanh`] of each of 8 values.
///
/// # Safety
/// The CPU must have avx512f.
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn tanh8(a: &mut [f64; 8]) {
    unsafe {
        let x = _mm512_loadu_pd(a.as_ptr());
        let bits = _mm512_castpd_si512(x);
        let sign = _mm512_set1_epi64(i64::MIN);
        let abs = _mm512_castsi512_pd(_mm512_and_si512(bits, _mm512_set1_epi64(i64::MAX)));
        let (s, q) = exp_parts(_mm512_mul_pd(splat(2.0), abs));
        let num = fma(s, q, _mm512_sub_pd(s, splat(1.0)));
        let den = fma(s, q, _mm512_add_pd(s, splat(1.0)));
        let t = _mm512_castpd_si512(_mm512_div_pd(num, den));
        // copysign(t, x): t's magnitude with x's sign bit.
        let y = _mm512_or_si512(
            _mm512_and_si512(t, _mm512_set1_epi64(i64::MAX)),
            _mm512_and_si512(bits, sign),
        );
        _mm512_storeu_pd(a.as_mut_ptr(), _mm512_castsi512_pd(y));
    }
}
