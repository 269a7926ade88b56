//! Parity with the paper's PyTorch code and with an independent implementation: every
//! `*.json` in `$RPB_GOLDEN_DIR` if it is set, else in `../shared/golden` next to the project
//! (or, where that folder does not exist, its copy in `tests/golden_paper`) and in
//! `tests/golden_extra`, is read and checked according to its `kind`, as described in that
//! directory's README. Nothing here depends on the particular files: sizes, seeds, batch sizes,
//! horizons, obstacle counts and options come from each file, and every key the format defines
//! must be present (`null` switches a loss term off): a missing key, an unknown variant or
//! activation is an error, never a default.
//!
//! Tolerances (README): relative error 1e-9 for values, 1e-7 for gradients. The relative error
//! of an array is measured element by element against max(|reference|, 1e-6 · ‖reference‖∞),
//! so an entry that is zero up to rounding in a large array is judged on the array's scale.

use rpb::core::controller::{Controller, M1, Variant};
use rpb::core::linalg::Matrix;
use rpb::core::loss::{LossConfig, Obstacle};
use rpb::core::mlp::{Activation, Layer, Mlp};
use rpb::core::optim::{Adam, AdamConfig};
use rpb::core::plant::{Plant, RobotPhysics, Robots};
use rpb::core::ren::{ContractiveParams, ContractiveRen, OutputConvention, RenDims};
use rpb::core::rollout::{ClosedLoop, Scenario, Trajectory};
use serde_json::Value;
use std::path::{Path, PathBuf};

const VALUE_TOL: f64 = 1e-9;
const GRAD_TOL: f64 = 1e-7;

/// The folders whose `*.json` files are checked: `$RPB_GOLDEN_DIR` alone if it is set, else
/// the paper's files (`../shared/golden`, or where that folder does not exist the copy in
/// `tests/golden_paper`) and the independent generator's `tests/golden_extra`.
fn golden_dirs() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if let Some(d) = std::env::var_os("RPB_GOLDEN_DIR") {
        return vec![PathBuf::from(d)];
    }
    let paper = if root.join("../shared/golden").is_dir() {
        root.join("../shared/golden")
    } else {
        eprintln!("../shared/golden not found; using the copy in tests/golden_paper");
        root.join("tests/golden_paper")
    };
    vec![paper, root.join("tests/golden_extra")]
}

// ---------- JSON helpers ----------

fn get<'a>(v: &'a Value, key: &str, file: &str) -> &'a Value {
    v.get(key)
        .unwrap_or_else(|| panic!("{file}: missing key `{key}`"))
}

fn num(v: &Value) -> f64 {
    v.as_f64()
        .unwrap_or_else(|| panic!("expected a number, got {v}"))
}

/// A key that must be present; `null` means "off" (None), anything else must be a number.
fn nullable_num(v: &Value, key: &str, file: &str) -> Option<f64> {
    match get(v, key, file) {
        Value::Null => None,
        x => Some(
            x.as_f64()
                .unwrap_or_else(|| panic!("{file}: `{key}` must be a number or null, got {x}")),
        ),
    }
}

fn boolean(v: &Value, key: &str, file: &str) -> bool {
    get(v, key, file)
        .as_bool()
        .unwrap_or_else(|| panic!("{file}: `{key}` must be true or false"))
}

fn string<'a>(v: &'a Value, key: &str, file: &str) -> &'a str {
    get(v, key, file)
        .as_str()
        .unwrap_or_else(|| panic!("{file}: `{key}` must be a string"))
}

fn flat(v: &Value) -> Vec<f64> {
    match v {
        Value::Array(a) => a.iter().flat_map(flat).collect(),
        _ => vec![num(v)],
    }
}

fn vec1(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(num).collect()
}

fn mat(v: &Value) -> Matrix {
    let rows: Vec<Vec<f64>> = v.as_array().expect("matrix").iter().map(vec1).collect();
    Matrix::from_rows(&rows).expect("rectangular matrix")
}

fn ren_params(v: &Value, file: &str) -> ContractiveParams {
    ContractiveParams {
        X: mat(get(v, "X", file)),
        Y: mat(get(v, "Y", file)),
        B2: mat(get(v, "B2", file)),
        C2: mat(get(v, "C2", file)),
        D21: mat(get(v, "D21", file)),
        D22: mat(get(v, "D22", file)),
        D12: mat(get(v, "D12", file)),
    }
}

