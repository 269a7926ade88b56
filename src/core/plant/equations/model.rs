//! The symbolic model of an equations plant: its names (states, inputs, parameters, the
//! controller's states), its parsed equations, and their lowering into a [`Graph`] — the
//! plant's dynamics (discrete, or continuous with an integrator), the output map, and the
//! base controller (integral gains or equations). Every name is resolved here; an unknown
//! one is refused at its character with the closest known names.

use super::expr::{BinOp, Equation, Expr, ExprError, MAX_DEPTH, Node, Target, too_deep};
use super::tape::{Fun, Graph, Id};
use std::collections::HashMap;

/// The most states, inputs or controller states a model may have: the base controller is
/// designed on the linearisation, whose Riccati iteration costs (n + p)³ per step; 256 states
/// design in well under a second, a thousand take tens of seconds.
pub(crate) const MAX_NAMES: usize = 256;

/// The most integrator sub-steps per step h: the sub-steps are unrolled into the tape.
pub(crate) const MAX_SUBSTEPS: usize = 10_000;

/// Where [`Model::check_finite_at`] says a non-finite value is, unless told otherwise.
pub(crate) const AT_INITIAL_STATE: &str =
    "at the initial state (x₀, with the base controller's input there)";

/// How x⁺ follows from the equations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Time {
    /// `x⁺ = …`: the equations are the step.
    Discrete,
    /// `dx/dt = …`, integrated over one step h (the input held) in `substeps` equal steps.
    Continuous {
        integrator: Integrator,
        substeps: usize,
    },
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Integrator {
    /// x ← x + hₛ f(x, u)
    Euler,
    /// The classical fourth-order Runge–Kutta scheme.
    Rk4,
}

impl Integrator {
    pub fn name(self) -> &'static str {
        match self {
            Integrator::Euler => "euler",
            Integrator::Rk4 => "rk4",
        }
    }
}

/// Where a problem of a model is: which list of the specification, which entry.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Place {
    Equation(usize),
    Output(usize),
    ControllerEquation(usize),
    State(usize),
    Input(usize),
    Param(usize),
    ControllerState(usize),
    /// The specification as a whole (a count that does not fit, …).
    Whole,
    /// The base controller's equations as a whole (a state or an input they leave out).
    Controller,
}

/// A refusal of a model: where and what ([`ExprError`]'s span is inside that entry's text;
/// for names and [`Place::Whole`] it is empty).
#[derive(Clone, Debug, PartialEq)]
pub struct ModelError {
    pub place: Place,
    pub error: ExprError,
}

impl ModelError {
    fn at(place: Place, error: ExprError) -> Self {
        Self { place, error }
    }

    fn whole(message: impl Into<String>) -> Self {
        Self {
            place: Place::Whole,
            error: ExprError::new(0..0, message),
        }
    }
}

/// The base controller as equations: its states z with `z⁺ = …`, and every plant input
/// `u = …`, functions of x, z, z⁺ (written `z⁺`), r, δ and y.
#[derive(Clone, Debug, PartialEq)]
pub struct ControllerEquations {
    pub states: Vec<String>,
    pub equations: Vec<Equation>,
}

/// What a user writes (parsed): the input of [`Model::new`].
#[derive(Clone, Debug, PartialEq)]
pub struct ModelSpec {
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    /// Parameter names with their nominal values, in order.
    pub params: Vec<(String, f64)>,
    pub equations: Vec<Equation>,
    /// y = h(x), one expression per tracked output.
    pub outputs: Vec<Expr>,
    /// `None`: continuous-time equations are integrated by this, and substeps.
    pub integrator: Integrator,
    pub substeps: usize,
    pub controller: Option<ControllerEquations>,
    /// The equations as written (plant, outputs, controller), for descriptions.
    pub source: Vec<String>,
}

/// The functions an expression may call, with their numbers of arguments (`None`: two or
/// more).
pub(crate) const FUNCTIONS: [(&str, Option<usize>); 26] = [
    ("sin", Some(1)),
    ("cos", Some(1)),
    ("tan", Some(1)),
    ("asin", Some(1)),
    ("acos", Some(1)),
    ("atan", Some(1)),
    ("sinh", Some(1)),
    ("cosh", Some(1)),
    ("tanh", Some(1)),
    ("exp", Some(1)),
    ("expm1", Some(1)),
    ("log", Some(1)),
    ("ln", Some(1)),
    ("log1p", Some(1)),
    ("log10", Some(1)),
    ("sqrt", Some(1)),
    ("abs", Some(1)),
    ("sign", Some(1)),
    ("sigmoid", Some(1)),
    ("softplus", Some(1)),
    ("pow", Some(2)),
    ("atan2", Some(2)),
    ("hypot", Some(2)),
    ("min", None),
    ("max", None),
    ("clamp", Some(3)),
];

