//! What made an output: [`Provenance`], the record every output rpb writes carries — in its
//! folder as [`layout::PROVENANCE`] (runs, evaluations, comparisons), inside the file for
//! single-file outputs (a certificate's `provenance` field, an export's metadata), and in
//! the figures' `<desc>`.
//!
//! It says which rpb (version, and the git commit it was built from), which command (the
//! command line and its working folder), when (UTC), and from what: every input run's
//! folder and the SHA-256 of the checkpoint read, the config's SHA-256 (of the resolved
//! config, defaults filled in, so two configs that mean the same thing hash alike), the
//! scenario set and the mismatch of the true plant.

use super::layout;
use super::write_json;
use crate::experiment::error::Result;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;
use std::sync::OnceLock;

/// `format` of every provenance record.
pub const PROVENANCE_FORMAT: &str = "rpb-provenance";

/// The git commit this rpb was built from, if it was built from a git checkout.
pub fn commit() -> Option<&'static str> {
    Some(env!("RPB_GIT_COMMIT")).filter(|c| !c.is_empty())
}

/// rpb's version, with the commit when known: `0.1.0 (b8cf1b0c…)`.
pub fn version_line() -> String {
    match commit() {
        Some(c) => format!("{} (commit {c})", env!("CARGO_PKG_VERSION")),
        None => format!("{} (commit unknown)", env!("CARGO_PKG_VERSION")),
    }
}

static COMMAND: OnceLock<Vec<String>> = OnceLock::new();

/// Records the command line that provenance reports, for a program that embeds rpb (e.g. a
/// Python binding, whose own arguments mean nothing to rpb). Without it, the process's
/// arguments are recorded. Only the first call counts.
pub fn set_command(command: Vec<String>) {
    let _ = COMMAND.set(command);
}

fn command() -> Vec<String> {
    COMMAND.get().cloned().unwrap_or_else(|| {
        std::env::args_os()
            .map(|a| a.to_string_lossy().into_owned())
            .collect()
    })
}

/// The SHA-256 of `bytes`, lower-case hex.
pub fn sha256(bytes: &[u8]) -> String {
    let digest = Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

/// The SHA-256 of a file's bytes.
pub fn sha256_file(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path)
        .map_err(|e| anyhow::anyhow!("cannot read {} to hash it: {e}", path.display()))?;
    Ok(sha256(&bytes))
}

/// A checkpoint an output was made from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputRun {
    /// What it is in the output: the label of a comparison's controller, or `run`.
    pub label: String,
    /// The run folder (as given, then as resolved).
    pub folder: String,
    /// The checkpoint file read.
    pub checkpoint: String,
    pub checkpoint_sha256: String,
    /// The training seed of a sweep's member, when there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

/// The config an output was made with.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConfigRef {
    pub experiment: String,
    /// The file named on the command line; absent when the config came from a checkpoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// SHA-256 of the resolved config (TOML, defaults filled in, overrides applied).
    pub resolved_sha256: String,
}

/// The scenarios an output was computed on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ScenarioRef {
    /// `test` (eval, compare) or `validation` (train).
    pub set: String,
    pub seed: u64,
    pub count: usize,
    /// The training horizon (steps).
    pub horizon: usize,
    /// The horizon the tracking metrics run over (eval, compare).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_horizon: Option<usize>,
}

/// The record of what made one output.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    pub format: String,
    /// `run`, `evaluation`, `comparison`, `certificate`, `export`, `figures`.
    pub output: String,
    pub rpb_version: String,
    /// The git commit rpb was built from (`null` when it was not built from git).
    pub rpb_commit: Option<String>,
    pub command: Vec<String>,
    /// The working folder of the command (relative paths in `command` are relative to it).
    pub working_dir: String,
    /// When the command started writing this output (UTC, RFC 3339).
    pub date: String,
    pub inputs: Vec<InputRun>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub config: Option<ConfigRef>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenarios: Option<ScenarioRef>,
    /// The `--mismatch` of the true plant, or `null`: the nominal model.
    pub mismatch: Option<String>,
    /// The records of earlier commands that wrote the same output (a resumed run), oldest
    /// first.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub earlier: Vec<Provenance>,
}

