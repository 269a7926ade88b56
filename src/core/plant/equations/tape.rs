//! The computation graph of a plant's step and its flat tape: what equations plants and
//! generic Rust plants compile to, evaluated (forward) and differentiated (reverse mode)
//! without any string work or allocation per step, for L rollouts in lockstep.
//!
//! [`Graph`] builds a DAG of scalar operations on inputs and constants. Every node is
//! hash-consed, so a subexpression that occurs twice — in one equation or across equations,
//! RK4 stages or the controller — is one node (common subexpressions shared); operations on
//! constants alone are folded with the same scalar function the tape would run (so folding
//! never changes a bit); a few exact identities (x·1, x/1, x − 0, x + 0, −(−x)) are dropped.
//!
//! [`Graph::compile`] keeps the nodes the outputs need, in creation order (a topological
//! order), as a [`Tape`]: one instruction per node writing its own slot after the input
//! slots, constants folded into the instructions that use them (x + c, c / x, k·x + y, xⁿ).
//! [`Tape::forward`] runs the instructions over lane vectors, in runs of one operation (an
//! order by level, which computes the same values: see [`Tape`]'s `schedule`), so that it
//! dispatches on the operation once per run; [`Tape::backward`] sweeps them in reverse slot
//! order, each instruction adding its operands' cotangents from its output's (the
//! partial derivatives of every function are below, next to its forward).
//! [`Graph::tangents`] derives the partial derivatives of outputs as nodes of the graph
//! itself (forward mode, once), for a VJP compiled as a tape of its own (the equations
//! plant's in discrete time with gains). Lane q of both
//! computes exactly what a one-lane call computes on lane q's values: tanh, exp and the
//! logistic are rpb's own ([`crate::core::fastmath`]), whose lane kernels give the scalar
//! bits; the other functions are the standard library's, lane by lane.

use crate::core::fastmath::{exp, exp_lanes, sigmoid, sigmoid_slice, tanh, tanh_slice};
use crate::core::lanes::kernels;
use std::collections::HashMap;

/// A node of a [`Graph`].
pub(crate) type Id = u32;

/// The scalar operations of the graph (before constants are folded into instructions).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Fun {
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    /// a·b + c with one rounding.
    Fma,
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Sinh,
    Cosh,
    Tanh,
    Exp,
    Expm1,
    Log,
    Log1p,
    Log10,
    Sqrt,
    Abs,
    Sign,
    Sigmoid,
    Softplus,
    Pow,
    Min,
    Max,
    Atan2,
    Hypot,
}

impl Fun {
    /// The number of operands.
    pub(crate) fn arity(self) -> usize {
        match self {
            Fun::Add
            | Fun::Sub
            | Fun::Mul
            | Fun::Div
            | Fun::Pow
            | Fun::Min
            | Fun::Max
            | Fun::Atan2
            | Fun::Hypot => 2,
            Fun::Fma => 3,
            _ => 1,
        }
    }

    /// The one-operand functions by the name an expression calls them.
    pub(crate) fn unary_named(name: &str) -> Option<Fun> {
        Some(match name {
            "sin" => Fun::Sin,
            "cos" => Fun::Cos,
            "tan" => Fun::Tan,
            "asin" => Fun::Asin,
            "acos" => Fun::Acos,
            "atan" => Fun::Atan,
            "sinh" => Fun::Sinh,
            "cosh" => Fun::Cosh,
            "tanh" => Fun::Tanh,
            "exp" => Fun::Exp,
            "expm1" => Fun::Expm1,
            "log" | "ln" => Fun::Log,
            "log1p" => Fun::Log1p,
            "log10" => Fun::Log10,
            "sqrt" => Fun::Sqrt,
            "abs" => Fun::Abs,
            "sign" => Fun::Sign,
            "sigmoid" => Fun::Sigmoid,
            "softplus" => Fun::Softplus,
            _ => return None,
        })
    }
}

/// The value of `f` at scalar operands (what folding and the tape compute).
pub fn eval(f: Fun, a: f64, b: f64, c: f64) -> f64 {
    match f {
        Fun::Add => a + b,
        Fun::Sub => a - b,
        Fun::Mul => a * b,
        Fun::Div => a / b,
        Fun::Neg => -a,
        Fun::Fma => a.mul_add(b, c),
        Fun::Sin => a.sin(),
        Fun::Cos => a.cos(),
        Fun::Tan => a.tan(),
        Fun::Asin => a.asin(),
        Fun::Acos => a.acos(),
        Fun::Atan => a.atan(),
        Fun::Sinh => a.sinh(),
        Fun::Cosh => a.cosh(),
        Fun::Tanh => tanh(a),
        Fun::Exp => exp(a),
        Fun::Expm1 => a.exp_m1(),
        Fun::Log => a.ln(),
        Fun::Log1p => a.ln_1p(),
        Fun::Log10 => a.log10(),
        Fun::Sqrt => a.sqrt(),
        Fun::Abs => a.abs(),
        Fun::Sign => sign(a),
        Fun::Sigmoid => sigmoid(a),
        Fun::Softplus => softplus(a),
        Fun::Pow => pow(a, b),
        Fun::Min => a.min(b),
        Fun::Max => a.max(b),
        Fun::Atan2 => a.atan2(b),
        Fun::Hypot => a.hypot(b),
    }
}

