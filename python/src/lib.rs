//! `rpb._rpb`: the native module of the Python package, a thin layer of pyo3 over the rpb
//! library — the same calls as the command line's recipes (src/cli/*.rs), run off the Python
//! thread with the GIL released, their errors turned into the package's exceptions with the
//! same messages. Arrays cross the boundary as little-endian float64 bytes with a shape
//! (`rpb/__init__.py` makes them numpy arrays), documents (metrics, certificates, configs) as
//! JSON text. The Python API itself, its documentation and its defaults are in `rpb/`.

mod arrays;
mod errors;
mod runner;

use arrays::{Array, read_array};
use errors::{Interrupted, to_py};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use rayon::prelude::*;
use rpb::core::plant::{BuiltinPlant, Plant};
use rpb::core::rollout::{ClosedLoop, Scenario, Trajectory};
use rpb::experiment::compare::{Lineup, compare as compare_runs};
use rpb::experiment::config::overrides::Set;
use rpb::experiment::config::{Experiment, Overrides};
use rpb::experiment::error::{Error, Result};
use rpb::experiment::eval::{Metrics, TestSetup, evaluate as evaluate_controller};
use rpb::experiment::io::resolve::resolve_run;
use rpb::experiment::io::{Checkpoint, OutputDir, OutputKind, layout, read_config};
use rpb::experiment::sweep::Sweep;
use rpb::experiment::train::{EpochProgress, TrainOptions, train_watched};
use rpb::report::certify::{Request, certify_run, is_certificate, test_references};
use rpb::report::export::Export;
use runner::run;
use std::path::{Path, PathBuf};

