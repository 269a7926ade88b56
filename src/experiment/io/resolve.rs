//! Turning what a user names on the command line into a run: a checkpoint file, a run
//! folder (its best.json, else its checkpoint.json), a name under results/, or a variant —
//! `rpb`, `bpb` or `base` — for the run of that variant under results/ trained last. A run
//! folder that is read is repaired first if an interrupted rpb left it half-swapped (and no
//! rpb is writing it).

use super::layout::{RESULTS, run};
use super::parent_of;
use super::staging::repair_if_free;
use crate::experiment::error::{Error, Result};
use std::path::{Path, PathBuf};

/// A run folder gives its best.json (or checkpoint.json); a file is taken as is. Returns the
/// checkpoint and the folder it belongs to.
pub fn resolve_checkpoint(path: &Path) -> Result<(PathBuf, PathBuf)> {
    if path.is_dir() {
        repair_if_free(path)?;
        for name in run::CHECKPOINTS {
            let p = path.join(name);
            if p.exists() {
                return Ok((p, path.to_path_buf()));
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
    Ok((path.to_path_buf(), parent_of(path).to_path_buf()))
}

/// A RUN argument of `eval`, `compare`, `certify` and `export`: a checkpoint, a folder, a
/// name under results/, or a variant — `rpb`, `bpb` or `base` — for the run of that variant
/// under results/ trained last (its best.json or checkpoint.json written last), with a note
/// saying which.
pub fn resolve_run(run: &str) -> Result<(PathBuf, PathBuf)> {
    let p = Path::new(run);
    if p.exists() {
        return resolve_checkpoint(p);
    }
    let under = Path::new(RESULTS).join(run);
    if under.exists() {
        return resolve_checkpoint(&under);
    }
    if let Some(dir) = latest_of_variant(Path::new(RESULTS), run) {
        crate::experiment::text::note(&format!(
            "{run}: the {run} run under {RESULTS}/ trained last is {}",
            dir.display()
        ));
        return resolve_checkpoint(&dir);
    }
    let hint = if matches!(run, "rpb" | "bpb" | "base") {
        format!("no run under {RESULTS}/ has variant {run}: train one, or pass a run folder")
    } else {
        "train it first (`rpb train CONFIG`), or pass the path of its run folder".to_string()
    };
    Err(Error::input(
        format!("no run {run:?}: it is neither a file, a folder, nor {RESULTS}/{run}"),
        hint,
    ))
}

/// The run folder directly under `results` whose controller has `variant` (`rpb`, `bpb`,
/// `base`) and whose checkpoint was written last.
pub fn latest_of_variant(results: &Path, variant: &str) -> Option<PathBuf> {
    if !matches!(variant, "rpb" | "bpb" | "base") {
        return None;
    }
    let mut latest: Option<(std::time::SystemTime, PathBuf)> = None;
    for entry in std::fs::read_dir(results).ok()?.flatten() {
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
        let Ok(when) = std::fs::metadata(&ck).and_then(|m| m.modified()) else {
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