fn mlp_layers(v: &Value, file: &str) -> Vec<Layer> {
    v.as_array()
        .expect("mlp layer list")
        .iter()
        .map(|l| Layer {
            weight: mat(get(l, "weight", file)),
            bias: vec1(get(l, "bias", file)),
        })
        .collect()
}

// ---------- comparison ----------

#[derive(Default)]
struct Report {
    failures: Vec<String>,
    checks: usize,
    /// Worst relative error over value checks and over gradient checks.
    worst: [f64; 2],
}

impl Report {
    fn close(&mut self, what: &str, got: &[f64], want: &[f64], tol: f64) {
        self.checks += 1;
        if got.len() != want.len() {
            self.failures.push(format!(
                "{what}: {} values, reference has {}",
                got.len(),
                want.len()
            ));
            return;
        }
        let scale = want.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let floor = (1e-6 * scale).max(f64::MIN_POSITIVE);
        let (mut worst, mut at) = (0.0f64, 0);
        // NaN counts as the worst possible error.
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let e = (g - w).abs() / w.abs().max(floor);
            if e > worst || e.is_nan() {
                worst = e;
                at = i;
            }
        }
        let slot = usize::from(tol > VALUE_TOL);
        self.worst[slot] = self.worst[slot].max(worst);
        if worst > tol || worst.is_nan() {
            self.failures.push(format!(
                "{what}: relative error {worst:.3e} > {tol:.0e} at index {at} (got {}, want {})",
                got[at], want[at]
            ));
        }
    }

    fn finish(self, file: &str) {
        assert!(self.checks > 0, "{file}: nothing was checked");
        eprintln!(
            "golden {file}: {} checks, worst relative error {:.1e} (values), {:.1e} (gradients)",
            self.checks, self.worst[0], self.worst[1]
        );
        assert!(
            self.failures.is_empty(),
            "{file}: {} of {} checks failed:\n  {}",
            self.failures.len(),
            self.checks,
            self.failures.join("\n  ")
        );
    }
}

// ---------- kind = "ren" ----------

fn check_ren(file: &str, g: &Value) {
    let dims_v = get(g, "dims", file);
    let dims = RenDims {
        input: num(get(dims_v, "dim_in", file)) as usize,
        output: num(get(dims_v, "dim_out", file)) as usize,
        state: num(get(dims_v, "dim_internal", file)) as usize,
        nl: num(get(dims_v, "dim_nl", file)) as usize,
    };
    let ren = ContractiveRen {
        dims,
        posdef_tol: num(get(g, "posdef_tol", file)),
        contraction_rate_lb: num(get(g, "contraction_rate_lb", file)),
        convention: OutputConvention::UpdatedState,
        params: ren_params(get(g, "params", file), file),
    };
    ren.params
        .check_shapes(dims)
        .unwrap_or_else(|e| panic!("{file}: {e}"));
    let mut rep = Report::default();

    let imp = ren.implicit();
    let ex = get(g, "explicit", file);
    for (name, m) in [
        ("E", &imp.e),
        ("F", &imp.f),
        ("B1", &imp.b1),
        ("C1", &imp.c1),
        ("D11", &imp.d11),
    ] {
        rep.close(
            &format!("explicit.{name}"),
            m.as_slice(),
            &flat(get(ex, name, file)),
            VALUE_TOL,
        );
    }
    rep.close(
        "explicit.Lambda",
        &imp.lambda,
        &flat(get(ex, "Lambda", file)),
        VALUE_TOL,
    );

    let explicit = ren.compile();
    let input = get(g, "input", file).as_array().expect("input").clone();
    let cot = get(g, "cotangent", file)
        .as_array()
        .expect("cotangent")
        .clone();
    let mut outputs = Vec::new();
    let mut grad_in = Vec::new();
    let mut objective = 0.0;
    let mut grads_total: Option<ContractiveParams> = None;
    for (b, (seq, cseq)) in input.iter().zip(&cot).enumerate() {
        let us: Vec<Vec<f64>> = seq.as_array().expect("sequence").iter().map(vec1).collect();
        let cs: Vec<Vec<f64>> = cseq
            .as_array()
            .expect("sequence")
            .iter()
            .map(vec1)
            .collect();
        let ys = rpb::core::ren::compiled::simulate(&explicit, &us);
        for (y, c) in ys.iter().zip(&cs) {
            objective += rpb::core::linalg::dot(y, c);
        }
        outputs.extend(ys.into_iter().flatten());
        let (gp, gi) = rpb::core::ren::contractive::sequence_vjp(&ren, &us, &cs);
        grad_in.extend(gi.into_iter().flatten());
        grads_total = Some(match grads_total {
            None => gp,
            Some(mut acc) => {
                for (a, bb) in acc.tensors_mut().into_iter().zip(gp.tensors()) {
                    rpb::core::linalg::axpy(a.as_mut_slice(), 1.0, bb.1.as_slice());
                }
                acc
            }
        });
        let _ = b;
    }
    rep.close("output", &outputs, &flat(get(g, "output", file)), VALUE_TOL);
    rep.close(
        "objective",
        &[objective],
        &[num(get(g, "objective", file))],
        VALUE_TOL,
    );
    rep.close(
        "grad_input",
        &grad_in,
        &flat(get(g, "grad_input", file)),
        GRAD_TOL,
    );
    let want = ren_params(get(g, "grad_params", file), file);
    let got = grads_total.expect("at least one sequence");
    for ((name, a), (_, b)) in got.tensors().into_iter().zip(want.tensors()) {
        rep.close(
            &format!("grad_params.{name}"),
            a.as_slice(),
            b.as_slice(),
            GRAD_TOL,
        );
    }
    rep.finish(file);
}

