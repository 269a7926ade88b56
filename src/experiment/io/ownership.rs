//! What rpb wrote, and so may replace or delete: the ownership rules of the output folders.
//!
//! - Every output folder carries a marker, [`MARKER`] (JSON: format, kind, version), and
//!   may hold only regular files and folders that rpb writes there ([`foreign_reason`], from
//!   the names of [`super::layout`]); a folder with anything else — a file of the user's, a
//!   link, a device — is not rpb's and is never replaced or deleted. (Folders of rpb versions
//!   before the marker are recognised by their contents, under the same rule.)
//! - A sweep folder also admits, at its top level only, the log files a job scheduler
//!   writes there ([`layout::sweep::is_scheduler_log`]: `*.out`, `*.err`, `*.log`, such
//!   as Slurm's `slurm-<job>_<task>.out`); they are not rpb's, and rpb never deletes a sweep
//!   folder, so they stay. Entries that vanish while a folder is checked (moved by another
//!   rpb writing beside it) are not held against it.
//! - A single file rpb writes into a folder of the user's (a certificate, an export, a
//!   figure) is recognised by its content ([`is_certificate`], [`is_export`],
//!   [`super::schema::is_rpb_svg`]).
//! - Deleting is done marker last ([`remove_output`]), so that a kill in the middle leaves a
//!   folder that is still recognisably rpb's; [`remove_stale_outputs`] removes what a resumed
//!   run made obsolete.

use super::layout::{
    self, MARKER, OLD, OutputKind, SEALED, STAGING, SubDir, figures, hidden_of, is_lock_tag,
    is_seed_dir, is_tmp_tag,
};
use super::{Checkpoint, fs_step, parent_of};
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The content of [`MARKER`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub(super) struct Marker {
    format: String,
    pub(super) kind: OutputKind,
    rpb_version: String,
}

const MARKER_FORMAT: &str = "rpb-output";

pub(super) fn write_marker(dir: &Path, kind: OutputKind) -> Result<()> {
    let marker = Marker {
        format: MARKER_FORMAT.into(),
        kind,
        rpb_version: env!("CARGO_PKG_VERSION").into(),
    };
    super::write_json(&dir.join(MARKER), &marker)?;
    Ok(())
}

pub(super) fn read_marker(dir: &Path) -> Option<Marker> {
    let meta = std::fs::symlink_metadata(dir.join(MARKER)).ok()?;
    if !meta.is_file() {
        return None;
    }
    let text = std::fs::read_to_string(dir.join(MARKER)).ok()?;
    serde_json::from_str::<Marker>(&text)
        .ok()
        .filter(|m| m.format == MARKER_FORMAT)
}

/// Whether the key file of `dir` (a run's checkpoint, an evaluation's metrics, …) is one rpb
/// wrote, by its content.
pub(super) fn key_file_is_rpbs(dir: &Path, kind: OutputKind) -> bool {
    match kind {
        OutputKind::Sweep => dir.join(layout::sweep::PLAN).is_file(),
        _ => legacy_key_file(dir, kind),
    }
}

/// Whether a file of a folder without a marker is the key file rpb wrote.
fn legacy_key_file(dir: &Path, kind: OutputKind) -> bool {
    let key = dir.join(kind.key_file());
    match kind {
        OutputKind::Run => Checkpoint::load(&key).is_ok(),
        OutputKind::Evaluation => std::fs::read_to_string(&key)
            .ok()
            .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
            .is_some_and(|v| {
                // The robots' metrics have collisions; every plant's have the rollout count.
                ["scenarios", "horizon", "eval_horizon"]
                    .iter()
                    .all(|k| v.get(k).is_some())
                    && ["robot_collisions", "non_finite_rollouts", "mean_loss"]
                        .iter()
                        .any(|k| v.get(k).is_some())
            }),
        OutputKind::Comparison => {
            dir.join(layout::comparison::TABLE_MD).is_file()
                && std::fs::read_to_string(&key).is_ok_and(|t| {
                    // With the variant column (this version), or without it (earlier).
                    use super::schema::{COMPARE_KEY, COMPARE_VARIANT};
                    [
                        format!("{COMPARE_KEY},{COMPARE_VARIANT},scenarios,"),
                        format!("{COMPARE_KEY},scenarios,"),
                    ]
                    .iter()
                    .any(|h| t.starts_with(h.as_str()))
                })
        }
        OutputKind::Sweep => false,
    }
}

/// Why `dir` is not an rpb output of `kind` (`None`: it is one, and holds nothing rpb did
/// not write).
pub(crate) fn foreign_reason(dir: &Path, kind: OutputKind) -> Option<String> {
    let meta = match std::fs::symlink_metadata(dir) {
        Ok(m) => m,
        Err(e) => return Some(format!("cannot be read ({e})")),
    };
    if meta.file_type().is_symlink() {
        return Some("is a symbolic link".into());
    }
    if !meta.is_dir() {
        return Some("is not a folder".into());
    }
    match read_marker(dir) {
        Some(m) if m.kind != kind => {
            return Some(format!(
                "holds {} written by rpb, not {}",
                m.kind.article(),
                kind.article()
            ));
        }
        Some(_) => {}
        None if legacy_key_file(dir, kind) => {}
        None => {
            return Some(format!(
                "has no {MARKER} marker and no {} of rpb's",
                kind.key_file()
            ));
        }
    }
    if let Some(why) = foreign_entry(dir, &|name, is_dir| {
        if is_dir {
            kind.allows_dir(name)
        } else if kind.allows_file(name) || is_rpb_figure(dir, name) {
            Some(SubDir::Point) // any Some: allowed
        } else {
            None
        }
    }) {
        return Some(why);
    }
    // Names are not trusted: a file under a name rpb writes must hold what rpb writes.
    let entries = std::fs::read_dir(dir).ok()?;
    let mut names: Vec<String> = entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| kind.allows_file(n))
        .collect();
    names.sort();
    names.into_iter().find_map(|name| {
        let path = dir.join(&name);
        (!file_content_is_rpbs(&path, &name) && !vanished(&path)).then(|| {
            format!("holds {name:?}, whose content is not what rpb writes under that name (a file of yours? move it elsewhere first)")
        })
    })
}