/// A config from a file (`path`) or from a document with the TOML's structure (`json`, the
/// text of a Python dict), with the overrides of `rpb train`.
fn experiment(
    path: Option<&str>,
    json: Option<&str>,
    sets: &[String],
    epochs: Option<usize>,
    seed: Option<u64>,
) -> Result<Experiment> {
    let sets = sets
        .iter()
        .map(|s| {
            Set::parse(s).map_err(|e| {
                Error::input(
                    format!("overrides: {e}"),
                    "e.g. overrides={\"loss.alpha_col\": 1000}",
                )
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let overrides = Overrides { epochs, seed, sets };
    match (path, json) {
        (Some(p), _) => read_config(Path::new(p), &overrides),
        (None, Some(j)) => {
            let text = json_to_toml(j)?;
            Ok(Experiment::from_str_with(
                &text,
                "<config dict>",
                "experiment",
                &overrides,
            )?)
        }
        (None, None) => Err(Error::input(
            "no config",
            "pass a path to a TOML file or a dict",
        )),
    }
}

/// The TOML text of a JSON document (a dict with the TOML's structure).
fn json_to_toml(json: &str) -> Result<String> {
    let value: serde_json::Value = serde_json::from_str(json).map_err(|e| {
        Error::input(
            format!("config dict: {e}"),
            "use dicts, lists, str, int, float and bool",
        )
    })?;
    let table: toml::Table = serde_json::from_value::<toml::Table>(value).map_err(|e| {
        Error::input(
            format!("config dict: {e}"),
            "a config is a dict of sections; None has no TOML form (leave the key out)",
        )
    })?;
    toml::to_string(&table).map_err(|e| {
        Error::input(
            format!("config dict: {e}"),
            "None has no TOML form: leave the key out",
        )
    })
}

/// The JSON text of TOML text (a run's config.toml as a Python dict).
#[pyfunction]
fn toml_to_json(text: &str) -> PyResult<String> {
    let table: toml::Table = toml::from_str(text)
        .map_err(|e| to_py(Error::input(format!("not TOML: {e}"), "pass a config.toml")))?;
    serde_json::to_string(&table).map_err(|e| to_py(Error::Run(e.into())))
}

/// The TOML text of a config dict's JSON text, as `rpb.train` would read it.
#[pyfunction]
fn config_toml(json: &str) -> PyResult<String> {
    json_to_toml(json).map_err(to_py)
}

/// The resolved config (defaults filled in) of a config, as TOML text; raises its errors.
#[pyfunction]
#[pyo3(signature = (path=None, json=None, sets=Vec::new(), epochs=None, seed=None))]
fn resolve_config(
    path: Option<&str>,
    json: Option<&str>,
    sets: Vec<String>,
    epochs: Option<usize>,
    seed: Option<u64>,
) -> PyResult<String> {
    let exp = experiment(path, json, &sets, epochs, seed).map_err(to_py)?;
    Ok(exp.resolved_toml)
}

/// `rpb train`: returns (run folder, epochs, best epoch, best validation loss, wall
/// seconds). `progress(epoch, losses)` is called on this thread after each epoch; Ctrl-C (or
/// an exception of `progress`) stops the run after the epoch it is in.
#[pyfunction]
#[pyo3(signature = (path=None, json=None, sets=Vec::new(), epochs=None, seed=None, out=None, resume=false, force=false, quiet=true, threads=None, progress=None))]
#[allow(clippy::too_many_arguments)]
fn train<'py>(
    py: Python<'py>,
    path: Option<&str>,
    json: Option<&str>,
    sets: Vec<String>,
    epochs: Option<usize>,
    seed: Option<u64>,
    out: Option<PathBuf>,
    resume: bool,
    force: bool,
    quiet: bool,
    threads: Option<usize>,
    progress: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyTuple>> {
    let exp = experiment(path, json, &sets, epochs, seed).map_err(to_py)?;
    let options = TrainOptions {
        out: out.unwrap_or_else(|| layout::runs_root().join(&exp.name)),
        resume,
        force,
        quiet,
    };
    let terms = exp.loss.term_names();
    let on_epoch = progress.map(|callback| {
        move |py: Python<'_>, p: &EpochProgress| -> PyResult<()> {
            let losses = progress_dict(py, &terms, p)?;
            callback.call1((p.epoch, losses))?;
            Ok(())
        }
    });
    let report = run(py, threads, on_epoch, |link| {
        train_watched(&exp, &options, &mut |p| link.watch(p))
    })?;
    (
        report.out.display().to_string(),
        report.epochs,
        report.best_epoch,
        report.best_val_loss,
        report.wall_seconds,
    )
        .into_pyobject(py)
}

/// The losses of an epoch under the column names of loss_curve.csv (the validation ones
/// None where the epoch is not validated).
fn progress_dict<'py>(
    py: Python<'py>,
    terms: &[&str],
    p: &EpochProgress,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("epoch", p.epoch)?;
    d.set_item("epochs", p.epochs)?;
    d.set_item("train_loss", p.train.total())?;
    d.set_item("val_loss", p.validation.map(|v| v.total()))?;
    for (t, v) in terms.iter().zip(p.train.values_of(terms)) {
        d.set_item(format!("train_{t}"), v)?;
    }
    let val = p.validation.map(|v| v.values_of(terms));
    for (i, t) in terms.iter().enumerate() {
        d.set_item(format!("val_{t}"), val.as_ref().map(|v| v[i]))?;
    }
    d.set_item("best", p.best)?;
    d.set_item("best_val_loss", p.best_val)?;
    d.set_item("lr", p.lr)?;
    d.set_item("wall_seconds", p.wall)?;
    Ok(d)
}

/// A trained controller with the experiment it was trained on (`rpb.Controller`).
#[pyclass(module = "rpb._rpb", frozen)]
struct Controller {
    checkpoint: Checkpoint,
    exp: Experiment,
    path: PathBuf,
    run_dir: PathBuf,
}

/// A checkpoint, the experiment it was trained on, checked to fit each other.
fn load_trained(run: &str) -> Result<(Checkpoint, Experiment, PathBuf, PathBuf)> {
    let found = resolve_run(run)?;
    let (path, run_dir) = (found.checkpoint, found.folder);
    let checkpoint = Checkpoint::load(&path)?;
    let exp = checkpoint.experiment(&path)?;
    checkpoint.check_fits(&exp, &path)?;
    Ok((checkpoint, exp, path, run_dir))
}

/// The arrays of recorded rollouts, each (B, T, dim): states, controller_states, outputs,
/// references, delta, w_hat, and inputs (the base controller's u_t, `Plant::input`; dim 0
/// for a plant that does not report it).
fn trajectory_arrays<P: Plant>(plant: &P, trs: &[Trajectory]) -> Vec<(&'static str, Array)> {
    let b = trs.len();
    let t = trs.first().map_or(0, |tr| tr.horizon);
    let (nx, nv, nr) = trs.first().map_or(
        (
            plant.state_dim(),
            plant.controller_dim(),
            plant.reference_dim(),
        ),
        |tr| (tr.state_dim, tr.controller_dim, tr.reference_dim),
    );
    let cat = |f: &dyn Fn(&Trajectory) -> &[f64]| -> Vec<f64> {
        trs.iter().flat_map(|tr| f(tr).iter().copied()).collect()
    };
    let nu = plant.input_dim();
    let (mut y, mut u) = (vec![0.0; nr], vec![0.0; nu]);
    let mut outputs = Vec::with_capacity(b * t * nr);
    let mut inputs = Vec::with_capacity(b * t * nu);
    for tr in trs {
        for s in 0..tr.horizon {
            plant.output(tr.x_at(s), &mut y);
            outputs.extend_from_slice(&y);
            let v = &tr.v[s * nv..(s + 1) * nv];
            plant.input(tr.x_at(s), v, tr.delta_at(s), tr.r_at(s), &mut u);
            inputs.extend_from_slice(&u);
        }
    }
    vec![
        ("states", Array::new(cat(&|tr| &tr.x), vec![b, t, nx])),
        (
            "controller_states",
            Array::new(cat(&|tr| &tr.v), vec![b, t, nv]),
        ),
        ("outputs", Array::new(outputs, vec![b, t, nr])),
        ("references", Array::new(cat(&|tr| &tr.r), vec![b, t, nr])),
        ("delta", Array::new(cat(&|tr| &tr.delta), vec![b, t, nr])),
        ("w_hat", Array::new(cat(&|tr| &tr.w_hat), vec![b, t, nx])),
        ("inputs", Array::new(inputs, vec![b, t, nu])),
    ]
}

fn arrays_dict<'py>(py: Python<'py>, arrays: Vec<(&str, Array)>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (k, a) in arrays {
        d.set_item(k, a.into_py(py)?)?;
    }
    Ok(d)
}

#[pymethods]
impl Controller {
    /// A run (a name under the results folder, a run folder or a checkpoint file).
    #[staticmethod]
    fn load(py: Python<'_>, run: &str) -> PyResult<Self> {
        let run = run.to_string();
        let (checkpoint, exp, path, run_dir) =
            runner::run(py, Some(1), runner::NO_PROGRESS, |_| load_trained(&run))?;
        Ok(Controller {
            checkpoint,
            exp,
            path,
            run_dir,
        })
    }

    #[getter]
    fn path(&self) -> String {
        self.path.display().to_string()
    }
    #[getter]
    fn run_dir(&self) -> String {
        self.run_dir.display().to_string()
    }
    #[getter]
    fn variant(&self) -> String {
        self.checkpoint.controller.variant.name().to_string()
    }
    #[getter]
    fn epoch(&self) -> usize {
        self.checkpoint.epoch
    }
    #[getter]
    fn experiment(&self) -> String {
        self.exp.name.clone()
    }
    #[getter]
    fn config_toml(&self) -> String {
        self.exp.resolved_toml.clone()
    }
    #[getter]
    fn state_dim(&self) -> usize {
        self.exp.plant.state_dim()
    }
    #[getter]
    fn reference_dim(&self) -> usize {
        self.exp.plant.reference_dim()
    }
    #[getter]
    fn horizon(&self) -> usize {
        self.exp.data.horizon
    }
    #[getter]
    fn eval_horizon(&self) -> usize {
        self.exp.data.eval_horizon
    }
    #[getter]
    fn num_params(&self) -> usize {
        self.checkpoint.controller.num_params()
    }

    /// Closed-loop rollouts of a batch on the nominal plant: x0 (B, n), reference (B, p) or
    /// (B, Tr, p), disturbance (B, Td, n) or None. Returns (arrays, per-rollout loss).
    #[pyo3(signature = (x0, reference, disturbance, horizon, threads=None))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        x0: (Vec<u8>, Vec<usize>),
        reference: (Vec<u8>, Vec<usize>),
        disturbance: Option<(Vec<u8>, Vec<usize>)>,
        horizon: usize,
        threads: Option<usize>,
    ) -> PyResult<(Bound<'py, PyDict>, Bound<'py, PyAny>)> {
        let scenarios = self.scenarios(x0, reference, disturbance).map_err(to_py)?;
        if horizon == 0 {
            return Err(to_py(Error::input(
                "horizon=0: nothing to simulate",
                "pass horizon=1 or more",
            )));
        }
        let plant = &self.exp.plant;
        let controller = &self.checkpoint.controller;
        let loss = &self.exp.loss;
        let (trs, losses) = run(py, threads, runner::NO_PROGRESS, |_| {
            let compiled = controller.compile();
            let cl = ClosedLoop {
                plant,
                model: plant,
                controller: &compiled,
                loss,
            };
            let out: Vec<(Trajectory, f64)> = scenarios
                .par_iter()
                .map(|sc| {
                    let mut tr = Trajectory::default();
                    let s = cl.simulate(sc, horizon, Some(&mut tr));
                    (tr, s.terms.total())
                })
                .collect();
            Ok(out.into_iter().unzip::<_, _, Vec<_>, Vec<_>>())
        })?;
        let b = trs.len();
        let arrays = arrays_dict(py, trajectory_arrays(plant, &trs))?;
        Ok((arrays, Array::new(losses, vec![b]).into_py(py)?))
    }

    /// The test scenarios of the controller's experiment (`scenarios` of them, default
    /// data.test): x0 (B, n), reference (B, Tr, p) (the last reference repeated to the
    /// longest), disturbance (B, Td, n) (zeros after a scenario's last) or None.
    #[pyo3(signature = (scenarios=None))]
    fn test_scenarios<'py>(
        &self,
        py: Python<'py>,
        scenarios: Option<usize>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let setup = TestSetup::new(self.exp.clone(), scenarios, None, None, 0).map_err(to_py)?;
        scenario_arrays(py, &setup.set)
    }

    /// Writes the controller as `rpb export --format json` does, to `path`.
    fn export_json(&self, path: PathBuf) -> PyResult<()> {
        let export = Export::new(&self.checkpoint.controller, &self.exp.plant)
            .map_err(to_py)?
            .with_meta("experiment", self.checkpoint.experiment.clone())
            .with_meta("epoch", self.checkpoint.epoch.to_string())
            .with_meta(
                "checkpoint",
                self.path
                    .file_name()
                    .map_or(String::new(), |n| n.to_string_lossy().into_owned()),
            );
        export.write_json(&path).map_err(|e| to_py(Error::Run(e)))
    }
}