/// `fma(a, b, c)` = a·b + c with one rounding (also accepted; not in [`FUNCTIONS`] for
/// brevity of messages).
const FMA: &str = "fma";

/// Names that cannot be states, inputs, parameters or definitions.
pub(crate) const RESERVED: [&str; 6] = ["h", "pi", "r", "y", "delta", "δ"];

/// An expression with the entry of the specification it comes from.
#[derive(Clone, Debug, PartialEq)]
pub struct Placed {
    pub expr: Expr,
    pub place: Place,
}

/// A resolved model (see the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct Model {
    pub states: Vec<String>,
    pub inputs: Vec<String>,
    pub param_names: Vec<String>,
    pub time: Time,
    /// The right-hand side for each state, in state order (x⁺ or dx/dt).
    rhs: Vec<Placed>,
    /// Plant definitions by name.
    defs: HashMap<String, Placed>,
    pub outputs: Vec<Placed>,
    pub controller: Option<ResolvedController>,
    pub source: Vec<String>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct ResolvedController {
    pub states: Vec<String>,
    /// z⁺ per controller state, in order.
    next: Vec<Placed>,
    /// u per plant input, in order.
    inputs: Vec<Placed>,
    defs: HashMap<String, Placed>,
}

/// What a name means in one lowering.
#[derive(Clone)]
enum Bound {
    Node(Id),
    /// A vector signal (r, δ, y): its nodes.
    Vector(Vec<Id>),
}

/// The names visible to one lowering, with the nodes they stand for.
struct Env<'a> {
    names: HashMap<String, Bound>,
    defs: &'a HashMap<String, Placed>,
    memo: HashMap<String, Id>,
    active: Vec<String>,
    params: &'a [(String, f64)],
    h: f64,
    /// Names that exist but may not be used here, with why.
    forbid: Vec<(String, &'static str)>,
    /// Refuse a node whose value is a non-finite constant (lowering at a point).
    check: bool,
    /// Nested calls of [`Env::expr`] under way, through definitions too (bounded by
    /// [`MAX_DEPTH`], so that lowering never runs out of stack).
    depth: usize,
}

fn err(span: std::ops::Range<usize>, m: impl Into<String>) -> ExprError {
    ExprError::new(span, m)
}

