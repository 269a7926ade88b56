//! The shell commands of a sweep's tasks: one per run (for GNU parallel, xargs, a job
//! runner), and the Slurm scripts of an array job with the comparison that follows it.

use super::SweepPlan;
use crate::experiment::io::layout;
use std::path::{Path, PathBuf};

/// One POSIX shell word.
pub fn shell_quote(s: &str) -> String {
    if !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=,+:%@".contains(c))
    {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', "'\\''"))
    }
}

/// The command line of run `index` of this sweep (`args` the sweep's own arguments, without
/// `--list`, `--task`, `--emit`).
pub fn task_command(program: &str, args: &[String], index: &str) -> String {
    format!("{} {}", shell_quote(program), task_words(args, index))
}

/// `sweep ARGS… --task INDEX`, quoted for the shell.
fn task_words(args: &[String], index: &str) -> String {
    let mut words = vec!["sweep".to_string()];
    words.extend(args.iter().map(|a| shell_quote(a)));
    words.push("--task".into());
    words.push(index.to_string());
    words.join(" ")
}

/// `path` made absolute against `cwd` (left as it is if it already is), without a trailing
/// `/` (so that a file joined to it has one separator).
fn absolute(path: &str, cwd: &Path) -> String {
    cwd.join(path)
        .components()
        .collect::<PathBuf>()
        .display()
        .to_string()
}

/// The sweep's arguments with its paths (the config, `--out`) made absolute.
fn absolute_args(args: &[String], cwd: &Path) -> Vec<String> {
    let mut out: Vec<String> = Vec::with_capacity(args.len());
    for (i, a) in args.iter().enumerate() {
        let is_path = i == 0 || out.last().is_some_and(|prev| prev == "--out");
        out.push(if is_path { absolute(a, cwd) } else { a.clone() });
    }
    out
}

/// `--threads` of a Slurm task: its `--cpus-per-task`.
const SLURM_THREADS: &str = "--threads \"${SLURM_CPUS_PER_TASK:-1}\"";

/// The Slurm batch scripts of a sweep (`args` its own arguments, `cwd` the folder its
/// relative paths are relative to): an array job, one task per run, and the job that runs
/// `rpb compare` on the sweep after it. Every path is absolute and both jobs start in `cwd`
/// (`--chdir`), so that they may be submitted from anywhere; each task's worker threads are
/// its `--cpus-per-task`; the logs go into the sweep folder as `slurm-*.out`, which the sweep
/// folder allows (a scheduler's logs, [`crate::experiment::io::layout::sweep`]).
pub fn slurm_scripts(
    program: &str,
    args: &[String],
    plan: &SweepPlan,
    dir: &Path,
    cwd: &Path,
) -> [String; 2] {
    let n = plan.runs.len();
    let dir = absolute(&dir.display().to_string(), cwd);
    let args = absolute_args(args, cwd);
    let program = shell_quote(program);
    let task = task_words(&args, "\"$SLURM_ARRAY_TASK_ID\"");
    let submit = submit_commands(&dir);
    let array = format!(
        "#!/bin/bash\n\
         # Written by rpb sweep --emit slurm: one array task per run of {dir}/sweep.toml.\n\
         # Submit it, and the comparison of its runs once every task succeeded, with:\n\
         #   {submit}\n\
         # (adjust the resources below to your cluster; each task uses --cpus-per-task threads)\n\
         #SBATCH --job-name=rpb-sweep\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=2\n\
         #SBATCH --chdir={cwd}\n\
         #SBATCH --output={dir}/slurm-%A_%a.out\n\
         set -euo pipefail\n\
         {program} {SLURM_THREADS} {task}\n",
        last = n.saturating_sub(1),
        cwd = cwd.display(),
    );
    let compare = format!(
        "#!/bin/bash\n\
         # Written by rpb sweep --emit slurm: `rpb compare` of the sweep {dir}, after its array job:\n\
         #   {submit}\n\
         #SBATCH --job-name=rpb-compare\n\
         #SBATCH --cpus-per-task=2\n\
         #SBATCH --chdir={cwd}\n\
         #SBATCH --output={dir}/slurm-compare-%j.out\n\
         set -euo pipefail\n\
         {program} {SLURM_THREADS} compare {}\n",
        shell_quote(&dir),
        cwd = cwd.display(),
    );
    [array, compare]
}

/// The shell line that submits a sweep's array job and then its comparison, to run when every
/// task of the array succeeded.
pub fn submit_commands(dir: &str) -> String {
    let dir = Path::new(dir);
    let sbatch = shell_quote(&dir.join(layout::sweep::SBATCH).display().to_string());
    let compare = shell_quote(
        &dir.join(layout::sweep::COMPARE_SCRIPT)
            .display()
            .to_string(),
    );
    format!(
        "jobid=$(sbatch --parsable {sbatch}) && sbatch --dependency=afterok:\"${{jobid%%;*}}\" {compare}"
    )
}
