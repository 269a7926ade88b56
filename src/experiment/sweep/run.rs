//! Running a sweep: [`Sweep`] (the plan, every run's experiment, the folder and the
//! arguments of its tasks) with its commands, one task or every run side by side, and the
//! state of each run's folder (absent, partial or complete) that makes running resumable.

use super::commands::{slurm_scripts, task_command};
use super::{GridAxis, PlannedRun, SweepPlan, open};
use crate::experiment::config::Experiment;
use crate::experiment::error::{Error, Result};
use crate::experiment::io::layout;
use crate::experiment::io::staging::{check_name_lengths, remove_idle_lock};
use crate::experiment::io::{Checkpoint, sweep_dir, write_atomic};
use crate::experiment::train::{TrainOptions, train};
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// A sweep ready to run (`rpb sweep`): its plan, every run's validated experiment, its
/// folder, and the arguments that name it in the commands of its tasks.
pub struct Sweep {
    pub plan: SweepPlan,
    /// One per run of the plan, in order.
    pub experiments: Vec<Experiment>,
    pub dir: PathBuf,
    /// The sweep's own arguments (config, `--seeds`, `--grid`…, `--out`), without `--list`,
    /// `--task`, `--emit`.
    pub args: Vec<String>,
}

/// How a sweep runs here: `jobs` runs side by side, each with `threads` worker threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Schedule {
    pub jobs: usize,
    pub threads: usize,
}