fn sign(a: f64) -> f64 {
    if a > 0.0 {
        1.0
    } else if a < 0.0 {
        -1.0
    } else {
        0.0 * a
    }
}

/// ln(1 + eˣ) without overflow.
fn softplus(a: f64) -> f64 {
    a.max(0.0) + (-a.abs()).exp().ln_1p()
}

/// aᵇ; an integral b of moderate size by repeated squaring (exact where the products are).
fn pow(a: f64, b: f64) -> f64 {
    if b.fract() == 0.0 && b.abs() <= 64.0 {
        powi(a, b as i32)
    } else {
        a.powf(b)
    }
}

/// aⁿ by repeated squaring, the same bits on every platform.
pub fn powi(a: f64, n: i32) -> f64 {
    let mut e = n.unsigned_abs();
    let (mut base, mut acc) = (a, 1.0);
    let mut first = true;
    while e > 0 {
        if e & 1 == 1 {
            acc = if first { base } else { acc * base };
            first = false;
        }
        e >>= 1;
        if e > 0 {
            base *= base;
        }
    }
    if n < 0 { 1.0 / acc } else { acc }
}

/// How an operand's tangent d enters a node's (see [`Graph::tangents`]).
#[derive(Clone, Copy)]
enum Partial {
    /// d
    One,
    /// p·d
    Times(Id),
    /// d / p
    Over(Id),
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum GNode {
    Input(u32),
    Const(f64),
    Op(Fun, [Id; 3]),
}

#[derive(Clone, Copy, PartialEq, Eq, Hash)]
enum Key {
    Input(u32),
    Const(u64),
    Op(Fun, [Id; 3]),
}

/// A DAG of scalar operations under construction (see the module doc).
#[derive(Clone, Debug, Default)]
pub struct Graph {
    nodes: Vec<GNode>,
    index: HashMap<KeyWrap, Id>,
    inputs: u32,
}

#[derive(Clone, Copy, PartialEq, Eq, Hash)]
struct KeyWrap(Key);

impl std::fmt::Debug for KeyWrap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("key")
    }
}

impl Graph {
    /// A graph with `inputs` input nodes (ids 0 … inputs − 1).
    pub fn new(inputs: usize) -> Self {
        let mut g = Graph::default();
        for i in 0..inputs {
            g.intern(GNode::Input(i as u32));
        }
        g.inputs = inputs as u32;
        g
    }

    pub fn input_count(&self) -> usize {
        self.inputs as usize
    }

    fn intern(&mut self, n: GNode) -> Id {
        let key = KeyWrap(match n {
            GNode::Input(i) => Key::Input(i),
            GNode::Const(c) => Key::Const(c.to_bits()),
            GNode::Op(f, a) => Key::Op(f, a),
        });
        if let Some(&id) = self.index.get(&key) {
            return id;
        }
        let id = self.nodes.len() as Id;
        self.nodes.push(n);
        self.index.insert(key, id);
        id
    }

    /// The input node i.
    pub fn input(&self, i: usize) -> Id {
        debug_assert!(i < self.inputs as usize);
        i as Id
    }

    pub fn constant(&mut self, c: f64) -> Id {
        self.intern(GNode::Const(c))
    }

    /// The value of a node if it is a constant.
    pub(crate) fn as_const(&self, id: Id) -> Option<f64> {
        match self.nodes[id as usize] {
            GNode::Const(c) => Some(c),
            _ => None,
        }
    }

    /// `f` applied to `args` (as many as [`Fun::arity`]), folded and simplified.
    pub(crate) fn apply(&mut self, f: Fun, args: &[Id]) -> Id {
        debug_assert_eq!(args.len(), f.arity());
        let mut a = [0 as Id; 3];
        a[..args.len()].copy_from_slice(args);
        let k: Vec<Option<f64>> = args.iter().map(|&x| self.as_const(x)).collect();
        if k.iter().all(Option::is_some) {
            let v = |i: usize| k.get(i).copied().flatten().unwrap_or(0.0);
            return self.constant(eval(f, v(0), v(1), v(2)));
        }
        let is = |i: usize, c: f64| k.get(i).copied().flatten() == Some(c);
        match f {
            Fun::Mul if is(1, 1.0) => return a[0],
            Fun::Mul if is(0, 1.0) => return a[1],
            Fun::Div if is(1, 1.0) => return a[0],
            Fun::Sub if is(1, 0.0) => return a[0],
            Fun::Add if is(1, 0.0) => return a[0],
            Fun::Add if is(0, 0.0) => return a[1],
            Fun::Neg => {
                if let GNode::Op(Fun::Neg, inner) = self.nodes[a[0] as usize] {
                    return inner[0];
                }
            }
            _ => {}
        }
        self.intern(GNode::Op(f, a))
    }

    pub fn add(&mut self, a: Id, b: Id) -> Id {
        self.apply(Fun::Add, &[a, b])
    }
    pub(crate) fn sub(&mut self, a: Id, b: Id) -> Id {
        self.apply(Fun::Sub, &[a, b])
    }
    pub(crate) fn mul(&mut self, a: Id, b: Id) -> Id {
        self.apply(Fun::Mul, &[a, b])
    }
    pub(crate) fn div(&mut self, a: Id, b: Id) -> Id {
        self.apply(Fun::Div, &[a, b])
    }
    pub(crate) fn neg(&mut self, a: Id) -> Id {
        self.apply(Fun::Neg, &[a])
    }
    /// a·b + c, one rounding.
    pub(crate) fn fma(&mut self, a: Id, b: Id, c: Id) -> Id {
        self.apply(Fun::Fma, &[a, b, c])
    }

