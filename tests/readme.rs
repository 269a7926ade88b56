//! README.md's commands, run as a new user would: on a copy of the repository's tracked files
//! (a fresh clone's content), the `rpb` lines of the set-up table and of every fenced block,
//! in order, each exiting 0 (`rpb train` with `--epochs 2`, the one flag the README allows
//! to shorten them), and afterwards no tracked file changed, none deleted, nothing new under
//! results/. Then the provenance every output kind records, read back and checked against
//! the files it names.

use rpb::experiment::io::provenance::{commit, sha256};
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

const RPB: &str = env!("CARGO_BIN_EXE_rpb");

/// The tracked files of the repository (as `git ls-files` lists them).
fn tracked() -> Vec<PathBuf> {
    let root = env!("CARGO_MANIFEST_DIR");
    let out = Command::new("git")
        .args(["ls-files", "-z"])
        .current_dir(root)
        .output()
        .expect("git runs (the test copies the repository's tracked files)");
    assert!(out.status.success(), "git ls-files failed");
    out.stdout
        .split(|b| *b == 0)
        .filter(|p| !p.is_empty())
        .map(|p| PathBuf::from(String::from_utf8_lossy(p).into_owned()))
        // A tracked file deleted in the working tree (an uncommitted change) is not copied.
        .filter(|p| Path::new(root).join(p).is_file())
        .collect()
}

/// The `rpb` command lines README.md gives: the set-up table's main job (after its
/// `cargo install`), then every line of a fenced block that starts with `rpb `, each split at
/// `&&`, comments dropped.
fn readme_commands(readme: &str) -> Vec<Vec<String>> {
    let mut lines: Vec<String> = Vec::new();
    let setup = readme
        .lines()
        .find(|l| l.contains("cargo install --path . --locked &&"))
        .expect("README's set-up table has the main job's `cargo install --path . --locked && …`");
    let cell = setup
        .split('`')
        .nth(1)
        .expect("the command is in backquotes");
    lines.push(cell.to_string());
    let mut fenced = false;
    for l in readme.lines() {
        if l.starts_with("```") {
            fenced = !fenced;
        } else if fenced && l.starts_with("rpb ") {
            lines.push(l.to_string());
        }
    }
    let mut commands = Vec::new();
    for line in lines {
        let line = line.split(" #").next().unwrap();
        for part in line.split("&&") {
            let words: Vec<String> = part.split_whitespace().map(str::to_string).collect();
            if words.first().map(String::as_str) != Some("rpb") {
                assert!(
                    words.first().map(String::as_str) == Some("cargo"),
                    "a README command this test cannot run: {part:?}"
                );
                continue;
            }
            assert!(
                !part.contains(['"', '\'', '$', '|', ';', '>']),
                "a README command with shell syntax this test does not run: {part:?}"
            );
            commands.push(words);
        }
    }
    commands
}

fn digest_all(root: &Path, files: &[PathBuf]) -> BTreeMap<PathBuf, String> {
    files
        .iter()
        .map(|f| {
            let bytes = std::fs::read(root.join(f))
                .unwrap_or_else(|e| panic!("tracked file {} is gone: {e}", f.display()));
            (f.clone(), sha256(&bytes))
        })
        .collect()
}

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            files_under(&p, out);
        } else {
            out.push(p);
        }
    }
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} is not JSON: {e}", path.display()))
}

fn file_sha(path: &Path) -> String {
    sha256(&std::fs::read(path).unwrap())
}