impl Env<'_> {
    fn known_names(&self) -> Vec<String> {
        let mut v: Vec<String> = self.names.keys().cloned().collect();
        v.extend(self.defs.keys().cloned());
        v.extend(self.params.iter().map(|p| p.0.clone()));
        v.extend(["h", "pi"].map(String::from));
        v.sort();
        v
    }

    fn lower(&mut self, g: &mut Graph, e: &Placed) -> Result<Id, ModelError> {
        self.expr(g, &e.expr).map_err(|(place, error)| ModelError {
            place: place.unwrap_or(e.place),
            error,
        })
    }

    /// Lowers `e`; an error in a definition carries the definition's place. With `check`,
    /// a node that is a non-finite constant (from finite operands) is refused at its span.
    fn expr(&mut self, g: &mut Graph, e: &Expr) -> Result<Id, (Option<Place>, ExprError)> {
        if self.depth >= MAX_DEPTH {
            let mut m = too_deep(e.span.clone());
            if !self.active.is_empty() {
                let chain = if self.active.len() > 6 {
                    format!(
                        "{} → … → {}",
                        self.active[..3].join(" → "),
                        self.active[self.active.len() - 2..].join(" → ")
                    )
                } else {
                    self.active.join(" → ")
                };
                m.message = format!(
                    "{}, counted through the definitions it uses ({} definitions deep: {chain})",
                    m.message,
                    self.active.len()
                );
            }
            return Err((None, m));
        }
        self.depth += 1;
        let r = self.expr_checked(g, e);
        self.depth -= 1;
        r
    }

    fn expr_checked(&mut self, g: &mut Graph, e: &Expr) -> Result<Id, (Option<Place>, ExprError)> {
        let id = self.expr_inner(g, e)?;
        if self.check
            && let Some(v) = g.as_const(id)
            && !v.is_finite()
        {
            let what = match &e.node {
                Node::Binary(BinOp::Div, _, b) if self.value_of(g, b) == Some(0.0) => {
                    "a division by zero".to_string()
                }
                Node::Call(f, _) => format!("`{f}(…)` is {v}"),
                _ => format!("is {v}"),
            };
            return Err((
                None,
                err(e.span.clone(), format!("{what} {AT_INITIAL_STATE}")),
            ));
        }
        Ok(id)
    }

    /// The constant value of a sub-expression already lowered at a point.
    fn value_of(&mut self, g: &mut Graph, e: &Expr) -> Option<f64> {
        let id = self.expr_inner(g, e).ok()?;
        g.as_const(id)
    }

    fn expr_inner(&mut self, g: &mut Graph, e: &Expr) -> Result<Id, (Option<Place>, ExprError)> {
        let here = |m: ExprError| (None, m);
        Ok(match &e.node {
            Node::Number(x) => g.constant(*x),
            Node::Name(name) => self.name(g, name, e)?,
            Node::Index(name, i) => match self.names.get(name.as_str()) {
                Some(Bound::Vector(v)) => match v.get(*i) {
                    Some(&id) => id,
                    None => {
                        return Err(here(err(
                            e.span.clone(),
                            format!(
                                "`{name}` has {} component{} (indices 0 … {}), not [{i}]",
                                v.len(),
                                if v.len() == 1 { "" } else { "s" },
                                v.len().saturating_sub(1)
                            ),
                        )));
                    }
                },
                _ => {
                    return Err(here(err(
                        e.span.clone(),
                        format!(
                            "`{name}[…]`: only the vector signals r, δ (delta) and y of the base controller are indexed"
                        ),
                    )));
                }
            },
            Node::Neg(a) => {
                let a = self.expr(g, a)?;
                g.neg(a)
            }
            Node::Binary(op, a, b) => {
                let (a, b) = (self.expr(g, a)?, self.expr(g, b)?);
                match op {
                    BinOp::Add => g.add(a, b),
                    BinOp::Sub => g.sub(a, b),
                    BinOp::Mul => g.mul(a, b),
                    BinOp::Div => g.div(a, b),
                    BinOp::Pow => g.apply(Fun::Pow, &[a, b]),
                }
            }
            Node::Call(name, args) => {
                if name == "next" {
                    return Err(here(err(
                        e.span.clone(),
                        "write the next value of a controller state as `z⁺`",
                    )));
                }
                let arity = FUNCTIONS
                    .iter()
                    .find(|f| f.0 == name)
                    .map(|f| f.1)
                    .or((name == FMA).then_some(Some(3)));
                let Some(arity) = arity else {
                    let names: Vec<String> = FUNCTIONS
                        .iter()
                        .map(|f| f.0.to_string())
                        .chain([FMA.to_string()])
                        .collect();
                    let mut m = err(
                        e.span.start..e.span.start + name.len(),
                        format!("unknown function `{name}`"),
                    );
                    m = match crate::core::names::closest(name, &names) {
                        Some(b) => m.with_help(format!(
                            "did you mean `{b}`? (the functions: {})",
                            names.join(", ")
                        )),
                        None => m.with_help(format!("the functions: {}", names.join(", "))),
                    };
                    return Err(here(m));
                };
                let ok = match arity {
                    Some(k) => args.len() == k,
                    None => args.len() >= 2,
                };
                if !ok {
                    let want = match arity {
                        Some(1) => "1 argument".to_string(),
                        Some(k) => format!("{k} arguments"),
                        None => "2 or more arguments".to_string(),
                    };
                    return Err(here(err(
                        e.span.clone(),
                        format!("`{name}` takes {want}, got {}", args.len()),
                    )));
                }
                let mut ids = Vec::with_capacity(args.len());
                for a in args {
                    ids.push(self.expr(g, a)?);
                }
                match name.as_str() {
                    "pow" => g.apply(Fun::Pow, &ids),
                    "atan2" => g.apply(Fun::Atan2, &ids),
                    "hypot" => g.apply(Fun::Hypot, &ids),
                    "fma" => g.apply(Fun::Fma, &ids),
                    "min" | "max" => {
                        let f = if name == "min" { Fun::Min } else { Fun::Max };
                        let mut acc = ids[0];
                        for &b in &ids[1..] {
                            acc = g.apply(f, &[acc, b]);
                        }
                        acc
                    }
                    "clamp" => {
                        let lo = g.apply(Fun::Max, &[ids[0], ids[1]]);
                        g.apply(Fun::Min, &[lo, ids[2]])
                    }
                    other => {
                        let f = Fun::unary_named(other).expect("a listed function");
                        g.apply(f, &ids)
                    }
                }
            }
        })
    }

    fn name(
        &mut self,
        g: &mut Graph,
        name: &str,
        e: &Expr,
    ) -> Result<Id, (Option<Place>, ExprError)> {
        if let Some(b) = self.names.get(name) {
            return match b {
                Bound::Node(id) => Ok(*id),
                Bound::Vector(v) if v.len() == 1 => Ok(v[0]),
                Bound::Vector(v) => Err((
                    None,
                    err(
                        e.span.clone(),
                        format!(
                            "`{name}` has {} components: write {name}[0] … {name}[{}]",
                            v.len(),
                            v.len() - 1
                        ),
                    ),
                )),
            };
        }
        if let Some(&id) = self.memo.get(name) {
            return Ok(id);
        }
        if let Some(def) = self.defs.get(name) {
            if self.active.iter().any(|a| a == name) {
                return Err((
                    Some(def.place),
                    err(
                        def.expr.span.clone(),
                        format!(
                            "`{name}` is defined in terms of itself ({} → {name})",
                            self.active.join(" → ")
                        ),
                    ),
                ));
            }
            self.active.push(name.to_string());
            let def = def.clone();
            let r = self
                .expr(g, &def.expr)
                .map_err(|(p, m)| (Some(p.unwrap_or(def.place)), m));
            self.active.pop();
            let id = r?;
            self.memo.insert(name.to_string(), id);
            return Ok(id);
        }
        if let Some((_, v)) = self.params.iter().find(|p| p.0 == name) {
            return Ok(g.constant(*v));
        }
        match name {
            "h" => return Ok(g.constant(self.h)),
            "pi" | "π" => return Ok(g.constant(std::f64::consts::PI)),
            _ => {}
        }
        if let Some((_, why)) = self.forbid.iter().find(|f| f.0 == name) {
            return Err((
                None,
                err(
                    e.span.clone(),
                    format!("`{name}` cannot be used here: {why}"),
                ),
            ));
        }
        let known = self.known_names();
        let mut m = err(e.span.clone(), format!("unknown name `{name}`"));
        let is_function = FUNCTIONS.iter().any(|f| f.0 == name);
        m = if is_function {
            m.with_help(format!("`{name}` is a function: call it as {name}(…)"))
        } else {
            match crate::core::names::closest(name, &known) {
                Some(b) => m.with_help(format!(
                    "did you mean `{b}`? (known here: {})",
                    known.join(", ")
                )),
                None => m.with_help(format!("known here: {}", known.join(", "))),
            }
        };
        Err((None, m))
    }
}

