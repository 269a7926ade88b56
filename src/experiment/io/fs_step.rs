//! Every change rpb makes to the filesystem — making a folder, creating a file, writing
//! its bytes, flushing a file or a folder to disk, renaming, removing — goes through one
//! function here, each call one numbered *step* of the process. The other io modules call
//! these instead of `std::fs`, so that the steps of a command are all counted in one place.
//!
//! The count serves one test hook ([`FAULT_ENV`], documented in docs/FORMATS.md): with
//! `RPB_FAULT_AT=k` set, the process aborts just before its k-th step — no clean-up, no
//! destructor, like a `kill -9` at that instant — so that a test can stop a command at
//! every step in turn and check that the same command, run again, finishes. Without the
//! variable a step costs one atomic increment.

use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// The environment variable of the fault hook: the number (from 1) of the step before which
/// the process aborts.
pub const FAULT_ENV: &str = "RPB_FAULT_AT";

/// The steps taken so far by this process.
static STEPS: AtomicU64 = AtomicU64::new(0);

/// The step at which to abort, read once from [`FAULT_ENV`] (`None`: unset or not a
/// number).
fn fault_at() -> Option<u64> {
    static AT: OnceLock<Option<u64>> = OnceLock::new();
    *AT.get_or_init(|| {
        std::env::var(FAULT_ENV)
            .ok()
            .and_then(|v| v.trim().parse().ok())
    })
}

/// Counts one step; aborts the process if it is the one [`FAULT_ENV`] names.
fn step() {
    let n = STEPS.fetch_add(1, Ordering::SeqCst) + 1;
    if fault_at() == Some(n) {
        std::process::abort();
    }
}

/// `std::fs::create_dir`, one step.
pub(crate) fn create_dir(path: &Path) -> std::io::Result<()> {
    step();
    std::fs::create_dir(path)
}

/// `std::fs::create_dir_all`, one step (whatever number of folders it makes).
pub(crate) fn create_dir_all(path: &Path) -> std::io::Result<()> {
    step();
    std::fs::create_dir_all(path)
}

/// `std::fs::File::create` (a new or truncated file), one step.
pub(crate) fn create_file(path: &Path) -> std::io::Result<File> {
    step();
    File::create(path)
}

/// Opens `path` for appending, creating it if `create`; one step when it may create.
pub(crate) fn open_append(path: &Path, create: bool) -> std::io::Result<File> {
    if create {
        step();
    }
    std::fs::OpenOptions::new()
        .create(create)
        .append(true)
        .open(path)
}

/// Opens (creating it if need be) a file to write without truncating it (a lock file), one
/// step.
pub(crate) fn open_or_create(path: &Path) -> std::io::Result<File> {
    step();
    std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)
}

/// Writes all of `bytes` to `w` (a file, or a writer in front of one), one step.
pub(crate) fn write_all(mut w: impl Write, bytes: &[u8]) -> std::io::Result<()> {
    step();
    w.write_all(bytes)
}

/// Runs `write`, which writes to a file (a streamed file's content, a flushed row), as one
/// step.
pub(crate) fn writing<T>(write: impl FnOnce() -> T) -> T {
    step();
    write()
}

/// `File::set_len`, one step.
pub(crate) fn set_len(file: &File, len: u64) -> std::io::Result<()> {
    step();
    file.set_len(len)
}

/// Flushes a file's content to disk (`fsync`), one step.
pub(crate) fn sync_file(file: &File) -> std::io::Result<()> {
    step();
    file.sync_all()
}

/// Flushes a folder's entries to disk (`fsync` of the folder), one step.
pub(crate) fn sync_folder(dir: &Path) -> std::io::Result<()> {
    step();
    File::open(dir).and_then(|d| d.sync_all())
}

/// `std::fs::rename`, one step.
pub(crate) fn rename(from: &Path, to: &Path) -> std::io::Result<()> {
    step();
    std::fs::rename(from, to)
}

/// `std::fs::remove_file`, one step.
pub(crate) fn remove_file(path: &Path) -> std::io::Result<()> {
    step();
    std::fs::remove_file(path)
}

/// `std::fs::remove_dir` (an empty folder), one step.
pub(crate) fn remove_dir(path: &Path) -> std::io::Result<()> {
    step();
    std::fs::remove_dir(path)
}

/// Creates (or truncates) `path` and writes `bytes` to it, not atomically: two steps (one
/// when `bytes` is empty).
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let f = create_file(path)?;
    if bytes.is_empty() {
        return Ok(());
    }
    write_all(&f, bytes)
}
