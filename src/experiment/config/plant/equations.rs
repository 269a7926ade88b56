//! `[plant] kind = "equations"`: a plant written as equations
//! ([`crate::core::plant::equations`]), with its base controller in `[base_controller]`.
//!
//! | `[plant]` key | default | |
//! |---|---|---|
//! | `states`, `inputs` | required | names of x's and u's components, in order |
//! | `params` | none | `{ name = value, … }`: named constants, changed by `[true_plant.params]` and `[training.plant_family.params]` |
//! | `equations` | required | one per state, all `"dx/dt = …"` (continuous time) or all `"x⁺ = …"` (discrete time; `x+` too), and definitions `"name = …"` |
//! | `outputs` | required | the tracked outputs y = h(x), one expression of the states each |
//! | `h` | required | the step (s): the integration step, or a discrete plant's period |
//! | `integrator`, `substeps` | `"rk4"`, 1 | continuous time: `"rk4"` or `"euler"`, sub-steps per h |
//! | `velocities` | `[]` | state indices penalised by `loss.q_speed` |
//! | `planar_agents` | false | the outputs are (x, y) positions of agents, in pairs: the robots' collision and obstacle terms and reference keys apply |
//!
//! `[base_controller]`: `gains = "lqr"` (default; `Q`, `R` as for the linear kind),
//! `"poles"` (`poles`), `"explicit"` (`k_p` = K, m × n, `k_i` = K_i, m × p) — all with
//! v⁺ = v + (r + δ − y), u = u_op − K (x − x_op) − K_i v⁺ and designed on the linearisation
//! at `x_op` (default 0) with the input `u_op` (default: solved so that x_op is an
//! equilibrium) — or `"equations"`: `states` (the controller's) and `equations`
//! (`"z⁺ = …"` per controller state, `"u = …"` per plant input, definitions), functions of
//! the states, z, z⁺, r, δ (`delta`) and y (`r[i]` for more than one output).
//!
//! Every problem of an expression is reported at its character in the file, exactly in
//! every form of TOML string (the literal is read again and its escape sequences decoded,
//! [`content_offset`]). Sizes the model cannot be built with in reasonable time and memory
//! (`substeps` beyond [`MAX_SUBSTEPS`], more than [`MAX_NAMES`] states or inputs) and
//! non-finite parameters are refused at their keys before the model is built, so that
//! nothing else is reported about them.

use super::{Pole, RawBaseController, RawPlant, matrix};
use crate::core::plant::equations::expr::{ExprError, parse_equation, parse_expr};
use crate::core::plant::equations::model::{
    ControllerEquations, Integrator, MAX_NAMES, MAX_SUBSTEPS, Model, ModelError, ModelSpec, Place,
};
use crate::core::plant::equations::{EquationsPlant, GainDesign, PlantOptions};
use crate::core::plant::{BuiltinPlant, PlantErrorKind};
use crate::experiment::config::diagnostics::{Checker, S, dflt};
use faer::c64;
use std::collections::BTreeMap;
use std::ops::Range;
use std::sync::Arc;
use toml::Spanned;

/// A list of strings with each entry's place.
pub(crate) type Strings = S<Vec<Spanned<String>>>;

/// `[plant] params`: names with their values' places.
pub(crate) type Params = Option<Spanned<BTreeMap<String, Spanned<f64>>>>;

/// (n, p) from the raw keys, if usable.
pub(super) fn dims(plant: &RawPlant) -> Option<(usize, usize)> {
    let n = plant.states.as_ref().map(|s| s.get_ref().len())?;
    let p = plant.outputs.as_ref().map(|s| s.get_ref().len())?;
    (n > 0 && p > 0).then_some((n, p))
}