/// The `format` field of a JSON document, if it is one (the other fields are skipped, not
/// kept).
fn json_format(bytes: &[u8]) -> Option<String> {
    #[derive(Deserialize)]
    struct Format {
        format: Option<String>,
    }
    serde_json::from_slice::<Format>(bytes).ok()?.format
}

/// Whether `path`, a file named `name` as rpb names one of its outputs, holds what rpb
/// writes under that name: a checkpoint, provenance, certificate or export with rpb's
/// `format`, metrics of rpb's fields, a CSV with rpb's first column. Files whose content
/// rpb does not mark (config.toml, train.log, compare.md, the sweep's plan and scripts) are
/// known by their name (the plan is checked where it is read).
fn file_content_is_rpbs(path: &Path, name: &str) -> bool {
    use super::schema;
    use layout::{PROVENANCE, certificate, comparison as c, evaluation as e, export, run};
    // The first `limit` bytes (a CSV's header, a safetensors header), or all of them.
    let head = |limit: u64| -> Option<Vec<u8>> {
        use std::io::Read;
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(limit).read_to_end(&mut bytes))
            .ok()?;
        Some(bytes)
    };
    let whole = || std::fs::read(path).ok();
    let first_column = |expected: &[&str]| {
        let Some(bytes) = head(4096) else {
            return false;
        };
        let first = bytes.split(|&b| b == b'\n').next().unwrap_or_default();
        let first = String::from_utf8_lossy(first);
        let column = first
            .trim_end_matches('\r')
            .split(',')
            .next()
            .unwrap_or_default();
        expected.contains(&column)
    };
    let csv_of = |base: &str| name == base || layout::is_labelled(name, base);
    match name {
        run::CHECKPOINT | run::BEST => {
            whole().is_some_and(|b| json_format(&b).as_deref() == Some(super::CHECKPOINT_FORMAT))
        }
        PROVENANCE => whole().is_some_and(|b| {
            json_format(&b).as_deref() == Some(super::provenance::PROVENANCE_FORMAT)
        }),
        certificate::FILE => whole().is_some_and(|b| is_certificate(&b)),
        export::JSON => whole().is_some_and(|b| is_export(&b)),
        // Its header (the format is in its metadata) is at the start, far below 16 MiB.
        export::SAFETENSORS => head(16 << 20).is_some_and(|b| is_export(&b)),
        n if csv_of(e::METRICS_JSON) => {
            let dir = parent_of(path);
            n != e::METRICS_JSON || legacy_key_file(dir, OutputKind::Evaluation)
        }
        run::LOSS_CURVE => first_column(&[schema::LOSS_CURVE_COLUMNS[0]]),
        e::METRICS_CSV => first_column(&[schema::METRIC_COLUMNS[0]]),
        n if csv_of(e::TRAJECTORIES)
            || csv_of(e::STATES)
            || csv_of(e::DECAY)
            || n == e::SCENARIOS =>
        {
            first_column(&[
                schema::TRAJECTORY_COLUMNS[0],
                schema::OUTPUT_TRAJECTORY_COLUMNS[0],
                schema::STATE_COLUMNS[0],
                schema::DECAY_COLUMNS[0],
                schema::SCENARIO_COLUMNS[0],
            ])
        }
        e::SIGNALS => first_column(&[schema::SIGNAL_COLUMNS[0]]),
        e::LIMITS => first_column(&[schema::LIMIT_COLUMNS[0]]),
        e::OBSTACLES => first_column(&[schema::OBSTACLE_COLUMNS[0]]),
        c::TABLE_CSV | c::PER_SEED | c::AGGREGATE => first_column(&[schema::COMPARE_KEY]),
        _ => true,
    }
}

