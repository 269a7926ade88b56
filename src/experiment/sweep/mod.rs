//! `rpb sweep`: one experiment over training seeds and a grid of config values, as
//! independent training runs — run here side by side, or one task at a time by an existing
//! job runner (Slurm array jobs, GNU parallel, xargs).
//!
//! A sweep is a plan ([`SweepPlan`], written to `DIR/sweep.toml` first): the config, the
//! seeds, the grid axes (any config key, `--grid loss.alpha_col=100,1000`) and the runs, one
//! per (grid point, seed), each `DIR/<point>/seed<k>/` (or `DIR/seed<k>/` without a grid),
//! trained with `--seed k --set key=value …`. Every point's config is validated before any
//! run starts. Running is resumable: complete runs are skipped, partial ones resumed, so that
//! an interrupted sweep, or its tasks run separately (`--task I`), give the same run folders
//! and checkpoints as one uninterrupted local sweep.

mod commands;
mod run;

pub use commands::{shell_quote, slurm_scripts, submit_commands, task_command};
pub use run::{RunState, Schedule, Sweep, default_jobs, run_all, run_one, run_state};

use crate::experiment::config::overrides::Set;
use crate::experiment::config::{Experiment, Overrides};
use crate::experiment::error::{Error, Result};
use crate::experiment::io::layout;
use crate::experiment::io::{read_config, sweep_dir};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One grid axis: a config key and its values (TOML values as written).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct GridAxis {
    pub key: String,
    pub values: Vec<String>,
}

impl GridAxis {
    /// Parses `KEY=V1,V2,…` (a list value: `KEY=[0,1];[1,2]` separates by `;`).
    pub fn parse(arg: &str) -> std::result::Result<GridAxis, String> {
        let (key, values) = arg.split_once('=').ok_or_else(|| {
            format!("--grid {arg:?}: expected KEY=V1,V2,…, e.g. loss.alpha_col=100,1000")
        })?;
        let sep = if values.contains('[') { ';' } else { ',' };
        let values: Vec<String> = values.split(sep).map(|v| v.trim().to_string()).collect();
        if values.iter().any(String::is_empty) {
            return Err(format!("--grid {arg:?}: an empty value"));
        }
        // The key is checked like a --set key.
        Set::parse(&format!("{key}={}", values[0])).map_err(|e| format!("--grid {e}"))?;
        let mut unique = values.clone();
        unique.sort();
        unique.dedup();
        if unique.len() != values.len() {
            return Err(format!("--grid {arg:?}: a value is given twice"));
        }
        Ok(GridAxis {
            key: key.trim().to_string(),
            values,
        })
    }

    /// The last part of the key (`loss.alpha_col` → `alpha_col`), for folder names.
    fn short(&self) -> &str {
        self.key.rsplit('.').next().unwrap_or(&self.key)
    }
}

/// One run of a sweep.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlannedRun {
    pub index: usize,
    /// The grid point's label (`alpha_col-1000_min_dist-1.3`; empty without a grid).
    pub point: String,
    pub seed: u64,
    /// The grid point's overrides, `KEY=VALUE`.
    pub sets: Vec<String>,
    /// The run folder, relative to the sweep folder.
    pub dir: String,
}

/// What `sweep.toml` holds: everything needed to run, resume, list or aggregate the sweep.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct SweepPlan {
    pub format: String,
    /// The config file, its absolute path (plans written before were as given on the
    /// command line: relative to the folder the sweep was started in).
    pub config: String,
    pub seeds: Vec<u64>,
    pub grid: Vec<GridAxis>,
    pub runs: Vec<PlannedRun>,
}

pub(crate) const SWEEP_FORMAT: &str = "rpb-sweep";