pub(super) fn resolve(plant: &mut RawPlant, base: &mut RawBaseController) {
    dflt(&mut plant.velocities, Vec::new());
    dflt(&mut plant.planar_agents, false);
    let continuous = plant.equations.as_ref().is_some_and(|eqs| {
        eqs.get_ref().iter().any(|e| {
            e.get_ref()
                .split('=')
                .next()
                .is_some_and(|l| l.trim().ends_with("/dt"))
        })
    });
    if continuous {
        dflt(&mut plant.integrator, "rk4".to_string());
        dflt(&mut plant.substeps, 1);
    }
    let implied = if base.equations.is_some() || base.states.is_some() {
        "equations"
    } else if base.k_p.is_some() || base.k_i.is_some() {
        "explicit"
    } else if base.poles.is_some() {
        "poles"
    } else {
        "lqr"
    };
    dflt(&mut base.gains, implied.to_string());
    if base.gains.as_ref().is_some_and(|g| g.get_ref() == "lqr")
        && let (Some((n, p)), Some(m)) = (
            dims(plant),
            plant.inputs.as_ref().map(|u| u.get_ref().len()),
        )
    {
        dflt(&mut base.q, super::Weights::Diagonal(vec![1.0; n + p]));
        dflt(&mut base.r, super::Weights::Diagonal(vec![1.0; m]));
    }
}

/// Where in the file (`text`) the character at byte `offset` of a string's content is: the
/// string's literal is read again from the file, its escape sequences decoded (`\t`, `\"`,
/// `\u00e9`, a line-ending backslash, …), so the place is exact in every form of TOML string;
/// the literal's start if the file does not hold it.
pub(crate) fn content_offset(text: &str, s: &Spanned<String>, offset: usize) -> usize {
    let sp = s.span();
    let Some(raw) = text.get(sp.clone()) else {
        return sp.start;
    };
    let (delim, basic) = if raw.starts_with("\"\"\"") {
        (3, true)
    } else if raw.starts_with("'''") {
        (3, false)
    } else if raw.starts_with('"') {
        (1, true)
    } else if raw.starts_with('\'') {
        (1, false)
    } else {
        return sp.start;
    };
    let Some(body) = raw.get(delim..raw.len().saturating_sub(delim)) else {
        return sp.start;
    };
    let mut i = 0;
    if delim == 3 {
        // A newline right after the opening delimiter is not part of the string.
        i = if body.starts_with("\r\n") {
            2
        } else {
            usize::from(body.starts_with('\n'))
        };
    }
    let offset = offset.min(s.get_ref().len());
    let mut produced = 0;
    while produced < offset && i < body.len() {
        let Some(c) = body[i..].chars().next() else {
            break;
        };
        if !(basic && c == '\\') {
            produced += c.len_utf8();
            i += c.len_utf8();
            continue;
        }
        let Some(e) = body[i + 1..].chars().next() else {
            break;
        };
        let hex = |digits: usize| {
            body.get(i + 2..i + 2 + digits)
                .and_then(|h| u32::from_str_radix(h, 16).ok())
                .and_then(char::from_u32)
        };
        match e {
            'u' | 'U' | 'x' => {
                let digits = match e {
                    'u' => 4,
                    'U' => 8,
                    _ => 2,
                };
                let Some(ch) = hex(digits) else {
                    return sp.start;
                };
                produced += ch.len_utf8();
                i += 2 + digits;
            }
            ' ' | '\t' | '\n' | '\r' => {
                // A line-ending backslash: the whitespace and newlines after it vanish.
                i += 1;
                while let Some(w) = body[i..].chars().next().filter(|w| w.is_whitespace()) {
                    i += w.len_utf8();
                }
            }
            _ => {
                produced += 1;
                i += 1 + e.len_utf8();
            }
        }
    }
    sp.start + delim + i
}

/// The file range of a range inside a string's content.
fn inside(text: &str, s: &Spanned<String>, r: &Range<usize>) -> Range<usize> {
    let a = content_offset(text, s, r.start);
    let b = content_offset(text, s, r.end.max(r.start + 1)).max(a + 1);
    a..b
}

/// Reports an expression error at its characters.
fn push_expr(checker: &mut Checker, s: &Spanned<String>, key: &str, e: &ExprError) {
    let help = e.help.clone().unwrap_or_else(|| {
        "see docs/FORMATS.md, \"Equations plants\": the grammar, the functions and the names".into()
    });
    checker.push(
        Some(inside(&checker.text, s, &e.span)),
        key,
        e.message.clone(),
        Some(&help),
    );
}

/// The strings of a list key (empty when absent), reported when missing.
fn strings<'a>(checker: &mut Checker, v: &'a Strings, key: &str) -> &'a [Spanned<String>] {
    checker.get(v, key).map_or(&[], |s| s.get_ref().as_slice())
}

