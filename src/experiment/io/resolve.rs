//! Turning what a user names on the command line into a run ([`RunRef`]): a checkpoint
//! file, a run folder (its best.json, else its checkpoint.json), a name — the user's run
//! `runs/NAME` first, else the shipped result `results/NAME` — or a variant, `rpb` or `bpb`,
//! for the user's run of that variant trained last (by the date its provenance records).
//!
//! Shipped results are read, never changed by a name: what a command derives from
//! `results/NAME` named as `NAME` (its evaluation, certificate, export) goes to
//! `runs/results/NAME/` ([`RunRef::derived`]); given as the path `results/NAME`, it goes
//! into that folder, as for any path. A run folder that is read is repaired first if an
//! interrupted rpb left it half-swapped (and no rpb is writing it).

use super::layout::{self, RESULTS, run};
use super::parent_of;
use super::staging::repair_if_free;
use crate::experiment::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A RUN argument, resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct RunRef {
    /// The checkpoint to read.
    pub checkpoint: PathBuf,
    /// The run folder it belongs to.
    pub folder: PathBuf,
    /// Where the outputs derived from it go by default: the run folder, or for a shipped
    /// result named by name, `runs/results/NAME`.
    pub derived: PathBuf,
}

impl RunRef {
    fn at(checkpoint: PathBuf, folder: PathBuf) -> RunRef {
        RunRef {
            derived: folder.clone(),
            checkpoint,
            folder,
        }
    }

    /// The name that labels this run in a comparison: its folder's name (`my_corridor`
    /// for `runs/my_corridor/best.json`).
    pub fn label(&self) -> String {
        let dir = if self.folder.as_os_str().is_empty() {
            Path::new(".")
        } else {
            self.folder.as_path()
        };
        std::path::absolute(dir)
            .ok()
            .and_then(|d| d.file_name().map(|n| n.to_string_lossy().into_owned()))
            .unwrap_or_else(|| "run".to_string())
    }
}

/// A run folder gives its best.json (or checkpoint.json); a file is taken as is.
pub fn resolve_checkpoint(path: &Path) -> Result<RunRef> {
    if path.is_dir() {
        repair_if_free(path)?;
        for name in run::CHECKPOINTS {
            let p = path.join(name);
            if p.exists() {
                return Ok(RunRef::at(p, path.to_path_buf()));
            }
        }
        return Err(Error::input(
            format!(
                "{} has no {} or {}",
                path.display(),
                run::BEST,
                run::CHECKPOINT
            ),
            "pass a run folder written by `rpb train`, or a checkpoint file",
        ));
    }
    if !path.exists() {
        // An interrupted swap may have left the folder aside.
        if repair_if_free(path)? && path.is_dir() {
            return resolve_checkpoint(path);
        }
        return Err(Error::input(
            format!("{} does not exist", path.display()),
            "pass a checkpoint file or a run folder",
        ));
    }
    Ok(RunRef::at(
        path.to_path_buf(),
        parent_of(path).to_path_buf(),
    ))
}

/// A RUN argument of `eval`, `compare`, `certify` and `export`: a path (checkpoint or run
/// folder), a name — `runs/NAME`, else the shipped `results/NAME` (with a note saying so) —
/// or a variant, `rpb` or `bpb`, for the run of that variant under `runs/` trained last
/// (with a note saying which).
pub fn resolve_run(run: &str) -> Result<RunRef> {
    let p = Path::new(run);
    if p.exists() {
        return resolve_checkpoint(p);
    }
    let runs = layout::runs_root();
    let mine = runs.join(run);
    if mine.exists() || is_plain_name(run) && repair_if_free(&mine)? && mine.exists() {
        return resolve_checkpoint(&mine);
    }
    let shipped = Path::new(RESULTS).join(run);
    if is_plain_name(run) && shipped.is_dir() {
        let mut r = resolve_checkpoint(&shipped)?;
        r.derived = layout::derived_of_shipped(run);
        crate::experiment::text::note(&format!(
            "{run}: the shipped result {} (there is no {}; shipped results are read, and what is made from them goes under {})",
            shipped.display(),
            mine.display(),
            runs.display()
        ));
        return Ok(r);
    }
    if let Some(dir) = latest_of_variant(&runs, run) {
        crate::experiment::text::note(&format!(
            "{run}: the {run} run under {} trained last is {}",
            folder_display(&runs),
            dir.display()
        ));
        return resolve_checkpoint(&dir);
    }
    let hint = if matches!(run, "rpb" | "bpb" | "base") {
        format!(
            "no run under {} has variant {run}: train one (`rpb train CONFIG`), or name a run; shipped results are named, not guessed (e.g. {})",
            folder_display(&runs),
            Path::new(RESULTS).join("corridor").display()
        )
    } else {
        "train it first (`rpb train CONFIG`), or pass the path of its run folder".to_string()
    };
    let what = if is_plain_name(run) {
        format!(
            "no run {run:?}: it is neither a file, a folder, {}, nor {}",
            mine.display(),
            shipped.display()
        )
    } else {
        format!("no run {run:?}: there is no such file or folder")
    };
    Err(Error::input(what, hint))
}