/// Nodes of one lowering of the controller: z⁺ and u.
pub(crate) struct ControllerNodes {
    pub next: Vec<Id>,
    pub inputs: Vec<Id>,
}

impl Model {
    /// Resolves a specification: names distinct and not reserved, one equation per state
    /// (all `dx/dt` or all `x⁺`), every symbol known.
    pub fn new(spec: &ModelSpec) -> Result<Model, Vec<ModelError>> {
        let mut errors = Vec::new();
        let mut seen: HashMap<String, &'static str> = HashMap::new();
        let function_names: Vec<&str> = FUNCTIONS.iter().map(|f| f.0).collect();
        let reserved = |name: &str| {
            RESERVED.contains(&name)
                || function_names.contains(&name)
                || name == FMA
                || name == "next"
        };
        let mut check_name = |name: &str,
                              what: &'static str,
                              place: Place,
                              errors: &mut Vec<ModelError>| {
            let msg = if !super::expr::is_valid_name(name) {
                Some(format!(
                    "{what} {name:?} is not a name: expected a letter or `_` followed by letters, digits or `_`"
                ))
            } else if reserved(name) {
                Some(format!(
                    "{what} {name:?} is a reserved name (h, pi, r, y, delta and the functions are built in)"
                ))
            } else {
                seen.get(name)
                    .map(|other| format!("{what} {name:?} is also the name of a {other}"))
            };
            match msg {
                Some(m) => errors.push(ModelError::at(place, ExprError::new(0..0, m))),
                None => {
                    seen.insert(name.to_string(), what);
                }
            }
        };
        for (i, s) in spec.states.iter().enumerate() {
            check_name(s, "state", Place::State(i), &mut errors);
        }
        for (i, s) in spec.inputs.iter().enumerate() {
            check_name(s, "input", Place::Input(i), &mut errors);
        }
        for (i, (s, _)) in spec.params.iter().enumerate() {
            check_name(s, "parameter", Place::Param(i), &mut errors);
        }
        if let Some(c) = &spec.controller {
            for (i, s) in c.states.iter().enumerate() {
                check_name(
                    s,
                    "controller state",
                    Place::ControllerState(i),
                    &mut errors,
                );
            }
        }
        for (what, count) in [
            ("states", spec.states.len()),
            ("inputs", spec.inputs.len()),
            (
                "controller states",
                spec.controller.as_ref().map_or(0, |c| c.states.len()),
            ),
        ] {
            if count > MAX_NAMES {
                errors.push(ModelError::whole(format!(
                    "{count} {what}, more than the {MAX_NAMES} an equations plant may have (the base controller's design on the linearisation grows with the cube of the states)"
                )));
            }
        }
        if spec.substeps > MAX_SUBSTEPS {
            errors.push(ModelError::whole(format!(
                "{} integrator sub-steps per step, expected at most {MAX_SUBSTEPS} (they are unrolled into the tape)",
                spec.substeps
            )));
        }
        if !errors.is_empty() {
            // Bad names or sizes: what the equations would say about them is noise.
            return Err(errors);
        }
        if spec.states.is_empty() {
            errors.push(ModelError::whole(
                "no states: expected at least one name in `states`",
            ));
        }
        if spec.outputs.is_empty() {
            errors.push(ModelError::whole(
                "no outputs: expected at least one tracked output in `outputs` (e.g. the name of a state)",
            ));
        }
        let n = spec.states.len();
        let mut rhs: Vec<Option<Placed>> = vec![None; n];
        let mut defs: HashMap<String, Placed> = HashMap::new();
        let mut kind: Option<(bool, usize)> = None;
        for (i, eq) in spec.equations.iter().enumerate() {
            let place = Place::Equation(i);
            let sp = eq.target_span.clone();
            let placed = Placed {
                expr: eq.rhs.clone(),
                place,
            };
            let (name, continuous) = match &eq.target {
                Target::Derivative(nm) => (nm, Some(true)),
                Target::Next(nm) => (nm, Some(false)),
                Target::Define(nm) => (nm, None),
            };
            let state = spec.states.iter().position(|s| s == name);
            match (continuous, state) {
                (Some(c), Some(j)) => {
                    let kind_name = |c: bool| {
                        if c {
                            "continuous-time (dx/dt = …)"
                        } else {
                            "discrete-time (x⁺ = …)"
                        }
                    };
                    if let Some((k, first)) = kind
                        && k != c
                    {
                        errors.push(ModelError::at(
                            place,
                            err(
                                sp.clone(),
                                format!(
                                    "is a {} equation, but equation {} is {}",
                                    kind_name(c),
                                    first + 1,
                                    kind_name(k)
                                ),
                            )
                            .with_help("write every state's equation as dx/dt = … (continuous time) or every one as x⁺ = … (discrete time)"),
                        ));
                    }
                    kind.get_or_insert((c, i));
                    if rhs[j].is_some() {
                        errors.push(ModelError::at(
                            place,
                            err(sp, format!("state `{name}` has a second equation")),
                        ));
                    } else {
                        rhs[j] = Some(placed);
                    }
                }
                (Some(_), None) => {
                    let mut m = err(
                        sp,
                        format!("`{name}` is not a state (the states: {})", spec.states.join(", ")),
                    );
                    if let Some(b) = crate::core::names::closest(name, &spec.states) {
                        m = m.with_help(format!("did you mean `{b}`?"));
                    }
                    errors.push(ModelError::at(place, m));
                }
                (None, Some(_)) => errors.push(ModelError::at(
                    place,
                    err(
                        sp,
                        format!("`{name}` is a state: write d{name}/dt = … (continuous time) or {name}⁺ = … (discrete time)"),
                    )
                    .with_help("a plain `name = …` defines an intermediate quantity, which must not be a state"),
                )),
                (None, None) => {
                    if seen.contains_key(name.as_str()) || reserved(name) {
                        errors.push(ModelError::at(
                            place,
                            err(
                                sp,
                                format!("`{name}` cannot be defined: it is already an input, parameter or built-in name"),
                            ),
                        ));
                    } else if defs.insert(name.clone(), placed).is_some() {
                        errors.push(ModelError::at(place, err(sp, format!("`{name}` is defined twice"))));
                    }
                }
            }
        }
        let missing: Vec<String> = spec
            .states
            .iter()
            .zip(&rhs)
            .filter(|(_, r)| r.is_none())
            .map(|(s, _)| format!("`{s}`"))
            .collect();
        if !missing.is_empty() {
            let have = n - missing.len();
            errors.push(ModelError::whole(format!(
                "{have} state equation{} for {n} state{}: no equation for {} (expected one `dx/dt = …` or `x⁺ = …` per state)",
                if have == 1 { "" } else { "s" },
                if n == 1 { "" } else { "s" },
                missing.join(", ")
            )));
        }
        let time = match kind {
            Some((false, _)) => Time::Discrete,
            _ => Time::Continuous {
                integrator: spec.integrator,
                substeps: spec.substeps.max(1),
            },
        };
        let controller = spec.controller.as_ref().map(|c| {
            let mut next: Vec<Option<Placed>> = vec![None; c.states.len()];
            let mut inputs: Vec<Option<Placed>> = vec![None; spec.inputs.len()];
            let mut cdefs: HashMap<String, Placed> = HashMap::new();
            for (i, eq) in c.equations.iter().enumerate() {
                let place = Place::ControllerEquation(i);
                let sp = eq.target_span.clone();
                let placed = Placed {
                    expr: eq.rhs.clone(),
                    place,
                };
                match &eq.target {
                    Target::Next(nm) => match c.states.iter().position(|s| s == nm) {
                        Some(j) if next[j].is_none() => next[j] = Some(placed),
                        Some(_) => errors.push(ModelError::at(
                            place,
                            err(sp, format!("controller state `{nm}` has a second equation")),
                        )),
                        None => errors.push(ModelError::at(
                            place,
                            err(
                                sp,
                                format!(
                                    "`{nm}` is not a controller state (base_controller.states: {})",
                                    c.states.join(", ")
                                ),
                            ),
                        )),
                    },
                    Target::Derivative(nm) => errors.push(ModelError::at(
                        place,
                        err(sp, format!("the base controller runs in discrete time: write {nm}⁺ = … for its states")),
                    )),
                    Target::Define(nm) => {
                        if let Some(j) = spec.inputs.iter().position(|s| s == nm) {
                            if inputs[j].is_some() {
                                errors.push(ModelError::at(place, err(sp, format!("input `{nm}` is given twice"))));
                            }
                            inputs[j] = Some(placed);
                        } else if seen.contains_key(nm.as_str()) || reserved(nm) {
                            errors.push(ModelError::at(
                                place,
                                err(
                                    sp,
                                    format!("`{nm}` cannot be defined here: it is a state, parameter or built-in name"),
                                ),
                            ));
                        } else if cdefs.insert(nm.clone(), placed).is_some() {
                            errors.push(ModelError::at(place, err(sp, format!("`{nm}` is defined twice"))));
                        }
                    }
                }
            }
            for (s, e) in c.states.iter().zip(&next) {
                if e.is_none() {
                    errors.push(ModelError {
                        place: Place::Controller,
                        error: ExprError::new(0..0, format!(
                            "the base controller has no equation for its state `{s}` (expected `{s}⁺ = …`)"
                        )),
                    });
                }
            }
            for (u, e) in spec.inputs.iter().zip(&inputs) {
                if e.is_none() {
                    errors.push(ModelError {
                        place: Place::Controller,
                        error: ExprError::new(0..0, format!(
                            "the base controller does not give the input `{u}` (expected `{u} = …` in base_controller.equations)"
                        )),
                    });
                }
            }
            ResolvedController {
                states: c.states.clone(),
                next: next.into_iter().flatten().collect(),
                inputs: inputs.into_iter().flatten().collect(),
                defs: cdefs,
            }
        });
        if !errors.is_empty() {
            return Err(errors);
        }
        let model = Model {
            states: spec.states.clone(),
            inputs: spec.inputs.clone(),
            param_names: spec.params.iter().map(|p| p.0.clone()).collect(),
            time,
            rhs: rhs.into_iter().flatten().collect(),
            defs,
            outputs: spec
                .outputs
                .iter()
                .enumerate()
                .map(|(i, e)| Placed {
                    expr: e.clone(),
                    place: Place::Output(i),
                })
                .collect(),
            controller,
            source: spec.source.clone(),
        };
        model.resolve_all(&spec.params)?;
        Ok(model)
    }