fn parse_list<T>(
    checker: &mut Checker,
    list: &[Spanned<String>],
    key: &str,
    parse: impl Fn(&str) -> Result<T, ExprError>,
) -> Option<Vec<T>> {
    let mut out = Vec::new();
    let mut ok = true;
    for (i, s) in list.iter().enumerate() {
        match parse(s.get_ref()) {
            Ok(t) => out.push(t),
            Err(e) => {
                push_expr(checker, s, &format!("{key}[{i}]"), &e);
                ok = false;
            }
        }
    }
    ok.then_some(out)
}

/// The model from the raw keys, its problems in `checker`.
fn build_model(checker: &mut Checker, plant: &RawPlant, base: &RawBaseController) -> Option<Model> {
    let states = strings(checker, &plant.states, "plant.states");
    let inputs = strings(checker, &plant.inputs, "plant.inputs");
    let eq_list = strings(checker, &plant.equations, "plant.equations");
    let out_list = strings(checker, &plant.outputs, "plant.outputs");
    let params: Vec<(String, Spanned<f64>)> = plant
        .params
        .as_ref()
        .map(|p| {
            p.get_ref()
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect()
        })
        .unwrap_or_default();
    for (name, v) in &params {
        if !v.get_ref().is_finite() {
            checker.push(
                Some(v.span()),
                &format!("plant.params.{name}"),
                format!("is {}, expected a finite number", v.get_ref()),
                None,
            );
        }
    }
    let integrator = match plant
        .integrator
        .as_ref()
        .map(|s| (s.get_ref().as_str(), s.span()))
    {
        None | Some(("rk4", _)) => Integrator::Rk4,
        Some(("euler", _)) => Integrator::Euler,
        Some((other, sp)) => {
            checker.push(
                Some(sp),
                "plant.integrator",
                format!("is {other:?}, expected \"rk4\" or \"euler\""),
                Some("\"rk4\": the classical Runge–Kutta scheme; \"euler\": explicit Euler"),
            );
            Integrator::Rk4
        }
    };
    let substeps = plant.substeps.as_ref().map_or(1, |s| *s.get_ref());
    // Sizes the model cannot be built with (it would take too long or too much memory):
    // reported at their keys, and the model is not built.
    let mut buildable = true;
    if let Some(s) = &plant.substeps
        && (*s.get_ref() == 0 || *s.get_ref() > MAX_SUBSTEPS)
    {
        checker.push(
            Some(s.span()),
            "plant.substeps",
            format!(
                "is {}, expected a whole number in 1 … {MAX_SUBSTEPS}",
                s.get_ref()
            ),
            Some("the integrator's steps per plant step h (each one is unrolled into the tape)"),
        );
        buildable = false;
    }
    for (list, key) in [
        (&plant.states, "plant.states"),
        (&plant.inputs, "plant.inputs"),
        (&base.states, "base_controller.states"),
    ] {
        if let Some(l) = list
            && l.get_ref().len() > MAX_NAMES
        {
            checker.push(
                Some(l.span()),
                key,
                format!(
                    "has {} names, more than the {MAX_NAMES} an equations plant may have",
                    l.get_ref().len()
                ),
                Some("the base controller is designed on the linearisation, at a cost that grows with the cube of the states: model a smaller system"),
            );
            buildable = false;
        }
    }
    if params.iter().any(|(_, v)| !v.get_ref().is_finite()) {
        buildable = false;
    }
    let equations = parse_list(checker, eq_list, "plant.equations", parse_equation);
    let outputs = parse_list(checker, out_list, "plant.outputs", parse_expr);
    let is_equations = base
        .gains
        .as_ref()
        .is_some_and(|g| g.get_ref() == "equations");
    let (c_states, c_eqs) = if is_equations {
        (
            strings(checker, &base.states, "base_controller.states"),
            strings(checker, &base.equations, "base_controller.equations"),
        )
    } else {
        (&[][..], &[][..])
    };
    let controller_eqs = parse_list(checker, c_eqs, "base_controller.equations", parse_equation);
    let (equations, outputs, controller_eqs) = (equations?, outputs?, controller_eqs?);
    if !buildable {
        return None;
    }
    let spec = ModelSpec {
        states: states.iter().map(|s| s.get_ref().clone()).collect(),
        inputs: inputs.iter().map(|s| s.get_ref().clone()).collect(),
        params: params
            .iter()
            .map(|(k, v)| (k.clone(), *v.get_ref()))
            .collect(),
        equations,
        outputs,
        integrator,
        substeps,
        controller: is_equations.then(|| ControllerEquations {
            states: c_states.iter().map(|s| s.get_ref().clone()).collect(),
            equations: controller_eqs,
        }),
        source: eq_list
            .iter()
            .chain(out_list.iter())
            .map(|s| s.get_ref().clone())
            .collect(),
    };
    match Model::new(&spec) {
        Ok(m) => Some(m),
        Err(errors) => {
            let places = Places {
                plant,
                base,
                params: &params,
            };
            for e in errors {
                places.report(checker, &e);
            }
            None
        }
    }
}

