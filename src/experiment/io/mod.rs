//! Everything that touches the filesystem: run folders, checkpoints, configs, CSV and JSON
//! outputs.
//!
//! - [`layout`] names every file and folder rpb writes, one table per output kind (the
//!   writers, the readers and the ownership check take their names from it).
//! - Every file is written atomically (a temporary file in the same folder, then a rename), so
//!   a crash never leaves a half-written checkpoint or metrics file ([`write_atomic`]).
//! - [`staging::OutputDir`] never replaces a good folder with a half-written one (the
//!   staging, lock and commit protocol); [`ownership`] decides what is rpb's to replace or
//!   delete; [`resolve`] turns a RUN argument into a checkpoint.
//! - [`checkpoint::Checkpoint`] is self-describing and checked on load.
//! - [`schema`] holds the layout of every CSV rpb writes, for its writers and its readers;
//!   [`run_files`] appends to and cuts back a run's `loss_curve.csv` and appends to its
//!   `train.log`.
//! - [`provenance`] records what made every output (version, commit, command, inputs).
//! - [`machine_memory`] reads what this process may allocate (for [`crate::experiment::budget`]).

pub mod checkpoint;
pub(crate) mod fs_step;
pub mod layout;
pub mod output_file;
pub(crate) mod ownership;
pub mod provenance;
pub mod resolve;
pub(crate) mod run_files;
pub mod schema;
pub mod staging;
pub(crate) mod sweep_dir;

pub use checkpoint::{CHECKPOINT_FORMAT, CHECKPOINT_VERSION, Checkpoint};
pub use layout::OutputKind;
pub use ownership::{CERTIFICATE_FORMAT, EXPORT_FORMAT, is_certificate, is_export};
pub use staging::OutputDir;

use crate::experiment::config::{Experiment, Overrides};
pub use crate::experiment::error::NotAFile;
use crate::experiment::error::{Error, Result};
use anyhow::Context;
use serde::Serialize;
use std::path::Path;

/// Reads, parses and validates a config file.
///
/// # Example
///
/// ```
/// use rpb::prelude::*;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quick.toml");
/// let exp = read_config(&path, &Overrides::default())?;
/// assert_eq!(exp.name, "quick");
/// // A bad value is an error that names the file, line and column.
/// let bad = Experiment::from_str("[training]\nepochs = -1\n", "bad.toml", "bad").unwrap_err();
/// assert!(bad.to_string().contains("bad.toml:2:"));
/// # Ok(())
/// # }
/// ```
pub fn read_config(path: &Path, overrides: &Overrides) -> Result<Experiment> {
    let text = read_input(path).map_err(|e| {
        Error::input(
            format!("cannot read config {}: {e}", path.display()),
            e.help(),
        )
    })?;
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("experiment");
    Ok(Experiment::from_str_with(
        &text,
        &path.display().to_string(),
        stem,
        overrides,
    )?)
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, flushed to disk,
/// renamed over `path`, and the folder flushed, so that a crash leaves the old file or the
/// new one, never a mix. `path` must be absent or a regular file (a device, a folder or a
/// link is refused, not replaced).
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    if let Ok(meta) = std::fs::symlink_metadata(path)
        && !meta.file_type().is_file()
    {
        return Err(anyhow::Error::new(NotAFile(path.to_path_buf())));
    }
    let dir = parent_of(path);
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = layout::tmp_file(dir, name, &n.to_string());
    let written = (|| -> anyhow::Result<()> {
        let f = fs_step::create_file(&tmp)
            .with_context(|| format!("cannot write {}", path.display()))?;
        fs_step::write_all(&f, bytes)
            .and_then(|()| fs_step::sync_file(&f))
            .with_context(|| format!("cannot write {}", path.display()))?;
        fs_step::rename(&tmp, path)
            .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
        sync_dir(dir)
    })();
    if written.is_err() {
        let _ = fs_step::remove_file(&tmp);
    }
    written
}

