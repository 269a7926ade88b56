//! Properties of the closed loop that the paper's claims rest on, checked on random
//! parameters: the full BPTT gradient against central differences, exact disturbance
//! reconstruction without model mismatch, tracking kept for any parameters (Theorem 1), and
//! results independent of the number of threads.

use rpb::core::controller::{Controller, ControllerSpec, M1Kind, Variant};
use rpb::core::loss::{LossConfig, Obstacle};
use rpb::core::plant::{BuiltinPlant, Plant, RobotPhysics, Robots};
use rpb::core::rng::Rng;
use rpb::core::rollout::{ClosedLoop, Scenario, Trajectory};

fn corridor_loss() -> LossConfig {
    LossConfig {
        q: Some(100.0),
        q_speed: Some(100.0),
        alpha_u: Some(0.1 / 400.0),
        alpha_col: Some(100.0),
        min_dist: 1.0,
        alpha_obst: Some(5000.0),
        planar_agents: true,
        limits: Vec::new(),
        obstacles: [[-2.5, 0.0], [2.5, 0.0], [-1.5, 0.0], [1.5, 0.0]]
            .iter()
            .map(|&c| Obstacle {
                center: c,
                cov: [0.2, 0.2],
                radius: 0.5,
            })
            .collect(),
    }
}

fn random_vec(rng: &mut Rng, n: usize, std: f64) -> Vec<f64> {
    (0..n).map(|_| std * rng.normal()).collect()
}

/// Robots starting close to each other and to the obstacles, so that every loss term is
/// active; a reference that switches once; a few disturbances.
fn busy_scenario(rng: &mut Rng, agents: usize) -> Scenario {
    let mut x0 = vec![0.0; 4 * agents];
    for a in 0..agents {
        x0[4 * a] = -0.3 + 0.6 * a as f64 + 0.1 * rng.normal();
        x0[4 * a + 1] = -0.4 + 0.1 * rng.normal();
        x0[4 * a + 2] = 0.5 * rng.normal();
        x0[4 * a + 3] = 0.5 * rng.normal();
    }
    let r1 = random_vec(rng, 2 * agents, 1.5);
    let r2 = random_vec(rng, 2 * agents, 1.5);
    let mut reference = vec![r1.clone(); 6];
    reference.push(r2);
    let mut disturbances = vec![vec![0.0; 4 * agents]; 5];
    disturbances[2] = random_vec(rng, 4 * agents, 0.3);
    disturbances[4] = random_vec(rng, 4 * agents, 0.3);
    Scenario {
        x0,
        reference,
        disturbances,
    }
}

/// [`busy_scenario`] with its reference switch and its disturbance moved to steps that depend
/// on `k`: in a lockstep block of such scenarios, M2's input repeats in some lanes and not in
/// others (the shared M2 evaluations of `ControllerTape` run lane by lane).
fn staggered_scenario(rng: &mut Rng, agents: usize, k: usize) -> Scenario {
    let mut sc = busy_scenario(rng, agents);
    let switch = 2 + k % 7;
    let (r1, r2) = (sc.reference[0].clone(), sc.reference[6].clone());
    sc.reference = vec![r1; switch];
    sc.reference.push(r2);
    let kick = sc.disturbances[2].clone();
    sc.disturbances = vec![vec![0.0; 4 * agents]; 10];
    if !k.is_multiple_of(3) {
        sc.disturbances[k % 10] = kick;
    }
    sc
}

fn spec(variant: Variant, std: f64) -> ControllerSpec {
    ControllerSpec {
        ren_init_std: std,
        mlp_init_std: std,
        ..ControllerSpec::paper(variant)
    }
}

#[test]
fn full_rollout_gradient_matches_central_differences() {
    let loss = corridor_loss();
    let plant = Robots::paper(2);
    // A mismatched true plant: the gradient must include ŵ's dependence on the past.
    let mismatched = plant.with_physics(RobotPhysics {
        mass: 1.3,
        b2: 0.25,
        ..RobotPhysics::PAPER
    });
    // (variant, M1, true plant, saturation bound of M1, Lipschitz constant of M2): the fourth
    // case saturates M1 hard; the last three use a Lipschitz (γ-) REN, the last one also an
    // M2 whose layers are all scaled onto their Frobenius balls.
    for (variant, m1, true_plant, bound, m2_lipschitz) in [
        (Variant::Rpb, M1Kind::Contractive, &plant, None, None),
        (Variant::Bpb, M1Kind::Contractive, &plant, None, None),
        (Variant::Rpb, M1Kind::Contractive, &mismatched, None, None),
        (Variant::Rpb, M1Kind::Contractive, &plant, Some(0.3), None),
        (Variant::Bpb, M1Kind::Lipschitz, &mismatched, None, None),
        (
            Variant::Rpb,
            M1Kind::Lipschitz,
            &mismatched,
            Some(0.5),
            None,
        ),
        (
            Variant::Rpb,
            M1Kind::Lipschitz,
            &mismatched,
            Some(0.5),
            Some(0.05),
        ),
    ] {
        let mut rng = Rng::seed_from_u64(42);
        let sp = ControllerSpec {
            m1,
            gamma: 0.7,
            output_convention: if m1 == M1Kind::Lipschitz {
                rpb::core::ren::OutputConvention::CurrentState
            } else {
                rpb::core::ren::OutputConvention::UpdatedState
            },
            m2_lipschitz,
            ..spec(variant, 0.3)
        };
        let mut ctrl = Controller::random(&sp, 8, 4, &mut rng);
        ctrl.m1_bound = bound;
        if let Some(m) = &ctrl.mlp
            && m2_lipschitz.is_some()
        {
            let effective = m.effective();
            assert!(
                effective
                    .layers
                    .iter()
                    .zip(&m.layers)
                    .all(|(e, r)| e.bias != r.bias),
                "some M2 layer is inside its ball: the test would not cover the scaling"
            );
        }
        let scenarios: Vec<Scenario> = (0..2).map(|_| busy_scenario(&mut rng, 2)).collect();
        let horizon = 12;
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: true_plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let bg = cl.batch_gradient(&ctrl, &scenarios, horizon);
        assert!(
            bg.summary.terms.collision > 0.0,
            "collision term inactive: the test would not cover it"
        );
        assert!(bg.summary.terms.obstacle > 0.0);

        let theta = ctrl.flat_params();
        let loss_at = |p: &[f64]| {
            let c = ctrl.with_flat_params(p);
            let comp = c.compile();
            let cl = ClosedLoop {
                plant: true_plant,
                model: &plant,
                controller: &comp,
                loss: &loss,
            };
            cl.batch_loss(&scenarios, horizon).terms.total()
        };
        let scale = bg.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
        let h = 1e-6;
        let mut worst = 0.0f64;
        for i in 0..theta.len() {
            let mut p = theta.clone();
            p[i] += h;
            let fp = loss_at(&p);
            p[i] -= 2.0 * h;
            let fm = loss_at(&p);
            let fd = (fp - fm) / (2.0 * h);
            let err = (fd - bg.grad[i]).abs() / fd.abs().max(1e-3 * scale);
            worst = worst.max(err);
            assert!(
                err < 1e-5,
                "{variant} param {i} ({:?}): fd {fd} vs bptt {}",
                block_of(&ctrl, i),
                bg.grad[i]
            );
        }
        eprintln!(
            "{variant} ({m1:?}, bound {bound:?}, M2 Lipschitz {m2_lipschitz:?}): {} parameters, worst relative error {worst:.2e}",
            theta.len()
        );
    }
}