/// The raw keys a [`ModelError`]'s place refers to.
struct Places<'a> {
    plant: &'a RawPlant,
    base: &'a RawBaseController,
    params: &'a [(String, Spanned<f64>)],
}

impl Places<'_> {
    fn entry(list: &Strings, i: usize) -> Option<&Spanned<String>> {
        list.as_ref().and_then(|l| l.get_ref().get(i))
    }

    fn report(&self, checker: &mut Checker, e: &ModelError) {
        let (list, key, i) = match e.place {
            Place::Equation(i) => (&self.plant.equations, "plant.equations", i),
            Place::Output(i) => (&self.plant.outputs, "plant.outputs", i),
            Place::ControllerEquation(i) => (&self.base.equations, "base_controller.equations", i),
            Place::State(i) => (&self.plant.states, "plant.states", i),
            Place::Input(i) => (&self.plant.inputs, "plant.inputs", i),
            Place::ControllerState(i) => (&self.base.states, "base_controller.states", i),
            Place::Param(i) => {
                let (name, v) = &self.params[i];
                checker.push(
                    Some(v.span()),
                    &format!("plant.params.{name}"),
                    e.error.message.clone(),
                    Some("rename the parameter"),
                );
                return;
            }
            Place::Controller => {
                let sp = self.base.equations.as_ref().map(|s| s.span());
                checker.push(
                    sp,
                    "base_controller.equations",
                    e.error.message.clone(),
                    e.error.help.as_deref().or(Some(
                        "one `z⁺ = …` per controller state and one `u = …` per plant input",
                    )),
                );
                return;
            }
            Place::Whole => {
                let sp = self.plant.equations.as_ref().map(|s| s.span());
                checker.push(
                    sp,
                    "plant.equations",
                    e.error.message.clone(),
                    e.error.help.as_deref().or(Some(
                        "one equation per state: dx/dt = … (continuous time) or x⁺ = … (discrete time)",
                    )),
                );
                return;
            }
        };
        let key = format!("{key}[{i}]");
        match Self::entry(list, i) {
            Some(s)
                if matches!(
                    e.place,
                    Place::State(_) | Place::Input(_) | Place::ControllerState(_)
                ) =>
            {
                checker.push(
                    Some(s.span()),
                    &key,
                    e.error.message.clone(),
                    e.error.help.as_deref().or(Some(
                        "names are a letter or _ followed by letters, digits or _",
                    )),
                );
            }
            Some(s) => push_expr(checker, s, &key, &e.error),
            None => checker.push(None, &key, e.error.message.clone(), e.error.help.as_deref()),
        }
    }
}

/// A vector key of `len` finite numbers.
fn vector(
    checker: &mut Checker,
    v: &S<Vec<f64>>,
    key: &str,
    len: usize,
    what: &str,
) -> Option<Vec<f64>> {
    let s = v.as_ref()?;
    if s.get_ref().len() != len || s.get_ref().iter().any(|x| !x.is_finite()) {
        checker.push(
            Some(s.span()),
            key,
            format!(
                "has {} entries, expected {len} finite numbers ({what})",
                s.get_ref().len()
            ),
            None,
        );
        return None;
    }
    Some(s.get_ref().clone())
}