/// A label usable as a folder name: `-` between key and value, `_` between axes, and
/// characters other than letters, digits, `.`, `+`, `-` replaced by `~`.
fn point_label(axes: &[(&GridAxis, &String)]) -> String {
    axes.iter()
        .map(|(a, v)| {
            let v: String = v
                .chars()
                .map(|c| {
                    if c.is_ascii_alphanumeric() || ".+-".contains(c) {
                        c
                    } else {
                        '~'
                    }
                })
                .collect();
            format!("{}-{v}", a.short())
        })
        .collect::<Vec<_>>()
        .join("_")
}

impl SweepPlan {
    /// The plan of a sweep: the grid's cartesian product (first axis slowest) × the seeds.
    pub fn new(config: &Path, seeds: &[u64], grid: &[GridAxis]) -> Result<SweepPlan> {
        if seeds.is_empty() {
            return Err(Error::input(
                "--seeds names no seed",
                "e.g. --seeds 1,2,3,4,5",
            ));
        }
        let mut sorted = seeds.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != seeds.len() {
            return Err(Error::input(
                "--seeds names a seed twice",
                "list each seed once",
            ));
        }
        let mut points: Vec<Vec<(&GridAxis, &String)>> = vec![Vec::new()];
        for axis in grid {
            points = points
                .into_iter()
                .flat_map(|p| {
                    axis.values.iter().map(move |v| {
                        let mut q = p.clone();
                        q.push((axis, v));
                        q
                    })
                })
                .collect();
        }
        let mut runs = Vec::new();
        for point in &points {
            let label = point_label(point);
            let sets: Vec<String> = point
                .iter()
                .map(|(a, v)| format!("{}={v}", a.key))
                .collect();
            for &seed in seeds {
                let dir = if label.is_empty() {
                    layout::sweep::seed_dir(seed)
                } else {
                    format!("{label}/seed{seed}")
                };
                runs.push(PlannedRun {
                    index: runs.len(),
                    point: label.clone(),
                    seed,
                    sets: sets.clone(),
                    dir,
                });
            }
        }
        // Absolute, so that a task started in another working folder reads the same file.
        let config = std::path::absolute(config).unwrap_or_else(|_| config.to_path_buf());
        Ok(SweepPlan {
            format: SWEEP_FORMAT.into(),
            config: config.display().to_string(),
            seeds: seeds.to_vec(),
            grid: grid.to_vec(),
            runs,
        })
    }

    /// The experiment of one run (the config with its seed and overrides), validated.
    pub fn experiment(&self, run: &PlannedRun) -> Result<Experiment> {
        let sets = run
            .sets
            .iter()
            .map(|s| Set::parse(s).map_err(|e| Error::input(format!("--grid {e}"), "fix the grid")))
            .collect::<Result<Vec<_>>>()?;
        read_config(
            Path::new(&self.config),
            &Overrides {
                seed: Some(run.seed),
                sets,
                ..Default::default()
            },
        )
    }

    /// The grid points, in order, each with its runs.
    pub fn points(&self) -> Vec<(String, Vec<&PlannedRun>)> {
        let mut out: Vec<(String, Vec<&PlannedRun>)> = Vec::new();
        for r in &self.runs {
            match out.last_mut() {
                Some((p, runs)) if *p == r.point => runs.push(r),
                _ => out.push((r.point.clone(), vec![r])),
            }
        }
        out
    }

    pub(crate) fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("a plan serialises")
    }

    /// Reads `DIR/sweep.toml`.
    pub fn load(dir: &Path) -> Result<SweepPlan> {
        let text = sweep_dir::read_plan(dir)?;
        SweepPlan::parse(&text, &sweep_dir::plan_path(dir))
    }

    /// A plan from the text of `path` (a sweep.toml).
    fn parse(text: &str, path: &Path) -> Result<SweepPlan> {
        let plan: SweepPlan = toml::from_str(text).map_err(|e| {
            Error::input(
                format!(
                    "{} is not an rpb sweep plan: {}",
                    path.display(),
                    e.message()
                ),
                "pass a folder written by `rpb sweep`",
            )
        })?;
        if plan.format != SWEEP_FORMAT {
            return Err(Error::input(
                format!("{} is not an rpb sweep plan", path.display()),
                "pass a folder written by `rpb sweep`",
            ));
        }
        Ok(plan)
    }
}