    pub fn state_dim(&self) -> usize {
        self.states.len()
    }

    pub fn input_dim(&self) -> usize {
        self.inputs.len()
    }

    pub(crate) fn output_dim(&self) -> usize {
        self.outputs.len()
    }

    pub(crate) fn controller_states(&self) -> usize {
        self.controller.as_ref().map_or(0, |c| c.states.len())
    }

    /// The components of x the outputs are, if every output is a state's name.
    pub(crate) fn output_states(&self) -> Option<Vec<usize>> {
        self.outputs
            .iter()
            .map(|o| match &o.expr.node {
                Node::Name(n) => self.states.iter().position(|s| s == n),
                _ => None,
            })
            .collect()
    }

    /// Lowers every expression once on placeholder inputs, collecting every problem.
    fn resolve_all(&self, params: &[(String, f64)]) -> Result<(), Vec<ModelError>> {
        let (n, m, p, nz) = (
            self.state_dim(),
            self.input_dim(),
            self.output_dim(),
            self.controller_states(),
        );
        let mut g = Graph::new(n + m + 3 * p + nz);
        let x: Vec<Id> = (0..n).map(|i| g.input(i)).collect();
        let u: Vec<Id> = (0..m).map(|i| g.input(n + i)).collect();
        let mut errors = Vec::new();
        if let Err(e) = self.lower_rhs(&mut g, params, 1.0, false, &x, &u) {
            errors.extend(e);
        }
        if let Err(e) = self.lower_outputs(&mut g, params, 1.0, false, &x) {
            errors.extend(e);
        }
        if self.controller.is_some() {
            let sig = |k: usize| -> Vec<Id> { (0..p).map(|i| (n + m + k * p + i) as Id).collect() };
            let z: Vec<Id> = (0..nz).map(|i| (n + m + 3 * p + i) as Id).collect();
            if let Err(e) = self.lower_controller(
                &mut g,
                params,
                1.0,
                &x,
                &z,
                &sig(0),
                &sig(1),
                &sig(2),
                false,
            ) {
                errors.extend(e);
            }
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(errors)
        }
    }