pub(super) fn validate(
    checker: &mut Checker,
    plant: &RawPlant,
    base: &RawBaseController,
) -> Option<BuiltinPlant> {
    let h = checker.float(&plant.h, "plant.h", |x| x > 0.0, "a positive time step (s)");
    let model = build_model(checker, plant, base);
    let gains = checker.get(&base.gains, "base_controller.gains")?.clone();
    let model = model?;
    if !h.is_finite() {
        return None;
    }
    let (n, m, p) = (model.state_dim(), model.input_dim(), model.output_dim());
    let velocities = plant
        .velocities
        .as_ref()
        .map_or_else(Vec::new, |v| v.get_ref().clone());
    if let Some(s) = &plant.velocities
        && let Some(&j) = velocities
            .iter()
            .enumerate()
            .find(|&(i, &j)| j >= n || velocities[..i].contains(&j))
            .map(|(_, j)| j)
    {
        checker.push(
            Some(s.span()),
            "plant.velocities",
            format!("lists state {j}: expected distinct state indices below n = {n}"),
            Some("the states (0-based, in the order of plant.states) whose square the loss weighs with q_speed"),
        );
    }
    if plant.planar_agents.as_ref().is_some_and(|s| *s.get_ref()) && p % 2 != 0 {
        checker.push(
            plant.outputs.as_ref().map(|s| s.span()),
            "plant.outputs",
            format!("has {p} outputs, but planar agents need (x, y) pairs: an even number"),
            Some("list each agent's x and y position, or set planar_agents = false"),
        );
    }
    let x_op = vector(
        checker,
        &base.x_op,
        "base_controller.x_op",
        n,
        "the operating point's states",
    );
    let u_op = vector(
        checker,
        &base.u_op,
        "base_controller.u_op",
        m,
        "the operating point's inputs",
    );
    let weights = |checker: &mut Checker, v: &S<super::Weights>, key: &str, size: usize| {
        super::linear::weights(checker, v, key, size)
    };
    let design = match gains.get_ref().as_str() {
        "lqr" => {
            let q = weights(checker, &base.q, "base_controller.Q", n + p);
            let r = weights(checker, &base.r, "base_controller.R", m);
            Some(GainDesign::Lqr { q: q?, r: r? })
        }
        "poles" => {
            let s = checker.get(&base.poles, "base_controller.poles")?;
            let poles: Vec<c64> = s
                .get_ref()
                .iter()
                .map(|p| match *p {
                    Pole::Real(re) => c64::new(re, 0.0),
                    Pole::Complex([re, im]) => c64::new(re, im),
                })
                .collect();
            Some(GainDesign::Poles(poles))
        }
        "explicit" => {
            let k = matrix(
                checker,
                &base.k_p,
                "base_controller.k_p",
                (Some(m), Some(n)),
                "the state feedback K (m × n)",
            );
            let k_i = matrix(
                checker,
                &base.k_i,
                "base_controller.k_i",
                (Some(m), Some(p)),
                "the integral gain K_i (m × p)",
            );
            Some(GainDesign::Explicit { k: k?, k_i: k_i? })
        }
        "equations" => None,
        other => {
            checker.push(
                Some(gains.span()),
                "base_controller.gains",
                format!("is {other:?}, expected \"lqr\", \"poles\", \"explicit\" or \"equations\" for an equations plant"),
                None,
            );
            return None;
        }
    };
    if (base.x_op.is_some() && x_op.is_none()) || (base.u_op.is_some() && u_op.is_none()) {
        return None;
    }
    let params: Vec<(String, f64)> = plant
        .params
        .as_ref()
        .map(|p| {
            p.get_ref()
                .iter()
                .map(|(k, v)| (k.clone(), *v.get_ref()))
                .collect()
        })
        .unwrap_or_default();
    let options = PlantOptions {
        params,
        h,
        velocities,
        x_op,
        u_op,
    };
    let model = Arc::new(model);
    match EquationsPlant::new(model.clone(), &options, design.as_ref()) {
        Ok(p) => Some(BuiltinPlant::Equations(p)),
        Err(e) => {
            if e.kind == PlantErrorKind::NonFinite
                && report_non_finite_at_operating_point(checker, plant, base, &model, &options)
            {
                return None;
            }
            let (key, sp) = match (&design, e.kind) {
                (Some(GainDesign::Lqr { .. }), PlantErrorKind::Design) => {
                    ("base_controller.Q", base.q.as_ref().map(|s| s.span()))
                }
                (Some(GainDesign::Poles(_)), _) => (
                    "base_controller.poles",
                    base.poles.as_ref().map(|s| s.span()),
                ),
                (Some(GainDesign::Explicit { .. }), _) => {
                    ("base_controller.k_p", base.k_p.as_ref().map(|s| s.span()))
                }
                (None, _) => (
                    "base_controller.equations",
                    base.equations.as_ref().map(|s| s.span()),
                ),
                _ => ("base_controller.gains", Some(gains.span())),
            };
            let sp = sp
                .filter(|s| s.end > 0)
                .or(Some(gains.span()))
                .filter(|s| s.end > 0)
                .or(plant.equations.as_ref().map(|s| s.span()));
            let help = match e.kind {
                PlantErrorKind::Untrackable => {
                    "the base controller must hold every output at any constant reference: integral action on each output (gains = \"lqr\" adds it) and inputs that reach them"
                }
                PlantErrorKind::Unstable => {
                    "choose gains that stabilise the loop at the operating point, or let rpb design them: gains = \"lqr\" (with Q and R) or \"poles\""
                }
                PlantErrorKind::NonFinite => {
                    "check the equations at the operating point base_controller.x_op for a division by zero or an overflow (h and the parameters in their units)"
                }
                _ => "see base_controller in configs/example.toml (the equations kind)",
            };
            checker.push(sp, key, e.message, Some(help));
            None
        }
    }
}