// ---------- kind = "closed_loop" ----------

struct ClosedLoopCase {
    robots: Robots,
    controller: Controller,
    loss: LossConfig,
    scenarios: Vec<Scenario>,
    horizon: usize,
}

fn build_closed_loop(file: &str, g: &Value) -> ClosedLoopCase {
    let pl = get(g, "plant", file);
    let agents = num(get(pl, "n_agents", file)) as usize;
    // The linear plant of the reference code ignores b2 (the files write 0 there).
    let linear = boolean(pl, "linear", file);
    let b2 = num(get(pl, "b2", file));
    let phys = RobotPhysics {
        h: num(get(pl, "h", file)),
        mass: num(get(pl, "mass", file)),
        k: num(get(pl, "k", file)),
        b: num(get(pl, "b", file)),
        b2: if linear { 0.0 } else { b2 },
    };
    let robots = Robots::new(
        agents,
        phys,
        &mat(get(pl, "K_p", file)),
        &mat(get(pl, "K_i", file)),
    );

    let c = get(g, "controller", file);
    let variant = match string(g, "variant", file) {
        "rpb" => Variant::Rpb,
        "bpb" => Variant::Bpb,
        "base" => Variant::Base,
        other => panic!("{file}: unknown variant `{other}` (expected rpb, bpb or base)"),
    };
    let init = get(g, "init_params", file);
    let (nx, nr) = (robots.state_dim(), robots.reference_dim());
    let (ren, mlp) = if variant == Variant::Base {
        (None, None)
    } else {
        let dims = RenDims {
            input: nx,
            output: nr,
            state: num(get(c, "dim_internal", file)) as usize,
            nl: num(get(c, "dim_nl", file)) as usize,
        };
        let ren = ContractiveRen {
            dims,
            posdef_tol: num(get(c, "posdef_tol", file)),
            contraction_rate_lb: num(get(c, "contraction_rate_lb", file)),
            convention: OutputConvention::UpdatedState,
            params: ren_params(get(init, "ren", file), file),
        };
        let uses_mlp = boolean(c, "uses_mlp", file);
        assert_eq!(
            uses_mlp,
            variant == Variant::Rpb,
            "{file}: uses_mlp = {uses_mlp} for variant {variant}"
        );
        let activation = match string(c, "mlp_activation", file) {
            "tanh" => Activation::Tanh,
            "sigmoid" => Activation::Sigmoid,
            other => panic!("{file}: unknown mlp_activation `{other}` (expected sigmoid or tanh)"),
        };
        let hidden: Vec<usize> = get(c, "mlp_hidden", file)
            .as_array()
            .unwrap_or_else(|| panic!("{file}: mlp_hidden must be a list"))
            .iter()
            .map(|w| num(w) as usize)
            .collect();
        let mlp = uses_mlp.then(|| {
            let layers = mlp_layers(get(init, "mlp", file), file);
            let widths: Vec<usize> = layers[..layers.len().saturating_sub(1)]
                .iter()
                .map(|l| l.weight.rows())
                .collect();
            assert_eq!(widths, hidden, "{file}: init_params.mlp against mlp_hidden");
            Mlp {
                activation,
                layers,
                lipschitz: None,
            }
        });
        (Some(M1::Contractive(ren)), mlp)
    };
    let controller = Controller {
        variant,
        amplification: num(get(c, "output_amplification", file)),
        ren,
        mlp,
        m1_bound: None,
        m1_inputs: Default::default(),
        m2_inputs: Default::default(),
    };
    controller
        .check_dims(nx, nr)
        .unwrap_or_else(|e| panic!("{file}: {e}"));

    let lc = get(g, "loss_config", file);
    let centers = get(lc, "obstacle_centers", file)
        .as_array()
        .unwrap_or_else(|| panic!("{file}: obstacle_centers must be a list"))
        .clone();
    let covs_v = if centers.is_empty() {
        Value::Null
    } else {
        get(lc, "obstacle_cov", file).clone()
    };
    let cov_for = |i: usize| -> [f64; 2] {
        match &covs_v {
            // One covariance for all obstacles, or one per obstacle.
            Value::Array(a) if a.first().is_some_and(Value::is_array) => {
                let v = vec1(&a[i]);
                [v[0], v[1]]
            }
            Value::Array(_) => {
                let v = vec1(&covs_v);
                [v[0], v[1]]
            }
            _ => panic!("{file}: obstacle_cov missing"),
        }
    };
    let obstacles = centers
        .iter()
        .enumerate()
        .map(|(i, cv)| {
            let cc = vec1(cv);
            Obstacle {
                center: [cc[0], cc[1]],
                cov: cov_for(i),
                radius: 0.0,
            }
        })
        .collect();
    let loss = LossConfig {
        q: nullable_num(lc, "Q", file),
        q_speed: nullable_num(lc, "Q_speed", file),
        alpha_u: nullable_num(lc, "alpha_u", file),
        alpha_col: nullable_num(lc, "alpha_col", file),
        min_dist: num(get(lc, "min_dist", file)),
        alpha_obst: nullable_num(lc, "alpha_obst", file),
        obstacles,
        planar_agents: true,
        limits: Vec::new(),
    };

    let x0s: Vec<Vec<f64>> = get(g, "x0", file)
        .as_array()
        .expect("x0")
        .iter()
        .map(vec1)
        .collect();
    let refs: Vec<Vec<f64>> = get(g, "refs", file)
        .as_array()
        .expect("refs")
        .iter()
        .map(vec1)
        .collect();
    assert_eq!(x0s.len(), refs.len(), "{file}: x0 and refs batch sizes");
    let scenarios = x0s
        .into_iter()
        .zip(refs)
        .map(|(x0, r)| Scenario::constant(x0, r))
        .collect();
    ClosedLoopCase {
        robots,
        controller,
        loss,
        scenarios,
        horizon: num(get(g, "horizon", file)) as usize,
    }
}