    /// The partial derivatives of `outputs` with respect to `vars`, as nodes of this graph,
    /// by forward-mode differentiation of the expressions (done once, when a plant is
    /// built): for each output, its nonzero ∂output/∂vars[w] as (w, node), w ascending. A var
    /// may be any node: it is then a leaf (its own operands are not looked through, so an
    /// input computed in the graph is held fixed). Each node's tangent is the sum, over its
    /// operands in order, of the operand's partial times the operand's tangent, summed left
    /// to right; a partial or tangent 1 is not multiplied, −1 subtracts, and constants fold as
    /// everywhere in the graph, so a chain of constant factors becomes one constant (e.g.
    /// ∂(q + h·(−p − q))/∂q is the constant 1 + h·(−1)). `None` if an expression uses min,
    /// max or a power with a variable exponent (whose derivatives need a branch).
    pub(crate) fn tangents(
        &mut self,
        vars: &[Id],
        outputs: &[Id],
    ) -> Option<Vec<Vec<(usize, Id)>>> {
        let end = outputs.iter().map(|&o| o as usize + 1).max().unwrap_or(0);
        let mut var_of = vec![usize::MAX; end];
        for (w, &v) in vars.iter().enumerate() {
            if (v as usize) < end {
                var_of[v as usize] = w;
            }
        }
        let one = self.constant(1.0);
        let mut tan: Vec<Vec<(usize, Id)>> = vec![Vec::new(); end];
        for id in 0..end {
            if var_of[id] != usize::MAX {
                tan[id] = vec![(var_of[id], one)];
                continue;
            }
            let GNode::Op(f, args) = self.nodes[id] else {
                continue;
            };
            let o = id as Id;
            let (a, b) = (args[0], args[1]);
            // (operand, sign, its partial: None = 1, or the term as a function of the
            // operand's tangent d)
            let mut terms: Vec<(usize, bool, Partial)> = Vec::new();
            let mut push = |i: usize, neg: bool, p: Partial| terms.push((i, neg, p));
            match f {
                Fun::Add => {
                    push(0, false, Partial::One);
                    push(1, false, Partial::One);
                }
                Fun::Sub => {
                    push(0, false, Partial::One);
                    push(1, true, Partial::One);
                }
                Fun::Neg => push(0, true, Partial::One),
                Fun::Mul => {
                    push(0, false, Partial::Times(b));
                    push(1, false, Partial::Times(a));
                }
                Fun::Fma => {
                    push(0, false, Partial::Times(b));
                    push(1, false, Partial::Times(a));
                    push(2, false, Partial::One);
                }
                Fun::Div => {
                    push(0, false, Partial::Over(b));
                    let q = self.div(o, b);
                    push(1, true, Partial::Times(q));
                }
                Fun::Pow => {
                    let k = self.as_const(b)?;
                    let km1 = self.constant(k - 1.0);
                    let pw = self.apply(Fun::Pow, &[a, km1]);
                    let kc = self.constant(k);
                    let p = self.mul(kc, pw);
                    push(0, false, Partial::Times(p));
                }
                Fun::Min | Fun::Max => return None,
                Fun::Atan2 => {
                    // atan2(y, x): ∂/∂y = x/(x² + y²), ∂/∂x = −y/(x² + y²)
                    let (xx, yy) = (self.mul(b, b), self.mul(a, a));
                    let r2 = self.add(xx, yy);
                    let py = self.div(b, r2);
                    let px = self.div(a, r2);
                    push(0, false, Partial::Times(py));
                    push(1, true, Partial::Times(px));
                }
                Fun::Hypot => {
                    let pa = self.div(a, o);
                    let pb = self.div(b, o);
                    push(0, false, Partial::Times(pa));
                    push(1, false, Partial::Times(pb));
                }
                Fun::Sign => {}
                _ => {
                    let p = self.unary_partial(f, a, o);
                    push(0, false, Partial::Times(p));
                }
            }
            let mut acc: Vec<(usize, Id)> = Vec::new();
            // Per var, the terms in operand order.
            let mut by_var: std::collections::BTreeMap<usize, Vec<(bool, Id)>> = Default::default();
            for (i, neg, p) in terms {
                for &(w, d) in &tan[args[i] as usize] {
                    let t = match p {
                        Partial::One => d,
                        Partial::Times(p) => self.mul(p, d),
                        Partial::Over(p) => self.div(d, p),
                    };
                    by_var.entry(w).or_default().push((neg, t));
                }
            }
            for (w, ts) in by_var {
                let mut sum: Option<Id> = None;
                for (neg, t) in ts {
                    sum = Some(match (sum, neg) {
                        (None, false) => t,
                        (None, true) => self.neg(t),
                        (Some(s), false) => self.add(s, t),
                        (Some(s), true) => self.sub(s, t),
                    });
                }
                let s = sum.expect("a term");
                if self.as_const(s) != Some(0.0) {
                    acc.push((w, s));
                }
            }
            tan[id] = acc;
        }
        Some(outputs.iter().map(|&o| tan[o as usize].clone()).collect())
    }