fn block_of(ctrl: &Controller, mut i: usize) -> (String, usize) {
    for (name, len) in ctrl.param_blocks() {
        if i < len {
            return (name, i);
        }
        i -= len;
    }
    ("?".into(), i)
}

#[test]
fn reconstructed_disturbance_equals_the_true_one_without_mismatch() {
    let plant = Robots::paper(2);
    let loss = corridor_loss();
    let mut rng = Rng::seed_from_u64(7);
    for variant in [Variant::Rpb, Variant::Bpb, Variant::Base] {
        let ctrl = Controller::random(&spec(variant, 0.5), 8, 4, &mut rng);
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: &plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let horizon = 200;
        let sc = Scenario {
            x0: random_vec(&mut rng, 8, 2.0),
            reference: vec![random_vec(&mut rng, 4, 2.0)],
            disturbances: (0..horizon).map(|_| random_vec(&mut rng, 8, 0.5)).collect(),
        };
        let mut tr = Trajectory::default();
        cl.simulate(&sc, horizon, Some(&mut tr));
        for t in 0..horizon {
            let w = sc.disturbance_at(t).unwrap();
            let x_scale = tr.x_at(t).iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for (a, b) in tr.w_hat_at(t).iter().zip(w) {
                // ŵ = (f + w) − f: exact up to the rounding of the addition.
                assert!(
                    (a - b).abs() <= 4.0 * f64::EPSILON * x_scale,
                    "{variant} t={t}: ŵ {a} vs w {b}"
                );
            }
        }
    }
}

/// Theorem 1: for any parameters, δ ∈ ℓp and e ∈ ℓp. Untrained controllers with large
/// parameters, random references and disturbances that stop after a while: over a long
/// horizon both the offset and the tracking error vanish.
fn tracking_is_kept(variant: Variant) {
    tracking_is_kept_with(variant, M1Kind::Contractive);
}

