//! The controllers `rpb compare` is given, as entries of a comparison: each RUN is a
//! checkpoint or run folder (one controller), or a sweep folder (one controller per grid
//! point, each over its seeds); the experiment whose scenarios they are compared on; the
//! check that every controller fits it; and the default name of the comparison folder.

use super::Entry;
use crate::core::controller::Controller;
use crate::experiment::config::{Experiment, Overrides};
use crate::experiment::error::{Error, Result};
use crate::experiment::eval::TestSetup;
use crate::experiment::io::checkpoint::check_fits;
use crate::experiment::io::layout;
use crate::experiment::io::provenance::Provenance;
use crate::experiment::io::resolve::resolve_run;
use crate::experiment::io::{Checkpoint, read_config};
use crate::experiment::scenario::SetKind;
use crate::experiment::sweep::{self, SweepPlan};
use std::path::{Path, PathBuf};

/// The controllers of a comparison and the experiment they are compared on.
pub struct Lineup {
    pub entries: Vec<Entry>,
    /// `--config`'s experiment, else the first run's.
    pub experiment: Experiment,
    /// The first sweep folder among the runs.
    pub sweep_dir: Option<PathBuf>,
    /// Every checkpoint read, in order: its entry's label, run folder, checkpoint file and
    /// training seed (a sweep's member), for the comparison's provenance.
    pub sources: Vec<Source>,
}

/// One checkpoint of a comparison, as its provenance records it.
#[derive(Clone, Debug)]
pub struct Source {
    pub label: String,
    pub folder: PathBuf,
    pub checkpoint: PathBuf,
    pub seed: Option<u64>,
}

impl Lineup {
    /// The entries of `runs` (names under results/, run folders, checkpoints, sweep folders),
    /// in order, compared on `config`'s experiment or else the first run's; every
    /// controller is checked to fit it.
    pub fn assemble(runs: &[String], config: Option<&Path>) -> Result<Lineup> {
        let mut found = Found::default();
        for r in runs {
            if r == "base" && !Path::new(r).exists() {
                crate::experiment::text::note(
                    "base: the base controller alone is in every comparison; it needs no run",
                );
                continue;
            }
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
            sources: found.sources,
        })
    }

    /// Where the comparison goes unless `--out` says: `compare/` in the sweep folder when
    /// it is the only one of `runs` given, else `runs/compare_<labels>` (the folder of the
    /// user's outputs, [`layout::runs_root`]).
    pub fn default_out(&self, runs: usize) -> PathBuf {
        match &self.sweep_dir {
            Some(d) if runs == 1 => d.join(layout::sweep::COMPARE_DIR),
            _ => {
                let labels: Vec<String> = self.entries.iter().map(|e| e.label.clone()).collect();
                layout::runs_root().join(default_compare_name(&labels))
            }
        }
    }
}

impl Lineup {
    /// The provenance record of a comparison of this lineup on `setup`'s scenarios.
    pub fn provenance(&self, setup: &TestSetup, config: Option<&Path>) -> Result<Provenance> {
        let mut p = Provenance::now("comparison")
            .config(&setup.exp, config)
            .scenarios(
                SetKind::Test.label(),
                setup.exp.data.test_seed,
                setup.set.len(),
                setup.exp.data.horizon,
                Some(setup.eval_horizon),
            )
            .mismatch(setup.mismatch.as_deref());
        for s in &self.sources {
            p = p.input(&s.label, &s.folder, &s.checkpoint, s.seed)?;
        }
        Ok(p)
    }

    /// The lines under a comparison's table that say what was compared: every label's run
    /// folder (a sweep point: its seeds' folders), and the plant the controllers ran on.
    pub fn sources_markdown(&self, mismatch: Option<&str>) -> String {
        let mut s = String::from("\nCompared: `base` (the base controller alone)");
        let mut labels: Vec<&str> = Vec::new();
        for src in &self.sources {
            if !labels.contains(&src.label.as_str()) {
                labels.push(&src.label);
            }
        }
        for label in labels {
            let folders: Vec<String> = self
                .sources
                .iter()
                .filter(|s| s.label == label)
                .map(|s| format!("{}", s.checkpoint.display()))
                .collect();
            s.push_str(&format!("; `{label}` {}", folders.join(", ")));
        }
        s.push_str(&match mismatch {
            Some(m) => format!(". True plant: the model with the mismatch {m}.\n"),
            None => ". Plant: the nominal model (no mismatch).\n".to_string(),
        });
        s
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
    sources: Vec<Source>,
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
                self.checks
                    .push((best.clone(), self.entries.len(), members.len()));
                self.sources.push(Source {
                    label: String::new(), // the entry's, set below
                    folder: dir.join(&run.dir),
                    checkpoint: best,
                    seed: Some(run.seed),
                });
                members.push((Some(run.seed), checkpoint.controller));
            }
            let name = if point.is_empty() {
                sweep_name.unwrap_or_else(|| "sweep".to_string())
            } else {
                point
            };
            let mut entry = Entry::new(&name, Controller::base(), &self.entries);
            entry.members = members;
            for s in self.sources.iter_mut().filter(|s| s.label.is_empty()) {
                s.label = entry.label.clone();
            }
            self.entries.push(entry);
        }
        Ok(())
    }

    /// One entry: the controller of a checkpoint or run named `run`, labelled by its run
    /// folder's name (two runs of one experiment get distinct labels).
    fn add_run(&mut self, run: &str) -> Result<()> {
        let found = resolve_run(run)?;
        let checkpoint = Checkpoint::load(&found.checkpoint)?;
        if self.first_experiment.is_none() {
            self.first_experiment = Some(checkpoint.experiment(&found.checkpoint)?);
        }
        self.checks
            .push((found.checkpoint.clone(), self.entries.len(), 0));
        let entry = Entry::new(&run_label(&found), checkpoint.controller, &self.entries);
        self.sources.push(Source {
            label: entry.label.clone(),
            folder: found.folder,
            checkpoint: found.checkpoint,
            seed: None,
        });
        self.entries.push(entry);
        Ok(())
    }
}

/// A run's label: its folder's name for a run's own checkpoint (`best.json`,
/// `checkpoint.json`), else the checkpoint file's stem; characters that cannot stand in a
/// file name become `_`.
fn run_label(found: &crate::experiment::io::resolve::RunRef) -> String {
    let file = found.checkpoint.file_name().map(|n| n.to_string_lossy());
    let raw = match file {
        Some(f) if !layout::run::CHECKPOINTS.contains(&f.as_ref()) => found
            .checkpoint
            .file_stem()
            .map_or_else(|| found.label(), |s| s.to_string_lossy().into_owned()),
        _ => found.label(),
    };
    let safe: String = raw
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.') {
                c
            } else {
                '_'
            }
        })
        .collect();
    if safe.trim_matches('.').is_empty() {
        "run".to_string()
    } else {
        safe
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
            sources: Vec::new(),
        };
        assert_eq!(
            lineup(Some("results/sweep_quick")).default_out(1),
            Path::new("results/sweep_quick/compare")
        );
        assert_eq!(
            lineup(Some("results/sweep_quick")).default_out(2),
            layout::runs_root().join("compare_a_b")
        );
        assert_eq!(
            lineup(None).default_out(1),
            layout::runs_root().join("compare_a_b")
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