    /// ∂f(a)/∂a as a node, for a one-operand `f` whose value at a is the node `o` (the
    /// derivatives of [`Tape::backward`]).
    fn unary_partial(&mut self, f: Fun, a: Id, o: Id) -> Id {
        let c = |g: &mut Self, v: f64| g.constant(v);
        match f {
            Fun::Sin => self.apply(Fun::Cos, &[a]),
            Fun::Cos => {
                let s = self.apply(Fun::Sin, &[a]);
                self.neg(s)
            }
            Fun::Tan => {
                let (one, sq) = (c(self, 1.0), self.mul(o, o));
                self.add(one, sq)
            }
            Fun::Asin | Fun::Acos => {
                let (one, sq) = (c(self, 1.0), self.mul(a, a));
                let d = self.sub(one, sq);
                let r = self.apply(Fun::Sqrt, &[d]);
                let num = c(self, if f == Fun::Asin { 1.0 } else { -1.0 });
                self.div(num, r)
            }
            Fun::Atan => {
                let (one, sq) = (c(self, 1.0), self.mul(a, a));
                let d = self.add(one, sq);
                self.div(one, d)
            }
            Fun::Sinh => self.apply(Fun::Cosh, &[a]),
            Fun::Cosh => self.apply(Fun::Sinh, &[a]),
            Fun::Tanh => {
                let (one, sq) = (c(self, 1.0), self.mul(o, o));
                self.sub(one, sq)
            }
            Fun::Exp => o,
            Fun::Expm1 => {
                let one = c(self, 1.0);
                self.add(o, one)
            }
            Fun::Log => {
                let one = c(self, 1.0);
                self.div(one, a)
            }
            Fun::Log1p => {
                let one = c(self, 1.0);
                let d = self.add(one, a);
                self.div(one, d)
            }
            Fun::Log10 => {
                let (one, ln10) = (c(self, 1.0), c(self, std::f64::consts::LN_10));
                let d = self.mul(a, ln10);
                self.div(one, d)
            }
            Fun::Sqrt => {
                let half = c(self, 0.5);
                self.div(half, o)
            }
            Fun::Abs => self.apply(Fun::Sign, &[a]),
            Fun::Sigmoid => {
                let one = c(self, 1.0);
                let d = self.sub(one, o);
                self.mul(o, d)
            }
            Fun::Softplus => self.apply(Fun::Sigmoid, &[a]),
            _ => unreachable!("{f:?} has its own rule"),
        }
    }

    /// The tape computing `outputs` (node ids) from the inputs.
    pub fn compile(&self, outputs: &[Id]) -> Tape {
        let n_in = self.inputs as usize;
        let mut needed = vec![false; self.nodes.len()];
        for &o in outputs {
            needed[o as usize] = true;
        }
        // Reverse creation order is a reverse topological order.
        let mut chosen: Vec<Option<(Op, [Id; 3], f64)>> = vec![None; self.nodes.len()];
        let mut const_slot = vec![false; self.nodes.len()];
        for id in (0..self.nodes.len()).rev() {
            if !needed[id] {
                continue;
            }
            match self.nodes[id] {
                GNode::Input(_) => {}
                GNode::Const(c) => {
                    const_slot[id] = true;
                    chosen[id] = Some((Op::Const, [0; 3], c));
                }
                GNode::Op(f, args) => {
                    let (op, operands, k, used) = self.specialise(f, args);
                    for &u in &used {
                        needed[u as usize] = true;
                    }
                    chosen[id] = Some((op, operands, k));
                }
            }
        }
        let mut slot = vec![u32::MAX; self.nodes.len()];
        for (i, s) in slot.iter_mut().enumerate().take(n_in) {
            *s = i as u32;
        }
        let mut ins = Vec::new();
        for id in n_in..self.nodes.len() {
            let Some((op, operands, k)) = chosen[id] else {
                continue;
            };
            if op == Op::Const && !const_slot[id] {
                continue;
            }
            let map = |x: Id| slot[x as usize];
            let arity = op.operands();
            let s = |j: usize| if j < arity { map(operands[j]) } else { 0 };
            ins.push(Ins {
                op,
                out: (n_in + ins.len()) as u32,
                a: s(0),
                b: s(1),
                c: s(2),
                k,
            });
            slot[id] = (n_in + ins.len() - 1) as u32;
        }
        let (schedule, runs) = schedule(n_in, &ins);
        Tape {
            n_in,
            outputs: outputs.iter().map(|&o| slot[o as usize]).collect(),
            ins,
            schedule,
            runs,
        }
    }

