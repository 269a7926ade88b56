//! The names of everything rpb writes, described once: one module of file names per output
//! kind, the kinds of output folder ([`OutputKind`]) with the files each may hold (what the
//! ownership check allows, [`OutputKind::allows_file`]), and the hidden names of the staging
//! protocol. Every writer and reader takes its names from here; no other module spells a
//! file name.
//!
//! | output | folder | files |
//! |---|---|---|
//! | [`run`] | a run folder (`OutputKind::Run`) | `provenance.json`, `config.toml`, `checkpoint.json`, `best.json`, `loss_curve.csv`, `train.log`; the [`certificate`] and [`export`] files; figures; `eval/` |
//! | [`evaluation`] | `eval/` of a run, or `--out` (`OutputKind::Evaluation`) | `provenance.json`, `metrics.json`, `metrics.csv`, `trajectories.csv`, `states.csv`, `obstacles.csv`, `limits.csv`, `scenarios.csv`; figures |
//! | [`comparison`] | `OutputKind::Comparison` | `provenance.json`, `compare.md`, `compare.csv`, `per_seed.csv`, `aggregate.csv`, `obstacles.csv`, `limits.csv`, `scenarios.csv`, and per controller `trajectories_<label>.csv`, `states_<label>.csv`, `metrics_<label>.json`; figures |
//! | [`sweep`] | `OutputKind::Sweep` | `sweep.toml`, `sbatch.sh`, `compare.sh`, `compare/`, `<point>/seed<k>/` (runs); a scheduler's logs `*.out`, `*.err`, `*.log` at the top level (not rpb's: never deleted) |
//! | [`certificate`] | a run folder, or `--out` | `certificate.json` |
//! | [`export`] | a run folder, or `--out` | `controller.safetensors`, `controller.json` |
//! | [`figures`] | beside what they draw | `loss_curve.svg`, `trajectories[_<label>].svg`, … |
//! | [`bench`] | `--out` | `bench.csv` |
//!
//! A file of one controller of a comparison is the plain name with its label before the
//! extension: [`labelled`]`(evaluation::TRAJECTORIES, "rpb")` is `trajectories_rpb.csv`
//! ([`with_suffix`] for a suffix that may be empty, [`is_labelled`] to recognise one).
//!
//! Hidden names next to an output folder `NAME` (the staging protocol, [`super::staging`]):
//! `.NAME.rpb-lock` (the write lock, [`lock_file`]), `.NAME.rpb-staging-<pid>-<ns>/` and
//! `.NAME.rpb-old-<pid>-<ns>/` ([`hidden_sibling`]), `.<file>.tmp-<pid>-<n>` (a file being
//! written atomically, [`tmp_file`]); inside a folder, [`MARKER`] and [`SEALED`].

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The folder of the results shipped with rpb (the paper's experiments): read by name
/// (`rpb eval corridor` reads `results/corridor` when the user has no run of that name), and
/// written only when a user names a path in it.
pub const RESULTS: &str = "results";

/// The default folder of the user's outputs (`rpb train` writes `runs/<experiment>/`), unless
/// the environment variable [`RUNS_ENV`] names another.
pub const RUNS: &str = "runs";

/// The environment variable that moves the folder of the user's outputs.
pub const RUNS_ENV: &str = "RPB_RUNS";

/// The folder of the user's outputs: `$RPB_RUNS` if set and not empty, else `runs`.
pub fn runs_root() -> PathBuf {
    match std::env::var_os(RUNS_ENV) {
        Some(v) if !v.is_empty() => PathBuf::from(v),
        _ => PathBuf::from(RUNS),
    }
}

/// Where the outputs derived from a shipped result `results/NAME` go when the result is
/// named rather than given as a path (shipped results stay unchanged): `runs/results/NAME`.
pub fn derived_of_shipped(name: &str) -> PathBuf {
    runs_root().join(RESULTS).join(name)
}

/// What made an output ([`super::provenance`]), in every output folder.
pub const PROVENANCE: &str = "provenance.json";

/// A training run (`rpb train`).
pub mod run {
    /// The resolved config the run was trained with.
    pub(crate) const CONFIG: &str = "config.toml";
    /// The last checkpoint (resumable).
    pub(crate) const CHECKPOINT: &str = "checkpoint.json";
    /// The checkpoint of the best validation loss (what `eval` and the others read).
    pub(crate) const BEST: &str = "best.json";
    /// One row per epoch.
    pub(crate) const LOSS_CURVE: &str = "loss_curve.csv";
    /// The lines `train` prints, appended.
    pub(crate) const LOG: &str = "train.log";
    /// The sub-folder of the run's evaluation.
    pub(crate) const EVAL_DIR: &str = "eval";
    /// The checkpoints a run folder gives when named on the command line, in this order.
    pub const CHECKPOINTS: [&str; 2] = [BEST, CHECKPOINT];
}

/// An evaluation (`rpb eval`).
pub mod evaluation {
    pub(crate) const METRICS_JSON: &str = "metrics.json";
    pub(crate) const METRICS_CSV: &str = "metrics.csv";
    /// Outputs, references and offsets (robots: positions).
    pub(crate) const TRAJECTORIES: &str = "trajectories.csv";
    /// The states of plants other than the robots.
    pub(crate) const STATES: &str = "states.csv";
    pub(crate) const OBSTACLES: &str = "obstacles.csv";
    pub(crate) const LIMITS: &str = "limits.csv";
    /// ‖δₜ‖ and the tracking error of the plotted scenarios at full precision (the decay
    /// figures).
    pub(crate) const DECAY: &str = "decay.csv";
    /// The names and units of the plant's states, outputs and inputs.
    pub(crate) const SIGNALS: &str = "signals.csv";
    /// Every test scenario at full precision.
    pub(crate) const SCENARIOS: &str = "scenarios.csv";
}

/// A comparison (`rpb compare`); its per-controller files are [`super::labelled`] names of
/// [`super::evaluation`]'s.
pub mod comparison {
    pub(crate) const TABLE_MD: &str = "compare.md";
    pub(crate) const TABLE_CSV: &str = "compare.csv";
    /// A sweep's comparison: every seed's metrics, and their statistics over seeds.
    pub(crate) const PER_SEED: &str = "per_seed.csv";
    pub(crate) const AGGREGATE: &str = "aggregate.csv";
}

/// A sweep (`rpb sweep`).
pub mod sweep {
    /// The plan: the base config, the grid and the seeds.
    pub(crate) const PLAN: &str = "sweep.toml";
    /// The Slurm array script (`--emit slurm`).
    pub const SBATCH: &str = "sbatch.sh";
    /// The Slurm script of the `rpb compare` job that runs after the array (`--emit slurm`).
    pub const COMPARE_SCRIPT: &str = "compare.sh";
    /// The extensions of the log files a job scheduler writes into a sweep folder (Slurm's
    /// `slurm-<job>_<task>.out`, `.err`; others' `*.log`): allowed at the sweep folder's top
    /// level only, never written, replaced or deleted by rpb.
    pub const SCHEDULER_LOG_EXTS: [&str; 3] = ["out", "err", "log"];
    /// The sub-folder of the sweep's comparison.
    pub(crate) const COMPARE_DIR: &str = "compare";
    /// The prefix of a seed's run folder, `seed<k>`.
    pub(crate) const SEED_PREFIX: &str = "seed";

    /// The run folder of training seed `k` in a grid point's folder.
    pub(crate) fn seed_dir(k: u64) -> String {
        format!("{SEED_PREFIX}{k}")
    }

    /// Whether `name` is a scheduler's log file ([`SCHEDULER_LOG_EXTS`]; not a hidden name).
    pub(crate) fn is_scheduler_log(name: &str) -> bool {
        !name.starts_with('.')
            && name
                .rsplit_once('.')
                .is_some_and(|(stem, ext)| !stem.is_empty() && SCHEDULER_LOG_EXTS.contains(&ext))
    }
}

/// `rpb certify`.
pub mod certificate {
    pub(crate) const FILE: &str = "certificate.json";
}

/// `rpb export`.
pub mod export {
    pub(crate) const SAFETENSORS: &str = "controller.safetensors";
    pub const JSON: &str = "controller.json";
}

/// `rpb plot`: figures are drawn beside the files they draw (any `.svg` rpb marked as its
/// own is allowed in every output folder); those of one controller are [`super::labelled`].
pub mod figures {
    /// The extension of every figure.
    pub(crate) const EXT: &str = "svg";
    pub const LOSS_CURVE: &str = "loss_curve.svg";
    /// A sweep's validation losses of every seed, and its metrics over seeds.
    pub const LOSS_CURVES: &str = "loss_curves.svg";
    pub const SPREAD: &str = "spread.svg";
    pub const TRAJECTORIES: &str = "trajectories.svg";
    pub const DELTA: &str = "delta.svg";
    pub const OUTPUTS: &str = "outputs.svg";
    pub const STATES: &str = "states.svg";
    pub const COMPARE: &str = "compare.svg";
    pub const OBSTACLES: &str = "obstacles.svg";

    /// The figure of a CSV file of this stem (`trajectories` → `trajectories.svg`).
    pub fn of_stem(stem: &str) -> String {
        format!("{stem}.{EXT}")
    }

    /// Whether `name` is a figure's file name.
    pub(crate) fn is_figure(name: &str) -> bool {
        name.strip_suffix(EXT).is_some_and(|s| s.ends_with('.'))
    }
}

/// `rpb bench`.
pub mod bench {
    pub const CSV: &str = "bench.csv";
}

/// `name` with `suffix` before its extension: `with_suffix("trajectories.csv", "_rpb")` is
/// `trajectories_rpb.csv`; an empty suffix gives `name`.
pub(crate) fn with_suffix(name: &str, suffix: &str) -> String {
    match name.rsplit_once('.') {
        Some((stem, ext)) => format!("{stem}{suffix}.{ext}"),
        None => format!("{name}{suffix}"),
    }
}

/// The file `name` of the controller labelled `label`: `trajectories.csv` →
/// `trajectories_<label>.csv`.
pub fn labelled(name: &str, label: &str) -> String {
    with_suffix(name, &format!("_{label}"))
}

/// Whether `file` is `name` of some labelled controller (`trajectories_<label>.csv` for
/// `trajectories.csv`; not `name` itself).
pub(crate) fn is_labelled(file: &str, name: &str) -> bool {
    let (stem, ext) = name.rsplit_once('.').unwrap_or((name, ""));
    file.strip_prefix(stem)
        .and_then(|rest| rest.strip_prefix('_'))
        .is_some_and(|rest| rest.ends_with(&format!(".{ext}")))
}

/// Whether `file` is `name` or a suffixed form of it (`trajectories*.csv`: what `rpb plot`
/// reads as that kind of file).
pub fn is_suffixed(file: &str, name: &str) -> bool {
    let (stem, ext) = name.rsplit_once('.').unwrap_or((name, ""));
    file.starts_with(stem) && file.ends_with(&format!(".{ext}"))
}

/// The marker file of an rpb output folder.
pub(crate) const MARKER: &str = ".rpb-output";
/// Written into a staging folder once its content is complete, before it is moved in.
pub(crate) const SEALED: &str = ".rpb-sealed";

/// What an output folder holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputKind {
    /// A training run (`rpb train`).
    Run,
    /// An evaluation (`rpb eval`).
    Evaluation,
    /// A comparison (`rpb compare`).
    Comparison,
    /// A sweep of runs (`rpb sweep`).
    Sweep,
}

