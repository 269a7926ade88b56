//! Fault injection: rpb killed at random instants, pointed at folders and files that are not
//! its own, fed non-finite numbers, traversal names, oversize sizes and damaged files. Every
//! case asserts the exit code, the message, and that the user's files are byte-identical
//! afterwards: rpb deletes or replaces only what it wrote, a run killed at any instant
//! leaves nothing or a complete run, and a non-finite number is an error, never a metric.

use crate::common;

use common::{Sandbox, code, stderr};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::Duration;

const QUICK: &str = include_str!("../configs/quick.toml");

/// The quick config with more epochs, so that a kill can land anywhere in a run.
fn long_quick() -> String {
    QUICK.replace("epochs = 20", "epochs = 120")
}

/// Exit code 2, `needle` in the message, no panic.
fn assert_refused(o: &Output, needle: &str) {
    let err = stderr(o);
    assert_eq!(code(o), 2, "{err}");
    assert!(err.contains(needle), "expected {needle:?} in:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
}

/// Every file under `dir` (hidden ones too) with its bytes; folders as empty entries.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Option<Vec<u8>>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            let p = e.path();
            let rel = p.strip_prefix(dir).unwrap().to_path_buf();
            let t = e.file_type().unwrap();
            if t.is_dir() {
                out.insert(rel, None);
                stack.push(p);
            } else {
                out.insert(rel, Some(std::fs::read(&p).unwrap_or_default()));
            }
        }
    }
    out
}

/// A checkpoint's JSON without its wall-clock field.
fn checkpoint(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("wall_seconds");
    v
}

/// loss_curve.csv without its wall-clock column.
fn curve(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
        .collect()
}

/// Names in `dir` that start with `.` (rpb's staging and old folders are hidden), but for
/// rpb's write locks, which stay by design.
fn hidden(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') && !n.ends_with(".rpb-lock") && n != ".rpb-output")
        .collect()
}

/// A seeded stream of delays in [0, max_ms], most of them short (the first milliseconds of a
/// run are where it creates its folder and first checkpoint).
fn delays(seed: u64, n: usize, max_ms: f64) -> Vec<Duration> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = (s >> 11) as f64 / (1u64 << 53) as f64;
            Duration::from_secs_f64(u * u * max_ms / 1000.0)
        })
        .collect()
}

