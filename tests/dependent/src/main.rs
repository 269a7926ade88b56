//! A dependent of rpb: a plant rpb does not ship — a mass on a hardening (Duffing) spring
//! under PI-D position control — checked, then trained with rPB through the library API, the
//! initial and final training loss printed. Exits with 1 if the VJP check fails, training
//! diverges, or the loss is non-finite or did not decrease.
//!
//!   p⁺ = p + h q,   q⁺ = q + (h/m)(F − k₁ p − k₃ p³ − b q),
//!   v⁺ = v + (r + δ − p),   F = −k_p p − k_d q − k_i v⁺.
//!
//! At rest F = k₁ p + k₃ p³, which the integrator supplies for p = r: the base controller
//! tracks every constant reference (the loop is Schur stable around r ∈ [0, 2] with these
//! gains), and rPB keeps that for any parameters.

use rpb::core::controller::{Controller, ControllerSpec, Variant};
use rpb::core::lanes::Kernels;
use rpb::core::loss::LossConfig;
use rpb::core::plant::Plant;
use rpb::core::plant::check::{VjpCheck, check_vjp};
use rpb::core::rng::Rng;
use rpb::core::rollout::{ClosedLoop, Scenario};
use rpb::experiment::train::{FitOptions, fit};
use std::process::ExitCode;

/// The mass on a hardening spring with its PI-D controller.
struct Duffing {
    h: f64,
    mass: f64,
    damping: f64,
    k1: f64,
    k3: f64,
    /// k_p, k_d, k_i.
    gains: [f64; 3],
}

impl Plant for Duffing {
    fn state_dim(&self) -> usize {
        2
    }
    fn controller_dim(&self) -> usize {
        1
    }
    fn reference_dim(&self) -> usize {
        1
    }
    fn tracked(&self) -> &[usize] {
        &[0]
    }
    fn velocities(&self) -> &[usize] {
        &[1]
    }
    fn step(&self, x: &[f64], v: &[f64], d: &[f64], r: &[f64], xn: &mut [f64], vn: &mut [f64]) {
        let [kp, kd, ki] = self.gains;
        let (p, q) = (x[0], x[1]);
        vn[0] = v[0] + (r[0] + d[0] - p);
        let force = -kp * p - kd * q - ki * vn[0];
        let spring = self.k1 * p + self.k3 * p * p * p;
        xn[0] = p + self.h * q;
        xn[1] = q + self.h / self.mass * (force - spring - self.damping * q);
    }
    fn step_vjp(
        &self,
        x: &[f64],
        _v: &[f64],
        _d: &[f64],
        _r: &[f64],
        gxn: &[f64],
        gvn: &[f64],
        gx: &mut [f64],
        gv: &mut [f64],
        gd: &mut [f64],
    ) {
        let [kp, kd, ki] = self.gains;
        let p = x[0];
        // Cotangent of the force (through q⁺), then of v⁺ (its own and through F).
        let g_force = self.h / self.mass * gxn[1];
        let g_vn = gvn[0] - ki * g_force;
        let d_spring = self.k1 + 3.0 * self.k3 * p * p;
        gx[0] += gxn[0] - kp * g_force - d_spring * g_force - g_vn;
        gx[1] += self.h * gxn[0] + gxn[1] - kd * g_force - self.damping * g_force;
        gv[0] += g_vn;
        gd[0] += g_vn;
    }
}

fn main() -> ExitCode {
    let plant = Duffing {
        h: 0.02,
        mass: 1.0,
        damping: 0.4,
        k1: 1.0,
        k3: 2.0,
        gains: [36.0, 8.0, -2.0],
    };
    match check_vjp(&plant, &VjpCheck::default()) {
        Ok(r) if r.worst_relative_error < 1e-6 => println!(
            "VJP against central differences: worst relative error {:.1e}",
            r.worst_relative_error
        ),
        Ok(r) => {
            eprintln!("the VJP is wrong: {r:?}");
            return ExitCode::FAILURE;
        }
        Err(e) => {
            eprintln!("the VJP check failed: {e}");
            return ExitCode::FAILURE;
        }
    }

    // From rest somewhere in [−1, 0.5] to a set-point in [0.5, 1.5].
    let mut rng = Rng::seed_from_u64(3);
    let train_set: Vec<Scenario> = (0..32)
        .map(|_| {
            Scenario::constant(
                vec![rng.uniform_in(-1.0, 0.5), 0.0],
                vec![rng.uniform_in(0.5, 1.5)],
            )
        })
        .collect();
    let loss = LossConfig::quadratic(10.0, 0.1, 1e-3);
    let controller = Controller::random(
        &ControllerSpec::paper(Variant::Rpb),
        plant.state_dim(),
        plant.reference_dim(),
        &mut Rng::seed_from_u64(1),
    );
    let options = FitOptions {
        epochs: 25,
        batch_size: 8,
        ..FitOptions::default()
    };
    println!("kernels: {}", Kernels::active());
    let horizon = 120;
    // The mean closed-loop loss over the training set (no training: a batch loss).
    let set_loss = |c: &Controller| {
        let compiled = c.compile();
        let closed_loop = ClosedLoop {
            plant: &plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        closed_loop.batch_loss(&train_set, horizon).terms.total()
    };
    let initial = set_loss(&controller);
    let (trained, curve) =
        match fit(&plant, &plant, &loss, controller, &train_set, horizon, &options) {
            Ok(result) => result,
            Err(d) => {
                eprintln!("training diverged: {}", d.what);
                return ExitCode::FAILURE;
            }
        };
    let last = set_loss(&trained);
    println!(
        "training loss: initial {initial:.6}, final {last:.6} ({} epochs; epoch means {:.6} → {:.6})",
        curve.len(),
        curve[0].total(),
        curve[curve.len() - 1].total()
    );
    if !(initial.is_finite() && last.is_finite() && last < initial) {
        eprintln!("the training loss did not decrease to a finite value");
        return ExitCode::FAILURE;
    }
    ExitCode::SUCCESS
}