    /// The instruction for `f(args)`: (op, its slot operands, its constant, the nodes it
    /// reads).
    fn specialise(&self, f: Fun, args: [Id; 3]) -> (Op, [Id; 3], f64, Vec<Id>) {
        let k = |i: usize| self.as_const(args[i]);
        let all = |op: Op| (op, args, 0.0, args[..f.arity()].to_vec());
        let one = |op: Op, x: Id, c: f64| (op, [x, 0, 0], c, vec![x]);
        match f {
            Fun::Add => match (k(0), k(1)) {
                (_, Some(c)) => one(Op::AddC, args[0], c),
                (Some(c), _) => one(Op::AddC, args[1], c),
                _ => all(Op::Add),
            },
            Fun::Sub => match (k(0), k(1)) {
                (_, Some(c)) => one(Op::SubC, args[0], c),
                (Some(c), _) => one(Op::CSub, args[1], c),
                _ => all(Op::Sub),
            },
            Fun::Mul => match (k(0), k(1)) {
                (_, Some(c)) => one(Op::MulC, args[0], c),
                (Some(c), _) => one(Op::MulC, args[1], c),
                _ if args[0] == args[1] => one(Op::Square, args[0], 0.0),
                _ => all(Op::Mul),
            },
            Fun::Div => match (k(0), k(1)) {
                (_, Some(c)) => one(Op::DivC, args[0], c),
                (Some(c), _) => one(Op::CDiv, args[1], c),
                _ => all(Op::Div),
            },
            Fun::Fma => match (k(0), k(1), k(2)) {
                (Some(c), None, _) => (Op::FmaC, [args[1], args[2], 0], c, vec![args[1], args[2]]),
                (None, Some(c), _) => (Op::FmaC, [args[0], args[2], 0], c, vec![args[0], args[2]]),
                _ => all(Op::Fma),
            },
            Fun::Pow => match k(1) {
                Some(c) if c.fract() == 0.0 && c.abs() <= 64.0 => one(Op::Powi, args[0], c),
                Some(c) => one(Op::PowC, args[0], c),
                None => all(Op::Pow),
            },
            Fun::Min => match (k(0), k(1)) {
                (_, Some(c)) => one(Op::MinC, args[0], c),
                _ => all(Op::Min),
            },
            Fun::Max => match (k(0), k(1)) {
                (_, Some(c)) => one(Op::MaxC, args[0], c),
                _ => all(Op::Max),
            },
            Fun::Neg => all(Op::Neg),
            Fun::Sin => all(Op::Sin),
            Fun::Cos => all(Op::Cos),
            Fun::Tan => all(Op::Tan),
            Fun::Asin => all(Op::Asin),
            Fun::Acos => all(Op::Acos),
            Fun::Atan => all(Op::Atan),
            Fun::Sinh => all(Op::Sinh),
            Fun::Cosh => all(Op::Cosh),
            Fun::Tanh => all(Op::Tanh),
            Fun::Exp => all(Op::Exp),
            Fun::Expm1 => all(Op::Expm1),
            Fun::Log => all(Op::Log),
            Fun::Log1p => all(Op::Log1p),
            Fun::Log10 => all(Op::Log10),
            Fun::Sqrt => all(Op::Sqrt),
            Fun::Abs => all(Op::Abs),
            Fun::Sign => all(Op::Sign),
            Fun::Sigmoid => all(Op::Sigmoid),
            Fun::Softplus => all(Op::Softplus),
            Fun::Atan2 => all(Op::Atan2),
            Fun::Hypot => all(Op::Hypot),
        }
    }
}

/// A tape instruction's operation: a [`Fun`], or one with a constant folded in (`k`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    Const,
    Add,
    Sub,
    Mul,
    Div,
    Neg,
    Fma,
    /// a + k
    AddC,
    /// a − k
    SubC,
    /// k − a
    CSub,
    /// a·k
    MulC,
    /// a / k
    DivC,
    /// k / a
    CDiv,
    /// k·a + b, one rounding
    FmaC,
    /// a·a
    Square,
    /// a^k, k integral
    Powi,
    /// a^k
    PowC,
    MinC,
    MaxC,
    Sin,
    Cos,
    Tan,
    Asin,
    Acos,
    Atan,
    Sinh,
    Cosh,
    Tanh,
    Exp,
    Expm1,
    Log,
    Log1p,
    Log10,
    Sqrt,
    Abs,
    Sign,
    Sigmoid,
    Softplus,
    Pow,
    Min,
    Max,
    Atan2,
    Hypot,
}

impl Op {
    /// Slot operands read.
    fn operands(self) -> usize {
        match self {
            Op::Const => 0,
            Op::Add
            | Op::Sub
            | Op::Mul
            | Op::Div
            | Op::FmaC
            | Op::Pow
            | Op::Min
            | Op::Max
            | Op::Atan2
            | Op::Hypot => 2,
            Op::Fma => 3,
            _ => 1,
        }
    }
}

/// One instruction: `op` on slots a, b, c (and the constant k), written to its own slot
/// `out`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ins {
    pub op: Op,
    pub out: u32,
    pub a: u32,
    pub b: u32,
    pub c: u32,
    pub k: f64,
}

/// A compiled graph: the input slots, one instruction per further slot, and the slots of
/// the outputs (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct Tape {
    n_in: usize,
    /// In slot order (instruction i writes slot `n_in + i`): the reverse sweep's order.
    ins: Vec<Ins>,
    outputs: Vec<u32>,
    /// The forward's order: the instructions by level (1 + the largest level of their
    /// operands, the inputs' being 0), each level's grouped by operation, so that the
    /// forward dispatches on the operation once per run of one operation
    /// (see [`schedule`]).
    schedule: Vec<Ins>,
    /// The runs of `schedule`: each one's operation and end.
    runs: Vec<(Op, u32)>,
}