/// An SVG that `rpb plot` drew.
fn is_rpb_figure(dir: &Path, name: &str) -> bool {
    figures::is_figure(name)
        && std::fs::read(dir.join(name)).is_ok_and(|b| super::schema::is_rpb_svg(&b))
}

/// The first entry of `dir` that rpb does not write there: `allowed(name, is_dir)` says
/// what an entry is (`None`: not rpb's); sub-folders are checked recursively.
fn foreign_entry(dir: &Path, allowed: &dyn Fn(&str, bool) -> Option<SubDir>) -> Option<String> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return Some(format!("cannot be listed ({e})")),
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Ok(t) = entry.file_type() else {
            return Some(format!("holds {name:?}, which cannot be read"));
        };
        if !(t.is_file() || t.is_dir()) {
            return Some(format!(
                "holds {name:?}, which is a link, a device or a pipe (rpb writes none)"
            ));
        }
        if name == MARKER || name == SEALED {
            if t.is_file() {
                continue;
            }
            return Some(format!("holds a folder named {name:?}"));
        }
        if let Some((base, rest)) = hidden_of(&name) {
            // rpb's own hidden files and folders next to an entry it writes here.
            let base_ok = if is_tmp_tag(rest) {
                allowed(base, false).is_some() || figures::is_figure(base) || base == MARKER
            } else {
                allowed(base, false).is_some() || allowed(base, true).is_some()
            };
            // A staging or old folder is rpb's as `own_siblings` sees it: with its marker,
            // or (killed before the marker was written) holding only temporary files. In
            // this order: rpb writes the marker first, so a folder that no longer holds only
            // temporary files has its marker from then on.
            let ours = match rest {
                r if is_tmp_tag(r) || is_lock_tag(r) => t.is_file(),
                _ => {
                    t.is_dir()
                        && (only_temporary(&entry.path()) || read_marker(&entry.path()).is_some())
                }
            };
            if base_ok && (ours || vanished(&entry.path())) {
                continue;
            }
            return Some(format!("holds {name:?}, which rpb did not write"));
        }
        match (t.is_dir(), allowed(&name, t.is_dir())) {
            (false, Some(_)) => {}
            (true, Some(SubDir::Output(kind))) => {
                if let Some(why) = foreign_reason(&entry.path(), kind)
                    && !vanished(&entry.path())
                {
                    return Some(format!("holds {name}/, which {why}"));
                }
            }
            (true, Some(SubDir::Point)) => {
                if let Some(why) = foreign_entry(&entry.path(), &|n, d| {
                    (d && is_seed_dir(n)).then_some(SubDir::Output(OutputKind::Run))
                }) && !vanished(&entry.path())
                {
                    return Some(format!("holds {name}/, which {why}"));
                }
            }
            _ => return Some(format!("holds {name:?}, which rpb does not write there")),
        }
    }
    None
}