/// The memory this process may use, in bytes: the smallest of the machine's physical
/// memory (`MemTotal`), the control group's limit (cgroup v2 `memory.max`, v1
/// `memory.limit_in_bytes`) and 80 % of the address-space limit (`ulimit -v`; the rest is
/// the program and its threads' stacks). `None` if none can be read.
pub(crate) fn machine_memory() -> Option<u128> {
    let read = |p: &str| std::fs::read_to_string(p).ok();
    let mem_total = read("/proc/meminfo").and_then(|t| {
        let line = t.lines().find(|l| l.starts_with("MemTotal:"))?.to_string();
        line.split_whitespace()
            .nth(1)?
            .parse::<u128>()
            .ok()
            .map(|k| k * 1024)
    });
    let cgroup = read("/sys/fs/cgroup/memory.max")
        .or_else(|| read("/sys/fs/cgroup/memory/memory.limit_in_bytes"))
        .and_then(|t| t.trim().parse::<u128>().ok());
    let address_space = read("/proc/self/limits").and_then(|t| {
        let line = t
            .lines()
            .find(|l| l.starts_with("Max address space"))?
            .to_string();
        let soft = line.split_whitespace().nth(3)?;
        soft.parse::<u128>().ok().map(|b| b / 10 * 8)
    });
    [mem_total, cgroup, address_space]
        .into_iter()
        .flatten()
        .min()
}

/// [`machine_memory`], or a conservative 8 GiB if it cannot be read: the limit that
/// [`crate::experiment::budget::Budget::check`] takes.
pub(crate) fn memory_limit() -> u128 {
    machine_memory().unwrap_or(8 << 30)
}

/// The folder a path is in (`.` for a bare name).
pub(crate) fn parent_of(path: &Path) -> &Path {
    path.parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."))
}

/// Flushes a folder's entries (a rename or a new file in it) to disk.
pub(crate) fn sync_dir(dir: &Path) -> anyhow::Result<()> {
    fs_step::sync_folder(dir).with_context(|| format!("cannot flush folder {}", dir.display()))
}

/// Writes `bytes` to `path` (atomically) only if `path` is absent or a file rpb wrote, as
/// told by `is_ours` on its current content; `what` names the file in the refusal.
pub fn write_own_file(
    path: &Path,
    bytes: &[u8],
    what: &str,
    is_ours: impl Fn(&[u8]) -> bool,
) -> Result<()> {
    check_own_file(path, what, is_ours)?;
    write_atomic(path, bytes).map_err(Error::from)
}

/// Whether [`write_own_file`] may write `path`: absent, or a regular file rpb wrote. Checked
/// before a long computation whose result goes there.
pub fn check_own_file(path: &Path, what: &str, is_ours: impl Fn(&[u8]) -> bool) -> Result<()> {
    match std::fs::symlink_metadata(path) {
        Err(_) => {}
        Ok(meta) if !meta.file_type().is_file() => {
            return Err(Error::input(
                NotAFile(path.to_path_buf()).to_string(),
                "choose another output path",
            ));
        }
        Ok(_) => {
            let current = std::fs::read(path).unwrap_or_default();
            if !is_ours(&current) {
                return Err(Error::input(
                    format!(
                        "{} exists and is not {what} written by rpb: rpb replaces only its own files",
                        path.display()
                    ),
                    "move it away, or choose another output path",
                ));
            }
        }
    }
    Ok(())
}

/// Writes a file atomically like [`write_atomic`], its content streamed by `fill` (for large
/// outputs: nothing is held in memory but the writer's buffer).
pub(crate) fn write_atomic_with(
    path: &Path,
    fill: impl FnOnce(&mut dyn std::io::Write) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    if let Ok(meta) = std::fs::symlink_metadata(path)
        && !meta.file_type().is_file()
    {
        return Err(anyhow::Error::new(NotAFile(path.to_path_buf())));
    }
    let dir = parent_of(path);
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = layout::tmp_file(dir, name, &format!("s{n}"));
    let written = (|| -> anyhow::Result<()> {
        let file = fs_step::create_file(&tmp)
            .with_context(|| format!("cannot write {}", path.display()))?;
        let mut w = std::io::BufWriter::new(file);
        fs_step::writing(|| fill(&mut w))
            .with_context(|| format!("cannot write {}", path.display()))?;
        let file = fs_step::writing(|| w.into_inner())
            .map_err(|e| anyhow::anyhow!("cannot write {}: {}", path.display(), e.error()))?;
        fs_step::sync_file(&file).with_context(|| format!("cannot write {}", path.display()))?;
        fs_step::rename(&tmp, path)
            .with_context(|| format!("cannot move {} to {}", tmp.display(), path.display()))?;
        sync_dir(dir)
    })();
    if written.is_err() {
        let _ = fs_step::remove_file(&tmp);
    }
    written
}