impl Controller {
    /// The scenarios of a batch given as arrays.
    fn scenarios(
        &self,
        x0: (Vec<u8>, Vec<usize>),
        reference: (Vec<u8>, Vec<usize>),
        disturbance: Option<(Vec<u8>, Vec<usize>)>,
    ) -> Result<Vec<Scenario>> {
        let (n, p) = (self.exp.plant.state_dim(), self.exp.plant.reference_dim());
        let x0 = read_array("x0", x0)?;
        let [b, nx] = x0.dims::<2>("x0", "(batch, state_dim)")?;
        if nx != n {
            return Err(Error::input(
                format!("x0 has {nx} columns; the plant has {n} states"),
                format!("x0 is (batch, {n})"),
            ));
        }
        let reference = read_array("reference", reference)?;
        let (tr, refs) = match reference.shape.len() {
            2 => (1, reference),
            3 => (reference.shape[1], reference),
            _ => {
                return Err(Error::input(
                    format!("reference has shape {:?}", reference.shape),
                    format!("reference is (batch, {p}) or (batch, steps, {p})"),
                ));
            }
        };
        let last = *refs.shape.last().unwrap_or(&0);
        if refs.shape[0] != b || last != p || tr == 0 {
            return Err(Error::input(
                format!(
                    "reference has shape {:?}; x0 has {b} rows and the plant {p} references",
                    refs.shape
                ),
                format!("reference is (batch, {p}) or (batch, steps, {p}), steps ≥ 1"),
            ));
        }
        let dist = match disturbance {
            None => None,
            Some(d) => {
                let d = read_array("disturbance", d)?;
                let [db, _, dn] = d.dims::<3>("disturbance", "(batch, steps, state_dim)")?;
                if db != b || dn != n {
                    return Err(Error::input(
                        format!("disturbance has shape {:?}", d.shape),
                        format!("disturbance is (batch={b}, steps, {n})"),
                    ));
                }
                Some(d)
            }
        };
        Ok((0..b)
            .map(|i| Scenario {
                x0: x0.data[i * n..(i + 1) * n].to_vec(),
                reference: (0..tr)
                    .map(|s| refs.data[(i * tr + s) * p..(i * tr + s + 1) * p].to_vec())
                    .collect(),
                disturbances: dist.as_ref().map_or_else(Vec::new, |d| {
                    let td = d.shape[1];
                    (0..td)
                        .map(|s| d.data[(i * td + s) * n..(i * td + s + 1) * n].to_vec())
                        .collect()
                }),
            })
            .collect())
    }
}