impl Provenance {
    /// The record of this process writing an output of kind `output` now.
    pub fn now(output: &str) -> Provenance {
        Provenance {
            format: PROVENANCE_FORMAT.into(),
            output: output.into(),
            rpb_version: env!("CARGO_PKG_VERSION").into(),
            rpb_commit: commit().map(str::to_string),
            command: command(),
            working_dir: std::env::current_dir()
                .map(|d| d.display().to_string())
                .unwrap_or_default(),
            date: humantime::format_rfc3339_micros(std::time::SystemTime::now()).to_string(),
            inputs: Vec::new(),
            config: None,
            scenarios: None,
            mismatch: None,
            earlier: Vec::new(),
        }
    }

    /// Adds the checkpoint `checkpoint` of run folder `folder` as input `label`.
    pub fn input(
        mut self,
        label: &str,
        folder: &Path,
        checkpoint: &Path,
        seed: Option<u64>,
    ) -> Result<Provenance> {
        self.inputs.push(InputRun {
            label: label.into(),
            folder: folder.display().to_string(),
            checkpoint: checkpoint.display().to_string(),
            checkpoint_sha256: sha256_file(checkpoint)?,
            seed,
        });
        Ok(self)
    }

    /// Records the experiment's resolved config (and the file it was read from, if any).
    pub fn config(
        mut self,
        exp: &crate::experiment::config::Experiment,
        file: Option<&Path>,
    ) -> Provenance {
        self.config = Some(ConfigRef {
            experiment: exp.name.clone(),
            file: file.map(|f| f.display().to_string()),
            resolved_sha256: sha256(exp.resolved_toml.as_bytes()),
        });
        self
    }

    /// Records the scenario set.
    pub fn scenarios(
        mut self,
        set: &str,
        seed: u64,
        count: usize,
        horizon: usize,
        eval_horizon: Option<usize>,
    ) -> Provenance {
        self.scenarios = Some(ScenarioRef {
            set: set.into(),
            seed,
            count,
            horizon,
            eval_horizon,
        });
        self
    }

    /// Records the mismatch of the true plant.
    pub fn mismatch(mut self, mismatch: Option<&str>) -> Provenance {
        self.mismatch = mismatch.map(str::to_string);
        self
    }

    /// Writes it as `dir`/provenance.json, keeping the records of an earlier command that
    /// wrote the same folder under `earlier` (a resumed run).
    pub fn write_into(mut self, dir: &Path) -> Result<()> {
        let path = dir.join(layout::PROVENANCE);
        if let Some(old) = read(&path) {
            let mut earlier = old.earlier.clone();
            let mut old = old;
            old.earlier.clear();
            earlier.push(old);
            self.earlier = earlier;
        }
        write_json(&path, &self)?;
        Ok(())
    }

    /// The record as one JSON line (for a file's metadata).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }

    /// A few lines for a figure's `<desc>` or a markdown footer: version, commit, date and
    /// the command.
    pub fn short(&self) -> String {
        format!(
            "rpb {} (commit {}), {}: {}",
            self.rpb_version,
            self.rpb_commit.as_deref().unwrap_or("unknown"),
            self.date,
            self.command.join(" ")
        )
    }
}

/// The provenance record of the output folder `dir`, if it has one rpb can read.
pub fn read(path: &Path) -> Option<Provenance> {
    let text = std::fs::read_to_string(path).ok()?;
    serde_json::from_str::<Provenance>(&text)
        .ok()
        .filter(|p| p.format == PROVENANCE_FORMAT)
}

/// When the output in `dir` was written, as its provenance records it.
pub(crate) fn recorded_date(dir: &Path) -> Option<std::time::SystemTime> {
    let p = read(&dir.join(layout::PROVENANCE))?;
    humantime::parse_rfc3339(&p.date).ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hash_is_sha256() {
        assert_eq!(
            sha256(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn a_rewritten_record_keeps_the_earlier_ones_and_its_date_is_read_back() {
        let tmp = tempfile::tempdir().unwrap();
        let mut first = Provenance::now("run");
        first.date = "2026-01-02T03:04:05Z".into();
        first.write_into(tmp.path()).unwrap();
        Provenance::now("run").write_into(tmp.path()).unwrap();
        let p = read(&tmp.path().join(layout::PROVENANCE)).unwrap();
        assert_eq!(p.earlier.len(), 1);
        assert_eq!(p.earlier[0].date, "2026-01-02T03:04:05Z");
        assert_eq!(p.rpb_version, env!("CARGO_PKG_VERSION"));
        assert!(
            recorded_date(tmp.path()).unwrap()
                > humantime::parse_rfc3339("2026-01-02T03:04:05Z").unwrap()
        );
    }
}