/// Reports, at their characters, the sub-expressions that are not finite at the operating
/// point (x_op, with u_op or else u = 0): whether any was found.
fn report_non_finite_at_operating_point(
    checker: &mut Checker,
    plant: &RawPlant,
    base: &RawBaseController,
    model: &Model,
    options: &PlantOptions,
) -> bool {
    let x = options
        .x_op
        .clone()
        .unwrap_or_else(|| vec![0.0; model.state_dim()]);
    let u = options
        .u_op
        .clone()
        .unwrap_or_else(|| vec![0.0; model.input_dim()]);
    let at = if options.u_op.is_some() {
        "at the operating point (base_controller.x_op, u_op), where the base controller is designed"
    } else {
        "at the operating point (base_controller.x_op, with u = 0), where the base controller is designed"
    };
    let Err(errors) = model.check_finite_at_point(&options.params, options.h, &x, &u, at) else {
        return false;
    };
    let params = spanned_params(plant);
    let places = Places {
        plant,
        base,
        params: &params,
    };
    for e in errors {
        places.report(checker, &e);
    }
    true
}

/// `[plant] params` with their places.
fn spanned_params(plant: &RawPlant) -> Vec<(String, Spanned<f64>)> {
    plant
        .params
        .as_ref()
        .map(|p| {
            p.get_ref()
                .iter()
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect()
        })
        .unwrap_or_default()
}

/// Refuses a non-finite value of the equations at the initial state x₀ (the data's mean
/// initial state), at the character that makes it.
pub(crate) fn check_initial_state(
    checker: &mut Checker,
    plant: &RawPlant,
    base: &RawBaseController,
    built: &EquationsPlant,
    x0: &[f64],
) {
    if x0.len() != built.model().state_dim() || x0.iter().any(|v| !v.is_finite()) {
        return;
    }
    if let Err(errors) = built.check_finite_at(x0) {
        let params: Vec<(String, Spanned<f64>)> = plant
            .params
            .as_ref()
            .map(|p| {
                p.get_ref()
                    .iter()
                    .map(|(k, v)| (k.clone(), v.clone()))
                    .collect()
            })
            .unwrap_or_default();
        let places = Places {
            plant,
            base,
            params: &params,
        };
        for e in errors {
            places.report(checker, &e);
        }
    }
}

/// Named parameter changes, `[true_plant.params]`: `name = value` or `name_change = c`
/// (a relative change: 0.3 or "+30%").
#[derive(Clone, Debug, PartialEq, serde::Deserialize, serde::Serialize)]
#[serde(untagged)]
pub(crate) enum Change {
    Number(f64),
    Text(String),
}