/// x0, reference and disturbance arrays of scenarios (see `Controller.test_scenarios`).
fn scenario_arrays<'py>(py: Python<'py>, set: &[Scenario]) -> PyResult<Bound<'py, PyDict>> {
    let b = set.len();
    let n = set.first().map_or(0, |s| s.x0.len());
    let p = set.first().map_or(0, |s| s.reference[0].len());
    let tr = set.iter().map(|s| s.reference.len()).max().unwrap_or(1);
    let td = set.iter().map(|s| s.disturbances.len()).max().unwrap_or(0);
    let x0: Vec<f64> = set.iter().flat_map(|s| s.x0.iter().copied()).collect();
    let mut refs = Vec::with_capacity(b * tr * p);
    let mut dist = Vec::with_capacity(b * td * n);
    for s in set {
        for t in 0..tr {
            refs.extend_from_slice(s.reference_at(t));
        }
        for t in 0..td {
            match s.disturbances.get(t) {
                Some(w) => dist.extend_from_slice(w),
                None => dist.extend(std::iter::repeat_n(0.0, n)),
            }
        }
    }
    let d = PyDict::new(py);
    d.set_item("x0", Array::new(x0, vec![b, n]).into_py(py)?)?;
    d.set_item("reference", Array::new(refs, vec![b, tr, p]).into_py(py)?)?;
    if td > 0 {
        d.set_item("disturbance", Array::new(dist, vec![b, td, n]).into_py(py)?)?;
    } else {
        d.set_item("disturbance", py.None())?;
    }
    Ok(d)
}