/// A folder as a message shows it: with one trailing `/` (`runs/`, also when `RPB_RUNS`
/// ends in one).
fn folder_display(dir: &Path) -> String {
    let shown = dir.display().to_string();
    format!("{}/", shown.trim_end_matches('/'))
}

/// A name without separators, `.` or `..` (what may name a run under runs/ or results/).
fn is_plain_name(run: &str) -> bool {
    !run.is_empty() && run != "." && run != ".." && !run.contains(['/', '\\'])
}

/// The run folder directly under `runs` whose controller has `variant` (`rpb`, `bpb`,
/// `base`) and that was trained last: by the date its provenance records, else (a run of
/// an rpb before provenance) its checkpoint's modification time.
pub fn latest_of_variant(runs: &Path, variant: &str) -> Option<PathBuf> {
    if !matches!(variant, "rpb" | "bpb" | "base") {
        return None;
    }
    let mut latest: Option<(std::time::SystemTime, PathBuf)> = None;
    for entry in std::fs::read_dir(runs).ok()?.flatten() {
        let dir = entry.path();
        let Some(ck) = run::CHECKPOINTS
            .iter()
            .map(|n| dir.join(n))
            .find(|p| p.is_file())
        else {
            continue;
        };
        let Ok(text) = std::fs::read_to_string(&ck) else {
            continue;
        };
        let is = serde_json::from_str::<serde_json::Value>(&text).is_ok_and(|v| {
            v.get("format").and_then(|f| f.as_str()) == Some(super::CHECKPOINT_FORMAT)
                && v.pointer("/controller/variant").and_then(|f| f.as_str()) == Some(variant)
        });
        let when = super::provenance::recorded_date(&dir)
            .or_else(|| std::fs::metadata(&ck).and_then(|m| m.modified()).ok());
        let Some(when) = when else {
            continue;
        };
        if is
            && latest
                .as_ref()
                .is_none_or(|(t, d)| when > *t || (when == *t && dir > *d))
        {
            latest = Some((when, dir));
        }
    }
    latest.map(|(_, d)| d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_variant_names_the_run_of_that_variant_trained_last() {
        let tmp = tempfile::tempdir().unwrap();
        let results = tmp.path();
        let write = |run: &str, variant: &str| {
            std::fs::create_dir_all(results.join(run)).unwrap();
            std::fs::write(
                results.join(run).join("best.json"),
                format!("{{\"format\": \"rpb-checkpoint\", \"controller\": {{\"variant\": \"{variant}\"}}}}"),
            )
            .unwrap();
            std::thread::sleep(std::time::Duration::from_millis(20));
        };
        write("corridor_bpb", "bpb");
        write("corridor", "rpb");
        write("mountain", "rpb");
        std::fs::create_dir_all(results.join("notes")).unwrap();
        std::fs::write(
            results.join("notes/best.json"),
            "{\"controller\": {\"variant\": \"bpb\"}}",
        )
        .unwrap();
        assert_eq!(
            latest_of_variant(results, "rpb"),
            Some(results.join("mountain"))
        );
        assert_eq!(
            latest_of_variant(results, "bpb"),
            Some(results.join("corridor_bpb"))
        );
        assert_eq!(latest_of_variant(results, "base"), None);
        assert_eq!(latest_of_variant(results, "corridor"), None);
    }
}
