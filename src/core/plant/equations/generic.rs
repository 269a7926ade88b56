//! Rust plants written once, as a step generic over its scalar type, whose derivatives rpb
//! derives: implement [`GenericPlant`] and wrap it in [`Derived`], which is a [`Plant`].
//!
//! [`Derived::new`] runs the step once on [`Traced`] scalars, which record every operation
//! into a [`Graph`] instead of computing it, and compiles the graph into the tape equations
//! plants use: exact VJPs by its reverse sweep, the lockstep lanes, shared subexpressions,
//! no allocation per step. The same `step` runs on `f64` for a plain evaluation.
//!
//! Why tracing, not dual numbers (e.g. num-dual's): a VJP by forward-mode duals needs a
//! tangent per input (n + 2p of them: the robots' 16), i.e. that many times the step's work
//! for every VJP, and a dual type per lane count; the traced tape costs one forward and one
//! reverse sweep whatever the number of inputs, runs the lanes like the built-in plants, and
//! needs no new dependency. The price, as with any tracing (JAX's `jit`): the step must do
//! the same operations for every input — it may not branch on a value (`Scalar` has no
//! comparisons, so such code does not compile); use `min`, `max`, `abs`, `clamp` instead.
//! A plant with a hand-written [`Plant`] implementation stays the fastest path.

use super::tape::{Fun, Graph, Id, Tape};
use super::{tape_output_lanes, tape_output_vjp_lanes, tape_step_lanes, tape_step_vjp_lanes};
use crate::core::lanes::{Lane, lanes, lanes_mut};
use crate::core::plant::Plant;
use std::cell::RefCell;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// A scalar a [`GenericPlant`]'s step is written over: `f64`, or [`Traced`].
pub trait Scalar:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
{
    /// A constant.
    fn constant(c: f64) -> Self;
    fn sin(self) -> Self;
    fn cos(self) -> Self;
    fn tan(self) -> Self;
    fn tanh(self) -> Self;
    fn exp(self) -> Self;
    fn ln(self) -> Self;
    fn sqrt(self) -> Self;
    fn abs(self) -> Self;
    fn atan(self) -> Self;
    fn sigmoid(self) -> Self;
    fn powi(self, n: i32) -> Self;
    fn powf(self, e: Self) -> Self;
    fn min(self, o: Self) -> Self;
    fn max(self, o: Self) -> Self;
    fn atan2(self, x: Self) -> Self;
    /// self·a + b with one rounding.
    fn mul_add(self, a: Self, b: Self) -> Self;
}