fn metrics_json(m: &Metrics) -> PyResult<String> {
    serde_json::to_string(m).map_err(|e| to_py(Error::Run(e.into())))
}

/// `rpb eval`, in memory: (metrics as JSON text, the first `trajectories` rollouts' arrays,
/// checkpoint path).
#[pyfunction]
#[pyo3(signature = (run, config=None, scenarios=None, horizon=None, mismatch=None, trajectories=0, threads=None))]
#[allow(clippy::too_many_arguments)]
fn evaluate<'py>(
    py: Python<'py>,
    run: &str,
    config: Option<PathBuf>,
    scenarios: Option<usize>,
    horizon: Option<usize>,
    mismatch: Option<String>,
    trajectories: usize,
    threads: Option<usize>,
) -> PyResult<(String, Bound<'py, PyDict>, String)> {
    let run_name = run.to_string();
    let (m, trs, plant, path) = runner::run(py, threads, runner::NO_PROGRESS, |_| {
        let (checkpoint, own, path, _) = load_trained(&run_name)?;
        let exp = match &config {
            Some(c) => read_config(c, &Overrides::default())?,
            None => own,
        };
        checkpoint.check_fits(&exp, &path)?;
        let setup = TestSetup::new(exp, scenarios, horizon, mismatch.as_deref(), trajectories)?;
        let (m, trs) = evaluate_controller(
            &setup.exp,
            &setup.plant,
            &checkpoint.controller,
            &setup.set,
            setup.exp.data.horizon,
            setup.eval_horizon,
            trajectories,
        );
        Ok((m, trs, setup.plant, path))
    })?;
    let arrays = if trs.is_empty() {
        PyDict::new(py)
    } else {
        arrays_dict(py, trajectory_arrays::<BuiltinPlant>(&plant, &trs))?
    };
    Ok((metrics_json(&m)?, arrays, path.display().to_string()))
}