    fn env<'a>(
        &'a self,
        params: &'a [(String, f64)],
        h: f64,
        defs: &'a HashMap<String, Placed>,
    ) -> Env<'a> {
        Env {
            names: HashMap::new(),
            defs,
            memo: HashMap::new(),
            active: Vec::new(),
            params,
            h,
            forbid: Vec::new(),
            check: false,
            depth: 0,
        }
    }

    /// The right-hand sides (x⁺, or dx/dt) at states `x` and inputs `u`.
    pub(crate) fn lower_rhs(
        &self,
        g: &mut Graph,
        params: &[(String, f64)],
        h: f64,
        check: bool,
        x: &[Id],
        u: &[Id],
    ) -> Result<Vec<Id>, Vec<ModelError>> {
        let mut env = self.env(params, h, &self.defs);
        env.check = check;
        for (s, &id) in self.states.iter().zip(x) {
            env.names.insert(s.clone(), Bound::Node(id));
        }
        for (s, &id) in self.inputs.iter().zip(u) {
            env.names.insert(s.clone(), Bound::Node(id));
        }
        for s in ["r", "delta", "δ", "y"] {
            env.forbid.push((s.to_string(), "the plant's equations see states, inputs and parameters; the reference and the outputs are the base controller's"));
        }
        collect(self.rhs.iter().map(|e| env.lower(g, e)))
    }

    /// The outputs y = h(x).
    pub(crate) fn lower_outputs(
        &self,
        g: &mut Graph,
        params: &[(String, f64)],
        h: f64,
        check: bool,
        x: &[Id],
    ) -> Result<Vec<Id>, Vec<ModelError>> {
        // Outputs may use the plant's definitions that depend on states alone.
        let mut env = self.env(params, h, &self.defs);
        env.check = check;
        for (s, &id) in self.states.iter().zip(x) {
            env.names.insert(s.clone(), Bound::Node(id));
        }
        for s in &self.inputs {
            env.forbid
                .push((s.clone(), "the outputs y = h(x) depend on the states alone"));
        }
        for s in ["r", "delta", "δ", "y"] {
            env.forbid.push((
                s.to_string(),
                "the outputs y = h(x) depend on the states alone",
            ));
        }
        collect(self.outputs.iter().map(|e| env.lower(g, e)))
    }

    /// The controller's z⁺ and u (the equations form) at x, z, r, δ and y.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn lower_controller(
        &self,
        g: &mut Graph,
        params: &[(String, f64)],
        h: f64,
        x: &[Id],
        z: &[Id],
        r: &[Id],
        delta: &[Id],
        y: &[Id],
        check: bool,
    ) -> Result<ControllerNodes, Vec<ModelError>> {
        let c = self.controller.as_ref().expect("a controller in equations");
        let mut env = self.env(params, h, &c.defs);
        env.check = check;
        for (s, &id) in self.states.iter().zip(x) {
            env.names.insert(s.clone(), Bound::Node(id));
        }
        for (s, &id) in c.states.iter().zip(z) {
            env.names.insert(s.clone(), Bound::Node(id));
        }
        env.names.insert("r".into(), Bound::Vector(r.to_vec()));
        env.names
            .insert("delta".into(), Bound::Vector(delta.to_vec()));
        env.names.insert("δ".into(), Bound::Vector(delta.to_vec()));
        env.names.insert("y".into(), Bound::Vector(y.to_vec()));
        for s in &c.states {
            env.forbid.push((format!("{s}⁺"), "a next value is known only once its equation is: the inputs may use it, the controller states' equations may not"));
        }
        for s in &self.inputs {
            env.forbid
                .push((s.clone(), "an input is what the base controller computes"));
        }
        let next = collect(c.next.iter().map(|e| env.lower(g, e)))?;
        for (s, &id) in c.states.iter().zip(&next) {
            env.names.insert(format!("{s}⁺"), Bound::Node(id));
        }
        env.forbid.clear();
        for s in &self.inputs {
            env.forbid.push((
                s.clone(),
                "an input is what the base controller computes, not one of its operands",
            ));
        }
        let inputs = collect(c.inputs.iter().map(|e| env.lower(g, e)))?;
        Ok(ControllerNodes { next, inputs })
    }

    /// The state after one step of h from `x` with the input `u` held: the equations
    /// themselves (discrete time) or the integrator's sub-steps (continuous time).
    pub(crate) fn lower_step(
        &self,
        g: &mut Graph,
        params: &[(String, f64)],
        h: f64,
        x: &[Id],
        u: &[Id],
    ) -> Result<Vec<Id>, Vec<ModelError>> {
        let Time::Continuous {
            integrator,
            substeps,
        } = self.time
        else {
            return self.lower_rhs(g, params, h, false, x, u);
        };
        let hs = h / substeps as f64;
        let mut x = x.to_vec();
        // x + c·k, elementwise
        let axpy = |g: &mut Graph, x: &[Id], c: f64, k: &[Id]| -> Vec<Id> {
            let c = g.constant(c);
            x.iter()
                .zip(k)
                .map(|(&xi, &ki)| {
                    let t = g.mul(c, ki);
                    g.add(xi, t)
                })
                .collect()
        };
        for _ in 0..substeps {
            x = match integrator {
                Integrator::Euler => {
                    let k1 = self.lower_rhs(g, params, h, false, &x, u)?;
                    axpy(g, &x, hs, &k1)
                }
                Integrator::Rk4 => {
                    let k1 = self.lower_rhs(g, params, h, false, &x, u)?;
                    let x2 = axpy(g, &x, hs / 2.0, &k1);
                    let k2 = self.lower_rhs(g, params, h, false, &x2, u)?;
                    let x3 = axpy(g, &x, hs / 2.0, &k2);
                    let k3 = self.lower_rhs(g, params, h, false, &x3, u)?;
                    let x4 = axpy(g, &x, hs, &k3);
                    let k4 = self.lower_rhs(g, params, h, false, &x4, u)?;
                    let two = g.constant(2.0);
                    // (k1 + 2 k2 + 2 k3 + k4), then x + hₛ/6 · it
                    let sum: Vec<Id> = (0..x.len())
                        .map(|i| {
                            let a = g.mul(two, k2[i]);
                            let b = g.mul(two, k3[i]);
                            let s = g.add(k1[i], a);
                            let s = g.add(s, b);
                            g.add(s, k4[i])
                        })
                        .collect();
                    axpy(g, &x, hs / 6.0, &sum)
                }
            };
        }
        Ok(x)
    }
}