fn check_closed_loop(file: &str, g: &Value) {
    let case = build_closed_loop(file, g);
    let mut rep = Report::default();
    let compiled = case.controller.compile();
    let cl = ClosedLoop {
        plant: &case.robots,
        model: &case.robots,
        controller: &compiled,
        loss: &case.loss,
    };
    // Trajectories.
    let (mut xs, mut us, mut es, mut vs) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut collisions = 0;
    for sc in &case.scenarios {
        let mut tr = Trajectory::default();
        let s = cl.simulate(sc, case.horizon, Some(&mut tr));
        collisions += s.collisions;
        xs.extend_from_slice(&tr.x);
        us.extend_from_slice(&tr.delta);
        vs.extend_from_slice(&tr.v);
        for t in 0..case.horizon {
            let x = tr.x_at(t);
            for (i, &idx) in case.robots.tracked().iter().enumerate() {
                es.push(tr.r_at(t)[i] - x[idx]);
            }
        }
    }
    rep.close("x_log", &xs, &flat(get(g, "x_log", file)), VALUE_TOL);
    rep.close("u_log", &us, &flat(get(g, "u_log", file)), VALUE_TOL);
    rep.close("e_log", &es, &flat(get(g, "e_log", file)), VALUE_TOL);
    rep.close("v_log", &vs, &flat(get(g, "v_log", file)), VALUE_TOL);
    rep.close(
        "collisions",
        &[collisions as f64],
        &[num(get(g, "collisions", file))],
        0.0,
    );

    // Loss and gradient.
    let bg = cl.batch_gradient(&case.controller, &case.scenarios, case.horizon);
    rep.close(
        "loss",
        &[bg.summary.terms.total()],
        &[num(get(g, "loss", file))],
        VALUE_TOL,
    );
    let grads = case.controller.with_flat_params(&bg.grad);
    compare_params(
        &mut rep,
        "grads",
        &grads,
        get(g, "grads", file),
        file,
        GRAD_TOL,
    );

    // Adam steps on the same batch.
    if let Some(adam_v) = g.get("adam") {
        let lr = num(get(adam_v, "lr", file));
        let betas = vec1(get(adam_v, "betas", file));
        assert_eq!(betas.len(), 2, "{file}: adam.betas must be [beta1, beta2]");
        let cfg = AdamConfig {
            lr,
            beta1: betas[0],
            beta2: betas[1],
            eps: num(get(adam_v, "eps", file)),
        };
        let steps = num(get(adam_v, "steps", file)) as usize;
        let mut ctrl = case.controller.clone();
        let mut params = ctrl.flat_params();
        let mut adam = Adam::new(cfg, params.len());
        let mut losses = Vec::new();
        for _ in 0..steps {
            let compiled = ctrl.compile();
            let cl = ClosedLoop {
                plant: &case.robots,
                model: &case.robots,
                controller: &compiled,
                loss: &case.loss,
            };
            let bg = cl.batch_gradient(&ctrl, &case.scenarios, case.horizon);
            losses.push(bg.summary.terms.total());
            adam.update(&mut params, &bg.grad, lr);
            ctrl.set_flat_params(&params);
        }
        let compiled = ctrl.compile();
        let cl = ClosedLoop {
            plant: &case.robots,
            model: &case.robots,
            controller: &compiled,
            loss: &case.loss,
        };
        let final_loss = cl.batch_loss(&case.scenarios, case.horizon).terms.total();
        // Losses and parameters are values: they are checked at the value tolerance.
        rep.close(
            "adam.losses",
            &losses,
            &vec1(get(adam_v, "losses", file)),
            VALUE_TOL,
        );
        rep.close(
            "adam.final_loss",
            &[final_loss],
            &[num(get(adam_v, "final_loss", file))],
            VALUE_TOL,
        );
        compare_params(
            &mut rep,
            "adam.final_params",
            &ctrl,
            get(adam_v, "final_params", file),
            file,
            VALUE_TOL,
        );
    }
    rep.finish(file);
}