/// Whether an entry seen in a listing is gone (another rpb moved or removed it meanwhile:
/// the tasks of a sweep write its folder side by side), so that it is not held against the
/// folder.
fn vanished(path: &Path) -> bool {
    std::fs::symlink_metadata(path).is_err_and(|e| e.kind() == std::io::ErrorKind::NotFound)
}

/// The hidden staging and old siblings of `target` that rpb wrote (they carry its marker,
/// or, killed before the marker was written, hold only its temporary files), each with its
/// tag.
pub(super) fn own_siblings(target: &Path) -> Vec<(PathBuf, &'static str)> {
    let prefix = layout::sibling_prefix(target);
    let Ok(entries) = std::fs::read_dir(parent_of(target)) else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = name.strip_prefix(&prefix) else {
            continue;
        };
        if !entry.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        for what in [STAGING, OLD] {
            if rest.starts_with(&format!("{what}-"))
                && (read_marker(&entry.path()).is_some() || only_temporary(&entry.path()))
            {
                found.push((entry.path(), what));
            }
        }
    }
    found.sort();
    found
}

pub(super) fn only_temporary(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries.flatten().all(|e| {
            let n = e.file_name().to_string_lossy().into_owned();
            e.file_type().is_ok_and(|t| t.is_file())
                && hidden_of(&n).is_some_and(|(_, r)| is_tmp_tag(r))
        })
    })
}

/// Removes the temporary files (`.NAME.tmp-*`, of a file NAME rpb writes in a folder of
/// `kind`, its marker or a figure) that an rpb killed while writing a file of `dir` left in
/// it; the caller holds the folder's write lock, so none is being written. Returns the
/// paths removed.
pub(super) fn remove_stale_temporaries(dir: &Path, kind: OutputKind) -> Result<Vec<PathBuf>> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Ok(Vec::new());
    };
    let mut stale: Vec<PathBuf> = entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            hidden_of(&name).is_some_and(|(base, rest)| {
                is_tmp_tag(rest)
                    && (kind.allows_file(base) || figures::is_figure(base) || base == MARKER)
            })
        })
        .map(|e| e.path())
        .collect();
    stale.sort();
    for p in &stale {
        fs_step::remove_file(p).with_context(|| format!("cannot remove {}", p.display()))?;
    }
    Ok(stale)
}

/// Deletes a folder rpb wrote — checked to hold nothing rpb did not write — its marker
/// last, so that a kill in the middle leaves a folder that is still recognisably rpb's.
pub(super) fn remove_own(dir: &Path, kind: OutputKind) -> Result<()> {
    if !only_temporary(dir) {
        let kind = read_marker(dir).map_or(kind, |m| m.kind);
        if let Some(why) = foreign_reason(dir, kind) {
            return Err(Error::input(
                format!("{} {why}; it was left alone", dir.display()),
                "move your files out of it, then remove it yourself",
            ));
        }
    }
    remove_marker_last(dir)
}

/// Deletes `dir` if it is rpb's own output of `kind` and holds nothing rpb did not write;
/// otherwise leaves it and says why (`Ok(Some(why))`).
pub(crate) fn remove_output(dir: &Path, kind: OutputKind) -> Result<Option<String>> {
    if let Some(why) = foreign_reason(dir, kind) {
        return Ok(Some(why));
    }
    remove_marker_last(dir)?;
    Ok(None)
}

pub(super) fn remove_marker_last(dir: &Path) -> Result<()> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    for entry in entries.flatten() {
        let name = entry.file_name();
        if name == MARKER {
            continue;
        }
        let p = entry.path();
        if entry.file_type().is_ok_and(|t| t.is_dir()) {
            remove_marker_last(&p)?;
        } else {
            fs_step::remove_file(&p).with_context(|| format!("cannot remove {}", p.display()))?;
        }
    }
    let marker = dir.join(MARKER);
    if marker.exists() {
        fs_step::remove_file(&marker)
            .with_context(|| format!("cannot remove {}", marker.display()))?;
    }
    fs_step::remove_dir(dir).with_context(|| format!("cannot remove {}", dir.display()))?;
    Ok(())
}