impl OutputKind {
    /// "a run", "an evaluation", … for messages.
    pub(crate) fn article(self) -> &'static str {
        match self {
            OutputKind::Run => "a run",
            OutputKind::Evaluation => "an evaluation",
            OutputKind::Comparison => "a comparison",
            OutputKind::Sweep => "a sweep",
        }
    }

    /// The regular files rpb writes into a folder of this kind (besides figures and the
    /// [`labelled_files`](Self::labelled_files)).
    pub fn files(self) -> &'static [&'static str] {
        use evaluation as e;
        match self {
            OutputKind::Run => &[
                PROVENANCE,
                run::CONFIG,
                run::CHECKPOINT,
                run::BEST,
                run::LOSS_CURVE,
                run::LOG,
                certificate::FILE,
                export::SAFETENSORS,
                export::JSON,
            ],
            OutputKind::Evaluation => &[
                PROVENANCE,
                e::METRICS_JSON,
                e::METRICS_CSV,
                e::TRAJECTORIES,
                e::STATES,
                e::OBSTACLES,
                e::LIMITS,
                e::SCENARIOS,
                e::DECAY,
                e::SIGNALS,
            ],
            OutputKind::Comparison => &[
                PROVENANCE,
                comparison::TABLE_MD,
                comparison::TABLE_CSV,
                e::OBSTACLES,
                e::LIMITS,
                e::SIGNALS,
                e::SCENARIOS,
                comparison::PER_SEED,
                comparison::AGGREGATE,
            ],
            OutputKind::Sweep => &[sweep::PLAN, sweep::SBATCH, sweep::COMPARE_SCRIPT],
        }
    }

    /// The files rpb writes once per controller into a folder of this kind, as
    /// [`labelled`] names of these.
    pub(crate) fn labelled_files(self) -> &'static [&'static str] {
        match self {
            OutputKind::Comparison => &[
                evaluation::TRAJECTORIES,
                evaluation::STATES,
                evaluation::DECAY,
                evaluation::METRICS_JSON,
            ],
            _ => &[],
        }
    }

    /// Whether rpb writes a regular file of this name into a folder of this kind (figures
    /// aside: those are recognised by their content).
    pub(crate) fn allows_file(self, name: &str) -> bool {
        self.files().contains(&name)
            || self.labelled_files().iter().any(|f| is_labelled(name, f))
            || (self == OutputKind::Sweep && sweep::is_scheduler_log(name))
    }

    /// The kind of a sub-folder of this name that rpb writes into a folder of this kind
    /// (checked on its own).
    pub(super) fn allows_dir(self, name: &str) -> Option<SubDir> {
        match self {
            OutputKind::Run if name == run::EVAL_DIR => {
                Some(SubDir::Output(OutputKind::Evaluation))
            }
            OutputKind::Sweep if name == sweep::COMPARE_DIR => {
                Some(SubDir::Output(OutputKind::Comparison))
            }
            OutputKind::Sweep if is_seed_dir(name) => Some(SubDir::Output(OutputKind::Run)),
            // A grid point's folder: its seeds' runs.
            OutputKind::Sweep => Some(SubDir::Point),
            _ => None,
        }
    }

    /// The file without which a folder of this kind (from before the marker) is not one.
    pub(crate) fn key_file(self) -> &'static str {
        match self {
            OutputKind::Run => run::CHECKPOINT,
            OutputKind::Evaluation => evaluation::METRICS_JSON,
            OutputKind::Comparison => comparison::TABLE_CSV,
            OutputKind::Sweep => sweep::PLAN,
        }
    }
}

