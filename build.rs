//! Records the git commit rpb is built from (`RPB_GIT_COMMIT`), for the provenance every
//! output carries and for `rpb --version`. Outside a git checkout (a crates.io package, a
//! tarball) the commit is unknown, unless the builder sets `RPB_GIT_COMMIT` itself. Local
//! changes to the checked-out commit are not detected.

use std::path::PathBuf;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    if !out.status.success() {
        return None;
    }
    let s = String::from_utf8(out.stdout).ok()?.trim().to_string();
    (!s.is_empty()).then_some(s)
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=RPB_GIT_COMMIT");
    let commit = std::env::var("RPB_GIT_COMMIT")
        .ok()
        .filter(|c| !c.is_empty())
        .or_else(|| {
            // Rebuild when HEAD moves: HEAD itself, the branch refs, the packed refs. Only
            // paths that exist are named: cargo reruns the script on every build for a
            // missing one (a repository whose refs were never packed has no packed-refs).
            if let Some(dir) = git(&["rev-parse", "--git-dir"]) {
                let mut watched = vec![PathBuf::from(dir).join("HEAD")];
                if let Some(common) = git(&["rev-parse", "--git-common-dir"]) {
                    let common = PathBuf::from(common);
                    // The checked-out branch's own ref when it is a loose file, so that a
                    // commit on another branch (or worktree) does not rebuild rpb; else the
                    // folder, so that the branch's ref written loose after being packed is seen.
                    let branch = git(&["symbolic-ref", "-q", "HEAD"]).map(|r| common.join(r));
                    match branch {
                        Some(r) if r.is_file() => watched.push(r),
                        _ => watched.push(common.join("refs").join("heads")),
                    }
                    watched.push(common.join("packed-refs"));
                }
                for path in watched.iter().filter(|p| p.exists()) {
                    println!("cargo:rerun-if-changed={}", path.display());
                }
            }
            git(&["rev-parse", "HEAD"])
        })
        .unwrap_or_default();
    println!("cargo:rustc-env=RPB_GIT_COMMIT={commit}");
    let shown = if commit.is_empty() {
        "unknown"
    } else {
        &commit
    };
    println!(
        "cargo:rustc-env=RPB_VERSION_LINE={} (commit {shown})",
        std::env::var("CARGO_PKG_VERSION").unwrap_or_default()
    );
}