/// The forward schedule of instructions in slot order (the first writing slot `n_in`) and
/// its runs of one operation ([`Tape`]'s `schedule` and `runs`). Every instruction comes
/// after those writing its operands, so the order computes every slot as the slot order
/// does: each instruction is the same operations on the same operand values, and only
/// independent instructions change places (no value depends on it).
fn schedule(n_in: usize, ins: &[Ins]) -> (Vec<Ins>, Vec<(Op, u32)>) {
    let mut level = vec![0u32; n_in + ins.len()];
    for i in ins {
        let operands = [i.a, i.b, i.c];
        let deepest = operands[..i.op.operands()]
            .iter()
            .map(|&s| level[s as usize])
            .max()
            .unwrap_or(0);
        level[i.out as usize] = deepest + 1;
    }
    let mut order: Vec<Ins> = ins.to_vec();
    // Stable: within a level and operation, slot order.
    order.sort_by_key(|i| (level[i.out as usize], i.op as u8));
    let mut runs: Vec<(Op, u32)> = Vec::new();
    for (end, i) in order.iter().enumerate() {
        match runs.last_mut() {
            Some((op, e)) if *op == i.op => *e = end as u32 + 1,
            _ => runs.push((i.op, end as u32 + 1)),
        }
    }
    (order, runs)
}

#[inline(always)]
fn map<const L: usize>(a: [f64; L], f: impl Fn(f64) -> f64) -> [f64; L] {
    std::array::from_fn(|q| f(a[q]))
}

#[inline(always)]
fn zip<const L: usize>(a: [f64; L], b: [f64; L], f: impl Fn(f64, f64) -> f64) -> [f64; L] {
    std::array::from_fn(|q| f(a[q], b[q]))
}

impl Tape {
    /// Number of slots (inputs and instructions).
    pub fn slots(&self) -> usize {
        self.n_in + self.ins.len()
    }

    pub fn inputs(&self) -> usize {
        self.n_in
    }

    /// The slot of each output.
    pub fn outputs(&self) -> &[u32] {
        &self.outputs
    }

    pub fn instructions(&self) -> &[Ins] {
        &self.ins
    }

    kernels::multiversion! {
        /// Runs every instruction: `vals[..inputs()]` must hold the inputs, and every further
        /// slot is written (`vals.len() ≥ slots()`). Compiled once per build of the kernels
        /// ([`crate::core::lanes::Kernels`]), as the built-in plants' steps are: the lanes of
        /// an instruction are one vector operation, and a fused multiply-add one instruction.
        pub fn forward as [forward_generic, forward_avx2, forward_avx512]
            => forward_body<const L: usize>(&self, vals: &mut [[f64; L]]);
    }

    kernels::multiversion! {
        /// The reverse sweep: given the forward's `vals` and the outputs' cotangents already
        /// added into `adj` (zero elsewhere), adds every slot's cotangent, the inputs'
        /// included. Compiled once per build of the kernels, as [`Self::forward`].
        pub fn backward as [backward_generic, backward_avx2, backward_avx512]
            => backward_body<const L: usize>(&self, vals: &[[f64; L]], adj: &mut [[f64; L]]);
    }