/// Writes rows as CSV (atomically).
pub(crate) fn write_csv(path: &Path, header: &[&str], rows: &[Vec<String>]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header)?;
    for r in rows {
        w.write_record(r)?;
    }
    let bytes = w.into_inner().map_err(|e| anyhow::anyhow!("csv: {e}"))?;
    write_atomic(path, &bytes)
}

/// The largest input file rpb reads (a config, checkpoint or export), unless the
/// environment variable [`MAX_INPUT_ENV`] (bytes) raises it: 256 MiB, far above any file rpb
/// writes (the paper's checkpoints are about 100 kB).
pub const MAX_INPUT_BYTES: u64 = 256 << 20;

/// The environment variable that raises [`MAX_INPUT_BYTES`].
pub const MAX_INPUT_ENV: &str = "RPB_MAX_INPUT_BYTES";

/// Why an input file cannot be read ([`read_input`]).
#[derive(Debug)]
pub enum InputError {
    /// A FIFO, device, socket or folder: reading it could block or never end.
    NotRegular(&'static str),
    /// Larger than the cap.
    TooLarge {
        size: u64,
        cap: u64,
    },
    Io(std::io::Error),
    NotText,
}

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            InputError::NotRegular(kind) => write!(f, "it is a {kind}, not a regular file"),
            InputError::TooLarge { size, cap } => {
                write!(f, "it has {size} bytes, more than the {cap} rpb reads")
            }
            InputError::Io(e) => write!(f, "{e}"),
            InputError::NotText => write!(f, "it is not UTF-8 text"),
        }
    }
}

impl InputError {
    /// How to fix it.
    pub fn help(&self) -> String {
        match self {
            InputError::NotRegular(_) => "pass the path of a regular file".into(),
            InputError::TooLarge { .. } => format!(
                "pass the right file; if it really is this large, raise the cap with {MAX_INPUT_ENV}=BYTES"
            ),
            InputError::Io(_) => "check the path; example configs are in configs/".into(),
            InputError::NotText => "pass a text file written by rpb or by you".into(),
        }
    }
}

/// The cap on input files: [`MAX_INPUT_ENV`] when set to a number, else [`MAX_INPUT_BYTES`].
fn input_cap() -> u64 {
    std::env::var(MAX_INPUT_ENV)
        .ok()
        .and_then(|v| v.trim().parse::<u64>().ok())
        .unwrap_or(MAX_INPUT_BYTES)
}

/// What kind of non-regular file `ft` is, in words.
fn special_kind(ft: std::fs::FileType) -> &'static str {
    if ft.is_dir() {
        return "folder";
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            return "FIFO (named pipe)";
        }
        if ft.is_char_device() || ft.is_block_device() {
            return "device";
        }
        if ft.is_socket() {
            return "socket";
        }
    }
    "special file"
}

/// Reads an input file's bytes: only a regular file (a FIFO or device is refused before it
/// is opened, so nothing blocks), of at most the cap ([`MAX_INPUT_BYTES`]; a file that grows
/// while it is read is cut at the cap and refused).
pub fn read_input_bytes(path: &Path) -> std::result::Result<Vec<u8>, InputError> {
    use std::io::Read;
    let meta = std::fs::metadata(path).map_err(InputError::Io)?;
    if !meta.file_type().is_file() {
        return Err(InputError::NotRegular(special_kind(meta.file_type())));
    }
    let cap = input_cap();
    if meta.len() > cap {
        return Err(InputError::TooLarge {
            size: meta.len(),
            cap,
        });
    }
    let file = std::fs::File::open(path).map_err(InputError::Io)?;
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(cap + 1)
        .read_to_end(&mut bytes)
        .map_err(InputError::Io)?;
    if bytes.len() as u64 > cap {
        return Err(InputError::TooLarge {
            size: bytes.len() as u64,
            cap,
        });
    }
    Ok(bytes)
}

/// [`read_input_bytes`] as text.
pub fn read_input(path: &Path) -> std::result::Result<String, InputError> {
    String::from_utf8(read_input_bytes(path)?).map_err(|_| InputError::NotText)
}

/// Writes a value as pretty JSON (atomically).
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    write_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests;