/// What a sub-folder of an output folder is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum SubDir {
    Output(OutputKind),
    /// A sweep's grid point: `seed<k>` runs only.
    Point,
}

/// Whether `name` is a seed's run folder, `seed<k>`.
pub(super) fn is_seed_dir(name: &str) -> bool {
    name.strip_prefix(sweep::SEED_PREFIX)
        .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
}

/// The tag of a temporary file's name, `.<file>.tmp-<pid>-<n>`.
const TMP_TAG: &str = "tmp-";
/// The tag of a write lock's name, `.<entry>.rpb-lock`.
const LOCK_TAG: &str = "rpb-lock";
/// The tags of the staging protocol's folders, `.<dir>.rpb-staging-…`, `.<dir>.rpb-old-…`.
pub(super) const STAGING: &str = "staging";
pub(super) const OLD: &str = "old";

/// `.<name>.<rest>` with `name` an entry rpb writes here: rpb's temporary files
/// (`.<file>.tmp-<pid>-<n>`), locks (`.<entry>.rpb-lock`) and staging or old folders
/// (`.<dir>.rpb-staging-…`, `.<dir>.rpb-old-…`).
pub(super) fn hidden_of(name: &str) -> Option<(&str, &str)> {
    let rest = name.strip_prefix('.')?;
    let tags = [
        format!(".{TMP_TAG}"),
        format!(".{LOCK_TAG}"),
        format!(".rpb-{STAGING}-"),
        format!(".rpb-{OLD}-"),
    ];
    for tag in &tags {
        if let Some(i) = rest.find(tag.as_str()) {
            return Some((&rest[..i], &rest[i + 1..]));
        }
    }
    None
}