pub use sweep_dir::is_sweep;

/// Opens (or creates) the sweep folder for `plan`: a new one (or one holding only a
/// scheduler's log files) gets its marker and sweep.toml, atomically even when many tasks of
/// the sweep start at once; an existing one must hold the same plan (compared by meaning:
/// the config file, the seeds, the grid), else it is refused naming the difference.
pub fn open(dir: &Path, plan: &SweepPlan) -> Result<()> {
    if let Some(text) = sweep_dir::open(dir, &plan.to_toml())? {
        let old = SweepPlan::parse(&text, &sweep_dir::plan_path(dir))?;
        if let Some(difference) = plan.difference(&old) {
            return Err(Error::input(
                format!(
                    "{} holds another sweep: {difference} (this command vs its {})",
                    dir.display(),
                    layout::sweep::PLAN
                ),
                "run the same sweep command to resume it, or choose another --out",
            ));
        }
    }
    sweep_dir::check_ours(dir)
}

/// Whether two config paths name the same file (as written, made absolute, or resolved: a
/// plan of an earlier version holds the path as given, relative to where it was started).
fn same_config(a: &str, b: &str) -> bool {
    let same =
        |f: fn(&str) -> std::io::Result<PathBuf>| matches!((f(a), f(b)), (Ok(x), Ok(y)) if x == y);
    a == b || same(|p| std::path::absolute(p)) || same(|p| std::fs::canonicalize(p))
}

fn join<T: ToString>(items: &[T]) -> String {
    items.iter().map(T::to_string).collect::<Vec<_>>().join(",")
}