/// The values rpb's tape computes, so that a step run on `f64` gives the compiled step's
/// bits (tanh, exp and the logistic are [`crate::core::fastmath`]'s).
impl Scalar for f64 {
    fn constant(c: f64) -> Self {
        c
    }
    fn sin(self) -> Self {
        f64::sin(self)
    }
    fn cos(self) -> Self {
        f64::cos(self)
    }
    fn tan(self) -> Self {
        f64::tan(self)
    }
    fn tanh(self) -> Self {
        super::tape::eval(Fun::Tanh, self, 0.0, 0.0)
    }
    fn exp(self) -> Self {
        super::tape::eval(Fun::Exp, self, 0.0, 0.0)
    }
    fn ln(self) -> Self {
        f64::ln(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn abs(self) -> Self {
        f64::abs(self)
    }
    fn atan(self) -> Self {
        f64::atan(self)
    }
    fn sigmoid(self) -> Self {
        super::tape::eval(Fun::Sigmoid, self, 0.0, 0.0)
    }
    fn powi(self, n: i32) -> Self {
        super::tape::powi(self, n)
    }
    fn powf(self, e: Self) -> Self {
        super::tape::eval(Fun::Pow, self, e, 0.0)
    }
    fn min(self, o: Self) -> Self {
        f64::min(self, o)
    }
    fn max(self, o: Self) -> Self {
        f64::max(self, o)
    }
    fn atan2(self, x: Self) -> Self {
        f64::atan2(self, x)
    }
    fn mul_add(self, a: Self, b: Self) -> Self {
        f64::mul_add(self, a, b)
    }
}

thread_local! {
    static TRACE: RefCell<Option<Graph>> = const { RefCell::new(None) };
}

fn with_graph<R>(f: impl FnOnce(&mut Graph) -> R) -> R {
    TRACE.with(|t| {
        let mut t = t.borrow_mut();
        f(t.as_mut()
            .expect("a Traced value is used only inside the step that Derived::new traces"))
    })
}

/// A scalar that records the operations done on it (see the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Traced(Id);

impl Traced {
    fn apply(f: Fun, args: &[Traced]) -> Traced {
        let ids: Vec<Id> = args.iter().map(|a| a.0).collect();
        Traced(with_graph(|g| g.apply(f, &ids)))
    }
}

macro_rules! traced_binary {
    ($tr:ident, $m:ident, $fun:expr) => {
        impl $tr for Traced {
            type Output = Traced;
            fn $m(self, o: Traced) -> Traced {
                Traced::apply($fun, &[self, o])
            }
        }
        impl $tr<f64> for Traced {
            type Output = Traced;
            fn $m(self, o: f64) -> Traced {
                let c = Traced::constant(o);
                Traced::apply($fun, &[self, c])
            }
        }
    };
}
traced_binary!(Add, add, Fun::Add);
traced_binary!(Sub, sub, Fun::Sub);
traced_binary!(Mul, mul, Fun::Mul);
traced_binary!(Div, div, Fun::Div);

impl Neg for Traced {
    type Output = Traced;
    fn neg(self) -> Traced {
        Traced::apply(Fun::Neg, &[self])
    }
}

impl Scalar for Traced {
    fn constant(c: f64) -> Self {
        Traced(with_graph(|g| g.constant(c)))
    }
    fn sin(self) -> Self {
        Traced::apply(Fun::Sin, &[self])
    }
    fn cos(self) -> Self {
        Traced::apply(Fun::Cos, &[self])
    }
    fn tan(self) -> Self {
        Traced::apply(Fun::Tan, &[self])
    }
    fn tanh(self) -> Self {
        Traced::apply(Fun::Tanh, &[self])
    }
    fn exp(self) -> Self {
        Traced::apply(Fun::Exp, &[self])
    }
    fn ln(self) -> Self {
        Traced::apply(Fun::Log, &[self])
    }
    fn sqrt(self) -> Self {
        Traced::apply(Fun::Sqrt, &[self])
    }
    fn abs(self) -> Self {
        Traced::apply(Fun::Abs, &[self])
    }
    fn atan(self) -> Self {
        Traced::apply(Fun::Atan, &[self])
    }
    fn sigmoid(self) -> Self {
        Traced::apply(Fun::Sigmoid, &[self])
    }
    fn powi(self, n: i32) -> Self {
        let e = Traced::constant(f64::from(n));
        Traced::apply(Fun::Pow, &[self, e])
    }
    fn powf(self, e: Self) -> Self {
        Traced::apply(Fun::Pow, &[self, e])
    }
    fn min(self, o: Self) -> Self {
        Traced::apply(Fun::Min, &[self, o])
    }
    fn max(self, o: Self) -> Self {
        Traced::apply(Fun::Max, &[self, o])
    }
    fn atan2(self, x: Self) -> Self {
        Traced::apply(Fun::Atan2, &[self, x])
    }
    fn mul_add(self, a: Self, b: Self) -> Self {
        Traced::apply(Fun::Fma, &[self, a, b])
    }
}

/// A plant whose step (and output map) is written once over any [`Scalar`]; [`Derived`]
/// makes it a [`Plant`]. The contract is [`Plant`]'s (tracking, dimensions, purity), and
/// the step must not branch on values (see the module doc).
pub trait GenericPlant {
    fn state_dim(&self) -> usize;
    fn controller_dim(&self) -> usize;
    fn reference_dim(&self) -> usize;
    /// As [`Plant::tracked`]: the components of x that are the outputs, or empty when
    /// [`GenericPlant::output`] is overridden.
    fn tracked(&self) -> Vec<usize>;
    fn velocities(&self) -> Vec<usize>;
    /// (x⁺, v⁺) = f(x, v, δ, r).
    fn step<S: Scalar>(
        &self,
        x: &[S],
        v: &[S],
        delta: &[S],
        r: &[S],
        x_next: &mut [S],
        v_next: &mut [S],
    );
    /// y = h(x); by default the tracked components.
    fn output<S: Scalar>(&self, x: &[S], y: &mut [S]) {
        for (yi, &i) in y.iter_mut().zip(&self.tracked()) {
            *yi = x[i];
        }
    }
}

/// A [`GenericPlant`] compiled into a tape, with exact VJPs (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct Derived {
    dims: (usize, usize, usize),
    step: Tape,
    output: Tape,
    tracked: Vec<usize>,
    velocities: Vec<usize>,
}

/// Runs `f` on a fresh graph of `inputs` inputs as the current trace; returns the graph and
/// `f`'s result.
fn trace<R>(inputs: usize, f: impl FnOnce(&[Traced]) -> R) -> (Graph, R) {
    let previous = TRACE.with(|t| t.borrow_mut().replace(Graph::new(inputs)));
    let args: Vec<Traced> = (0..inputs as u32).map(Traced).collect();
    let out = f(&args);
    let g = TRACE.with(|t| std::mem::replace(&mut *t.borrow_mut(), previous));
    (g.expect("the trace's graph"), out)
}

impl Derived {
    /// Traces `plant`'s step and output map once and compiles them.
    pub fn new<P: GenericPlant>(plant: &P) -> Self {
        let (nx, nv, nr) = (
            plant.state_dim(),
            plant.controller_dim(),
            plant.reference_dim(),
        );
        let (g, outs) = trace(nx + nv + 2 * nr, |a| {
            let (x, rest) = a.split_at(nx);
            let (v, rest) = rest.split_at(nv);
            let (d, r) = rest.split_at(nr);
            let zero = Traced::constant(0.0);
            let (mut xn, mut vn) = (vec![zero; nx], vec![zero; nv]);
            plant.step(x, v, d, r, &mut xn, &mut vn);
            xn.into_iter().chain(vn).map(|t| t.0).collect::<Vec<Id>>()
        });
        let step = g.compile(&outs);
        let (g, outs) = trace(nx, |x| {
            let mut y = vec![Traced::constant(0.0); nr];
            plant.output(x, &mut y);
            y.into_iter().map(|t| t.0).collect::<Vec<Id>>()
        });
        let output = g.compile(&outs);
        Self {
            dims: (nx, nv, nr),
            step,
            output,
            tracked: plant.tracked(),
            velocities: plant.velocities(),
        }
    }

