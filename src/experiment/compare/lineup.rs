//! The controllers `rpb compare` is given, as entries of a comparison: each RUN is a
//! checkpoint or run folder (one controller), or a sweep folder (one controller per grid
//! point, each over its seeds); the experiment whose scenarios they are compared on; the
//! check that every controller fits it; and the default name of the comparison folder.

use super::Entry;
use crate::core::controller::Controller;
use crate::experiment::config::{Experiment, Overrides};
use crate::experiment::error::{Error, Result};
use crate::experiment::io::checkpoint::check_fits;
use crate::experiment::io::run_dir::resolve_run;
use crate::experiment::io::{Checkpoint, read_config};
use crate::experiment::sweep::{self, SweepPlan};
use std::path::{Path, PathBuf};

/// The controllers of a comparison and the experiment they are compared on.
pub struct Lineup {
    pub entries: Vec<Entry>,
    /// `--config`'s experiment, else the first run's.
    pub experiment: Experiment,
    /// The first sweep folder among the runs.
    pub sweep_dir: Option<PathBuf>,
}

impl Lineup {
    /// The entries of `runs` (names under results/, run folders, checkpoints, sweep folders),
    /// in order, compared on `config`'s experiment or else the first run's; every
    /// controller is checked to fit it.
    pub fn assemble(runs: &[String], config: Option<&Path>) -> Result<Lineup> {
        let mut found = Found::default();
        for r in runs {
            let dir = Path::new(r);
            if dir.is_dir() && sweep::is_sweep(dir) {
                found.add_sweep(dir)?;
            } else {
                found.add_run(r)?;
            }
        }
        let experiment = match (config, found.first_experiment) {
            (Some(c), _) => read_config(c, &Overrides::default())?,
            (None, Some(e)) => e,
            (None, None) => {
                return Err(Error::input("no runs to compare", "name at least one run"));
            }
        };
        for (path, e, m) in &found.checks {
            check_fits(&found.entries[*e].members[*m].1, &experiment, path)?;
        }
        Ok(Lineup {
            entries: found.entries,
            experiment,
            sweep_dir: found.sweep_dir,
        })
    }

    /// Where the comparison goes unless `--out` says: `compare/` in the sweep folder when
    /// it is the only one of `runs` given, else results/compare_<labels>.
    pub fn default_out(&self, runs: usize) -> PathBuf {
        match &self.sweep_dir {
            Some(d) if runs == 1 => d.join("compare"),
            _ => {
                let labels: Vec<String> = self.entries.iter().map(|e| e.label.clone()).collect();
                Path::new("results").join(default_compare_name(&labels))
            }
        }
    }
}

/// The entries as they are found, with the checkpoints to check against the experiment
/// (path, entry, member).
#[derive(Default)]
struct Found {
    entries: Vec<Entry>,
    checks: Vec<(PathBuf, usize, usize)>,
    first_experiment: Option<Experiment>,
    sweep_dir: Option<PathBuf>,
}

impl Found {
    /// One entry per grid point of the sweep in `dir`, its members the point's seeds.
    fn add_sweep(&mut self, dir: &Path) -> Result<()> {
        let plan = SweepPlan::load(dir)?;
        self.sweep_dir.get_or_insert_with(|| dir.to_path_buf());
        for (point, runs) in plan.points() {
            let mut members = Vec::new();
            // This sweep's experiment (not the first run's of the command line).
            let mut sweep_name = None;
            for run in runs {
                let Some(best) = sweep::best_of(dir, run) else {
                    return Err(Error::input(
                        format!("{}: run {} has not been trained", dir.display(), run.dir),
                        "finish the sweep first (the same `rpb sweep` command resumes it)",
                    ));
                };
                let checkpoint = Checkpoint::load(&best)?;
                if self.first_experiment.is_none() {
                    self.first_experiment = Some(checkpoint.experiment(&best)?);
                }
                sweep_name.get_or_insert_with(|| checkpoint.experiment.clone());
                self.checks.push((best, self.entries.len(), members.len()));
                members.push((Some(run.seed), checkpoint.controller));
            }
            let name = if point.is_empty() {
                sweep_name.unwrap_or_else(|| "sweep".to_string())
            } else {
                point
            };
            let mut entry = Entry::new(&name, Controller::base(), &self.entries);
            entry.members = members;
            self.entries.push(entry);
        }
        Ok(())
    }

    /// One entry: the controller of a checkpoint or run named `run`.
    fn add_run(&mut self, run: &str) -> Result<()> {
        let (ckpt_path, _) = resolve_run(run)?;
        let checkpoint = Checkpoint::load(&ckpt_path)?;
        if self.first_experiment.is_none() {
            self.first_experiment = Some(checkpoint.experiment(&ckpt_path)?);
        }
        self.checks.push((ckpt_path, self.entries.len(), 0));
        self.entries.push(Entry::new(
            &checkpoint.experiment,
            checkpoint.controller,
            &self.entries,
        ));
        Ok(())
    }
}

/// `compare_<labels>`, shortened when there are many runs (a folder name must stay short).
fn default_compare_name(labels: &[String]) -> String {
    let name = format!("compare_{}", labels.join("_"));
    if name.len() <= 100 {
        return name;
    }
    format!("compare_{}_and_{}_more", labels[0], labels.len() - 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn entry(label: &str) -> Entry {
        Entry {
            label: label.into(),
            members: vec![(None, Controller::base())],
        }
    }

    #[test]
    fn the_default_folder_is_named_after_the_labels_and_stays_short() {
        let labels: Vec<String> = ["corridor", "corridor_bpb"].map(String::from).to_vec();
        assert_eq!(
            default_compare_name(&labels),
            "compare_corridor_corridor_bpb"
        );
        let many: Vec<String> = (0..30).map(|i| format!("run{i}")).collect();
        assert_eq!(default_compare_name(&many), "compare_run0_and_29_more");
    }

    #[test]
    fn one_sweep_alone_is_compared_into_its_own_folder() {
        let lineup = |sweep_dir: Option<&str>| Lineup {
            entries: vec![entry("a"), entry("b")],
            experiment: Experiment::from_str_with(
                include_str!("../../../configs/quick.toml"),
                "quick.toml",
                "quick",
                &Overrides::default(),
            )
            .unwrap(),
            sweep_dir: sweep_dir.map(PathBuf::from),
        };
        assert_eq!(
            lineup(Some("results/sweep_quick")).default_out(1),
            Path::new("results/sweep_quick/compare")
        );
        assert_eq!(
            lineup(Some("results/sweep_quick")).default_out(2),
            Path::new("results/compare_a_b")
        );
        assert_eq!(
            lineup(None).default_out(1),
            Path::new("results/compare_a_b")
        );
    }

    #[test]
    fn nothing_to_compare_is_bad_input() {
        let e = Lineup::assemble(&[], None).err().unwrap();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().starts_with("no runs to compare"), "{e}");
        let e = Lineup::assemble(&["no/such/run".into()], None)
            .err()
            .unwrap();
        assert_eq!(e.exit_code(), 2, "{e}");
    }
}