impl Sweep {
    /// The sweep of `config` over `seeds` and the `--grid` axes `grid` (as given), in `out`
    /// (default results/sweep_<experiment.name>). Every run's config is checked before any
    /// run starts.
    pub fn prepare(
        config: &Path,
        seeds: &[u64],
        grid: &[String],
        sets: &[String],
        out: Option<PathBuf>,
    ) -> Result<Sweep> {
        for s in sets {
            crate::experiment::config::overrides::Set::parse(s)
                .map_err(|e| Error::input(format!("--set {e}"), "e.g. --set training.epochs=60"))?;
        }
        let axes = grid
            .iter()
            .map(|g| {
                GridAxis::parse(g)
                    .map_err(|e| Error::input(e, "e.g. --grid loss.alpha_col=100,1000"))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut plan = SweepPlan::new(config, seeds, &axes)?;
        // Settings of every run (`--set`, `--epochs`): before the grid point's, and not in
        // the points' labels.
        for r in &mut plan.runs {
            r.sets.splice(0..0, sets.iter().cloned());
        }
        let experiments = plan
            .runs
            .iter()
            .map(|r| plan.experiment(r))
            .collect::<Result<Vec<_>>>()?;
        // Without a trailing `/` or `.` components: the folder's one name in every message.
        let dir: PathBuf = out
            .unwrap_or_else(|| layout::runs_root().join(format!("sweep_{}", experiments[0].name)))
            .components()
            .collect();
        // A run folder whose name the filesystem refuses would fail after the plan is
        // written: refused now, before anything is.
        for r in &plan.runs {
            let new = Path::new(&r.dir).components().count() + 1;
            check_name_lengths(
                &dir.join(&r.dir),
                new,
                "a grid point's folder is named after its values (the last part of each --grid key, a dash, the value, `_` between axes): sweep over shorter values (e.g. 1e-3, not 0.0010000000) or fewer axes, or choose a shorter --out",
            )?;
        }
        let mut args = vec![config.display().to_string(), "--seeds".into()];
        args.push(
            seeds
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(","),
        );
        for s in sets {
            args.push("--set".into());
            args.push(s.clone());
        }
        for g in grid {
            args.push("--grid".into());
            args.push(g.clone());
        }
        args.push("--out".into());
        args.push(dir.display().to_string());
        Ok(Sweep {
            plan,
            experiments,
            dir,
            args,
        })
    }

    /// One shell command per run (`program` is rpb's own path), in order.
    pub fn task_commands(&self, program: &str) -> Vec<String> {
        self.plan
            .runs
            .iter()
            .map(|r| task_command(program, &self.args, &r.index.to_string()))
            .collect()
    }

    /// Opens (or creates) the sweep folder ([`open`]).
    pub fn open(&self) -> Result<()> {
        open(&self.dir, &self.plan)
    }

    /// Writes the Slurm scripts of the sweep into its folder — the array job and the
    /// `rpb compare` job to run after it, every path in them absolute — and returns their
    /// paths.
    pub fn write_slurm_script(&self, program: &str) -> Result<[PathBuf; 2]> {
        let cwd = std::env::current_dir().map_err(anyhow::Error::from)?;
        // The running binary (a bare `rpb` found on PATH here may not be on the nodes' PATH).
        let program = std::env::current_exe()
            .map_or_else(|_| program.to_string(), |p| p.display().to_string());
        let scripts = slurm_scripts(&program, &self.args, &self.plan, &self.dir, &cwd);
        let paths = [
            self.dir.join(layout::sweep::SBATCH),
            self.dir.join(layout::sweep::COMPARE_SCRIPT),
        ];
        for (path, script) in paths.iter().zip(&scripts) {
            write_atomic(path, script.as_bytes())?;
        }
        Ok(paths)
    }

    /// Runs run `i` alone (`--task i`) with the current thread pool; returns what happened.
    pub fn run_task(&self, i: usize) -> Result<String> {
        let Some(run) = self.plan.runs.get(i) else {
            return Err(Error::input(
                format!(
                    "--task {i}: the sweep has {} runs (0 to {})",
                    self.plan.runs.len(),
                    self.plan.runs.len().saturating_sub(1)
                ),
                "see --list",
            ));
        };
        run_one(&self.dir, run, &self.experiments[i])
    }

    /// `jobs` runs at a time (default [`default_jobs`]; at least 1, at most the runs), the
    /// `cores` shared among them.
    pub fn schedule(&self, jobs: Option<usize>, cores: usize) -> Schedule {
        let runs = self.plan.runs.len();
        let jobs = jobs
            .unwrap_or_else(|| default_jobs(&self.experiments[0], cores, runs))
            .clamp(1, runs.max(1));
        Schedule {
            jobs,
            threads: (cores / jobs).max(1),
        }
    }

    /// The line that announces a local sweep.
    pub fn describe(&self, schedule: Schedule) -> String {
        format!(
            "sweep {}: {} runs ({} grid points × {} seeds), {} at a time, {} thread(s) each",
            self.dir.display(),
            self.plan.runs.len(),
            self.plan.points().len(),
            self.plan.seeds.len(),
            schedule.jobs,
            schedule.threads
        )
    }

    /// Runs every run here ([`run_all`]); returns the failed ones.
    pub fn run_all(&self, schedule: Schedule) -> Vec<(usize, Error)> {
        run_all(
            &self.dir,
            &self.plan,
            &self.experiments,
            schedule.jobs,
            schedule.threads,
        )
    }

    /// How many runs of the plan are complete now (other tasks may be running beside).
    pub fn complete_runs(&self) -> usize {
        self.plan
            .runs
            .iter()
            .zip(&self.experiments)
            .filter(|(r, e)| run_state(&self.dir.join(&r.dir), e) == RunState::Complete)
            .count()
    }

    /// Removes the write locks of the runs (`.seed<k>.rpb-lock`) that no rpb holds: a
    /// complete sweep leaves only its runs. Best effort: a lock that cannot be removed is left
    /// (it is re-used by the next rpb that writes the run).
    fn remove_idle_locks(&self) {
        for r in &self.plan.runs {
            let _ = remove_idle_lock(&self.dir.join(&r.dir));
        }
    }

    /// What the sweep (or its `task`) ends with: the line to print when no run failed —
    /// "N runs complete" only when every run of the plan is (the runs' idle locks are then
    /// removed), else "k of N" (with the task's
    /// own outcome first) — else the error that lists the failed runs.
    pub fn outcome(&self, failed: &[(usize, Error)], task: Option<usize>) -> Result<String> {
        if failed.is_empty() {
            let (n, k) = (self.plan.runs.len(), self.complete_runs());
            let task = task.map_or(String::new(), |i| {
                format!("task {i} ({}) complete; ", self.plan.runs[i].dir)
            });
            if k == n {
                self.remove_idle_locks();
                let runs = if n == 1 { "run" } else { "runs" };
                return Ok(format!(
                    "{}: {task}{n} {runs} complete; `rpb compare {}` aggregates them\n",
                    self.dir.display(),
                    self.dir.display()
                ));
            }
            return Ok(format!(
                "{}: {task}{k} of {n} runs complete\n",
                self.dir.display()
            ));
        }
        let list: Vec<String> = failed
            .iter()
            .map(|(i, e)| format!("{}: {e}", self.plan.runs[*i].dir))
            .collect();
        Err(Error::Run(anyhow::anyhow!(
            "{} of {} runs failed:\n  {}",
            failed.len(),
            self.plan.runs.len(),
            list.join("\n  ")
        )))
    }
}

/// The state of one run's folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunState {
    Absent,
    /// Trained to this epoch of the config's.
    Partial(usize),
    Complete,
}

pub fn run_state(dir: &Path, exp: &Experiment) -> RunState {
    match Checkpoint::load(&dir.join(layout::run::CHECKPOINT)) {
        Ok(ck) if ck.epoch >= exp.training.epochs => RunState::Complete,
        Ok(ck) => RunState::Partial(ck.epoch),
        Err(_) if dir.exists() => RunState::Partial(0),
        Err(_) => RunState::Absent,
    }
}

/// Trains one run of the sweep in `dir` (resumed if partial, skipped if complete), with the
/// current thread pool. Returns what happened, for the progress line.
pub fn run_one(dir: &Path, run: &PlannedRun, exp: &Experiment) -> Result<String> {
    let out = dir.join(&run.dir);
    let state = run_state(&out, exp);
    if state == RunState::Complete {
        return Ok("complete, skipped".into());
    }
    sweep_dir::create_run_parent(&out)?;
    let report = train(
        exp,
        &TrainOptions {
            out: out.clone(),
            resume: state != RunState::Absent && out.join(layout::run::CHECKPOINT).exists(),
            force: false,
            quiet: true,
        },
    )?;
    Ok(format!(
        "{} epochs in {:.1} s, best validation loss {:.4e}",
        report.epochs, report.wall_seconds, report.best_val_loss
    ))
}

/// Runs every run of the plan, `jobs` at a time, each with `threads` worker threads; a
/// line per run on stderr. Returns the failed runs.
pub fn run_all(
    dir: &Path,
    plan: &SweepPlan,
    experiments: &[Experiment],
    jobs: usize,
    threads: usize,
) -> Vec<(usize, Error)> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let failed = Mutex::new(Vec::new());
    let total = plan.runs.len();
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(|| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads.max(1))
                    .build()
                    .expect("a thread pool");
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= total {
                        break;
                    }
                    let run = &plan.runs[i];
                    let started = std::time::Instant::now();
                    let result = pool.install(|| run_one(dir, run, &experiments[i]));
                    let k = done.fetch_add(1, Ordering::SeqCst) + 1;
                    match result {
                        Ok(what) => crate::experiment::text::progress(&format!(
                            "[{k}/{total}] {}: {what} ({:.1} s)",
                            run.dir,
                            started.elapsed().as_secs_f64()
                        )),
                        Err(e) => {
                            crate::experiment::text::progress(&format!(
                                "[{k}/{total}] {}: FAILED: {e}",
                                run.dir
                            ));
                            failed.lock().expect("no panics").push((i, e));
                        }
                    }
                }
            });
        }
    });
    let mut failed = failed.into_inner().expect("no panics");
    failed.sort_by_key(|(i, _)| *i);
    failed
}

/// `--jobs` by default: whole runs side by side when a batch is too small to keep the cores
/// busy (fewer rollouts than 4 per core), else one run at a time on every core.
pub fn default_jobs(exp: &Experiment, cores: usize, runs: usize) -> usize {
    if exp.training.batch_size < 4 * cores {
        cores.min(runs).max(1)
    } else {
        1
    }
}