/// `rpb compare`: a list of (label, variant, [(seed, metrics JSON)], {metric: stats}) and the
/// markdown table; the comparison folder is written when `out` is given.
#[pyfunction]
#[pyo3(signature = (runs, config=None, scenarios=None, horizon=None, mismatch=None, out=None, force=false, trajectories=10, precision=8, threads=None))]
#[allow(clippy::too_many_arguments)]
fn compare<'py>(
    py: Python<'py>,
    runs: Vec<String>,
    config: Option<PathBuf>,
    scenarios: Option<usize>,
    horizon: Option<usize>,
    mismatch: Option<String>,
    out: Option<PathBuf>,
    force: bool,
    trajectories: usize,
    precision: usize,
    threads: Option<usize>,
) -> PyResult<(Bound<'py, PyAny>, String, Option<String>)> {
    if !(1..=17).contains(&precision) {
        return Err(to_py(Error::input(
            format!("precision={precision}: expected 1 to 17"),
            "17 writes the exact values",
        )));
    }
    let (cmp, md, written) = runner::run(py, threads, runner::NO_PROGRESS, |_| {
        let lineup = Lineup::assemble(&runs, config.as_deref())?;
        let setup = TestSetup::new(
            lineup.experiment,
            scenarios,
            horizon,
            mismatch.as_deref(),
            trajectories,
        )?;
        let dir = match &out {
            Some(o) => Some(OutputDir::create(o, force, OutputKind::Comparison)?),
            None => None,
        };
        let keep = if dir.is_some() { trajectories } else { 0 };
        let cmp = compare_runs(&setup, lineup.entries, keep);
        let title = format!("{} — {} test scenarios", setup.exp.name, setup.set.len());
        let md = cmp.markdown(&title);
        let written = match dir {
            Some(dir) => {
                cmp.write(&dir, &md, &setup, precision)?;
                Some(dir.commit()?.display().to_string())
            }
            None => None,
        };
        Ok((cmp, md, written))
    })?;
    let mut groups = Vec::new();
    for g in &cmp.groups {
        let members: Vec<(Option<u64>, String)> = g
            .members
            .iter()
            .map(|(s, m)| Ok((*s, metrics_json(m)?)))
            .collect::<PyResult<_>>()?;
        let stats = PyDict::new(py);
        if let Some((_, first)) = g.members.first() {
            for (name, _) in first.rows() {
                if let Some(s) = g.stats(name) {
                    let d = PyDict::new(py);
                    d.set_item("n", s.n)?;
                    d.set_item("mean", s.mean)?;
                    d.set_item("std", s.std)?;
                    d.set_item("min", s.min)?;
                    d.set_item("max", s.max)?;
                    d.set_item("ci95_low", s.ci95.0)?;
                    d.set_item("ci95_high", s.ci95.1)?;
                    stats.set_item(name, d)?;
                }
            }
        }
        groups.push((
            g.label.clone(),
            g.variant.name().to_string(),
            members,
            stats,
        ));
    }
    Ok((groups.into_pyobject(py)?.into_any(), md, written))
}

/// A sweep's folder, its run folders, the failed ones with their errors, the outcome's text.
type SweepOutcome = (String, Vec<String>, Vec<(String, String)>, String);