/// The (name, value) pairs of `[true_plant.params]` for `nominal`, problems in `checker`.
pub(crate) fn true_params(
    checker: &mut Checker,
    table: &Spanned<BTreeMap<String, Spanned<Change>>>,
    nominal: &BuiltinPlant,
) -> Vec<(String, f64)> {
    let names = nominal.parameter_names();
    let mut out: Vec<(String, f64)> = Vec::new();
    if nominal.kind() != "equations" {
        checker.foreign_key(
            table.span(),
            "true_plant.params",
            &["equations"],
            nominal.kind(),
        );
        return out;
    }
    for (key, v) in table.get_ref() {
        let (name, relative) = match key.strip_suffix("_change") {
            Some(n) if nominal.parameter(key).is_none() => (n, true),
            _ => (key.as_str(), false),
        };
        let full = format!("true_plant.params.{key}");
        let Some(nom) = nominal.parameter(name) else {
            let guess = crate::experiment::config::diagnostics::closest(name, &names)
                .map_or(String::new(), |b| format!("did you mean `{b}`? "));
            checker.push(
                Some(v.span()),
                &full,
                format!(
                    "`{name}` is not a parameter of the plant (its parameters: {})",
                    names.join(", ")
                ),
                Some(&format!(
                    "{guess}write `name = value` or `name_change = 0.3` (or \"+30%\")"
                )),
            );
            continue;
        };
        let value = match (v.get_ref(), relative) {
            (Change::Number(x), false) => Some(*x),
            (Change::Number(c), true) => Some(nom * (1.0 + c)),
            (Change::Text(t), true) => parse_percent(t).map(|c| nom * (1.0 + c)),
            (Change::Text(_), false) => None,
        };
        match value {
            Some(x) if x.is_finite() => {
                if out.iter().any(|(n, _)| n == name) {
                    checker.push(
                        Some(v.span()),
                        &full,
                        format!("`{name}` is given twice"),
                        Some("give either the value or the relative change"),
                    );
                } else {
                    out.push((name.to_string(), x));
                }
            }
            _ => checker.push(
                Some(v.span()),
                &full,
                format!(
                    "is {}, expected a finite number{}",
                    show(v.get_ref()),
                    if relative {
                        " or a change like \"+30%\""
                    } else {
                        ""
                    }
                ),
                Some(&format!(
                    "e.g. {name} = {nom} or {name}_change = 0.3 (+30 %)"
                )),
            ),
        }
    }
    out
}

fn show(c: &Change) -> String {
    match c {
        Change::Number(x) => x.to_string(),
        Change::Text(t) => format!("{t:?}"),
    }
}

/// "+30%" → 0.3, "-5 %" → −0.05.
fn parse_percent(t: &str) -> Option<f64> {
    let p: f64 = t.trim().strip_suffix('%')?.trim().parse().ok()?;
    Some(p / 100.0)
}

/// `[training.plant_family.params]`: `name_change = [lo, hi]` per parameter, as ranges in
/// the order of the plant's parameters.
pub(crate) fn family_ranges(
    checker: &mut Checker,
    table: &Spanned<BTreeMap<String, Spanned<Vec<f64>>>>,
    plant: &BuiltinPlant,
    ranges: &mut [[f64; 2]],
) {
    if plant.kind() != "equations" {
        checker.foreign_key(
            table.span(),
            "training.plant_family.params",
            &["equations"],
            plant.kind(),
        );
        return;
    }
    let names = plant.parameter_names();
    for (key, v) in table.get_ref() {
        let full = format!("training.plant_family.params.{key}");
        let name = key.strip_suffix("_change").unwrap_or(key);
        let Some(i) = names
            .iter()
            .position(|n| n == name)
            .filter(|_| key.ends_with("_change"))
        else {
            let guess = crate::experiment::config::diagnostics::closest(name, &names)
                .map_or(String::new(), |b| format!("did you mean `{b}_change`? "));
            checker.push(
                Some(v.span()),
                &full,
                format!(
                    "expected `<parameter>_change = [lo, hi]` with a parameter of the plant ({})",
                    names.join(", ")
                ),
                Some(&format!(
                    "{guess}e.g. {}_change = [-0.3, 0.3]",
                    names.first().map_or("m", String::as_str)
                )),
            );
            continue;
        };
        let r = v.get_ref();
        if r.len() != 2 || !r.iter().all(|x| x.is_finite()) || r[0] > r[1] {
            checker.push(
                Some(v.span()),
                &full,
                format!(
                    "is {r:?}, expected [lo, hi] with lo ≤ hi (relative changes: -0.3 is −30 %)"
                ),
                Some("e.g. [-0.3, 0.3] for ±30 %"),
            );
            continue;
        }
        ranges[i] = [r[0], r[1]];
    }
}

#[cfg(test)]
#[path = "equations_tests.rs"]
mod tests;
