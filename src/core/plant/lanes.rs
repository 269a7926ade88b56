//! The lockstep form of a plant: [`Plant::step_lanes`] and its companions run the plant for
//! L rollouts side by side, every vector as lanes ([`crate::core::lanes`]: element-major,
//! lane-minor), so that a batch's closed loop runs in one layout from plant to controller to
//! loss.
//!
//! A plant need not implement them: the defaults here run the per-rollout methods lane by
//! lane (copying each lane's vectors out and back), which gives lane q exactly the bits of
//! the per-rollout call. The built-in plants override them with true lane code, and define
//! their per-rollout methods as the one-lane case of it, so the two agree bit for bit
//! ([`super::check::check_vjp`] checks it for any plant).

use super::Plant;
use crate::core::lanes::Lane;

/// Runs `f` on a zeroed scratch buffer of `len` values: on the stack when it is small.
#[inline]
fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f64]) -> R) -> R {
    const STACK: usize = 256;
    if len <= STACK {
        let mut buf = [0.0; STACK];
        f(&mut buf[..len])
    } else {
        f(&mut vec![0.0; len])
    }
}

/// Lane q of lane vectors into a plain vector.
#[inline]
pub(crate) fn get_lane<const L: usize>(dst: &mut [f64], src: &[Lane<L>], q: usize) {
    for (d, s) in dst.iter_mut().zip(src) {
        crate::core::lanes::per_element::<L>();
        *d = s[q];
    }
}

/// A plain vector into lane q of lane vectors.
#[inline]
pub(crate) fn set_lane<const L: usize>(dst: &mut [Lane<L>], src: &[f64], q: usize) {
    for (d, s) in dst.iter_mut().zip(src) {
        crate::core::lanes::per_element::<L>();
        d[q] = *s;
    }
}

/// Cuts `buf` into consecutive pieces of the given lengths.
fn split<const N: usize>(mut buf: &mut [f64], lens: [usize; N]) -> [&mut [f64]; N] {
    lens.map(|n| {
        let (head, tail) = std::mem::take(&mut buf).split_at_mut(n);
        buf = tail;
        head
    })
}

/// [`Plant::step_lanes`] by [`Plant::step_recorded`] lane by lane.
#[allow(clippy::too_many_arguments)]
pub(crate) fn step_per_lane<P: Plant + ?Sized, const L: usize>(
    plant: &P,
    x: &[Lane<L>],
    v: &[Lane<L>],
    delta: &[Lane<L>],
    r: &[Lane<L>],
    x_next: &mut [Lane<L>],
    v_next: &mut [Lane<L>],
    record: &mut [Lane<L>],
) {
    let (nx, nv, nr, nrec) = (x.len(), v.len(), delta.len(), record.len());
    with_scratch(2 * nx + 2 * nv + 2 * nr + nrec, |buf| {
        let [xs, vs, ds, rs, xn, vn, rec] = split(buf, [nx, nv, nr, nr, nx, nv, nrec]);
        for q in 0..L {
            get_lane(xs, x, q);
            get_lane(vs, v, q);
            get_lane(ds, delta, q);
            get_lane(rs, r, q);
            plant.step_recorded(xs, vs, ds, rs, xn, vn, rec);
            set_lane(x_next, xn, q);
            set_lane(v_next, vn, q);
            set_lane(record, rec, q);
        }
    });
}

/// [`Plant::step_vjp_lanes`] by [`Plant::step_vjp_recorded`] lane by lane.
#[allow(clippy::too_many_arguments)]
pub(crate) fn step_vjp_per_lane<P: Plant + ?Sized, const L: usize>(
    plant: &P,
    x: &[Lane<L>],
    v: &[Lane<L>],
    delta: &[Lane<L>],
    r: &[Lane<L>],
    record: &[Lane<L>],
    gx_next: &[Lane<L>],
    gv_next: &[Lane<L>],
    gx: &mut [Lane<L>],
    gv: &mut [Lane<L>],
    gdelta: &mut [Lane<L>],
) {
    let (nx, nv, nr, nrec) = (x.len(), v.len(), delta.len(), record.len());
    with_scratch(3 * nx + 3 * nv + 3 * nr + nrec, |buf| {
        let [xs, vs, ds, rs, rec, gxn, gvn, gxs, gvs, gds] =
            split(buf, [nx, nv, nr, nr, nrec, nx, nv, nx, nv, nr]);
        for q in 0..L {
            get_lane(xs, x, q);
            get_lane(vs, v, q);
            get_lane(ds, delta, q);
            get_lane(rs, r, q);
            get_lane(rec, record, q);
            get_lane(gxn, gx_next, q);
            get_lane(gvn, gv_next, q);
            get_lane(gxs, gx, q);
            get_lane(gvs, gv, q);
            get_lane(gds, gdelta, q);
            plant.step_vjp_recorded(xs, vs, ds, rs, rec, gxn, gvn, gxs, gvs, gds);
            set_lane(gx, gxs, q);
            set_lane(gv, gvs, q);
            set_lane(gdelta, gds, q);
        }
    });
}

/// [`Plant::output_lanes`] by [`Plant::output`] lane by lane.
pub(crate) fn output_per_lane<P: Plant + ?Sized, const L: usize>(
    plant: &P,
    x: &[Lane<L>],
    y: &mut [Lane<L>],
) {
    let (nx, ny) = (x.len(), y.len());
    with_scratch(nx + ny, |buf| {
        let [xs, ys] = split(buf, [nx, ny]);
        for q in 0..L {
            get_lane(xs, x, q);
            plant.output(xs, ys);
            set_lane(y, ys, q);
        }
    });
}

/// [`Plant::output_vjp_lanes`] by [`Plant::output_vjp`] lane by lane.
pub(crate) fn output_vjp_per_lane<P: Plant + ?Sized, const L: usize>(
    plant: &P,
    x: &[Lane<L>],
    gy: &[Lane<L>],
    gx: &mut [Lane<L>],
) {
    let (nx, ny) = (x.len(), gy.len());
    with_scratch(2 * nx + ny, |buf| {
        let [xs, gys, gxs] = split(buf, [nx, ny, nx]);
        for q in 0..L {
            get_lane(xs, x, q);
            get_lane(gys, gy, q);
            get_lane(gxs, gx, q);
            plant.output_vjp(xs, gys, gxs);
            set_lane(gx, gxs, q);
        }
    });
}

/// [`Plant::output_lanes`] of a plant whose outputs are components of x
/// ([`Plant::tracked`]).
#[inline]
pub(crate) fn output_tracked<const L: usize>(tracked: &[usize], x: &[Lane<L>], y: &mut [Lane<L>]) {
    for (yi, &i) in y.iter_mut().zip(tracked) {
        *yi = x[i];
    }
}

/// [`Plant::output_vjp_lanes`] of such a plant.
#[inline]
pub(crate) fn output_vjp_tracked<const L: usize>(
    tracked: &[usize],
    gy: &[Lane<L>],
    gx: &mut [Lane<L>],
) {
    for (g, &i) in gy.iter().zip(tracked) {
        for q in 0..L {
            gx[i][q] += g[q];
        }
    }
}