fn collect(it: impl Iterator<Item = Result<Id, ModelError>>) -> Result<Vec<Id>, Vec<ModelError>> {
    let mut ok = Vec::new();
    let mut errors = Vec::new();
    for r in it {
        match r {
            Ok(id) => ok.push(id),
            Err(e) => errors.push(e),
        }
    }
    if errors.is_empty() {
        Ok(ok)
    } else {
        Err(errors)
    }
}

impl Model {
    /// Refuses a non-finite value at a point — a division by zero, the log of a negative
    /// number, an overflow — at the smallest sub-expression that makes it: the outputs at
    /// x, the right-hand sides at (x, u), and the controller's equations (if any) at x with
    /// z = 0, δ = 0 and r = y(x).
    pub(crate) fn check_finite_at(
        &self,
        params: &[(String, f64)],
        h: f64,
        x: &[f64],
        u: &[f64],
    ) -> Result<(), Vec<ModelError>> {
        let mut g = Graph::new(0);
        let xs: Vec<Id> = x.iter().map(|&v| g.constant(v)).collect();
        let us: Vec<Id> = u.iter().map(|&v| g.constant(v)).collect();
        let y = self.lower_outputs(&mut g, params, h, true, &xs)?;
        self.lower_rhs(&mut g, params, h, true, &xs, &us)?;
        if let Some(c) = &self.controller {
            let zero = g.constant(0.0);
            let z = vec![zero; c.states.len()];
            let d = vec![zero; y.len()];
            self.lower_controller(&mut g, params, h, &xs, &z, &y, &d, &y, true)?;
        }
        Ok(())
    }

    /// [`Model::check_finite_at`] with the point named `at` in the messages (e.g. "at the
    /// operating point") instead of [`AT_INITIAL_STATE`].
    pub(crate) fn check_finite_at_point(
        &self,
        params: &[(String, f64)],
        h: f64,
        x: &[f64],
        u: &[f64],
        at: &str,
    ) -> Result<(), Vec<ModelError>> {
        self.check_finite_at(params, h, x, u).map_err(|errors| {
            errors
                .into_iter()
                .map(|mut e| {
                    e.error.message = e.error.message.replace(AT_INITIAL_STATE, at);
                    e
                })
                .collect()
        })
    }
}