    /// The compiled step (its instructions, for statistics).
    pub fn step_tape(&self) -> &Tape {
        &self.step
    }
}

impl Plant for Derived {
    fn state_dim(&self) -> usize {
        self.dims.0
    }
    fn controller_dim(&self) -> usize {
        self.dims.1
    }
    fn reference_dim(&self) -> usize {
        self.dims.2
    }
    fn tracked(&self) -> &[usize] {
        &self.tracked
    }
    fn velocities(&self) -> &[usize] {
        &self.velocities
    }
    fn output(&self, x: &[f64], y: &mut [f64]) {
        tape_output_lanes::<1>(&self.output, lanes(x), lanes_mut(y));
    }
    fn output_vjp(&self, x: &[f64], gy: &[f64], gx: &mut [f64]) {
        tape_output_vjp_lanes::<1>(&self.output, lanes(x), lanes(gy), lanes_mut(gx));
    }
    fn step(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        x_next: &mut [f64],
        v_next: &mut [f64],
    ) {
        tape_step_lanes::<1>(
            &self.step,
            [lanes(x), lanes(v), lanes(delta), lanes(r)],
            lanes_mut(x_next),
            lanes_mut(v_next),
        );
    }
    fn step_vjp(
        &self,
        x: &[f64],
        v: &[f64],
        delta: &[f64],
        r: &[f64],
        gx_next: &[f64],
        gv_next: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gdelta: &mut [f64],
    ) {
        tape_step_vjp_lanes::<1>(
            &self.step,
            [lanes(x), lanes(v), lanes(delta), lanes(r)],
            [lanes(gx_next), lanes(gv_next)],
            lanes_mut(gx),
            lanes_mut(gv),
            lanes_mut(gdelta),
        );
    }
    fn step_lanes<const L: usize>(
        &self,
        x: &[Lane<L>],
        v: &[Lane<L>],
        delta: &[Lane<L>],
        r: &[Lane<L>],
        x_next: &mut [Lane<L>],
        v_next: &mut [Lane<L>],
        _record: &mut [Lane<L>],
    ) {
        tape_step_lanes(&self.step, [x, v, delta, r], x_next, v_next);
    }
    fn step_vjp_lanes<const L: usize>(
        &self,
        x: &[Lane<L>],
        v: &[Lane<L>],
        delta: &[Lane<L>],
        r: &[Lane<L>],
        _record: &[Lane<L>],
        gx_next: &[Lane<L>],
        gv_next: &[Lane<L>],
        gx: &mut [Lane<L>],
        gv: &mut [Lane<L>],
        gdelta: &mut [Lane<L>],
    ) {
        tape_step_vjp_lanes(
            &self.step,
            [x, v, delta, r],
            [gx_next, gv_next],
            gx,
            gv,
            gdelta,
        );
    }
    fn output_lanes<const L: usize>(&self, x: &[Lane<L>], y: &mut [Lane<L>]) {
        tape_output_lanes(&self.output, x, y);
    }
    fn output_vjp_lanes<const L: usize>(&self, x: &[Lane<L>], gy: &[Lane<L>], gx: &mut [Lane<L>]) {
        tape_output_vjp_lanes(&self.output, x, gy, gx);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::plant::check::{VjpCheck, check_vjp};

    /// The example's cart, written once.
    struct Cart;

    impl GenericPlant for Cart {
        fn state_dim(&self) -> usize {
            2
        }
        fn controller_dim(&self) -> usize {
            1
        }
        fn reference_dim(&self) -> usize {
            1
        }
        fn tracked(&self) -> Vec<usize> {
            vec![0]
        }
        fn velocities(&self) -> Vec<usize> {
            vec![1]
        }
        fn step<S: Scalar>(&self, x: &[S], v: &[S], d: &[S], r: &[S], xn: &mut [S], vn: &mut [S]) {
            vn[0] = v[0] + (r[0] + d[0] - x[0]);
            let force = -(x[0] * 49.0) - x[1] * 10.5 + vn[0] * 1.5;
            let friction = x[1] * 0.5 + (x[1] / 0.05).tanh() * 0.3;
            xn[0] = x[0] + x[1] * 0.02;
            xn[1] = x[1] + (force - friction) * (0.02 / 1.0);
        }
    }

    #[test]
    fn a_generic_plant_is_traced_into_exact_derivatives_and_runs_as_on_f64() {
        let plant = Derived::new(&Cart);
        let r = check_vjp(&plant, &VjpCheck::default()).unwrap();
        assert!(r.worst_relative_error < 1e-7, "{r:?}");
        let (x, v, d, rr) = ([0.3, -0.7], [0.2], [0.1], [1.0]);
        let (mut a, mut va, mut b, mut vb) = ([0.0; 2], [0.0], [0.0; 2], [0.0]);
        plant.step(&x, &v, &d, &rr, &mut a, &mut va);
        Cart.step(&x, &v, &d, &rr, &mut b, &mut vb);
        assert_eq!((a, va), (b, vb));
    }
}
