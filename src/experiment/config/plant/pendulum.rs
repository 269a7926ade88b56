//! `[plant] kind = "pendulum"`: N damped pendulums (single-link arms) with a PI-D base
//! controller each, tracking angle set-points ([`crate::core::plant::pendulum`]).
//!
//! | `[plant]` key | default | |
//! |---|---|---|
//! | `links` | 1 | number of pendulums |
//! | `h` | 0.01 | time step (s) |
//! | `mass`, `length`, `b`, `g` | 1, 1, 0.5, 9.81 | tip mass (kg), length (m), viscous friction (N·m·s/rad), gravity (m/s²) |
//!
//! `[base_controller]`: `gains = "poles"` (the default: `poles`, the three poles of one link's
//! loop linearised at the set-point `about` (rad), default exp(h·{−4, −5, −6}) about 0) or
//! `"explicit"` (`k_p = [[k_p, k_d]]`, `k_i = [[k_i]]`: τ = −k_p θ − k_d ω − k_i v⁺).
//! The references must lie in the set-points whose equilibria the loop makes locally stable
//! (checked with the `[data]` section).

use super::{Pole, RawBaseController, RawPlant, matrix};
use crate::core::plant::{BuiltinPlant, LinkGains, PendulumPhysics, Pendulums};
use crate::experiment::config::diagnostics::{Checker, dflt};
use faer::c64;

pub(super) fn resolve(plant: &mut RawPlant, base: &mut RawBaseController) {
    let d = PendulumPhysics::DEFAULT;
    dflt(&mut plant.links, 1);
    dflt(&mut plant.h, d.h);
    dflt(&mut plant.mass, d.mass);
    dflt(&mut plant.length, d.length);
    dflt(&mut plant.b, d.b);
    dflt(&mut plant.g, d.g);
    let implied = if base.k_p.is_some() || base.k_i.is_some() {
        "explicit"
    } else {
        "poles"
    };
    dflt(&mut base.gains, implied.to_string());
    if base.gains.as_ref().is_some_and(|g| g.get_ref() == "poles") {
        let h = plant.h.as_ref().map_or(d.h, |h| *h.get_ref());
        dflt(
            &mut base.poles,
            [-4.0, -5.0, -6.0]
                .iter()
                .map(|s: &f64| Pole::Real((s * h).exp()))
                .collect(),
        );
        dflt(&mut base.about, 0.0);
    }
}

pub(super) fn validate(
    checker: &mut Checker,
    plant: &RawPlant,
    base: &RawBaseController,
) -> Option<BuiltinPlant> {
    let links = checker.count(&plant.links, "plant.links", 1);
    let phys = PendulumPhysics {
        h: checker.float(&plant.h, "plant.h", |x| x > 0.0, "a positive time step"),
        mass: checker.float(&plant.mass, "plant.mass", |x| x > 0.0, "a positive mass"),
        length: checker.float(
            &plant.length,
            "plant.length",
            |x| x > 0.0,
            "a positive length",
        ),
        b: checker.float(&plant.b, "plant.b", |x| x >= 0.0, "a viscous friction ≥ 0"),
        g: checker.float(&plant.g, "plant.g", |x| x >= 0.0, "a gravity ≥ 0"),
    };
    let usable = [phys.h, phys.mass, phys.length, phys.b, phys.g]
        .iter()
        .all(|x| x.is_finite());
    let gains_s = checker.get(&base.gains, "base_controller.gains")?.clone();
    let gains = match gains_s.get_ref().as_str() {
        "poles" => placed_gains(checker, base, &phys, usable)?,
        "explicit" => explicit_gains(checker, base)?,
        other => {
            checker.push(
                Some(gains_s.span()),
                "base_controller.gains",
                format!("is {other:?}, expected \"poles\" or \"explicit\" for pendulums"),
                None,
            );
            return None;
        }
    };
    if !usable {
        return None;
    }
    match Pendulums::new(links.max(1), phys, gains) {
        Ok(p) => Some(BuiltinPlant::Pendulum(p)),
        Err(e) => {
            let sp = base
                .k_p
                .as_ref()
                .map(|s| s.span())
                .or(base.poles.as_ref().map(|s| s.span()))
                .or(Some(gains_s.span()));
            checker.push(
                sp,
                "base_controller.gains",
                e.message,
                Some("the poles about the hanging set-point must be stable: choose k_i < 0 and k_p, k_d large enough, or gains = \"poles\""),
            );
            None
        }
    }
}

/// `gains = "poles"`: one link's three poles (θ, ω, integrator), placed about the angle
/// `about` (only when the physical constants are `usable`).
fn placed_gains(
    checker: &mut Checker,
    base: &RawBaseController,
    phys: &PendulumPhysics,
    usable: bool,
) -> Option<LinkGains> {
    let s = checker.get(&base.poles, "base_controller.poles")?;
    let about = base.about.as_ref().map_or(0.0, |a| *a.get_ref());
    let poles: Vec<c64> = s
        .get_ref()
        .iter()
        .map(|p| match *p {
            Pole::Real(re) => c64::new(re, 0.0),
            Pole::Complex([re, im]) => c64::new(re, im),
        })
        .collect();
    if poles.len() != 3
        || poles
            .iter()
            .any(|z| !(z.re.is_finite() && z.im.is_finite() && z.norm() < 1.0))
    {
        checker.push(
            Some(s.span()),
            "base_controller.poles",
            format!(
                "is [{}], expected the 3 discrete-time poles (θ, ω, integrator) inside the unit circle",
                poles.iter().map(|z| if z.im == 0.0 { format!("{}", z.re) } else { format!("{z}") }).collect::<Vec<_>>().join(", ")
            ),
            Some("e.g. exp(h·[-4, -5, -6]) = [0.9608, 0.9512, 0.9418] for h = 0.01"),
        );
        return None;
    }
    if !usable || !about.is_finite() {
        return None;
    }
    match LinkGains::place(phys, [poles[0], poles[1], poles[2]], about) {
        Ok(g) => Some(g),
        Err(e) => {
            checker.push(
                Some(s.span()),
                "base_controller.poles",
                e.message,
                Some("real poles, or a conjugate pair [re, im], [re, −im] and a real one"),
            );
            None
        }
    }
}

/// `gains = "explicit"`: one link's [[k_p, k_d]] and [[k_i]].
fn explicit_gains(checker: &mut Checker, base: &RawBaseController) -> Option<LinkGains> {
    let kp = matrix(
        checker,
        &base.k_p,
        "base_controller.k_p",
        (Some(1), Some(2)),
        "one link's [[k_p, k_d]] (τ = −k_p θ − k_d ω − k_i v⁺)",
    );
    let ki = matrix(
        checker,
        &base.k_i,
        "base_controller.k_i",
        (Some(1), Some(1)),
        "one link's [[k_i]] (negative for integral action)",
    );
    let (kp, ki) = (kp?, ki?);
    Some(LinkGains {
        kp: kp[(0, 0)],
        kd: kp[(0, 1)],
        ki: ki[(0, 0)],
    })
}