    #[inline(always)]
    fn forward_body<const L: usize>(&self, vals: &mut [[f64; L]]) {
        debug_assert!(vals.len() >= self.slots());
        let mut start = 0;
        for &(op, end) in &self.runs {
            let run = &self.schedule[start..end as usize];
            start = end as usize;
            // Every instruction i of the run, `out` computed from the slot values v.
            macro_rules! each {
                (|$i:ident, $v:ident| $out:expr) => {
                    for $i in run {
                        let $v: &[[f64; L]] = vals;
                        let out: [f64; L] = $out;
                        vals[$i.out as usize] = out;
                    }
                };
            }
            match op {
                Op::Const => each!(|i, _v| [i.k; L]),
                Op::Add => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], |a, b| a + b)),
                Op::Sub => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], |a, b| a - b)),
                Op::Mul => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], |a, b| a * b)),
                Op::Div => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], |a, b| a / b)),
                Op::Neg => each!(|i, v| map(v[i.a as usize], |a| -a)),
                Op::Fma => each!(|i, v| {
                    let (a, b, c) = (v[i.a as usize], v[i.b as usize], v[i.c as usize]);
                    std::array::from_fn(|q| a[q].mul_add(b[q], c[q]))
                }),
                Op::AddC => each!(|i, v| map(v[i.a as usize], |a| a + i.k)),
                Op::SubC => each!(|i, v| map(v[i.a as usize], |a| a - i.k)),
                Op::CSub => each!(|i, v| map(v[i.a as usize], |a| i.k - a)),
                Op::MulC => each!(|i, v| map(v[i.a as usize], |a| a * i.k)),
                Op::DivC => each!(|i, v| map(v[i.a as usize], |a| a / i.k)),
                Op::CDiv => each!(|i, v| map(v[i.a as usize], |a| i.k / a)),
                Op::FmaC => {
                    each!(|i, v| zip(v[i.a as usize], v[i.b as usize], |a, b| i.k.mul_add(a, b)))
                }
                Op::Square => each!(|i, v| map(v[i.a as usize], |a| a * a)),
                Op::Powi => each!(|i, v| map(v[i.a as usize], |a| powi(a, i.k as i32))),
                Op::PowC => each!(|i, v| map(v[i.a as usize], |a| a.powf(i.k))),
                Op::MinC => each!(|i, v| map(v[i.a as usize], |a| a.min(i.k))),
                Op::MaxC => each!(|i, v| map(v[i.a as usize], |a| a.max(i.k))),
                Op::Sin => each!(|i, v| map(v[i.a as usize], f64::sin)),
                Op::Cos => each!(|i, v| map(v[i.a as usize], f64::cos)),
                Op::Tan => each!(|i, v| map(v[i.a as usize], f64::tan)),
                Op::Asin => each!(|i, v| map(v[i.a as usize], f64::asin)),
                Op::Acos => each!(|i, v| map(v[i.a as usize], f64::acos)),
                Op::Atan => each!(|i, v| map(v[i.a as usize], f64::atan)),
                Op::Sinh => each!(|i, v| map(v[i.a as usize], f64::sinh)),
                Op::Cosh => each!(|i, v| map(v[i.a as usize], f64::cosh)),
                Op::Tanh => each!(|i, v| {
                    let mut t = v[i.a as usize];
                    if L == 1 {
                        t[0] = tanh(t[0]);
                    } else {
                        tanh_slice(&mut t);
                    }
                    t
                }),
                Op::Exp => each!(|i, v| {
                    let mut t = v[i.a as usize];
                    exp_lanes(&mut t);
                    t
                }),
                Op::Expm1 => each!(|i, v| map(v[i.a as usize], f64::exp_m1)),
                Op::Log => each!(|i, v| map(v[i.a as usize], f64::ln)),
                Op::Log1p => each!(|i, v| map(v[i.a as usize], f64::ln_1p)),
                Op::Log10 => each!(|i, v| map(v[i.a as usize], f64::log10)),
                Op::Sqrt => each!(|i, v| map(v[i.a as usize], f64::sqrt)),
                Op::Abs => each!(|i, v| map(v[i.a as usize], f64::abs)),
                Op::Sign => each!(|i, v| map(v[i.a as usize], sign)),
                Op::Sigmoid => each!(|i, v| {
                    let mut t = v[i.a as usize];
                    if L == 1 {
                        t[0] = sigmoid(t[0]);
                    } else {
                        sigmoid_slice(&mut t);
                    }
                    t
                }),
                Op::Softplus => each!(|i, v| map(v[i.a as usize], softplus)),
                Op::Pow => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], pow)),
                Op::Min => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], f64::min)),
                Op::Max => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], f64::max)),
                Op::Atan2 => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], f64::atan2)),
                Op::Hypot => each!(|i, v| zip(v[i.a as usize], v[i.b as usize], f64::hypot)),
            }
        }
    }

    #[inline(always)]
    fn backward_body<const L: usize>(&self, vals: &[[f64; L]], adj: &mut [[f64; L]]) {
        for ins in self.ins.iter().rev() {
            let o = ins.out as usize;
            let g = adj[o];
            let (ia, ib, ic) = (ins.a as usize, ins.b as usize, ins.c as usize);
            let a = vals[ia];
            let out = vals[o];
            let k = ins.k;
            // d: ∂out/∂a per lane, for the one-operand functions.
            let d: [f64; L] = match ins.op {
                Op::Const => continue,
                Op::Add => {
                    add(&mut adj[ia], g);
                    add(&mut adj[ib], g);
                    continue;
                }
                Op::Sub => {
                    add(&mut adj[ia], g);
                    add(&mut adj[ib], map(g, |g| -g));
                    continue;
                }
                Op::Mul => {
                    let b = vals[ib];
                    add(&mut adj[ia], zip(g, b, |g, b| g * b));
                    add(&mut adj[ib], zip(g, a, |g, a| g * a));
                    continue;
                }
                Op::Div => {
                    let b = vals[ib];
                    add(&mut adj[ia], zip(g, b, |g, b| g / b));
                    let gb: [f64; L] = std::array::from_fn(|q| -g[q] * out[q] / b[q]);
                    add(&mut adj[ib], gb);
                    continue;
                }
                Op::Fma => {
                    let b = vals[ib];
                    add(&mut adj[ia], zip(g, b, |g, b| g * b));
                    add(&mut adj[ib], zip(g, a, |g, a| g * a));
                    add(&mut adj[ic], g);
                    continue;
                }
                Op::FmaC => {
                    add(&mut adj[ia], map(g, |g| g * k));
                    add(&mut adj[ib], g);
                    continue;
                }
                Op::Pow => {
                    let b = vals[ib];
                    let ga: [f64; L] = std::array::from_fn(|q| g[q] * b[q] * pow(a[q], b[q] - 1.0));
                    add(&mut adj[ia], ga);
                    let gb: [f64; L] = std::array::from_fn(|q| {
                        if a[q] > 0.0 {
                            g[q] * out[q] * a[q].ln()
                        } else {
                            0.0
                        }
                    });
                    add(&mut adj[ib], gb);
                    continue;
                }
                Op::Min | Op::Max => {
                    let b = vals[ib];
                    let (ga, gb): ([f64; L], [f64; L]) = (
                        std::array::from_fn(|q| if out[q] == a[q] { g[q] } else { 0.0 }),
                        std::array::from_fn(|q| if out[q] == a[q] { 0.0 } else { g[q] }),
                    );
                    let _ = b;
                    add(&mut adj[ia], ga);
                    add(&mut adj[ib], gb);
                    continue;
                }
                Op::Atan2 => {
                    // atan2(y, x): ∂/∂y = x/(x² + y²), ∂/∂x = −y/(x² + y²)
                    let x = vals[ib];
                    let r2: [f64; L] = std::array::from_fn(|q| x[q] * x[q] + a[q] * a[q]);
                    add(&mut adj[ia], std::array::from_fn(|q| g[q] * x[q] / r2[q]));
                    add(&mut adj[ib], std::array::from_fn(|q| -g[q] * a[q] / r2[q]));
                    continue;
                }
                Op::Hypot => {
                    let b = vals[ib];
                    add(&mut adj[ia], std::array::from_fn(|q| g[q] * a[q] / out[q]));
                    add(&mut adj[ib], std::array::from_fn(|q| g[q] * b[q] / out[q]));
                    continue;
                }
                Op::Neg => [-1.0; L],
                Op::AddC | Op::SubC => [1.0; L],
                Op::CSub => [-1.0; L],
                Op::MulC => [k; L],
                Op::DivC => [1.0 / k; L],
                Op::CDiv => zip(out, a, |o, a| -o / a),
                Op::Square => map(a, |a| 2.0 * a),
                Op::Powi => map(a, |a| k * powi(a, k as i32 - 1)),
                Op::PowC => map(a, |a| k * a.powf(k - 1.0)),
                Op::MinC => zip(out, a, |o, a| if o == a { 1.0 } else { 0.0 }),
                Op::MaxC => zip(out, a, |o, a| if o == a { 1.0 } else { 0.0 }),
                Op::Sin => map(a, f64::cos),
                Op::Cos => map(a, |a| -a.sin()),
                Op::Tan => map(out, |o| 1.0 + o * o),
                Op::Asin => map(a, |a| 1.0 / (1.0 - a * a).sqrt()),
                Op::Acos => map(a, |a| -1.0 / (1.0 - a * a).sqrt()),
                Op::Atan => map(a, |a| 1.0 / (1.0 + a * a)),
                Op::Sinh => map(a, f64::cosh),
                Op::Cosh => map(a, f64::sinh),
                Op::Tanh => map(out, |o| 1.0 - o * o),
                Op::Exp => out,
                Op::Expm1 => map(out, |o| o + 1.0),
                Op::Log => map(a, |a| 1.0 / a),
                Op::Log1p => map(a, |a| 1.0 / (1.0 + a)),
                Op::Log10 => map(a, |a| 1.0 / (a * std::f64::consts::LN_10)),
                Op::Sqrt => map(out, |o| 0.5 / o),
                Op::Abs => map(a, |a| sign(a) + 0.0),
                Op::Sign => [0.0; L],
                Op::Sigmoid => map(out, |o| o * (1.0 - o)),
                Op::Softplus => map(a, sigmoid),
            };
            add(&mut adj[ia], zip(g, d, |g, d| g * d));
        }
    }
}