/// The fields every provenance record has, checked; returns the record.
fn check_common(p: &Value, output: &str, command_word: &str) {
    assert_eq!(p["format"], "rpb-provenance", "{p}");
    assert_eq!(p["output"], output, "{p}");
    assert_eq!(p["rpb_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(p["rpb_commit"].as_str(), commit(), "{p}");
    let command: Vec<&str> = p["command"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(command[1], command_word, "{p}");
    assert!(
        humantime::parse_rfc3339(p["date"].as_str().unwrap()).is_ok(),
        "{p}"
    );
    assert!(!p["working_dir"].as_str().unwrap().is_empty());
}

#[test]
fn readme_commands_work_on_a_fresh_copy_and_change_no_shipped_file() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let files = tracked();
    let tmp = tempfile::tempdir().unwrap();
    let clone = tmp.path();
    for f in &files {
        let to = clone.join(f);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(root.join(f), &to).unwrap();
    }
    let before = digest_all(clone, &files);
    let readme = std::fs::read_to_string(clone.join("README.md")).unwrap();
    let commands = readme_commands(&readme);
    assert!(commands.len() >= 10, "{commands:?}");
    for words in &commands {
        let mut args: Vec<String> = words[1..].to_vec();
        if args[0] == "train" && !args.iter().any(|a| a == "--epochs") {
            args.extend(["--epochs".into(), "2".into(), "--quiet".into()]);
        }
        let out = Command::new(RPB)
            .args(&args)
            .current_dir(clone)
            .env_remove("RPB_RUNS")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "`rpb {}` exited {:?}:\n{}{}",
            args.join(" "),
            out.status.code(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // No tracked file changed or deleted.
    let after = digest_all(clone, &files);
    let changed: Vec<_> = before
        .iter()
        .filter(|(f, h)| after.get(*f) != Some(*h))
        .map(|(f, _)| f.display().to_string())
        .collect();
    assert!(changed.is_empty(), "tracked files changed: {changed:?}");
    // Nothing new under results/ (the shipped results are read only).
    let mut now = Vec::new();
    files_under(&clone.join("results"), &mut now);
    let new: Vec<_> = now
        .iter()
        .map(|p| p.strip_prefix(clone).unwrap().to_path_buf())
        .filter(|p| !files.contains(p))
        .collect();
    assert!(new.is_empty(), "files written under results/: {new:?}");

    // The provenance of every output kind the commands made.
    let runs = clone.join("runs");
    let run = json(&runs.join("corridor/provenance.json"));
    check_common(&run, "run", "train");
    assert_eq!(run["config"]["experiment"], "corridor");
    let config_toml = std::fs::read(runs.join("corridor/config.toml")).unwrap();
    assert_eq!(run["config"]["resolved_sha256"], sha256(&config_toml));
    assert_eq!(run["scenarios"]["set"], "validation");

    let eval = json(&runs.join("corridor/eval/provenance.json"));
    check_common(&eval, "evaluation", "eval");
    let metrics = json(&runs.join("corridor/eval/metrics.json"));
    assert_eq!(eval["scenarios"]["set"], "test");
    assert_eq!(eval["scenarios"]["count"], metrics["scenarios"]);
    assert_eq!(eval["scenarios"]["eval_horizon"], metrics["eval_horizon"]);
    let input = &eval["inputs"][0];
    assert_eq!(input["folder"], "runs/corridor");
    assert_eq!(
        input["checkpoint_sha256"],
        file_sha(&runs.join("corridor/best.json"))
    );
    assert_eq!(eval["mismatch"], Value::Null);

    let cmp = json(&runs.join("compare_corridor_bpb_corridor/provenance.json"));
    check_common(&cmp, "comparison", "compare");
    let labels: Vec<&str> = cmp["inputs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["label"].as_str().unwrap())
        .collect();
    assert_eq!(labels, ["corridor_bpb", "corridor"]);
    let md =
        std::fs::read_to_string(runs.join("compare_corridor_bpb_corridor/compare.md")).unwrap();
    assert!(md.contains("runs/corridor_bpb/best.json"), "{md}");
    assert!(md.contains("runs/corridor/best.json"), "{md}");
    assert!(md.contains("no mismatch"), "{md}");

    let mm = json(&runs.join("compare_mountain/provenance.json"));
    check_common(&mm, "comparison", "compare");
    assert_eq!(mm["mismatch"], "b2=+30%");
    assert_eq!(mm["inputs"][0]["folder"], "results/mountain");
    assert_eq!(
        mm["inputs"][0]["checkpoint_sha256"],
        file_sha(&clone.join("results/mountain/best.json"))
    );
    let md = std::fs::read_to_string(runs.join("compare_mountain/compare.md")).unwrap();
    assert!(md.contains("mismatch b2=+30%"), "{md}");
    assert!(md.contains("tail tracking error"), "{md}");

    let cert = json(&runs.join("results/mountain_certified/certificate.json"));
    check_common(&cert["provenance"], "certificate", "certify");
    assert_eq!(
        cert["provenance"]["inputs"][0]["checkpoint_sha256"],
        file_sha(&clone.join("results/mountain_certified/best.json"))
    );

    // The export's metadata: the safetensors header (8-byte length, then JSON).
    let st = std::fs::read(runs.join("corridor/controller.safetensors")).unwrap();
    let n = u64::from_le_bytes(st[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&st[8..8 + n]).unwrap();
    let p: Value =
        serde_json::from_str(header["__metadata__"]["provenance"].as_str().unwrap()).unwrap();
    check_common(&p, "export", "export");
    assert_eq!(
        p["inputs"][0]["checkpoint_sha256"],
        file_sha(&runs.join("corridor/best.json"))
    );
}

#[test]
fn two_runs_of_one_experiment_get_distinct_labels_and_the_variant_is_chosen_by_recorded_date() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quick.toml");
    for name in ["first", "second"] {
        let out = Command::new(RPB)
            .args([
                "train",
                config.to_str().unwrap(),
                "--epochs",
                "1",
                "--quiet",
            ])
            .args(["--out", &format!("runs/{name}")])
            .current_dir(dir)
            .env_remove("RPB_RUNS")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    // The date recorded in the runs decides which is "trained last", not file times.
    let p = dir.join("runs/first/provenance.json");
    let text = std::fs::read_to_string(&p).unwrap();
    let mut v: Value = serde_json::from_str(&text).unwrap();
    v["date"] = "2099-01-01T00:00:00Z".into();
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    let out = Command::new(RPB)
        .args([
            "compare",
            "rpb",
            "runs/second",
            "--scenarios",
            "5",
            "--trajectories",
            "0",
        ])
        .current_dir(dir)
        .env_remove("RPB_RUNS")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("the rpb run under runs/ trained last is runs/first"),
        "{stderr}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("| metric | base | first | second |"),
        "{stdout}"
    );
    assert!(dir.join("runs/compare_first_second/compare.md").is_file());
}