fn tracking_is_kept_with(variant: Variant, m1: M1Kind) {
    let plant = Robots::paper(2);
    let loss = corridor_loss();
    let horizon = 4000;
    for draw in 0..25u64 {
        let mut rng = Rng::seed_from_u64(1000 + draw);
        let std = 1.0 + 2.0 * rng.uniform();
        let sp = ControllerSpec {
            m1,
            gamma: 2.0,
            output_convention: if m1 == M1Kind::Lipschitz {
                rpb::core::ren::OutputConvention::CurrentState
            } else {
                rpb::core::ren::OutputConvention::UpdatedState
            },
            ..spec(variant, std)
        };
        let ctrl = Controller::random(&sp, 8, 4, &mut rng);
        assert_eq!(ctrl.ren.as_ref().map(|r| r.kind()), Some(m1));
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: &plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let active = 50 + rng.below(150);
        let sc = Scenario {
            x0: random_vec(&mut rng, 8, 3.0),
            reference: vec![random_vec(&mut rng, 4, 4.0)],
            disturbances: (0..active).map(|_| random_vec(&mut rng, 8, 0.3)).collect(),
        };
        let mut tr = Trajectory::default();
        cl.simulate(&sc, horizon, Some(&mut tr));
        let peak_delta = (0..horizon)
            .map(|t| rpb::core::linalg::norm2(tr.delta_at(t)))
            .fold(0.0f64, f64::max);
        assert!(
            peak_delta > 1e-2,
            "draw {draw}: the controller never acted (peak |δ| {peak_delta})"
        );
        let t_end = horizon - 1;
        let delta_end = rpb::core::linalg::norm2(tr.delta_at(t_end));
        let err_end: f64 = plant
            .tracked()
            .iter()
            .zip(tr.r_at(t_end))
            .map(|(&i, r)| (r - tr.x_at(t_end)[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(
            delta_end < 1e-6 * peak_delta.max(1.0) && err_end < 1e-6,
            "{variant} draw {draw} (std {std:.2}): |δ_T| = {delta_end:.3e} (peak {peak_delta:.3e}), |e_T| = {err_end:.3e}"
        );
    }
}

#[test]
fn rpb_keeps_tracking_for_any_parameters() {
    tracking_is_kept(Variant::Rpb);
}

#[test]
fn bpb_keeps_tracking_for_any_parameters() {
    tracking_is_kept(Variant::Bpb);
}

#[test]
fn lipschitz_m1_keeps_tracking_for_any_parameters() {
    tracking_is_kept_with(Variant::Rpb, M1Kind::Lipschitz);
    tracking_is_kept_with(Variant::Bpb, M1Kind::Lipschitz);
}

#[test]
fn gradients_do_not_depend_on_the_number_of_threads() {
    let plant = Robots::paper(2);
    let loss = corridor_loss();
    let mut rng = Rng::seed_from_u64(5);
    let ctrl = Controller::random(&spec(Variant::Rpb, 0.3), 8, 4, &mut rng);
    let scenarios: Vec<Scenario> = (0..9).map(|_| busy_scenario(&mut rng, 2)).collect();
    let compiled = ctrl.compile();
    let cl = ClosedLoop {
        plant: &plant,
        model: &plant,
        controller: &compiled,
        loss: &loss,
    };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| cl.batch_gradient(&ctrl, &scenarios, 60))
    };
    let one = run(1);
    let two = run(2);
    assert_eq!(
        one.summary.terms.total().to_bits(),
        two.summary.terms.total().to_bits()
    );
    assert_eq!(one.grad.len(), two.grad.len());
    for (a, b) in one.grad.iter().zip(&two.grad) {
        assert_eq!(a.to_bits(), b.to_bits());
    }
}

/// The builds of the kernels other than the generic one that this CPU runs; the others are
/// skipped, and stderr says so.
fn other_kernel_builds(test: &str) -> Vec<rpb::core::lanes::Kernels> {
    use rpb::core::lanes::Kernels;
    Kernels::ALL
        .into_iter()
        .filter(|&k| k != Kernels::Generic)
        .filter(|k| {
            if !k.available() {
                eprintln!(
                    "{test}: the {k} build is not compared: this CPU lacks {}",
                    k.missing().join(", ")
                );
            }
            k.available()
        })
        .collect()
}

/// A whole batch gradient (loss, collisions and every gradient entry) and a batch loss have
/// the same bits in every build of the kernels this CPU runs (`rpb::core::lanes::Kernels`):
/// the robots with every loss term, with and without model mismatch (the cotangent of ŵ),
/// on 1 and 2 threads (the workers run the caller's build), blocks of 8, 4, 2 and 1; and a
/// plant of every other kind with state limits.
#[test]
fn batch_gradients_have_the_same_bits_in_every_kernel_build() {
    use rpb::core::lanes::Kernels;
    let builds = other_kernel_builds("batch_gradients_have_the_same_bits_in_every_kernel_build");
    let bits = |g: &rpb::core::rollout::BatchGradient| -> Vec<u64> {
        let mut v: Vec<u64> = g.grad.iter().map(|x| x.to_bits()).collect();
        v.push(g.summary.terms.total().to_bits());
        v.push(g.summary.collisions as u64);
        v
    };
    let mut rng = Rng::seed_from_u64(17);
    let robots = Robots::paper(2);
    let heavier = robots.with_physics(RobotPhysics {
        mass: 1.3 * robots.physics().mass,
        ..robots.physics()
    });
    let loss = corridor_loss();
    let ctrl = Controller::random(&spec(Variant::Rpb, 0.3), 8, 4, &mut rng);
    let compiled = ctrl.compile();
    let scenarios: Vec<Scenario> = (0..15)
        .map(|k| staggered_scenario(&mut rng, 2, k))
        .collect();
    for (what, model) in [("no mismatch", &robots), ("mismatch", &heavier)] {
        let cl = ClosedLoop {
            plant: &robots,
            model,
            controller: &compiled,
            loss: &loss,
        };
        let run = |k: Kernels, threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                k.scope(|| {
                    let g = cl.batch_gradient(&ctrl, &scenarios, 40);
                    let l = cl.batch_loss(&scenarios, 40);
                    (bits(&g), l.terms.total().to_bits(), l.collisions)
                })
                .unwrap()
            })
        };
        let generic = run(Kernels::Generic, 1);
        assert!(
            generic.0.len() > 1000,
            "{what}: {} entries",
            generic.0.len()
        );
        for &k in &builds {
            for threads in [1, 2] {
                let got = run(k, threads);
                assert!(got == generic, "robots, {what}: {k} on {threads} threads");
            }
        }
    }
    for (name, plant, scale, r_scale) in plants_of_every_kind().into_iter().skip(1) {
        let loss = limit_loss(&plant);
        let (nx, nr) = (plant.state_dim(), plant.reference_dim());
        let ctrl = Controller::random(&spec(Variant::Rpb, 0.5), nx, nr, &mut rng);
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: &plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let scenarios: Vec<Scenario> = (0..7)
            .map(|_| Scenario {
                x0: random_vec(&mut rng, nx, scale),
                reference: vec![random_vec(&mut rng, nr, r_scale)],
                disturbances: (0..5)
                    .map(|_| random_vec(&mut rng, nx, 0.1 * scale))
                    .collect(),
            })
            .collect();
        let run = |k: Kernels| {
            k.scope(|| bits(&cl.batch_gradient(&ctrl, &scenarios, 30)))
                .unwrap()
        };
        let generic = run(Kernels::Generic);
        for &k in &builds {
            assert!(run(k) == generic, "{name}: {k}");
        }
    }
}

