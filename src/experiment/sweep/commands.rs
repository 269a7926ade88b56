//! The shell commands of a sweep's tasks: one per run (for GNU parallel, xargs, a job
//! runner) and a Slurm array job.

use super::SweepPlan;
use std::path::Path;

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
    let mut words = vec![shell_quote(program), "sweep".to_string()];
    words.extend(args.iter().map(|a| shell_quote(a)));
    words.push("--task".into());
    words.push(index.to_string());
    words.join(" ")
}

/// A Slurm batch script that runs the sweep as an array job, one task per run.
pub fn slurm_script(program: &str, args: &[String], plan: &SweepPlan, dir: &Path) -> String {
    let n = plan.runs.len();
    format!(
        "#!/bin/bash\n\
         # Written by rpb sweep --emit slurm: one array task per run of {dir}/sweep.toml.\n\
         # Submit with: sbatch {dir}/sbatch.sh   (adjust the resources below to your cluster)\n\
         #SBATCH --job-name=rpb-sweep\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --cpus-per-task=2\n\
         #SBATCH --output={dir}/slurm-%A_%a.out\n\
         set -euo pipefail\n\
         {command}\n",
        dir = dir.display(),
        last = n.saturating_sub(1),
        command = task_command(program, args, "\"$SLURM_ARRAY_TASK_ID\""),
    )
}