fn compare_params(
    rep: &mut Report,
    what: &str,
    got: &Controller,
    want: &Value,
    file: &str,
    tol: f64,
) {
    if let Some(M1::Contractive(ren)) = &got.ren {
        let w = ren_params(get(want, "ren", file), file);
        for ((name, a), (_, b)) in ren.params.tensors().into_iter().zip(w.tensors()) {
            rep.close(
                &format!("{what}.ren.{name}"),
                a.as_slice(),
                b.as_slice(),
                tol,
            );
        }
    }
    if let Some(mlp) = &got.mlp {
        let w = mlp_layers(get(want, "mlp", file), file);
        assert_eq!(w.len(), mlp.layers.len(), "{file}: {what}: MLP layer count");
        for (i, (a, b)) in mlp.layers.iter().zip(&w).enumerate() {
            rep.close(
                &format!("{what}.mlp.{i}.weight"),
                a.weight.as_slice(),
                b.weight.as_slice(),
                tol,
            );
            rep.close(&format!("{what}.mlp.{i}.bias"), &a.bias, &b.bias, tol);
        }
    }
}

#[test]
fn golden_files_match_the_reference_implementation() {
    let mut files: Vec<PathBuf> = Vec::new();
    for dir in golden_dirs() {
        let mut here: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| {
                panic!(
                    "cannot read golden directory {}: {e} (set RPB_GOLDEN_DIR)",
                    dir.display()
                )
            })
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "json"))
            .collect();
        assert!(
            !here.is_empty(),
            "no *.json golden files in {}",
            dir.display()
        );
        here.sort();
        files.extend(here);
    }
    let mut failures = Vec::new();
    for path in &files {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{name}: {e}"));
        let g: Value =
            serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: invalid JSON: {e}"));
        let kind = g.get("kind").and_then(Value::as_str).unwrap_or("");
        let result = std::panic::catch_unwind(|| match kind {
            "ren" => check_ren(&name, &g),
            "closed_loop" => check_closed_loop(&name, &g),
            other => panic!("{name}: unknown kind `{other}`"),
        });
        match result {
            Ok(()) => eprintln!("golden {name} ({kind}): ok"),
            Err(e) => {
                let msg = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                failures.push(msg);
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}