#[cfg(feature = "certify")]
fn mismatch_run(ctrl: &Controller, true_plant: &Robots, seed: u64) -> (f64, f64) {
    let model = Robots::paper(2);
    let loss = corridor_loss();
    let compiled = ctrl.compile();
    let cl = ClosedLoop {
        plant: true_plant,
        model: &model,
        controller: &compiled,
        loss: &loss,
    };
    let mut rng = Rng::seed_from_u64(seed);
    let horizon = 4000;
    let sc = Scenario {
        x0: random_vec(&mut rng, 8, 2.0),
        reference: vec![random_vec(&mut rng, 4, 3.0)],
        disturbances: (0..100).map(|_| random_vec(&mut rng, 8, 0.2)).collect(),
    };
    let mut tr = Trajectory::default();
    cl.simulate(&sc, horizon, Some(&mut tr));
    let t = horizon - 1;
    let err = model
        .tracked()
        .iter()
        .zip(tr.r_at(t))
        .map(|(&i, r)| (r - tr.x_at(t)[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    (err, rpb::core::linalg::norm2(tr.delta_at(t)))
}

/// Theorem 2 with a *certified* condition (issue 17, item 2): a +30 % drag mismatch has the
/// exact α_Δ = h|Δb2|/m, the true plant's α(Fˣ) is bounded by its Lur'e LMI, and γ-REN
/// controllers with a saturated M1 have a certified α(M); every verdict is "certified", and
/// tracking is kept on the true plant.
#[cfg(feature = "certify")]
#[test]
fn tracking_survives_a_mismatch_that_satisfies_a_certified_theorem_2() {
    use rpb::report::certify::{Verdict, certify, mismatch, plant_gain};
    let nominal = BuiltinPlant::Robots(Robots::paper(2));
    let true_builtin = nominal.with_parameters(&[("b2", 0.13)]).unwrap();
    let true_plant = true_builtin.as_robots().unwrap().clone();
    let r = vec![1.0, 2.0, -1.0, 2.0];
    let search = rpb::report::certify::SearchSettings {
        horizon: 30,
        plant_horizon: 200,
        restarts: 4,
        iterations: 60,
        seed: 1,
    };
    let pg = plant_gain::of_plant(
        &true_builtin,
        plant_gain::Scope::TruePlant,
        "b2 = 0.13",
        &r,
        &search,
    );
    let af = pg.gain.value.unwrap();
    assert!(pg.gain.is_bound() && af >= 27.58, "{:?}", pg.gain);
    let mm = mismatch::of_plants(&nominal, &true_builtin, &r, &search);
    assert!((mm.gain.value.unwrap() - 0.05 * 0.03).abs() < 1e-15);
    for seed in 0..8u64 {
        let sp = ControllerSpec {
            m1: M1Kind::Lipschitz,
            gamma: 0.25,
            m1_bound: Some(2.0),
            output_convention: rpb::core::ren::OutputConvention::CurrentState,
            ren_init_std: 0.5,
            ..ControllerSpec::paper(Variant::Rpb)
        };
        let ctrl = Controller::random(&sp, 8, 4, &mut Rng::seed_from_u64(seed));
        let cert = certify(
            &ctrl,
            &nominal,
            std::slice::from_ref(&r),
            pg.clone(),
            Some(mm.clone()),
            rpb::report::certify::SearchSettings { seed, ..search },
        );
        assert_eq!(
            cert.theorem2_verdict,
            Verdict::Certified,
            "seed {seed}: {}",
            cert.summary()
        );
        assert!(cert.theorem2_holds && cert.theorem2_margin.unwrap() > 0.0);
        let (err, delta) = mismatch_run(&ctrl, &true_plant, seed);
        assert!(
            err < 1e-6 && delta < 1e-6,
            "seed {seed}: |e_T| = {err:.3e}, |δ_T| = {delta:.3e}"
        );
    }
}

/// The tracking error and ‖δ‖ after 4000 steps of a trained controller (a committed
/// checkpoint in results/) on a true plant, for each of the first `n` test scenarios of its
/// experiment.
#[cfg(feature = "certify")]
fn trained_on(run: &str, true_plant: &Robots, n: usize) -> Vec<(f64, f64)> {
    use rpb::experiment::io::Checkpoint;
    use rpb::experiment::scenario::{SetKind, scenario_set};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("results")
        .join(run)
        .join("best.json");
    let ck = Checkpoint::load(&path).unwrap();
    let exp = ck.experiment(&path).unwrap();
    let model = exp.plant.as_robots().unwrap().clone();
    let loss = exp.loss.clone();
    let compiled = ck.controller.compile();
    let cl = ClosedLoop {
        plant: true_plant,
        model: &model,
        controller: &compiled,
        loss: &loss,
    };
    let mut data = exp.data.clone();
    data.n_test = n;
    let horizon = 4000;
    scenario_set(&data, exp.seed, SetKind::Test)
        .unwrap()
        .iter()
        .map(|sc| {
            let mut tr = Trajectory::default();
            cl.simulate(sc, horizon, Some(&mut tr));
            let t = horizon - 1;
            let err = model
                .tracked()
                .iter()
                .zip(tr.r_at(t))
                .map(|(&i, r)| (r - tr.x_at(t)[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            (err, rpb::core::linalg::norm2(tr.delta_at(t)))
        })
        .collect()
}

/// Issue 17, item 2, the other side: a +30 % mass mismatch, for which α_Δ is unbounded and
/// Theorem 2 says nothing, breaks the tracking of the paper's (contractive, uncertified)
/// mountain controller — while the base controller alone and the certified controller keep
/// it on the same plant.
#[cfg(feature = "certify")]
#[test]
fn a_mass_mismatch_breaks_an_uncertified_controller() {
    use rpb::report::certify::{Verdict, certify, mismatch, plant_gain};
    let nominal = BuiltinPlant::Robots(Robots::paper(2));
    let heavy = nominal.with_parameters(&[("mass", 1.3)]).unwrap();
    let heavy_robots = heavy.as_robots().unwrap().clone();
    let broken = trained_on("mountain", &heavy_robots, 6);
    let worst = broken.iter().map(|e| e.0).fold(0.0, f64::max);
    assert!(
        worst > 1e-2,
        "the mountain controller still tracks on mass × 1.3: {broken:?}"
    );
    for (run, what) in [("mountain_certified", "certified"), ("mountain", "paper")] {
        let kept = trained_on(run, &nominal.as_robots().unwrap().clone(), 6);
        assert!(
            kept.iter().all(|e| e.0 < 1e-6),
            "{what} controller on the nominal plant: {kept:?}"
        );
    }
    let certified = trained_on("mountain_certified", &heavy_robots, 6);
    assert!(
        certified.iter().all(|e| e.0 < 1e-6),
        "certified controller on mass × 1.3: {certified:?}"
    );
    // What certify says of it: α_Δ unbounded, hence not_applicable (and M has no certified gain).
    let r = vec![1.0, 4.0, 3.0, 4.0];
    let search = rpb::report::certify::SearchSettings {
        horizon: 10,
        plant_horizon: 100,
        restarts: 2,
        iterations: 20,
        seed: 1,
    };
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("results/mountain/best.json");
    let ck = rpb::experiment::io::Checkpoint::load(&path).unwrap();
    let cert = certify(
        &ck.controller,
        &nominal,
        std::slice::from_ref(&r),
        plant_gain::given(
            27.8,
            rpb::report::certify::Quantity::not_available("not searched"),
            "test",
        ),
        Some(mismatch::of_plants(&nominal, &heavy, &r, &search)),
        search,
    );
    assert_eq!(cert.theorem2_verdict, Verdict::NotApplicable);
    assert!(cert.mismatch_gain.value.is_none() && cert.m_gain.value.is_none());
    eprintln!(
        "mass × 1.3: mountain (contractive) |e_T| per scenario {:?}; mountain_certified {:?}",
        broken.iter().map(|e| e.0).collect::<Vec<_>>(),
        certified.iter().map(|e| e.0).collect::<Vec<_>>()
    );
}

/// Largest singular value by power iteration on MᵀM (independent of the crate's SVD).
#[cfg(feature = "certify")]
fn power_norm(m: &rpb::core::linalg::Matrix) -> f64 {
    let mut v = vec![1.0; m.cols()];
    let mut s = 0.0;
    for _ in 0..3000 {
        let mv: Vec<f64> = (0..m.rows())
            .map(|i| (0..m.cols()).map(|j| m[(i, j)] * v[j]).sum())
            .collect();
        let mtmv: Vec<f64> = (0..m.cols())
            .map(|j| (0..m.rows()).map(|i| m[(i, j)] * mv[i]).sum())
            .collect();
        let n = mtmv.iter().map(|x| x * x).sum::<f64>().sqrt();
        s = n.sqrt();
        v = mtmv.iter().map(|x| x / n).collect();
    }
    s
}

/// Issue 17, item 3: on the committed certified controller (results/mountain_certified), the
/// certified α(M) equals a (B γ + A L2) recomputed here from its parameters (L2 over W₁'s ŵ
/// columns only), is above the empirical estimate, and within a factor 1.25 of it — an
/// inflated or infinite bound fails. (Measured: 9.86 against 8.94.)
#[cfg(feature = "certify")]
#[test]
fn certified_gain_of_the_trained_controller_is_recomputed_and_close_to_its_estimate() {
    use rpb::core::controller::M1;
    use rpb::report::certify::{Kind, Quantity, certify, plant_gain};
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("results/mountain_certified/best.json");
    let ck = rpb::experiment::io::Checkpoint::load(&path).unwrap();
    let c = &ck.controller;
    let nominal = Robots::paper(2);
    let search = rpb::report::certify::SearchSettings {
        horizon: 40,
        plant_horizon: 10,
        restarts: 8,
        iterations: 150,
        seed: 1,
    };
    let cert = certify(
        c,
        &nominal,
        &[vec![1.0, 4.0, 3.0, 4.0]],
        plant_gain::given(27.8, Quantity::not_available("not searched"), "test"),
        None,
        search,
    );
    let bound = cert.m_gain.value.unwrap();
    assert_eq!(cert.m_gain.kind, Kind::Bound);
    let mlp = c.mlp.as_ref().unwrap().effective();
    let last = mlp.layers.last().unwrap();
    let b = (0..last.weight.rows())
        .map(|i| last.weight.row(i).iter().map(|w| w.abs()).sum::<f64>() + last.bias[i].abs())
        .fold(0.0, f64::max);
    let w1 = &mlp.layers[0].weight;
    let w1_hat = rpb::core::linalg::Matrix::from_fn(w1.rows(), 8, |i, j| w1[(i, j)]);
    let mut l2 = power_norm(&w1_hat);
    for l in &mlp.layers[1..] {
        l2 *= 0.25 * power_norm(&l.weight);
    }
    let Some(M1::Lipschitz(ren)) = &c.ren else {
        panic!("a γ-REN")
    };
    let want = c.amplification * (b * ren.gamma + c.m1_bound.unwrap() * l2);
    assert!(
        (bound - want).abs() <= 1e-8 * want,
        "certified {bound} vs recomputed {want} (B {b}, L2 {l2})"
    );
    let est = cert.m_gain_estimate.value.unwrap();
    assert!(
        est <= bound && bound <= 1.25 * est,
        "bound {bound} vs estimate {est}"
    );
    eprintln!("mountain_certified: α(M) ≤ {bound:.6} (B {b:.6}, L2 {l2:.6}), estimate {est:.6}");
}

// ---------------------------------------------------------------------------------------
// Every plant kind: the same properties on the linear plants and the pendulums.

use rpb::core::linalg::Matrix;
use rpb::core::loss::StateLimit;
use rpb::core::plant::{LinearPlant, Pendulums};

/// The two-mass flexible system of configs/linear.toml (zero-order hold, h = 0.05): force on
/// the motor mass, the load position tracked (a selection C); LQR gains.
fn two_mass() -> LinearPlant {
    let a = Matrix::from_rows(&[
        vec![
            0.995049652571,
            0.0049503474294,
            0.0495454748322,
            0.000329733240989,
        ],
        vec![
            0.0049503474294,
            0.995049652571,
            0.000329733240989,
            0.0495454748322,
        ],
        vec![
            -0.196862966365,
            0.196862966365,
            0.980251956769,
            0.0147605224235,
        ],
        vec![
            0.196862966365,
            -0.196862966365,
            0.0147605224235,
            0.980251956769,
        ],
    ])
    .unwrap();
    let b = Matrix::from_rows(&[
        vec![0.00124275306279],
        vec![5.16620544065e-06],
        vec![0.0495454748322],
        vec![0.000329733240989],
    ])
    .unwrap();
    let c = Matrix::from_rows(&[vec![0.0, 1.0, 0.0, 0.0]]).unwrap();
    let q = Matrix::from_fn(5, 5, |i, j| {
        if i == j {
            [1.0, 10.0, 0.1, 0.1, 1.0][i]
        } else {
            0.0
        }
    });
    let r = Matrix::from_fn(1, 1, |_, _| 0.01);
    LinearPlant::lqr(&a, &b, &c, &q, &r, &[2, 3]).unwrap().0
}

/// A random open-loop unstable plant with 3 states, 2 inputs and 2 general outputs y = C x
/// (not components of x: the closed loop must use `output` and `output_vjp`); LQR gains.
fn random_linear() -> LinearPlant {
    let mut rng = Rng::seed_from_u64(21);
    let mut m = |r: usize, c: usize, s: f64| Matrix::from_fn(r, c, |_, _| s * rng.normal());
    let (a, b, c) = (m(3, 3, 0.6), m(3, 2, 1.0), m(2, 3, 1.0));
    LinearPlant::lqr(&a, &b, &c, &Matrix::identity(5), &Matrix::identity(2), &[0])
        .unwrap()
        .0
}

/// (name, plant, state scale, reference scale) of every kind.
fn plants_of_every_kind() -> Vec<(&'static str, BuiltinPlant, f64, f64)> {
    vec![
        ("robots", BuiltinPlant::Robots(Robots::paper(2)), 3.0, 4.0),
        (
            "linear two-mass",
            BuiltinPlant::Linear(two_mass()),
            1.0,
            2.0,
        ),
        (
            "linear general C",
            BuiltinPlant::Linear(random_linear()),
            1.0,
            2.0,
        ),
        (
            "pendulum",
            BuiltinPlant::Pendulum(Pendulums::with_default_gains(2).unwrap()),
            0.5,
            1.0,
        ),
    ]
}

/// A loss with every term a non-robot plant has, the limits active on typical states.
fn limit_loss(plant: &BuiltinPlant) -> LossConfig {
    let mut loss = LossConfig::quadratic(10.0, 1.0, 0.1);
    let n = plant.state_dim();
    loss.limits = vec![
        StateLimit {
            state: 0,
            min: Some(-0.2),
            max: Some(0.3),
            weight: 50.0,
            margin: 0.05,
        },
        StateLimit {
            state: n - 1,
            min: None,
            max: Some(0.1),
            weight: 20.0,
            margin: 0.0,
        },
    ];
    loss
}

#[test]
fn every_kind_passes_the_public_vjp_check() {
    use rpb::core::plant::check::{VjpCheck, check_vjp};
    for (name, plant, scale, _) in plants_of_every_kind() {
        let settings = VjpCheck {
            points: 8,
            scale,
            ..VjpCheck::default()
        };
        let report = check_vjp(&plant, &settings).unwrap_or_else(|e| panic!("{name}: {e}"));
        eprintln!(
            "{name}: {} partial derivatives, worst relative error {:.2e}",
            report.compared, report.worst_relative_error
        );
        assert!(report.worst_relative_error < 1e-7, "{name}: {report:?}");
    }
}

#[test]
fn full_rollout_gradient_matches_central_differences_for_every_new_kind() {
    for (name, plant, scale, r_scale) in plants_of_every_kind().into_iter().skip(1) {
        // A mismatched true plant from named constants: ŵ then depends on the past too.
        let changes: Vec<(&str, f64)> = match &plant {
            BuiltinPlant::Pendulum(_) => vec![("mass", 1.3), ("b", 0.3)],
            _ => vec![("A[1][0]", plant.parameter("A[1][0]").unwrap() * 1.2 + 0.01)],
        };
        let mismatched = plant.with_parameters(&changes).unwrap();
        let loss = limit_loss(&plant);
        let (nx, nr) = (plant.state_dim(), plant.reference_dim());
        for (label, true_plant) in [("nominal", &plant), ("mismatched", &mismatched)] {
            for variant in [Variant::Rpb, Variant::Bpb] {
                let mut rng = Rng::seed_from_u64(17);
                let ctrl = Controller::random(&spec(variant, 0.3), nx, nr, &mut rng);
                let scenarios: Vec<Scenario> = (0..2)
                    .map(|_| {
                        let mut reference = vec![random_vec(&mut rng, nr, r_scale); 5];
                        reference.push(random_vec(&mut rng, nr, r_scale));
                        let mut disturbances = vec![vec![0.0; nx]; 4];
                        disturbances[1] = random_vec(&mut rng, nx, 0.2 * scale);
                        disturbances[3] = random_vec(&mut rng, nx, 0.2 * scale);
                        Scenario {
                            x0: random_vec(&mut rng, nx, scale),
                            reference,
                            disturbances,
                        }
                    })
                    .collect();
                let horizon = 12;
                let compiled = ctrl.compile();
                let cl = ClosedLoop {
                    plant: true_plant,
                    model: &plant,
                    controller: &compiled,
                    loss: &loss,
                };
                let bg = cl.batch_gradient(&ctrl, &scenarios, horizon);
                assert!(
                    bg.summary.terms.limit > 0.0,
                    "{name}: the limits are inactive, the test would not cover them"
                );
                let theta = ctrl.flat_params();
                let loss_at = |p: &[f64]| {
                    let comp = ctrl.with_flat_params(p).compile();
                    let cl = ClosedLoop {
                        plant: true_plant,
                        model: &plant,
                        controller: &comp,
                        loss: &loss,
                    };
                    cl.batch_loss(&scenarios, horizon).terms.total()
                };
                let scale_g = bg.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
                assert!(scale_g > 0.0);
                let h = 1e-6;
                let mut worst = 0.0f64;
                for i in 0..theta.len() {
                    let mut p = theta.clone();
                    p[i] += h;
                    let fp = loss_at(&p);
                    p[i] -= 2.0 * h;
                    let fm = loss_at(&p);
                    let fd = (fp - fm) / (2.0 * h);
                    let err = (fd - bg.grad[i]).abs() / fd.abs().max(1e-3 * scale_g);
                    worst = worst.max(err);
                    assert!(
                        err < 1e-5,
                        "{name} {label} {variant} param {i} ({:?}): fd {fd} vs bptt {}",
                        block_of(&ctrl, i),
                        bg.grad[i]
                    );
                }
                eprintln!(
                    "{name} {label} {variant}: {} parameters, worst relative error {worst:.2e}",
                    theta.len()
                );
            }
        }
    }
}

#[test]
fn reconstructed_disturbance_equals_the_true_one_without_mismatch_for_every_kind() {
    for (name, plant, scale, r_scale) in plants_of_every_kind() {
        let loss = limit_loss(&plant);
        let (nx, nr) = (plant.state_dim(), plant.reference_dim());
        let mut rng = Rng::seed_from_u64(7);
        for variant in [Variant::Rpb, Variant::Bpb, Variant::Base] {
            let ctrl = Controller::random(&spec(variant, 0.5), nx, nr, &mut rng);
            let compiled = ctrl.compile();
            let cl = ClosedLoop {
                plant: &plant,
                model: &plant,
                controller: &compiled,
                loss: &loss,
            };
            let horizon = 200;
            let sc = Scenario {
                x0: random_vec(&mut rng, nx, scale),
                reference: vec![random_vec(&mut rng, nr, r_scale)],
                disturbances: (0..horizon)
                    .map(|_| random_vec(&mut rng, nx, 0.2 * scale))
                    .collect(),
            };
            let mut tr = Trajectory::default();
            cl.simulate(&sc, horizon, Some(&mut tr));
            for t in 0..horizon {
                let w = sc.disturbance_at(t).unwrap();
                let x_scale = tr.x_at(t).iter().fold(1.0f64, |m, v| m.max(v.abs()));
                for (a, b) in tr.w_hat_at(t).iter().zip(w) {
                    assert!(
                        (a - b).abs() <= 4.0 * f64::EPSILON * x_scale,
                        "{name} {variant} t={t}: ŵ {a} vs w {b}"
                    );
                }
            }
        }
    }
}

/// Theorem 1 on every kind: untrained rPB and bPB controllers with large parameters, random
/// references and disturbances that stop; over 4000 steps δ and the tracking error r − y
/// (through the plant's output map) vanish.
#[test]
fn tracking_is_kept_for_any_parameters_on_every_kind() {
    for (name, plant, scale, r_scale) in plants_of_every_kind().into_iter().skip(1) {
        let loss = limit_loss(&plant);
        let (nx, nr) = (plant.state_dim(), plant.reference_dim());
        let horizon = 4000;
        for variant in [Variant::Rpb, Variant::Bpb] {
            let mut worst = (0.0f64, 0.0f64);
            for draw in 0..10u64 {
                let mut rng = Rng::seed_from_u64(300 + draw);
                let std = 1.0 + 2.0 * rng.uniform();
                let ctrl = Controller::random(&spec(variant, std), nx, nr, &mut rng);
                let compiled = ctrl.compile();
                let cl = ClosedLoop {
                    plant: &plant,
                    model: &plant,
                    controller: &compiled,
                    loss: &loss,
                };
                let active = 50 + rng.below(150);
                let sc = Scenario {
                    x0: random_vec(&mut rng, nx, scale),
                    reference: vec![random_vec(&mut rng, nr, r_scale)],
                    disturbances: (0..active)
                        .map(|_| random_vec(&mut rng, nx, 0.1 * scale))
                        .collect(),
                };
                let mut tr = Trajectory::default();
                cl.simulate(&sc, horizon, Some(&mut tr));
                let peak_delta = (0..horizon)
                    .map(|t| rpb::core::linalg::norm2(tr.delta_at(t)))
                    .fold(0.0f64, f64::max);
                assert!(
                    peak_delta > 1e-2,
                    "{name} {variant} draw {draw}: the controller never acted (peak |δ| {peak_delta})"
                );
                let t_end = horizon - 1;
                let mut y = vec![0.0; nr];
                plant.output(tr.x_at(t_end), &mut y);
                let err_end = y
                    .iter()
                    .zip(tr.r_at(t_end))
                    .map(|(y, r)| (r - y).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let delta_end = rpb::core::linalg::norm2(tr.delta_at(t_end));
                assert!(
                    delta_end < 1e-6 * peak_delta.max(1.0) && err_end < 1e-6,
                    "{name} {variant} draw {draw} (std {std:.2}): |δ_T| = {delta_end:.3e} (peak {peak_delta:.3e}), |e_T| = {err_end:.3e}"
                );
                worst = (worst.0.max(err_end), worst.1.max(delta_end));
            }
            eprintln!(
                "{name} {variant}: after {horizon} steps worst |e_T| = {:.2e}, |δ_T| = {:.2e} over 10 random controllers",
                worst.0, worst.1
            );
        }
    }
}

/// Lockstep blocks (`core::lanes`): a batch runs in blocks of 8, 4, 2 and 1 rollouts side by
/// side. Each rollout's forward pass must be the bits of the same rollout run alone, and a
/// batch gradient the sum of the single-rollout gradients up to the order of the additions;
/// on a mismatched plant (ŵ ≠ w) and with a saturated M1, for batch sizes that exercise every
/// block width, at 1 and 3 threads; the scenarios' references switch and their disturbances
/// come at different steps, so that M2's input repeats in some lanes of a block only.
#[test]
fn lockstep_blocks_equal_rollouts_run_alone() {
    let plant = Robots::paper(2);
    let mismatched = plant.with_physics(RobotPhysics {
        mass: 1.15,
        ..plant.physics()
    });
    let loss = corridor_loss();
    let mut rng = Rng::seed_from_u64(11);
    for (true_plant, bound) in [(&plant, None), (&mismatched, Some(0.05))] {
        let mut ctrl = Controller::random(&spec(Variant::Rpb, 0.3), 8, 4, &mut rng);
        ctrl.m1_bound = bound;
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: true_plant,
            model: &plant,
            controller: &compiled,
            loss: &loss,
        };
        let horizon = 25;
        for n in [1, 2, 3, 7, 8, 13, 15] {
            let scenarios: Vec<Scenario> = (0..n)
                .map(|k| match k % 2 {
                    0 => busy_scenario(&mut rng, 2),
                    _ => staggered_scenario(&mut rng, 2, k),
                })
                .collect();
            // Alone: one-lane simulations and gradients, summed in scenario order.
            let alone: Vec<_> = scenarios
                .iter()
                .map(|sc| cl.simulate(sc, horizon, None))
                .collect();
            let mut want_terms = rpb::core::loss::LossTerms::default();
            for s in &alone {
                want_terms.add(&s.terms);
            }
            let want_loss = want_terms.scaled(1.0 / n as f64).total();
            let mut sum = rpb::core::controller::ControllerGrads::zeros(&ctrl);
            let mut g = rpb::core::controller::ControllerGrads::zeros(&ctrl);
            let mut tape = rpb::core::rollout::Tape::new(true_plant, &compiled, horizon, true, 1);
            for sc in &scenarios {
                g.fill_zero();
                let s = cl.gradient(sc, horizon, &mut tape, &mut g);
                assert_eq!(
                    s.terms.total().to_bits(),
                    cl.simulate(sc, horizon, None).terms.total().to_bits()
                );
                sum.add(&g);
            }
            let want_grad: Vec<f64> = sum
                .to_flat(&ctrl, &compiled)
                .iter()
                .map(|v| v / n as f64)
                .collect();
            for threads in [1, 3] {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .unwrap();
                let (loss_only, bg) = pool.install(|| {
                    (
                        cl.batch_loss(&scenarios, horizon),
                        cl.batch_gradient(&ctrl, &scenarios, horizon),
                    )
                });
                // The forward pass: the same bits, with or without the gradient.
                assert_eq!(
                    loss_only.terms.total().to_bits(),
                    want_loss.to_bits(),
                    "n = {n}"
                );
                assert_eq!(
                    bg.summary.terms.total().to_bits(),
                    want_loss.to_bits(),
                    "n = {n}"
                );
                let collisions: usize = alone.iter().map(|s| s.collisions).sum();
                assert_eq!(bg.summary.collisions, collisions);
                // The gradient: the same sum, added in another order.
                let scale = want_grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(scale > 0.0);
                for (i, (a, b)) in bg.grad.iter().zip(&want_grad).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-12 * scale,
                        "n = {n}, parameter {i}: lockstep {a} vs alone {b}"
                    );
                }
            }
        }
    }
}

/// The closed loop with the model the plant itself (M2's evaluations shared, no cotangent of
/// ŵ) against the same loop with the model an equal copy (a different object: every step
/// evaluates M2 and the backward sweep carries ŵ's cotangent through the model): the same
/// loss bits and the same gradient up to rounding, for block sizes with every width and
/// horizons from 1, on scenarios whose M2 inputs repeat in some lanes only.
#[test]
fn shared_m2_evaluations_give_the_gradient_of_the_full_backward_sweep() {
    let plant = Robots::paper(2);
    let copy = plant.clone();
    let loss = corridor_loss();
    let mut rng = Rng::seed_from_u64(12);
    let ctrl = Controller::random(&spec(Variant::Rpb, 0.3), 8, 4, &mut rng);
    let compiled = ctrl.compile();
    let shared = ClosedLoop {
        plant: &plant,
        model: &plant,
        controller: &compiled,
        loss: &loss,
    };
    let full = ClosedLoop {
        model: &copy,
        ..shared
    };
    for horizon in [1, 2, 9, 25] {
        for n in [1, 3, 8, 11] {
            let scenarios: Vec<Scenario> =
                (0..n).map(|k| staggered_scenario(&mut rng, 2, k)).collect();
            let (a, b) = (
                shared.batch_gradient(&ctrl, &scenarios, horizon),
                full.batch_gradient(&ctrl, &scenarios, horizon),
            );
            assert_eq!(
                a.summary.terms.total().to_bits(),
                b.summary.terms.total().to_bits(),
                "T = {horizon}, n = {n}"
            );
            let scale = b.grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
            assert!(scale > 0.0);
            for (i, (x, y)) in a.grad.iter().zip(&b.grad).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-10 * scale,
                    "T = {horizon}, n = {n}, parameter {i}: shared {x} vs full {y}"
                );
            }
        }
    }
}

#[test]
fn lockstep_block_widths_cover_the_batch_in_order() {
    use rpb::core::rollout::block_widths;
    for n in 0..40 {
        let w = block_widths(n);
        assert_eq!(w.iter().sum::<usize>(), n);
        assert!(w.windows(2).all(|p| p[0] >= p[1]), "{w:?}");
        assert!(w.iter().all(|x| matches!(x, 1 | 2 | 4 | 8)));
        // Never two blocks of a width below 8 (they would be one wider block).
        for small in [1, 2, 4] {
            assert!(w.iter().filter(|&&x| x == small).count() <= 1, "{w:?}");
        }
    }
}