#[inline(always)]
fn add<const L: usize>(dst: &mut [f64; L], v: [f64; L]) {
    for q in 0..L {
        dst[q] += v[q];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_subexpressions_are_one_instruction_and_constants_fold() {
        let mut g = Graph::new(2);
        let (x, y) = (g.input(0), g.input(1));
        let s1 = g.apply(Fun::Sin, &[x]);
        let s2 = g.apply(Fun::Sin, &[x]);
        assert_eq!(s1, s2);
        let two = g.constant(2.0);
        let three = g.constant(3.0);
        let six = g.mul(two, three);
        assert_eq!(g.as_const(six), Some(6.0));
        let one = g.constant(1.0);
        assert_eq!(g.mul(y, one), y);
        let a = g.mul(s1, six);
        let b = g.add(a, s2);
        let dead = g.apply(Fun::Cos, &[y]);
        let _ = dead;
        let t = g.compile(&[b]);
        // sin x, 6·sin x, + sin x: three instructions, the dead cos and the constants gone.
        assert_eq!(t.instructions().len(), 3, "{:?}", t.instructions());
        let mut v = vec![[0.0; 1]; t.slots()];
        v[0] = [0.7];
        t.forward(&mut v);
        let want = 0.7f64.sin() * 6.0 + 0.7f64.sin();
        assert_eq!(v[t.outputs()[0] as usize][0], want);
    }

    #[test]
    fn the_forward_runs_each_level_by_operation_and_computes_the_slot_orders_values() {
        let mut g = Graph::new(2);
        let (x, y) = (g.input(0), g.input(1));
        let sx = g.apply(Fun::Sin, &[x]);
        let s = g.add(x, y);
        let sy = g.apply(Fun::Sin, &[y]);
        let b = g.mul(sx, s);
        let c = g.mul(sy, s);
        let t = g.compile(&[b, c]);
        // Level 1: sin x, x + y, sin y (the two sines one run); level 2: the products.
        let ops: Vec<Op> = t.runs.iter().map(|r| r.0).collect();
        assert_eq!(ops, [Op::Add, Op::Sin, Op::Mul]);
        let mut v = vec![[0.0; 2]; t.slots()];
        v[0] = [0.3, -1.1];
        v[1] = [0.7, 2.5];
        t.forward(&mut v);
        for q in 0..2 {
            let (x, y) = (v[0][q], v[1][q]);
            assert_eq!(v[t.outputs()[0] as usize][q], x.sin() * (x + y));
            assert_eq!(v[t.outputs()[1] as usize][q], y.sin() * (x + y));
        }
    }

    #[test]
    fn powi_is_repeated_multiplication() {
        assert_eq!(powi(3.0, 4), 81.0);
        assert_eq!(powi(2.0, -2), 0.25);
        assert_eq!(powi(1.7, 0), 1.0);
        assert_eq!(powi(1.1, 2), 1.1 * 1.1);
    }
}