/// Starts `rpb args`, kills it (SIGKILL) after `delay`; returns whether it had already ended.
fn kill_after(sb: &Sandbox, args: &[&str], delay: Duration) -> bool {
    let mut child = sb
        .command(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn rpb");
    std::thread::sleep(delay);
    let finished = child.try_wait().unwrap().is_some();
    let _ = child.kill();
    let _ = child.wait();
    finished
}

#[test]
fn a_run_killed_at_any_instant_leaves_nothing_or_a_complete_resumable_run() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &long_quick());
    let cfg = cfg.to_str().unwrap();
    // The uninterrupted run, the reference.
    let o = sb.rpb(&["train", cfg, "--out", "reference", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let (mut absent, mut resumed, mut complete) = (0, 0, 0);
    for (k, delay) in delays(11, 28, 260.0).into_iter().enumerate() {
        let out = format!("run{k}");
        let finished = kill_after(&sb, &["train", cfg, "--out", &out, "--quiet"], delay);
        let dir = sb.path(&out);
        if !dir.exists() {
            // Nothing was published: the next plain run cleans up and succeeds.
            absent += 1;
            let o = sb.rpb(&["train", cfg, "--out", &out, "--quiet"]);
            assert_eq!(
                code(&o),
                0,
                "rerun after a kill at {delay:?}: {}",
                stderr(&o)
            );
        } else if finished {
            complete += 1;
        } else {
            // A published run is resumable to exactly the uninterrupted result.
            resumed += 1;
            let o = sb.rpb(&["train", cfg, "--out", &out, "--resume", "--quiet"]);
            assert_eq!(
                code(&o),
                0,
                "resume after a kill at {delay:?}: {}",
                stderr(&o)
            );
        }
        for f in ["checkpoint.json", "best.json"] {
            assert_eq!(
                checkpoint(&dir.join(f)),
                checkpoint(&sb.path("reference").join(f)),
                "{f} after a kill at {delay:?}"
            );
        }
        assert_eq!(
            curve(&dir.join("loss_curve.csv")),
            curve(&sb.path("reference/loss_curve.csv")),
            "curve after a kill at {delay:?}"
        );
        let left = hidden(sb.root());
        assert!(left.is_empty(), "left behind after {delay:?}: {left:?}");
    }
    eprintln!("kills: {absent} before the run existed, {resumed} resumed, {complete} already done");
    assert!(absent > 0 && resumed > 0, "the kills must hit both windows");
}

#[test]
fn a_forced_replacement_killed_at_any_instant_keeps_the_old_run_or_the_new_one() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &long_quick());
    let cfg = cfg.to_str().unwrap();
    let o = sb.rpb(&["train", cfg, "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mut current = checkpoint(&sb.path("run/checkpoint.json"));
    // Each replacement trains with another seed, so that old and new can be told apart.
    for (k, delay) in delays(5, 16, 260.0).into_iter().enumerate() {
        let seed = (100 + k).to_string();
        kill_after(
            &sb,
            &[
                "train", cfg, "--out", "run", "--force", "--seed", &seed, "--quiet",
            ],
            delay,
        );
        // The next command that uses the folder repairs whatever the kill left.
        let o = sb.rpb(&[
            "eval",
            "--checkpoint",
            "run",
            "--scenarios",
            "2",
            "--out",
            &format!("e{k}"),
        ]);
        assert_eq!(
            code(&o),
            0,
            "eval after a kill at {delay:?}: {}",
            stderr(&o)
        );
        let now = checkpoint(&sb.path("run/checkpoint.json"));
        let new_seed = now["config"]
            .as_str()
            .unwrap()
            .contains(&format!("seed = {seed}"));
        if new_seed {
            assert_eq!(
                now["epoch"], 120,
                "a replacement is swapped in only when complete"
            );
            current = now;
        } else {
            assert_eq!(
                now, current,
                "the old run, whole, after a kill at {delay:?}"
            );
        }
        assert!(hidden(sb.root()).is_empty(), "{:?}", hidden(sb.root()));
    }
    // Not killed, the replacement happens.
    let o = sb.rpb(&[
        "train", cfg, "--out", "run", "--force", "--seed", "999", "--quiet",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let now = checkpoint(&sb.path("run/checkpoint.json"));
    assert!(now["config"].as_str().unwrap().contains("seed = 999"));
}

#[test]
fn folders_and_files_that_are_not_rpbs_are_never_replaced() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    let o = sb.rpb(&["train", cfg, "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    sb.user_folder("mydata");
    sb.write("plain.txt", "mine\n");
    sb.write("mydata.old/keep.txt", "mine\n");
    sb.write("run.staging/keep.txt", "mine\n");
    sb.write("results/other/notes.md", "mine\n");
    let before = snapshot(sb.root());
    for args in [
        vec!["train", cfg, "--out", "mydata", "--force"],
        vec!["train", cfg, "--out", "plain.txt", "--force"],
        vec!["train", cfg, "--out", "mydata"],
        vec!["eval", "--checkpoint", "run", "--out", "mydata", "--force"],
        vec!["eval", "--checkpoint", "run", "--out", "results", "--force"],
        vec!["eval", "--checkpoint", "run", "--out", "run", "--force"],
        vec!["compare", "run", "--out", "mydata", "--force"],
        vec!["compare", "run", "--out", "plain.txt", "--force"],
        vec!["compare", "run", "--out", "run", "--force"],
        vec!["plot", "run", "--out", "plain.txt"],
    ] {
        let o = sb.rpb(&args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{args:?}: {}", stderr(&o));
    }
    assert_eq!(snapshot(sb.root()), before, "a user's file changed");
    // A user's file put into an rpb run makes it no longer rpb's alone.
    sb.write("run/mine.txt", "mine\n");
    let o = sb.rpb(&["train", cfg, "--out", "run", "--force", "--quiet"]);
    assert_refused(&o, "\"mine.txt\"");
    assert_eq!(
        std::fs::read_to_string(sb.path("run/mine.txt")).unwrap(),
        "mine\n"
    );
    // Without --force even rpb's own output is kept.
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "run",
        "--scenarios",
        "2",
        "--out",
        "ev",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "run",
        "--scenarios",
        "2",
        "--out",
        "ev",
    ]);
    assert_refused(&o, "--force");
}

#[test]
fn outputs_go_only_to_regular_files() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // A device, a folder, and a file of the user's where certificate.json would go.
    let o = sb.rpb(&[
        "certify",
        "run",
        "--horizon",
        "5",
        "--restarts",
        "1",
        "--out",
        "/dev/null",
    ]);
    assert_refused(&o, "not a regular file");
    assert!(!Path::new("/dev/null").is_file());
    std::fs::create_dir(sb.path("adir")).unwrap();
    let o = sb.rpb(&[
        "certify",
        "run",
        "--horizon",
        "5",
        "--restarts",
        "1",
        "--out",
        "adir",
    ]);
    assert_refused(&o, "not a regular file");
    sb.write("mine.json", "{\"mine\": 1}");
    let o = sb.rpb(&[
        "certify",
        "run",
        "--horizon",
        "5",
        "--restarts",
        "1",
        "--out",
        "mine.json",
    ]);
    assert_refused(&o, "not a certificate written by rpb");
    assert_eq!(
        std::fs::read_to_string(sb.path("mine.json")).unwrap(),
        "{\"mine\": 1}"
    );
    // rpb's own certificate is replaced.
    for _ in 0..2 {
        let o = sb.rpb(&["certify", "run", "--horizon", "5", "--restarts", "1"]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    sb.write("b/bench.csv", "my,own\n");
    let o = sb.rpb(&["bench", "--out", "b"]);
    assert_refused(&o, "not a bench.csv written by rpb");
    assert_eq!(
        std::fs::read_to_string(sb.path("b/bench.csv")).unwrap(),
        "my,own\n"
    );
}

#[test]
fn non_finite_rollouts_are_errors_and_never_tracking() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for spec in ["k=1e308", "mass=1e-320", "b=1e308"] {
        let out = format!("ev_{}", spec.replace(['=', '-'], "_"));
        let o = sb.rpb(&[
            "eval",
            "--checkpoint",
            "run",
            "--mismatch",
            spec,
            "--out",
            &out,
        ]);
        assert_eq!(code(&o), 1, "{spec}: {}", stderr(&o));
        assert!(stderr(&o).contains("non-finite"), "{spec}: {}", stderr(&o));
        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(sb.path(&format!("{out}/metrics.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(m["non_finite_rollouts"], m["scenarios"], "{spec}: {m}");
        for key in [
            "final_tracking_error",
            "tail_tracking_error",
            "settled_fraction",
            "mean_loss",
        ] {
            assert!(
                m.get(key).is_none(),
                "{spec}: {key} reported for diverged rollouts: {m}"
            );
        }
        let o = sb.rpb(&[
            "compare",
            "run",
            "--mismatch",
            spec,
            "--scenarios",
            "3",
            "--out",
            &format!("c{out}"),
        ]);
        assert_eq!(code(&o), 1, "{spec}: {}", stderr(&o));
        assert!(!String::from_utf8_lossy(&o.stdout).contains("| tracking error at end | 0 |"));
    }
    // A true plant that the base controller destabilises (a mass 85% below the model's):
    // every rollout stays finite but grows far beyond its scenario's scale. It is flagged
    // (counted, with a warning), not reported as plain tracking; the nominal plant is not.
    for (spec, outside) in [("mass=-85%", true), ("mass=-10%", false)] {
        let out = format!("env_{}", spec.replace(['=', '-', '%'], "_"));
        let o = sb.rpb(&[
            "eval",
            "--checkpoint",
            "run",
            "--mismatch",
            spec,
            "--scenarios",
            "4",
            "--out",
            &out,
        ]);
        assert_eq!(code(&o), 0, "{spec}: {}", stderr(&o));
        assert_eq!(
            stderr(&o).contains("left the envelope"),
            outside,
            "{spec}: {}",
            stderr(&o)
        );
        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(sb.path(&format!("{out}/metrics.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(m["non_finite_rollouts"], 0, "{spec}: {m}");
        let expected = if outside { 4 } else { 0 };
        assert_eq!(m["rollouts_outside_envelope"], expected, "{spec}: {m}");
        // compare's table shows the flag, where some rollout left the envelope.
        let o = sb.rpb(&[
            "compare",
            "run",
            "--mismatch",
            spec,
            "--scenarios",
            "4",
            "--out",
            &format!("c{out}"),
        ]);
        assert_eq!(code(&o), 0, "{spec}: {}", stderr(&o));
        let table = std::fs::read_to_string(sb.path(&format!("c{out}/compare.md"))).unwrap();
        assert_eq!(
            table.contains("| rollouts outside the envelope (diverging) |"),
            outside,
            "{spec}: {table}"
        );
    }
    // A checkpoint whose parameters are finite but huge diverges the same way.
    let mut ck: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("run/best.json")).unwrap()).unwrap();
    let scale = |v: &mut serde_json::Value| {
        for row in v.as_array_mut().unwrap() {
            for x in row.as_array_mut().unwrap() {
                *x = serde_json::json!(x.as_f64().unwrap() * 1e300);
            }
        }
    };
    scale(&mut ck["controller"]["ren"]["params"]["D22"]);
    scale(&mut ck["controller"]["ren"]["params"]["B2"]);
    sb.write("huge.json", &ck.to_string());
    let o = sb.rpb(&["eval", "--checkpoint", "huge.json", "--out", "evh"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    // A checkpoint with null (a non-finite number once written) is refused as damaged.
    let text = std::fs::read_to_string(sb.path("run/checkpoint.json")).unwrap();
    let broken = text.replacen("\"m\":[", "\"m\":[null,", 1);
    sb.write("null.json", &broken);
    let o = sb.rpb(&["eval", "--checkpoint", "null.json", "--out", "evn"]);
    assert_refused(&o, "null.json");
}

#[test]
fn divergence_stops_with_finite_checkpoints_and_says_what_is_left() {
    let sb = Sandbox::new();
    // A learning rate that overflows the parameters in the first update: no checkpoint beyond
    // epoch 0. (1e50 once did; with fused multiply-adds its gradients stay finite.)
    let cfg = sb.write(
        "lr.toml",
        &QUICK.replace("learning_rate = 2e-3", "learning_rate = 1e308"),
    );
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("diverged in epoch 1") && err.contains("epoch 0"),
        "{err}"
    );
    // What is left loads, is finite, and train.log records the divergence.
    let ck = sb.rpb(&[
        "eval",
        "--checkpoint",
        "run",
        "--scenarios",
        "2",
        "--out",
        "ev",
    ]);
    assert_eq!(code(&ck), 0, "{}", stderr(&ck));
    let log = std::fs::read_to_string(sb.path("run/train.log")).unwrap();
    assert!(log.contains("diverged in epoch 1"), "{log}");
    // A plant family with absurd springs: the rollouts themselves diverge.
    let cfg = sb.write(
        "fam.toml",
        &format!("{QUICK}\n[training.plant_family]\nk_change = [0, 3e5]\n"),
    );
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "fam", "--quiet"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    for f in ["checkpoint.json", "best.json"] {
        let text = std::fs::read_to_string(sb.path("fam").join(f)).unwrap();
        assert!(!text.contains("null"), "{f} holds a non-finite number");
    }
    // Diverging at epoch 0 (the untrained loss is not finite) leaves nothing.
    let cfg = sb.write(
        "nan.toml",
        &format!("{QUICK}\n[true_plant]\nk = 1e308\ntrain = true\n"),
    );
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "nan", "--quiet"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no checkpoint of this run was kept"),
        "{}",
        stderr(&o)
    );
    assert!(!sb.path("nan").exists() && hidden(sb.root()).is_empty());
    // A diverging --force replacement leaves the old run as it was.
    let good = sb.write("good.toml", QUICK);
    let o = sb.rpb(&["train", good.to_str().unwrap(), "--out", "keep", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let before = snapshot(&sb.path("keep"));
    let o = sb.rpb(&[
        "train",
        sb.path("lr.toml").to_str().unwrap(),
        "--out",
        "keep",
        "--force",
        "--quiet",
    ]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("was left as it was"), "{}", stderr(&o));
    assert_eq!(snapshot(&sb.path("keep")), before);
    assert!(hidden(sb.root()).is_empty());
}

#[test]
fn names_from_checkpoints_never_leave_the_output_folder() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let text = std::fs::read_to_string(sb.path("run/best.json")).unwrap();
    for name in ["../../../outside", "a/b", ".hidden", ""] {
        let evil = text.replacen(
            "\"experiment\":\"quick\"",
            &format!("\"experiment\":{name:?}"),
            1,
        );
        assert_ne!(evil, text);
        sb.write("evil/best.json", &evil);
        let before = snapshot(sb.root());
        let o = sb.rpb(&["compare", "evil", "--out", "cmp"]);
        assert_refused(&o, "cannot name a file");
        assert_eq!(snapshot(sb.root()), before, "{name}");
    }
    let outside = sb.root().parent().unwrap().join("outside");
    assert!(!outside.exists());
}

#[test]
fn oversize_requests_are_refused_before_allocating() {
    let sb = Sandbox::new();
    for (extra, needle) in [
        ("[controller]\nren_state = 100000\n", "would need"),
        ("[controller]\nmlp_hidden = [100000000]\n", "would need"),
        ("[data]\ntrain = 10000000000000\n", "would need"),
        ("[plant]\nagents = 100000000\n", "plant.agents"),
    ] {
        let cfg = sb.write("big.toml", extra);
        let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "big", "--quiet"]);
        assert_refused(&o, needle);
        assert!(!sb.path("big").exists());
    }
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for args in [
        vec!["eval", "--checkpoint", "run", "--horizon", "100000000000"],
        vec![
            "eval",
            "--checkpoint",
            "run",
            "--scenarios",
            "1000000000000",
        ],
        vec!["certify", "run", "--restarts", "100000000000"],
    ] {
        let o = sb.rpb(&args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
    }
}

#[test]
fn damaged_inputs_are_bad_input_and_stay_as_they_were() {
    let sb = Sandbox::new();
    sb.write("empty.csv", "");
    sb.write(
        "ragged.csv",
        "scenario,t,agent,px,py,ref_x,ref_y,delta_x,delta_y\n0,0,0,1\n",
    );
    sb.write("binary.csv", "\u{0}\u{1}\u{2}\u{fffd}garbage");
    sb.write("config.toml", QUICK);
    sb.user_folder("notarun");
    let before = snapshot(sb.root());
    for target in [
        "empty.csv",
        "ragged.csv",
        "binary.csv",
        "config.toml",
        "notarun",
        "/dev/null",
    ] {
        let o = sb.rpb(&["plot", target, "--out", "figs"]);
        assert_eq!(code(&o), 2, "{target}: {}", stderr(&o));
    }
    let mut after = snapshot(sb.root());
    after.retain(|p, _| !p.starts_with("figs"));
    assert_eq!(after, before);
    // A loss curve damaged before --resume.
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    sb.write("run/loss_curve.csv", "epoch,oops\nnot,a,curve\n");
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--out",
        "run",
        "--resume",
        "--epochs",
        "25",
        "--quiet",
    ]);
    assert_refused(&o, "loss_curve.csv");
}

#[test]
fn command_line_mistakes_are_refused_with_a_reason() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for (spec, needle) in [
        ("", "names no constant"),
        (",", "names no constant"),
        ("mass=+10%,mass=+20%", "mass is given twice"),
        (
            "mas=+10%",
            "unknown constant of the robots plant (expected mass, k, b, b2); did you mean \"mass\"?",
        ),
    ] {
        let o = sb.rpb(&[
            "eval",
            "--checkpoint",
            "run",
            "--mismatch",
            spec,
            "--out",
            "ev",
        ]);
        assert_refused(&o, needle);
    }
    let o = sb.rpb(&["certify", "run", "--mismatch-gain", "-0.1"]);
    assert_refused(&o, "--mismatch-gain -0.1: expected a gain ≥ 0");
}

/// The failures a hostile review found after the first round of fixes, each reproduced.
#[test]
fn hostile_review_cases_stay_fixed() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    let o = sb.rpb(&["train", cfg, "--out", "run", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let copy = |from: &str, to: &str| {
        let st = Command::new("cp")
            .args(["-r", from, to])
            .current_dir(sb.root())
            .status()
            .unwrap();
        assert!(st.success());
    };
    // A sealed replacement left next to a folder the user has since added a file to: no
    // later command swaps it in over the user's file.
    copy("run", "x3");
    copy("run", ".x3.rpb-staging-999999-1");
    sb.write(".x3.rpb-staging-999999-1/.rpb-sealed", "");
    sb.write("x3/notes.txt", "notes\n");
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "x3",
        "--scenarios",
        "2",
        "--out",
        "e3",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = sb.rpb(&["train", cfg, "--out", "x3", "--force", "--quiet"]);
    assert_refused(&o, "notes.txt");
    assert_eq!(
        std::fs::read_to_string(sb.path("x3/notes.txt")).unwrap(),
        "notes\n"
    );
    // Entries rpb does not write, even if they look like its own: a figures/ folder, a PNG,
    // a temporary-looking name, a symlink, an SVG of the user's.
    for (rel, text) in [
        ("figures/thesis.tex", "thesis"),
        ("talk.png", "slides"),
        (".draft.tmp-2024", "draft"),
        (
            "mine.svg",
            "<svg xmlns=\"http://www.w3.org/2000/svg\"></svg>",
        ),
    ] {
        copy("run", "t9");
        sb.write(&format!("t9/{rel}"), text);
        let o = sb.rpb(&["train", cfg, "--out", "t9", "--force", "--quiet"]);
        assert_refused(&o, "");
        assert_eq!(
            std::fs::read_to_string(sb.path(&format!("t9/{rel}"))).unwrap(),
            text
        );
        std::fs::remove_dir_all(sb.path("t9")).unwrap();
    }
    // A folder from before the marker (like the committed results/) is replaced, and its
    // old copy deleted; so is an old copy a kill left half deleted (its marker goes last).
    let o = sb.rpb(&["eval", "--checkpoint", "run", "--scenarios", "2"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    copy("run/eval", "run/.eval.rpb-old-999999-2");
    std::fs::remove_file(sb.path("run/.eval.rpb-old-999999-2/metrics.json")).unwrap();
    std::fs::remove_file(sb.path("run/eval/.rpb-output")).unwrap();
    let o = sb.rpb(&["eval", "--checkpoint", "run", "--scenarios", "3", "--force"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sb.path("run/eval/metrics.json")).unwrap())
            .unwrap();
    assert_eq!(m["scenarios"], 3);
    assert!(
        hidden(&sb.path("run")).is_empty(),
        "{:?}",
        hidden(&sb.path("run"))
    );
    // One writer at a time: a --force while a --resume trains is refused.
    let o = sb.rpb(&["train", cfg, "--out", "rf", "--epochs", "10", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mut resume = sb
        .command(&[
            "train", cfg, "--out", "rf", "--epochs", "2000", "--resume", "--quiet",
        ])
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let o = sb.rpb(&["train", cfg, "--out", "rf", "--force", "--quiet"]);
    let _ = resume.kill();
    let _ = resume.wait();
    assert_refused(&o, "another rpb is writing");
    // A link or a pipe inside a run folder: --resume refuses to write through it.
    let o = sb.rpb(&["train", cfg, "--out", "t4", "--epochs", "5", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    sb.write("diary.txt", "dear diary\n");
    std::fs::remove_file(sb.path("t4/train.log")).unwrap();
    std::os::unix::fs::symlink(sb.path("diary.txt"), sb.path("t4/train.log")).unwrap();
    let o = sb.rpb(&["train", cfg, "--out", "t4", "--resume", "--quiet"]);
    assert_refused(&o, "link");
    assert_eq!(
        std::fs::read_to_string(sb.path("diary.txt")).unwrap(),
        "dear diary\n"
    );
    // A trailing slash does not follow a link.
    std::fs::create_dir(sb.path("tgt")).unwrap();
    std::os::unix::fs::symlink(sb.path("tgt"), sb.path("l2")).unwrap();
    let o = sb.rpb(&["train", cfg, "--out", "l2/", "--force", "--quiet"]);
    assert_refused(&o, "symbolic link");
    assert!(
        std::fs::symlink_metadata(sb.path("l2"))
            .unwrap()
            .file_type()
            .is_symlink()
    );
    // A closed stdout is not a panic; a full one is an I/O error.
    let mut child = sb
        .command(&["compare", "run", "--scenarios", "2", "--out", "cp"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    assert!(!String::from_utf8_lossy(&out.stderr).contains("panicked"));
    assert_eq!(out.status.code(), Some(0));
    let full = std::fs::File::create("/dev/full").unwrap();
    let o = sb
        .command(&[
            "eval",
            "--checkpoint",
            "run",
            "--scenarios",
            "2",
            "--out",
            "e9",
        ])
        .stdout(full)
        .output()
        .unwrap();
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    // Limits and paths that name no folder.
    let o = sb.rpb(&["--threads", "100000", "train", cfg, "--out", "th"]);
    assert_refused(&o, "--threads 100000");
    let o = sb.rpb(&["train", cfg, "--out", "newdir/..", "--quiet"]);
    assert_refused(&o, "does not name a folder");
    let o = sb.rpb(&[
        "certify",
        "run",
        "--horizon",
        "5",
        "--restarts",
        "1",
        "--out",
        "quick.toml/c.json",
    ]);
    assert_refused(&o, "not a folder");
    // A checkpoint whose settings its config would refuse.
    let text = std::fs::read_to_string(sb.path("run/best.json")).unwrap();
    let bad = text.replacen(
        "\"contraction_rate_lb\":1.0",
        "\"contraction_rate_lb\":0.0",
        1,
    );
    assert_ne!(bad, text);
    sb.write("rho0.json", &bad);
    let o = sb.rpb(&["eval", "--checkpoint", "rho0.json", "--out", "e10"]);
    assert_refused(&o, "contraction_rate_lb");
}

/// What the same command must leave after any fault and a re-run: every file under `dir`
/// (hidden ones too) with its bytes, but rpb's write locks (a killed rpb leaves its lock
/// file, which the next one re-uses) and what differs between two uninterrupted runs — the
/// date and working folder in provenance.json (and its `earlier` invocations, which a
/// resumed run records), a checkpoint's wall clock, loss_curve.csv's
/// wall-clock column, train.log (its timings, and the lines of a resumed run); train.log
/// must be there — and with the folder `base` the command ran in written `BASE` (the
/// sweep's plan records its config's absolute path).
fn outputs(base: &Path, dir: &Path) -> BTreeMap<PathBuf, Option<Vec<u8>>> {
    let mut all = snapshot(dir);
    let base = base.display().to_string();
    all.retain(|p, _| !p.to_string_lossy().ends_with(".rpb-lock"));
    for (path, bytes) in all.iter_mut() {
        let Some(b) = bytes else { continue };
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        let drop_keys = |b: &[u8], keys: &[&str]| {
            let mut v: serde_json::Value =
                serde_json::from_slice(b).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            for k in keys {
                v.as_object_mut().unwrap().remove(*k);
            }
            v.to_string().into_bytes()
        };
        *b = match name.as_str() {
            "provenance.json" => drop_keys(b, &["date", "working_dir", "earlier"]),
            "checkpoint.json" | "best.json" => drop_keys(b, &["wall_seconds"]),
            "loss_curve.csv" => String::from_utf8_lossy(b)
                .lines()
                .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string() + "\n")
                .collect::<String>()
                .into_bytes(),
            "train.log" => Vec::new(),
            _ => match std::str::from_utf8(b) {
                Ok(text) if text.contains(&base) => text.replace(&base, "BASE").into_bytes(),
                _ => continue,
            },
        };
    }
    all
}

/// Copies the folder `from` to `to` (made), recursively.
fn copy_folder(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_folder(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), &target).unwrap();
        }
    }
}

/// How the runs of one command stopped at each of its filesystem steps in turn ended.
#[derive(Debug, Default)]
struct FaultOutcomes {
    /// The steps of the uninterrupted command (each was a fault point).
    points: usize,
    /// The re-run finished (exit 0) with the uninterrupted run's outputs.
    rerun_finished: usize,
    /// The fault came after the outputs were complete and in place (at the release of the
    /// write lock): the re-run said "already exists" (exit 2), as it does after an
    /// uninterrupted run, and the outputs are the uninterrupted run's.
    already_complete: usize,
}

/// Runs `rpb args` in a fresh folder `root/k<k>` (made by `setup`) with the fault hook
/// `RPB_FAULT_AT=k` for k = 1, 2, … until a run finishes without reaching step k; after
/// each fault, runs the same command again without the hook and asserts that it finishes
/// and leaves exactly the outputs (under `out`, relative to the folder) of an uninterrupted
/// run in `root/reference`.
fn fault_every_step(
    sb: &Sandbox,
    root: &str,
    setup: &dyn Fn(&Path),
    args: &[&str],
    out: &str,
) -> FaultOutcomes {
    use std::os::unix::process::ExitStatusExt;
    // Run from `dir`, without core dumps (the hook aborts).
    let run = |dir: &Path, fault: Option<usize>| -> Output {
        let mut c = Command::new("sh");
        c.arg("-c")
            .arg("ulimit -c 0; exec \"$0\" \"$@\"")
            .arg(env!("CARGO_BIN_EXE_rpb"))
            .args(["--threads", "1"])
            .args(args)
            .current_dir(dir)
            .env_remove("RPB_FAULT_AT");
        if let Some(k) = fault {
            c.env("RPB_FAULT_AT", k.to_string());
        }
        c.output().expect("run rpb")
    };
    let reference = sb.path(&format!("{root}/reference"));
    setup(&reference);
    let o = run(&reference, None);
    assert_eq!(code(&o), 0, "{args:?}: {}", stderr(&o));
    let expected = outputs(&reference, &reference.join(out));
    let before = hidden(&reference);
    let mut outcomes = FaultOutcomes::default();
    for k in 1.. {
        let dir = sb.path(&format!("{root}/k{k}"));
        setup(&dir);
        let o = run(&dir, Some(k));
        if o.status.success() {
            outcomes.points = k - 1;
            assert_eq!(
                outputs(&dir, &dir.join(out)),
                expected,
                "{args:?} with no fault"
            );
            std::fs::remove_dir_all(&dir).unwrap();
            break;
        }
        assert_eq!(
            o.status.signal(),
            Some(6),
            "{args:?}, fault at step {k}: rpb failed before the fault: {}",
            stderr(&o)
        );
        let again = run(&dir, None);
        let said = stderr(&again);
        let finished = match code(&again) {
            0 => true,
            2 if said.contains("already exists") => false,
            c => panic!("{args:?} after a fault at step {k}: exit {c}: {said}"),
        };
        let got = outputs(&dir, &dir.join(out));
        if got != expected {
            let differ: Vec<_> = got
                .keys()
                .chain(expected.keys())
                .filter(|p| got.get(*p) != expected.get(*p))
                .collect();
            panic!(
                "{args:?} after a fault at step {k} and a re-run (exit {}): the outputs differ from an uninterrupted run's in {differ:?}\n{said}",
                code(&again)
            );
        }
        assert_eq!(
            hidden(&dir),
            before,
            "{args:?}: left beside the output after a fault at step {k}"
        );
        if finished {
            outcomes.rerun_finished += 1;
        } else {
            outcomes.already_complete += 1;
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
    outcomes
}

/// Issue 23: `rpb sweep`, `rpb eval RUN` and `rpb compare SWEEP` each stopped at every one
/// of their filesystem steps in turn (the fault hook `RPB_FAULT_AT` aborts the process
/// just before its k-th mkdir, file creation, write, fsync, rename or removal, as a kill at
/// that instant would), and each time followed by the same command: it finishes and leaves
/// the uninterrupted command's outputs, byte for byte (but for dates and wall clocks). No
/// state the hook can leave is one the same command cannot finish.
#[test]
fn sweep_eval_and_compare_stopped_at_every_filesystem_step_finish_when_run_again() {
    let sb = Sandbox::new();
    let cfg = QUICK
        .replace("epochs = 20", "epochs = 2")
        .replace("test = 20", "test = 2");
    let seeded = |dir: &Path| {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join("quick.toml"), &cfg).unwrap();
    };
    let sweep = [
        "sweep",
        "quick.toml",
        "--seeds",
        "1,2",
        "--jobs",
        "1",
        "--out",
        "S",
    ];
    let swept = fault_every_step(&sb, "sweep", &seeded, &sweep, "S");
    // The trained sweep, the input of eval and compare.
    let trained = sb.path("sweep/reference");
    let with_sweep = |dir: &Path| {
        seeded(dir);
        copy_folder(&trained.join("S"), &dir.join("S"));
    };
    let eval = fault_every_step(
        &sb,
        "eval",
        &with_sweep,
        &["eval", "S/seed1", "--scenarios", "2", "--trajectories", "2"],
        "S",
    );
    let compare = fault_every_step(
        &sb,
        "compare",
        &with_sweep,
        &["compare", "S", "--scenarios", "2", "--trajectories", "2"],
        "S",
    );
    for (what, o) in [
        ("sweep (2 seeds, 2 epochs)", &swept),
        ("eval RUN", &eval),
        ("compare SWEEP", &compare),
    ] {
        eprintln!(
            "{what}: {} fault points; the same command then finished {} times, found the output complete {} times",
            o.points, o.rerun_finished, o.already_complete
        );
        assert!(o.points > 10, "{what}: {o:?}");
        assert_eq!(o.rerun_finished + o.already_complete, o.points, "{what}");
    }
}