/// Whether the `rest` of a [`hidden_of`] name is a temporary file's.
pub(super) fn is_tmp_tag(rest: &str) -> bool {
    rest.starts_with(TMP_TAG)
}

/// Whether the `rest` of a [`hidden_of`] name is a lock's.
pub(super) fn is_lock_tag(rest: &str) -> bool {
    rest.starts_with(LOCK_TAG)
}

/// The temporary file, in `dir`, that becomes `name` when written atomically:
/// `.<name>.tmp-<pid>-<tag>` (`tag` unique within the process).
pub(crate) fn tmp_file(dir: &Path, name: &str, tag: &str) -> PathBuf {
    dir.join(format!(".{name}.{TMP_TAG}{}-{tag}", std::process::id()))
}

/// The longest file or folder name the filesystems rpb runs on allow, in bytes (Linux's
/// `NAME_MAX`; a longer one fails with "File name too long").
pub(crate) const NAME_MAX: usize = 255;

/// The longest name of a folder rpb creates: [`NAME_MAX`] less what its longest hidden
/// sibling adds to it (`.<name>.rpb-staging-<pid>-<nanos>`: a dot, the tag, a pid of up to
/// 10 digits, a dash and 20 digits of nanoseconds).
pub(crate) const FOLDER_NAME_MAX: usize = NAME_MAX - 1 - ".rpb-staging-".len() - 10 - 1 - 20;