/// `rpb sweep` (every run here): its [`SweepOutcome`].
#[pyfunction]
#[pyo3(signature = (config, seeds, grid=Vec::new(), out=None, jobs=None, threads=None))]
fn sweep(
    py: Python<'_>,
    config: PathBuf,
    seeds: Vec<u64>,
    grid: Vec<String>,
    out: Option<PathBuf>,
    jobs: Option<usize>,
    threads: Option<usize>,
) -> PyResult<SweepOutcome> {
    runner::run(py, threads, runner::NO_PROGRESS, |_| {
        if seeds.is_empty() {
            return Err(Error::input("seeds=[]: no runs", "e.g. seeds=[1, 2, 3]"));
        }
        let sweep = Sweep::prepare(&config, &seeds, &grid, &[], out.clone())?;
        sweep.open()?;
        let schedule = sweep.schedule(jobs, rayon::current_num_threads());
        let failed = sweep.run_all(schedule);
        let text = sweep.outcome(&failed, None)?;
        let runs = sweep
            .plan
            .runs
            .iter()
            .map(|r| sweep.dir.join(&r.dir).display().to_string())
            .collect();
        let failed = failed
            .iter()
            .map(|(i, e)| {
                (
                    sweep
                        .dir
                        .join(&sweep.plan.runs[*i].dir)
                        .display()
                        .to_string(),
                    e.to_string(),
                )
            })
            .collect();
        Ok((sweep.dir.display().to_string(), runs, failed, text))
    })
}

/// `rpb certify`: the certificate as JSON text; written to `out` when given.
#[pyfunction]
#[pyo3(signature = (run, mismatch_gain=None, mismatch=None, plant_gain=None, horizon=40, plant_horizon=400, restarts=8, out=None, threads=None))]
#[allow(clippy::too_many_arguments)]
fn certify(
    py: Python<'_>,
    run: &str,
    mismatch_gain: Option<f64>,
    mismatch: Option<String>,
    plant_gain: Option<f64>,
    horizon: usize,
    plant_horizon: usize,
    restarts: usize,
    out: Option<PathBuf>,
    threads: Option<usize>,
) -> PyResult<String> {
    let run_name = run.to_string();
    runner::run(py, threads, runner::NO_PROGRESS, |_| {
        if mismatch_gain.is_some() && mismatch.is_some() {
            return Err(Error::input(
                "mismatch_gain and mismatch together",
                "pass one of them",
            ));
        }
        let request = Request {
            mismatch_gain,
            mismatch: mismatch.clone(),
            plant_gain,
            horizon,
            plant_horizon,
            restarts,
        };
        request.check()?;
        let (checkpoint, exp, _, _) = load_trained(&run_name)?;
        let references = test_references(&exp)?;
        if let Some(path) = &out {
            rpb::experiment::io::output_file::prepare_file_output(
                path,
                "a certificate",
                is_certificate,
            )?;
        }
        let cert = certify_run(&request, &exp, &checkpoint.controller, &references)?;
        let text = serde_json::to_string_pretty(&cert).map_err(anyhow::Error::from)?;
        if let Some(path) = &out {
            rpb::experiment::io::write_own_file(
                path,
                text.as_bytes(),
                "a certificate",
                is_certificate,
            )?;
        }
        Ok(text)
    })
}

/// An array of float64 from Python (bytes, shape) for the tests of this boundary.
#[pyfunction]
fn echo_array(py: Python<'_>, a: (Vec<u8>, Vec<usize>)) -> PyResult<Bound<'_, PyAny>> {
    let a = read_array("a", a).map_err(to_py)?;
    a.into_py(py)
}

/// Raises the exception of each kind of error, for the tests of the mapping.
#[pyfunction]
fn raise_error(kind: &str) -> PyResult<()> {
    let e = match kind {
        "input" => Error::input("what", "how"),
        "run" => Error::Run(anyhow::anyhow!("what")),
        "interrupted" => Error::Run(anyhow::Error::new(Interrupted)),
        _ => Error::Diverged {
            epoch: 3,
            what: "what".into(),
            kept: None,
        },
    };
    Err(to_py(e))
}

#[pymodule]
fn _rpb(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::add(m)?;
    m.add_class::<Controller>()?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate, m)?)?;
    m.add_function(wrap_pyfunction!(compare, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(certify, m)?)?;
    m.add_function(wrap_pyfunction!(toml_to_json, m)?)?;
    m.add_function(wrap_pyfunction!(config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(echo_array, m)?)?;
    m.add_function(wrap_pyfunction!(raise_error, m)?)?;
    m.add("RUNS_DIR", layout::runs_root().display().to_string())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