/// The `format` field of certificate.json.
pub const CERTIFICATE_FORMAT: &str = "rpb-certificate";

/// Whether `bytes` are a certificate rpb wrote (so that it may replace them): marked with
/// [`CERTIFICATE_FORMAT`], or of the layout earlier versions wrote without the mark (with
/// every one of their fields `variant`, `m_gain_estimate`, `plant_gain_is_estimate`,
/// `mismatch_gain_is_estimate`, `theorem2_holds`).
pub fn is_certificate(bytes: &[u8]) -> bool {
    let Ok(serde_json::Value::Object(v)) = serde_json::from_slice::<serde_json::Value>(bytes)
    else {
        return false;
    };
    match v.get("format") {
        Some(f) => f.as_str() == Some(CERTIFICATE_FORMAT),
        None => [
            "variant",
            "m_gain_estimate",
            "plant_gain_is_estimate",
            "mismatch_gain_is_estimate",
            "theorem2_holds",
        ]
        .iter()
        .all(|k| v.contains_key(*k)),
    }
}

/// The `format` of an export (`rpb export`): its metadata key in a safetensors file, its
/// top-level field in JSON.
pub const EXPORT_FORMAT: &str = "rpb-torch-export";

/// Whether `bytes` are an export rpb wrote (safetensors or JSON, [`EXPORT_FORMAT`]): what
/// `rpb export` may replace.
pub fn is_export(bytes: &[u8]) -> bool {
    let format_of = |v: &serde_json::Value, pointer: &str| {
        v.pointer(pointer).and_then(|f| f.as_str()) == Some(EXPORT_FORMAT)
    };
    if let Ok(v) = serde_json::from_slice::<serde_json::Value>(bytes) {
        return format_of(&v, "/format");
    }
    let Some(len) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")) as usize)
    else {
        return false;
    };
    bytes
        .get(8..8usize.saturating_add(len))
        .and_then(|h| serde_json::from_slice::<serde_json::Value>(h).ok())
        .is_some_and(|v| format_of(&v, "/__metadata__/format"))
}

/// What a resumed run removes from its folder when it replaces best.json: the outputs made
/// from the older one — `eval/` (if it is an evaluation of rpb's alone), `certificate.json`,
/// the exports `controller.safetensors` and `controller.json`, and the figures rpb drew
/// there — each only if rpb wrote it. Returns one line per removal (or per output left
/// because it is not rpb's alone).
pub(crate) fn remove_stale_outputs(run: &Path) -> Result<Vec<String>> {
    use super::schema::is_rpb_svg;
    let mut lines = Vec::new();
    let eval = run.join(layout::run::EVAL_DIR);
    if eval.is_dir() {
        match remove_output(&eval, OutputKind::Evaluation)? {
            None => lines.push(format!(
                "removed {}: it evaluated the previous best.json",
                eval.display()
            )),
            Some(why) => lines.push(format!(
                "note: {} evaluated the previous best.json but was left ({why})",
                eval.display()
            )),
        }
    }
    let Ok(entries) = std::fs::read_dir(run) else {
        return Ok(lines);
    };
    let mut names: Vec<String> = entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_file()))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut removed = Vec::new();
    for name in names {
        let ours: fn(&[u8]) -> bool = match name.as_str() {
            layout::certificate::FILE => is_certificate,
            layout::export::SAFETENSORS | layout::export::JSON => is_export,
            n if figures::is_figure(n) => is_rpb_svg,
            _ => continue,
        };
        let path = run.join(&name);
        if std::fs::read(&path).is_ok_and(|b| ours(&b)) {
            fs_step::remove_file(&path).map_err(|e| {
                Error::Run(anyhow::anyhow!("cannot remove {}: {e}", path.display()))
            })?;
            removed.push(name);
        }
    }
    if !removed.is_empty() {
        lines.push(format!(
            "removed {} from {}: made from the previous best.json",
            removed.join(", "),
            run.display()
        ));
    }
    Ok(lines)
}