/// The write lock of `target`: `.<name>.rpb-lock` next to it.
pub(crate) fn lock_file(target: &Path) -> PathBuf {
    target.with_file_name(format!(".{}.{LOCK_TAG}", file_name(target)))
}

/// A unique hidden sibling of `target`: `.<name>.rpb-<what>-<pid>-<nanos>`.
pub(super) fn hidden_sibling(target: &Path, what: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    target.with_file_name(format!(
        ".{}.rpb-{what}-{}-{nanos}",
        file_name(target),
        std::process::id()
    ))
}

/// The prefix of every hidden sibling of `target`, `.<name>.rpb-`.
pub(super) fn sibling_prefix(target: &Path) -> String {
    format!(".{}.rpb-", file_name(target))
}

/// The visible name under which new results go when the folder they were to replace is no
/// longer rpb's alone: `<name>.rpb-new-<nanos>`.
pub(super) fn aside_sibling(target: &Path) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    target.with_file_name(format!("{}.rpb-new-{nanos}", file_name(target)))
}

/// The last component of `path` ("out" if none).
pub(super) fn file_name(path: &Path) -> String {
    path.file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labelled_names_put_the_label_before_the_extension() {
        assert_eq!(
            labelled(evaluation::TRAJECTORIES, "rpb"),
            "trajectories_rpb.csv"
        );
        assert_eq!(with_suffix(figures::DELTA, ""), "delta.svg");
        assert!(is_labelled(
            "metrics_corridor_bpb.json",
            evaluation::METRICS_JSON
        ));
        assert!(!is_labelled("metrics.json", evaluation::METRICS_JSON));
        assert!(!is_labelled("metrics_a.csv", evaluation::METRICS_JSON));
        assert!(is_suffixed("states_rpb.csv", evaluation::STATES));
        assert!(figures::is_figure("a.svg") && !figures::is_figure("svg"));
    }

    #[test]
    fn every_kind_allows_its_files_and_no_other_kinds_key_file() {
        assert!(OutputKind::Comparison.allows_file("trajectories_rpb.csv"));
        assert!(!OutputKind::Comparison.allows_file("trajectories.csv"));
        assert!(OutputKind::Run.allows_file("controller.json"));
        assert!(!OutputKind::Run.allows_file("metrics.json"));
        for kind in [
            OutputKind::Run,
            OutputKind::Evaluation,
            OutputKind::Comparison,
            OutputKind::Sweep,
        ] {
            assert!(kind.allows_file(kind.key_file()), "{kind:?}");
        }
        assert_eq!(
            hidden_of(".a.csv.tmp-12-3"),
            Some(("a.csv", "tmp-12-3")),
            "a temporary file"
        );
        assert_eq!(hidden_of(".run.rpb-lock"), Some(("run", "rpb-lock")));
        assert_eq!(
            hidden_of(".run.rpb-staging-1-2"),
            Some(("run", "rpb-staging-1-2"))
        );
        assert!(is_seed_dir("seed12") && !is_seed_dir("seed") && !is_seed_dir("seedx"));
        for name in ["slurm-12_3.out", "slurm-12_3.err", "job.log"] {
            assert!(sweep::is_scheduler_log(name), "{name}");
            assert!(OutputKind::Sweep.allows_file(name), "{name}");
            assert!(!OutputKind::Run.allows_file(name), "{name}");
        }
        for name in [".out", ".slurm.out", "notes.txt", "out"] {
            assert!(!sweep::is_scheduler_log(name), "{name}");
        }
    }
}