impl SweepPlan {
    /// How `self` differs from `other` in meaning (`None`: the same plan): the first of the
    /// config file, the seeds, the grid and the runs that differ, `self`'s first.
    pub fn difference(&self, other: &SweepPlan) -> Option<String> {
        if !same_config(&self.config, &other.config) {
            return Some(format!("config {} vs {}", self.config, other.config));
        }
        if self.seeds != other.seeds {
            return Some(format!(
                "seeds {} vs {}",
                join(&self.seeds),
                join(&other.seeds)
            ));
        }
        if self.grid != other.grid {
            let axes = |p: &SweepPlan| {
                if p.grid.is_empty() {
                    return "no grid".to_string();
                }
                p.grid
                    .iter()
                    .map(|a| format!("--grid {}={}", a.key, a.values.join(",")))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            return Some(format!("{} vs {}", axes(self), axes(other)));
        }
        let mut a = self.clone();
        a.config.clone_from(&other.config);
        (a != *other).then(|| "the runs differ".to_string())
    }
}

/// Where a finished run's best checkpoint is, if the run is complete.
pub fn best_of(dir: &Path, run: &PlannedRun) -> Option<PathBuf> {
    let p = dir.join(&run.dir).join(layout::run::BEST);
    p.is_file().then_some(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_is_the_grid_times_the_seeds_with_safe_names() {
        let grid = vec![
            GridAxis::parse("loss.alpha_col=100,1000").unwrap(),
            GridAxis::parse("loss.min_dist=1.0,1.3").unwrap(),
        ];
        let plan = SweepPlan::new(Path::new("c.toml"), &[1, 2, 3], &grid).unwrap();
        assert_eq!(plan.runs.len(), 12);
        let dirs: Vec<&str> = plan.runs.iter().map(|r| r.dir.as_str()).collect();
        assert_eq!(dirs[0], "alpha_col-100_min_dist-1.0/seed1");
        assert_eq!(dirs[2], "alpha_col-100_min_dist-1.0/seed3");
        assert_eq!(dirs[3], "alpha_col-100_min_dist-1.3/seed1");
        assert_eq!(dirs[11], "alpha_col-1000_min_dist-1.3/seed3");
        assert_eq!(
            plan.runs[11].sets,
            ["loss.alpha_col=1000", "loss.min_dist=1.3"]
        );
        assert!(plan.runs.iter().enumerate().all(|(i, r)| r.index == i));
        assert_eq!(plan.points().len(), 4);
        // Round trip through sweep.toml.
        let back: SweepPlan = toml::from_str(&plan.to_toml()).unwrap();
        assert_eq!(back, plan);
        // No grid: one point, one folder per seed.
        let plan = SweepPlan::new(Path::new("c.toml"), &[5, 7], &[]).unwrap();
        assert_eq!(plan.runs[1].dir, "seed7");
        assert_eq!(plan.points()[0].0, "");
        // List values, odd characters.
        let axis = GridAxis::parse("data.reference.x=[-1,1];[-2,2]").unwrap();
        assert_eq!(axis.values, ["[-1,1]", "[-2,2]"]);
        let plan = SweepPlan::new(Path::new("c.toml"), &[1], &[axis]).unwrap();
        assert_eq!(plan.runs[0].dir, "x-~-1~1~/seed1");
    }

    #[test]
    fn plans_are_compared_by_meaning_and_their_difference_is_named() {
        let grid = vec![GridAxis::parse("loss.alpha_col=100,1000").unwrap()];
        let a = SweepPlan::new(Path::new("c.toml"), &[1, 2], &grid).unwrap();
        assert_eq!(a.difference(&a.clone()), None);
        // Written twice, read back: the same plan.
        let back: SweepPlan = toml::from_str(&a.to_toml()).unwrap();
        assert_eq!(a.difference(&back), None);
        let b = SweepPlan::new(Path::new("c.toml"), &[1, 2, 3], &grid).unwrap();
        assert_eq!(a.difference(&b).unwrap(), "seeds 1,2 vs 1,2,3");
        let c = SweepPlan::new(Path::new("c.toml"), &[1, 2], &[]).unwrap();
        assert_eq!(
            a.difference(&c).unwrap(),
            "--grid loss.alpha_col=100,1000 vs no grid"
        );
        let d = SweepPlan::new(Path::new("d.toml"), &[1, 2], &grid).unwrap();
        let here = std::env::current_dir().unwrap();
        assert_eq!(
            a.difference(&d).unwrap(),
            format!(
                "config {} vs {}",
                here.join("c.toml").display(),
                here.join("d.toml").display()
            )
        );
        // A plan written before the config was made absolute: resolved here.
        let mut old = a.clone();
        old.config = "c.toml".into();
        assert_eq!(a.difference(&old), None);
        // The config file by another name (resolved): the same plan.
        let e = SweepPlan::new(Path::new("Cargo.toml"), &[1], &[]).unwrap();
        let f = SweepPlan::new(&here.join("src/../Cargo.toml"), &[1], &[]).unwrap();
        assert_eq!(e.difference(&f), None);
    }

    #[test]
    fn bad_plans_are_refused() {
        assert!(GridAxis::parse("loss.alpha_col").is_err());
        assert!(GridAxis::parse("loss.alpha_col=1,,2").is_err());
        assert!(GridAxis::parse("loss.alpha_col=1,1").is_err());
        assert!(SweepPlan::new(Path::new("c.toml"), &[], &[]).is_err());
        assert!(SweepPlan::new(Path::new("c.toml"), &[1, 1], &[]).is_err());
    }

    #[test]
    fn commands_are_quoted_for_the_shell() {
        assert_eq!(
            shell_quote("loss.alpha_col=100,1000"),
            "loss.alpha_col=100,1000"
        );
        assert_eq!(shell_quote("a b"), "'a b'");
        assert_eq!(shell_quote("it's"), "'it'\\''s'");
        let args = vec!["c.toml".to_string(), "--seeds".into(), "1,2".into()];
        assert_eq!(
            task_command("rpb", &args, "3"),
            "rpb sweep c.toml --seeds 1,2 --task 3"
        );
    }
}
