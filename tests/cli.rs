//! The command line end to end, in one test binary with a temporary folder per test:
//! train → eval → compare, the error messages and exit codes of bad input, thread-count
//! independence, resume = uninterrupted run, checkpoint round trip, divergence handling.

use crate::common;

use common::{Sandbox, code, stderr, stdout};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const QUICK: &str = include_str!("../configs/quick.toml");
const LINEAR: &str = include_str!("../configs/linear.toml");
const PENDULUM: &str = include_str!("../configs/pendulum.toml");

/// The command was refused as bad input (exit code 2) with a message containing `needle`.
fn assert_refused(o: &Output, needle: &str) {
    assert_eq!(code(o), 2, "{}", stderr(o));
    assert!(stderr(o).contains(needle), "{}", stderr(o));
}

/// `RPB_KERNELS` forces a build of the kernels; a name that is not a build, or a build this
/// CPU cannot run, is bad input (exit code 2) that names the choices.
#[test]
fn rpb_kernels_forces_a_build_and_refuses_a_bad_one() {
    use rpb::core::lanes::Kernels;
    let run = |value: &str| {
        Command::new(env!("CARGO_BIN_EXE_rpb"))
            .arg("--version")
            .env("RPB_KERNELS", value)
            .output()
            .expect("run rpb")
    };
    for k in Kernels::ALL {
        let o = run(k.name());
        if k.available() {
            assert_eq!(code(&o), 0, "{k}: {}", stderr(&o));
        } else {
            assert_refused(&o, "this CPU lacks");
        }
    }
    for ok in ["", "auto"] {
        assert_eq!(code(&run(ok)), 0, "{ok:?}");
    }
    let o = run("avx-512");
    assert_refused(&o, "RPB_KERNELS=\"avx-512\" is not a kernel build");
    assert!(
        stderr(&o).contains("generic, avx2 or avx512"),
        "{}",
        stderr(&o)
    );
}

/// The quick config with `[training] epochs` replaced.
fn quick_with(epochs: usize) -> String {
    QUICK.replace("epochs = 20", &format!("epochs = {epochs}"))
}

/// loss_curve.csv without the wall-clock column.
fn curve_without_time(text: &str) -> Vec<String> {
    text.lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a).to_string())
        .collect()
}

/// A checkpoint without its wall-clock field.
fn checkpoint_without_time(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("wall_seconds");
    v
}

#[test]
fn train_eval_compare_end_to_end() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    for f in [
        "config.toml",
        "checkpoint.json",
        "best.json",
        "loss_curve.csv",
        "train.log",
    ] {
        assert!(sb.path("runs/quick").join(f).exists(), "missing {f}");
    }
    let curve = sb.read("runs/quick/loss_curve.csv");
    assert_eq!(
        curve.lines().count(),
        1 + 21,
        "header + epochs 0 to 20:\n{curve}"
    );
    // Every epoch has its training loss; the validation loss is at epochs 0, 5, 10, 15, 20.
    let cells = |k: usize| -> Vec<String> {
        curve
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(k).unwrap().to_string())
            .collect()
    };
    assert!(cells(1).iter().all(|c| c.parse::<f64>().is_ok()));
    let validated: Vec<usize> = cells(2)
        .iter()
        .enumerate()
        .filter(|(_, c)| !c.is_empty())
        .map(|(e, _)| e)
        .collect();
    assert_eq!(validated, [0, 5, 10, 15, 20]);
    // Training lowered the validation loss.
    let vals: Vec<f64> = cells(2).iter().filter_map(|c| c.parse().ok()).collect();
    assert!(vals.last().unwrap() < &vals[0], "{vals:?}");

    let o = sb.rpb(&["eval", "--checkpoint", "runs/quick"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stdout(&o).contains("robot_collisions"));
    let m: serde_json::Value =
        serde_json::from_str(&sb.read("runs/quick/eval/metrics.json")).unwrap();
    assert_eq!(m["scenarios"], 20);
    assert_eq!(m["eval_horizon"], 240);
    // Tracking is kept: at 4T the robots are on their targets and δ has vanished.
    assert!(m["extended_tracking_error"].as_f64().unwrap() < 1e-6, "{m}");
    assert!(m["extended_max_abs_delta"].as_f64().unwrap() < 1e-6, "{m}");
    let traj = sb.read("runs/quick/eval/trajectories.csv");
    assert!(traj.starts_with("scenario,t,time,agent,px,py,vx,vy,ref_x,ref_y,delta_x,delta_y\n"));
    // The time column is t·h (h = 0.05 s): step 3 of agent 0 is its 7th data line.
    assert!(
        traj.lines().nth(7).unwrap().starts_with("0,3,0.15,0,"),
        "{traj:.400}"
    );
    assert_eq!(traj.lines().count(), 1 + 10 * 240 * 2);

    let o = sb.rpb(&["compare", "quick", "--scenarios", "8", "--out", "cmp"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let md = stdout(&o);
    assert!(md.contains("| metric | base | quick |"), "{md}");
    let csv = sb.read("cmp/compare.csv");
    assert!(csv.starts_with("controller,variant,scenarios,"), "{csv}");
    assert!(
        csv.lines().nth(1).unwrap().starts_with("base,base,8,"),
        "{csv}"
    );
    assert!(
        csv.lines().nth(2).unwrap().starts_with("quick,rpb,8,"),
        "{csv}"
    );
    assert!(
        sb.path("cmp/trajectories_base.csv").exists()
            && sb.path("cmp/trajectories_quick.csv").exists()
    );
}

/// The grammar of the other commands: eval takes the run as a positional argument (like
/// compare, certify and export); `rpb`/`bpb` name the run of that variant trained last; a
/// resumed run that replaces best.json removes what was made from the old one.
#[test]
fn positional_runs_variant_aliases_and_stale_outputs() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet", "--epochs", "5"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = sb.rpb(&["eval", "quick", "--scenarios", "3"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(sb.path("runs/quick/eval/scenarios.csv").exists());
    let o = sb.rpb(&["eval", "rpb", "--scenarios", "3", "--out", "by_variant"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("the rpb run under runs/ trained last is runs/quick"),
        "{}",
        stderr(&o)
    );
    let o = sb.rpb(&["eval", "bpb"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no run under runs/ has variant bpb"),
        "{}",
        stderr(&o)
    );
    let o = sb.rpb(&["export", "quick"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // Resuming to more epochs improves the validation loss: best.json is replaced.
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet", "--resume"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let log = sb.read("runs/quick/train.log");
    assert!(log.contains("it evaluated the previous best.json"), "{log}");
    assert!(log.contains("removed controller.safetensors"), "{log}");
    assert!(!sb.path("runs/quick/eval").exists());
    assert!(!sb.path("runs/quick/controller.safetensors").exists());
    assert!(sb.path("runs/quick/best.json").exists());
}

/// 1, 2 and 3 threads give the same run (curve, checkpoints) and the same evaluation
/// (metrics and trajectories), bit for bit.
#[test]
fn thread_count_does_not_change_the_run() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(10));
    for (t, out) in [("1", "one"), ("2", "two"), ("3", "three")] {
        let o = sb.rpb(&[
            "--threads",
            t,
            "train",
            cfg.to_str().unwrap(),
            "--out",
            out,
            "--quiet",
        ]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let o = sb.rpb(&[
            "--threads",
            t,
            "eval",
            "--checkpoint",
            &format!("{out}/best.json"),
            "--scenarios",
            "7",
            "--out",
            &format!("ev_{out}"),
        ]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    for other in ["two", "three"] {
        assert_eq!(
            curve_without_time(&sb.read("one/loss_curve.csv")),
            curve_without_time(&sb.read(&format!("{other}/loss_curve.csv"))),
            "{other}"
        );
        for f in ["checkpoint.json", "best.json"] {
            assert_eq!(
                checkpoint_without_time(&sb.path("one").join(f)),
                checkpoint_without_time(&sb.path(other).join(f)),
                "{other}/{f}"
            );
        }
        for f in ["metrics.json", "metrics.csv", "trajectories.csv"] {
            assert_eq!(
                sb.read(&format!("ev_one/{f}")),
                sb.read(&format!("ev_{other}/{f}")),
                "{other}: {f}"
            );
        }
    }
}

/// Training on a family of perturbed plants (one drawn per Adam step) is deterministic for
/// any thread count and across a resume, and differs from training on the nominal plant.
#[test]
fn plant_family_training_is_reproducible() {
    let sb = Sandbox::new();
    let family = format!(
        "{}\n[training.plant_family]\nmass_change = [-0.3, 0.3]\nb2_change = [-0.5, 0.5]\n",
        quick_with(10)
    );
    let cfg = sb.write("family.toml", &family);
    let nominal = sb.write("nominal.toml", &quick_with(10));
    let run = |cfg: &Path, args: &[&str]| {
        let mut a = vec!["train", cfg.to_str().unwrap(), "--quiet"];
        a.extend_from_slice(args);
        let o = sb.rpb(&a);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    };
    run(&cfg, &["--threads", "1", "--out", "one"]);
    run(&cfg, &["--threads", "2", "--out", "two"]);
    run(&cfg, &["--out", "split", "--epochs", "5"]);
    run(&cfg, &["--out", "split", "--resume"]);
    run(&nominal, &["--out", "nominal"]);
    let curve = |d: &str| curve_without_time(&sb.read(&format!("{d}/loss_curve.csv")));
    assert_eq!(curve("one"), curve("two"));
    assert_eq!(curve("one"), curve("split"));
    let ctrl = |d: &str| {
        checkpoint_without_time(&sb.path(d).join("checkpoint.json"))["controller"].clone()
    };
    assert_eq!(ctrl("one"), ctrl("two"));
    assert_eq!(ctrl("one"), ctrl("split"));
    assert_ne!(ctrl("one"), ctrl("nominal"));
    assert!(sb.read("one/config.toml").contains("plant_family"));
}

/// Asserts that two run folders hold the same run: whole checkpoints and best.json (but for
/// the wall-clock time) and the loss curve (but for its time column).
fn assert_same_run(sb: &Sandbox, a: &str, b: &str) {
    assert_eq!(
        curve_without_time(&sb.read(&format!("{a}/loss_curve.csv"))),
        curve_without_time(&sb.read(&format!("{b}/loss_curve.csv"))),
        "{a} vs {b}: loss_curve.csv"
    );
    for f in ["checkpoint.json", "best.json"] {
        assert_eq!(
            checkpoint_without_time(&sb.path(a).join(f)),
            checkpoint_without_time(&sb.path(b).join(f)),
            "{a} vs {b}: {f}"
        );
    }
}

/// A run stopped by `--epochs` at an epoch that is not a multiple of `log_interval` (7, 13)
/// or at one that is (10), or killed, and then resumed, equals the uninterrupted run:
/// whole checkpoints, best.json and the curve.
#[test]
fn resumed_run_equals_uninterrupted_run() {
    let sb = Sandbox::new();
    let full = sb.write("full.toml", &quick_with(20));
    let train = |out: &str, extra: &[&str]| {
        let mut a = vec!["train", full.to_str().unwrap(), "--out", out, "--quiet"];
        a.extend_from_slice(extra);
        let o = sb.rpb(&a);
        assert_eq!(code(&o), 0, "{out} {extra:?}: {}", stderr(&o));
    };
    train("straight", &[]);
    for stop in ["7", "10", "13"] {
        let out = format!("split{stop}");
        train(&out, &["--epochs", stop]);
        let early = checkpoint_without_time(&sb.path(&out).join("checkpoint.json"));
        assert_eq!(early["epoch"].to_string(), stop);
        train(&out, &["--resume"]);
        assert_same_run(&sb, "straight", &out);
    }
    let a = checkpoint_without_time(&sb.path("straight/checkpoint.json"));
    assert_eq!(a["epoch"], 20);

    // Killed (SIGKILL) part-way through a longer run, then resumed.
    let long = sb.write("long.toml", &quick_with(300));
    let o = sb.rpb(&["train", long.to_str().unwrap(), "--out", "long", "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mut child = Command::new(env!("CARGO_BIN_EXE_rpb"))
        .args([
            "train",
            long.to_str().unwrap(),
            "--out",
            "killed",
            "--quiet",
        ])
        .current_dir(sb.root())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Kill once a few checkpoints exist (the curve has rows up to epoch 15 at least).
    let curve = sb.path("killed/loss_curve.csv");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    while std::fs::read_to_string(&curve).map_or(0, |t| t.lines().count()) < 5 {
        assert!(std::time::Instant::now() < deadline, "no progress");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let at = checkpoint_without_time(&sb.path("killed/checkpoint.json"))["epoch"]
        .as_u64()
        .unwrap();
    assert!(at < 300, "the run ended before it was killed (epoch {at})");
    let o = sb.rpb(&[
        "train",
        long.to_str().unwrap(),
        "--out",
        "killed",
        "--resume",
        "--quiet",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_same_run(&sb, "long", "killed");
    eprintln!("killed at epoch {at} of 300, resumed: identical run");

    // A different config is refused on resume.
    let other = sb.write(
        "other.toml",
        &quick_with(20).replace("learning_rate = 2e-3", "learning_rate = 1e-3"),
    );
    let o = sb.rpb(&[
        "train",
        other.to_str().unwrap(),
        "--out",
        "split10",
        "--resume",
    ]);
    assert_eq!(code(&o), 2);
    assert!(stderr(&o).contains("config differs"), "{}", stderr(&o));
}

#[test]
fn checkpoint_round_trip_gives_identical_evaluation() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(5));
    assert_eq!(
        code(&sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"])),
        0
    );
    let ck = rpb::experiment::io::Checkpoint::load(&sb.path("runs/quick/best.json")).unwrap();
    ck.save(&sb.path("copy.json")).unwrap();
    let again = rpb::experiment::io::Checkpoint::load(&sb.path("copy.json")).unwrap();
    assert_eq!(ck, again);
    for (ckp, out) in [("runs/quick/best.json", "e1"), ("copy.json", "e2")] {
        let o = sb.rpb(&[
            "eval",
            "--checkpoint",
            ckp,
            "--out",
            out,
            "--scenarios",
            "6",
        ]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    assert_eq!(sb.read("e1/metrics.json"), sb.read("e2/metrics.json"));
    assert_eq!(
        sb.read("e1/trajectories.csv"),
        sb.read("e2/trajectories.csv")
    );
}

/// Runs `rpb train` on `config_text` and expects exit code 2 and every `needles` in stderr.
fn expect_config_error(config_text: &str, needles: &[&str]) {
    let sb = Sandbox::new();
    let cfg = sb.write("bad.toml", config_text);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    let err = stderr(&o);
    assert_eq!(code(&o), 2, "{err}");
    for n in needles {
        assert!(err.contains(n), "expected {n:?} in:\n{err}");
    }
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        !sb.path("runs").exists(),
        "a bad config must not create a run folder"
    );
}

#[test]
fn bad_configs_are_explained_with_file_line_and_column() {
    expect_config_error(
        "[plant]\nmas = 1.0\n",
        &["bad.toml:2:1", "unknown key `mas`", "did you mean `mass`?"],
    );
    expect_config_error(
        "[data]\nhorizon = \"long\"\n",
        &["bad.toml:2:11", "invalid type"],
    );
    expect_config_error(
        "[data]\nhorizon = 0\n",
        &["bad.toml:2:11", "data.horizon", "at least 1"],
    );
    expect_config_error(
        "[[loss.obstacles]]\ncenter = [0, 0]\ncov = [0.2, 0.0]\n",
        &["bad.toml:3:7", "loss.obstacles[0].cov", "> 0"],
    );
    expect_config_error(
        "[loss]\nmin_dist = 0\n",
        &["bad.toml:2:12", "loss.min_dist", "positive"],
    );
    expect_config_error(
        "[controller]\nmlp_hidden = [15, 0, 14]\n",
        &["bad.toml:2:14", "zero-width layer"],
    );
    expect_config_error(
        "[data]\ntrain = 4\n[training]\nbatch_size = 8\n",
        &["bad.toml:4:14", "larger than the training set"],
    );
    expect_config_error(
        "[data.reference]\nkind = \"box\"\nx = [0, 0.5]\ny = [2, 2]\nmin_separation = 1\n",
        &["bad.toml:5:18", "cannot be met"],
    );
    // Several problems at once.
    expect_config_error(
        "[data]\nhorizon = 0\n[loss]\nmin_dist = -1\n",
        &["2 problems", "data.horizon", "loss.min_dist"],
    );
}

#[test]
fn bad_files_and_arguments_exit_with_code_2() {
    let sb = Sandbox::new();
    let o = sb.rpb(&["train", "missing.toml"]);
    assert_refused(&o, "cannot read config missing.toml");
    let o = sb.rpb(&["eval", "--checkpoint", "nowhere"]);
    assert_refused(&o, "nowhere does not exist");
    let o = sb.rpb(&["compare", "nosuchrun"]);
    assert_refused(&o, "no run \"nosuchrun\"");
    let o = sb.rpb(&["train"]);
    assert_eq!(code(&o), 2, "clap usage errors are code 2");
    let o = sb.rpb(&["--threads", "0", "bench"]);
    assert_eq!(code(&o), 2);
    let o = sb.rpb(&["--help"]);
    assert_eq!(code(&o), 0);
    assert!(stdout(&o).contains("Exit codes"));
}

#[test]
fn checkpoints_that_are_damaged_or_do_not_fit_are_refused() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(0));
    assert_eq!(
        code(&sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"])),
        0
    );
    // Truncated.
    let text = sb.read("runs/quick/best.json");
    sb.write("cut.json", &text[..text.len() / 2]);
    let o = sb.rpb(&["eval", "--checkpoint", "cut.json"]);
    assert_refused(&o, "checkpoint cut.json: truncated at line 1");
    // Does not fit: a config for three robots.
    let three = quick_with(0)
        .replace(
            "initial_positions = [[-2.0, -2.0], [2.0, -2.0]]",
            "initial_positions = [[-2.0, -2.0], [0.0, -2.0], [2.0, -2.0]]",
        )
        .replace("[data]", "[plant]\nagents = 3\n\n[data]");
    let other = sb.write("other.toml", &three);
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "runs/quick",
        "--config",
        other.to_str().unwrap(),
    ]);
    assert_refused(&o, "does not fit the config");
    // Not a checkpoint at all.
    sb.write("x.json", "[1, 2, 3]");
    let o = sb.rpb(&["eval", "--checkpoint", "x.json"]);
    assert_refused(&o, "is not an rpb checkpoint");
}

#[test]
fn an_existing_run_is_kept_unless_forced() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(5));
    assert_eq!(
        code(&sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"])),
        0
    );
    let before = sb.read("runs/quick/checkpoint.json");
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("already exists") && stderr(&o).contains("--force"),
        "{}",
        stderr(&o)
    );
    assert_eq!(before, sb.read("runs/quick/checkpoint.json"));
    // A forced run with a bad config fails before touching the old run.
    let bad = sb.write(
        "bad.toml",
        "[data]\nhorizon = 0\n[experiment]\nname = \"quick\"\n",
    );
    assert_eq!(
        code(&sb.rpb(&["train", bad.to_str().unwrap(), "--force"])),
        2
    );
    assert_eq!(before, sb.read("runs/quick/checkpoint.json"));
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--force",
        "--quiet",
        "--seed",
        "9",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_ne!(before, sb.read("runs/quick/checkpoint.json"));
    assert!(!sb.path("runs/quick.staging").exists());
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--resume",
        "--out",
        "elsewhere",
    ]);
    assert_refused(&o, "cannot resume");
}

/// The data rows of loss_curve.csv: (epoch, best flag).
fn curve_epochs(text: &str) -> Vec<(u64, bool)> {
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    let best = header.iter().position(|c| *c == "best").unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            (cells[0].parse().unwrap(), cells[best] == "1")
        })
        .collect()
}

/// Every divergence branch of training that a config can reach stops with exit code 1 and
/// says which checkpoint is left, and that checkpoint, best.json and the curve are those of
/// the last good epoch. (The epoch-0 branch, which leaves nothing, is in tests/faults.rs.)
#[test]
fn divergence_stops_with_exit_1_and_keeps_the_last_good_checkpoint() {
    let sb = Sandbox::new();
    let epoch_of = |f: &str| {
        checkpoint_without_time(&sb.path(f))["epoch"]
            .as_u64()
            .unwrap()
    };
    // An absurd learning rate: the first update is finite but huge, the next batch loss NaN.
    // A plant family with absurd springs: the Adam update itself is not finite.
    for (name, text, branch) in [
        (
            "lr",
            quick_with(20).replace("learning_rate = 2e-3", "learning_rate = 1e300"),
            "the batch loss is NaN",
        ),
        (
            "family",
            format!(
                "{}\n[training.plant_family]\nk_change = [0, 3e5]\n",
                quick_with(20)
            ),
            "the Adam update of ren.X (learning rate 2e-3) is not finite",
        ),
    ] {
        let cfg = sb.write(&format!("{name}.toml"), &text);
        let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", name, "--quiet"]);
        assert_eq!(code(&o), 1, "{name}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(
            err.contains(&format!("training diverged in epoch 1: {branch}"))
                && err.contains(&format!(
                    "the last good checkpoint (epoch 0) is {name}/checkpoint.json"
                )),
            "{name}: {err}"
        );
        assert_eq!(epoch_of(&format!("{name}/checkpoint.json")), 0, "{name}");
        assert_eq!(epoch_of(&format!("{name}/best.json")), 0, "{name}");
        assert_eq!(
            curve_epochs(&sb.read(&format!("{name}/loss_curve.csv"))),
            vec![(0, true)],
            "{name}"
        );
        let ck =
            rpb::experiment::io::Checkpoint::load(&sb.path(&format!("{name}/checkpoint.json")))
                .expect("last good checkpoint");
        assert!(ck.controller.flat_params().iter().all(|x| x.is_finite()));
        assert!(
            sb.read(&format!("{name}/train.log"))
                .contains("diverged in epoch 1")
        );
    }
    // A divergence after several checkpoints: a run of 10 epochs whose checkpoint is then
    // made to diverge (finite but huge parameters) and resumed. What was there is kept.
    let cfg = sb.write("late.toml", &quick_with(20));
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--out",
        "late",
        "--epochs",
        "10",
        "--quiet",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mut ck: serde_json::Value = serde_json::from_str(&sb.read("late/checkpoint.json")).unwrap();
    for m in ["D22", "B2"] {
        for row in ck["controller"]["ren"]["params"][m].as_array_mut().unwrap() {
            for x in row.as_array_mut().unwrap() {
                *x = serde_json::json!(x.as_f64().unwrap() * 1e300);
            }
        }
    }
    sb.write("late/checkpoint.json", &ck.to_string());
    let before = (
        sb.read("late/checkpoint.json"),
        sb.read("late/best.json"),
        sb.read("late/loss_curve.csv"),
    );
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--out",
        "late",
        "--resume",
        "--quiet",
    ]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("training diverged in epoch 11: the batch loss is")
            && stderr(&o).contains("the last good checkpoint (epoch 10) is late/checkpoint.json"),
        "{}",
        stderr(&o)
    );
    let after = (
        sb.read("late/checkpoint.json"),
        sb.read("late/best.json"),
        sb.read("late/loss_curve.csv"),
    );
    assert_eq!(before, after, "the run's files changed");
    // The curve has a row for every epoch up to the last good one, none beyond.
    let epochs: Vec<u64> = curve_epochs(&after.2).iter().map(|e| e.0).collect();
    assert_eq!(epochs, (0..=10).collect::<Vec<u64>>());
}

#[test]
fn shipped_configs_are_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    // Every *.toml under configs/, subfolders (configs/mountain_variants/) included.
    let mut n = 0;
    let mut variants = 0;
    let mut folders = vec![dir.clone()];
    while let Some(d) = folders.pop() {
        for entry in std::fs::read_dir(&d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                folders.push(path);
            } else if path.extension().is_some_and(|e| e == "toml") {
                rpb::experiment::io::read_config(&path, &Default::default())
                    .unwrap_or_else(|e| panic!("{e}"));
                n += 1;
                variants += usize::from(path.parent() != Some(dir.as_path()));
            }
        }
    }
    assert!(
        n >= 5,
        "configs/ should hold the example and the paper's experiments"
    );
    assert!(variants >= 1, "configs/mountain_variants/ was not read");
    // The documented example is the defaults, apart from what it names explicitly.
    let ex =
        rpb::experiment::io::read_config(&dir.join("example.toml"), &Default::default()).unwrap();
    let dflt = rpb::experiment::config::Experiment::from_str("", "empty.toml", "example").unwrap();
    // The plant: physics and base gains.
    assert_eq!(ex.plant, dflt.plant);
    assert_eq!(ex.controller, dflt.controller);
    assert_eq!(ex.training, dflt.training);
}

/// The numbers of a robots trajectories.csv by (scenario, t, agent): px, py, vx, vy, ref_x,
/// ref_y, delta_x, delta_y.
fn trajectory_rows(text: &str) -> std::collections::HashMap<(usize, usize, usize), Vec<f64>> {
    text.lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let key = (
                c[0].parse().unwrap(),
                c[1].parse().unwrap(),
                c[3].parse().unwrap(),
            );
            (key, c[4..].iter().map(|v| v.parse().unwrap()).collect())
        })
        .collect()
}

#[test]
fn evaluation_on_a_mismatched_plant_reports_tracking_tails() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(5));
    assert_eq!(
        code(&sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"])),
        0
    );
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "runs/quick",
        "--mismatch",
        "mass=+10%,b2=-30%",
        "--out",
        "mm",
        "--scenarios",
        "5",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let mm: serde_json::Value = serde_json::from_str(&sb.read("mm/metrics.json")).unwrap();
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "runs/quick",
        "--out",
        "nom",
        "--scenarios",
        "5",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let nom: serde_json::Value = serde_json::from_str(&sb.read("nom/metrics.json")).unwrap();
    assert_ne!(
        mm["mean_loss"], nom["mean_loss"],
        "the true plant must differ from the model"
    );
    // The trajectories are those of the true plant driven by a controller that reconstructs
    // ŵ with the *nominal* model: recomputed here (ŵ_t − w_t = f_true(x_{t−1}) −
    // f_model(x_{t−1}) is checked on the rollout itself in src/core/rollout/tests.rs), they
    // match trajectories.csv to its 8 digits, while a controller fed the true plant as its
    // model (ŵ = w) is far off.
    let csv = trajectory_rows(&sb.read("mm/trajectories.csv"));
    let path = sb.path("runs/quick/best.json");
    let ck = rpb::experiment::io::Checkpoint::load(&path).unwrap();
    let exp = ck.experiment(&path).unwrap();
    let nominal = exp.plant.clone();
    let truth = nominal
        .with_parameters(&[("mass", 1.1), ("b2", 0.1 * (1.0 - 0.3))])
        .unwrap();
    let compiled = ck.controller.compile();
    let mut data = exp.data.clone();
    data.n_test = 5;
    let set = rpb::experiment::scenario::scenario_set(
        &data,
        exp.seed,
        rpb::experiment::scenario::SetKind::Test,
    )
    .unwrap();
    let deviation = |model: &rpb::core::plant::BuiltinPlant| {
        let cl = rpb::core::rollout::ClosedLoop {
            plant: &truth,
            model,
            controller: &compiled,
            loss: &exp.loss,
        };
        let (mut worst, mut rows) = (0.0f64, 0);
        for (s, sc) in set.iter().enumerate() {
            let mut tr = rpb::core::rollout::Trajectory::default();
            cl.simulate(sc, exp.data.eval_horizon, Some(&mut tr));
            for t in 0..tr.horizon {
                for a in 0..2 {
                    let row = &csv[&(s, t, a)];
                    let x = &tr.x_at(t)[4 * a..4 * a + 4];
                    let d = &tr.delta_at(t)[2 * a..2 * a + 2];
                    for (got, want) in row[..4].iter().zip(x).chain(row[6..].iter().zip(d)) {
                        worst = worst.max((got - want).abs() / (want.abs() + 1e-12));
                    }
                    rows += 1;
                }
            }
        }
        assert_eq!(rows, csv.len());
        worst
    };
    let with_nominal = deviation(&nominal);
    let with_truth = deviation(&truth);
    assert!(with_nominal < 1e-6, "{with_nominal:e}");
    assert!(
        with_truth > 1e-3,
        "a true-plant model should give other δ: {with_truth:e}"
    );
    // A small mismatch with a trained (small-gain) controller: tracking survives.
    assert!(mm["tail_tracking_error"].as_f64().unwrap() < 1e-3, "{mm}");
    for bad in ["mass", "mass=-200%", "inertia=2", "mass=abc"] {
        let o = sb.rpb(&["eval", "--checkpoint", "runs/quick", "--mismatch", bad]);
        assert_eq!(code(&o), 2, "{bad}: {}", stderr(&o));
        assert!(stderr(&o).contains("--mismatch"), "{}", stderr(&o));
    }
    // The same through the config.
    let with_tp = format!(
        "{}\n[true_plant]\nmass_change = 0.1\nb2 = 0.07\n",
        quick_with(0)
    );
    let e = rpb::experiment::config::Experiment::from_str(&with_tp, "tp.toml", "tp").unwrap();
    let tp = e.true_plant.unwrap().as_robots().unwrap().physics();
    assert!(
        (tp.mass - 1.1).abs() < 1e-12 && (tp.b2 - 0.07).abs() < 1e-12 && !e.train_on_true_plant
    );
    let both = format!(
        "{}\n[true_plant]\nmass = 1.2\nmass_change = 0.1\n",
        quick_with(0)
    );
    let err = rpb::experiment::config::Experiment::from_str(&both, "tp.toml", "tp")
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("true_plant.mass_change: given together with true_plant.mass"),
        "{err}"
    );
}

#[test]
fn checkpoints_of_format_version_1_are_upgraded() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(0));
    assert_eq!(
        code(&sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"])),
        0
    );
    let mut v: serde_json::Value = serde_json::from_str(&sb.read("runs/quick/best.json")).unwrap();
    // Version 1 had an untagged (always contractive) REN.
    v["version"] = 1.into();
    v["controller"]["ren"]
        .as_object_mut()
        .unwrap()
        .remove("kind");
    sb.write("v1.json", &v.to_string());
    let new = rpb::experiment::io::Checkpoint::load(&sb.path("runs/quick/best.json")).unwrap();
    let old = rpb::experiment::io::Checkpoint::load(&sb.path("v1.json")).unwrap();
    assert_eq!(old.controller, new.controller);
    assert_eq!(old.version, rpb::experiment::io::CHECKPOINT_VERSION);
}

/// `rpb certify` on a committed checkpoint with small searches, writing into the sandbox;
/// returns the output and the certificate.
fn certify_run(sb: &Sandbox, run: &str, extra: &[&str]) -> (Output, serde_json::Value) {
    let ckpt = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("results")
        .join(run)
        .join("best.json");
    let out = sb.path(&format!(
        "cert_{}.json",
        extra.join("_").replace(['=', '%', '+', '-'], "")
    ));
    let mut args = vec![
        "certify",
        ckpt.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--horizon",
        "10",
        "--plant-horizon",
        "100",
        "--restarts",
        "2",
    ];
    args.extend_from_slice(extra);
    let o = sb.rpb(&args);
    assert_eq!(code(&o), 0, "{extra:?}: {}", stderr(&o));
    let cert = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    (o, cert)
}

/// The end-to-end certify promises of README.md: certificate.json's fields, every number
/// with its kind, the verdicts, --plant-gain and --mismatch-gain, and bad input refused.
#[test]
fn certify_reports_bounds_estimates_and_verdicts_end_to_end() {
    let sb = Sandbox::new();
    let val = |c: &serde_json::Value, k: &str| c[k]["value"].as_f64();
    let kind = |c: &serde_json::Value, k: &str| c[k]["kind"].as_str().unwrap().to_string();
    // A drag mismatch on the certified controller: certified, with its true margin.
    let (o, c) = certify_run(&sb, "mountain_certified", &["--mismatch", "b2=+30%"]);
    assert_eq!(c["format"], "rpb-certificate");
    assert_eq!(c["theorem2_verdict"], "certified", "{c:#}");
    assert_eq!(c["theorem2_holds"], true);
    assert_eq!(kind(&c, "plant_gain"), "bound");
    assert_eq!(c["plant_gain_scope"], "true_plant");
    let af = val(&c, "plant_gain").unwrap();
    assert!((27.58..27.9).contains(&af), "{af}");
    assert!(val(&c, "plant_gain_estimate").unwrap() <= af);
    assert_eq!(kind(&c, "plant_gain_estimate"), "estimate");
    assert_eq!(kind(&c, "mismatch_gain"), "exact");
    assert!((val(&c, "mismatch_gain").unwrap() - 0.0015).abs() < 1e-15);
    let am = val(&c, "m_gain").unwrap();
    assert_eq!(kind(&c, "m_gain"), "bound");
    assert!((9.8..9.9).contains(&am), "α(M) {am}");
    assert!(val(&c, "m2_lipschitz").unwrap() < 0.05);
    assert!(val(&c, "m2_lipschitz_all_inputs").unwrap() > 0.5);
    let limit = val(&c, "theorem2_limit").unwrap();
    assert!((limit - 1.0 / (0.0015 * (af + 1.0))).abs() < 1e-9);
    assert!((c["theorem2_margin"].as_f64().unwrap() - (limit - am)).abs() < 1e-9);
    assert_eq!(c["lmi"]["status"], "holds");
    assert!(c["plant_gain_solver"]["seconds"].as_f64().unwrap() > 0.0);
    let text = stdout(&o);
    assert!(text.contains("certified (margin"), "{text}");
    assert!(text.contains("27.7") && text.contains("bound"), "{text}");
    // A mass mismatch: α_Δ unbounded, null with the reason.
    let (_, c) = certify_run(&sb, "mountain_certified", &["--mismatch", "mass=+30%"]);
    assert_eq!(c["theorem2_verdict"], "not_applicable");
    assert_eq!(c["theorem2_holds"], false);
    assert!(c["mismatch_gain"]["value"].is_null());
    assert!(
        c["mismatch_gain"]["how"]
            .as_str()
            .unwrap()
            .contains("unbounded")
    );
    // Given gains count as bounds; a given α(Fˣ) below the estimate does not.
    let given = ["--plant-gain", "27.8", "--mismatch-gain", "0.0015"];
    let (_, c) = certify_run(&sb, "mountain_certified", &given);
    assert_eq!(kind(&c, "plant_gain"), "given");
    assert_eq!(kind(&c, "mismatch_gain"), "given");
    assert_eq!(c["plant_gain_scope"], "given");
    assert_eq!(c["theorem2_verdict"], "certified");
    let low = ["--plant-gain", "1", "--mismatch-gain", "0.0015"];
    let (_, c) = certify_run(&sb, "mountain_certified", &low);
    assert_eq!(kind(&c, "plant_gain"), "estimate");
    assert_eq!(c["theorem2_verdict"], "holds_with_estimates");
    // --mismatch-gain alone: α(Fˣ) is the model's, not the (unknown) true plant's.
    let (_, c) = certify_run(&sb, "mountain_certified", &["--mismatch-gain", "0.0015"]);
    assert_eq!(c["plant_gain_scope"], "model");
    assert_eq!(c["theorem2_verdict"], "holds_with_estimates");
    // A large mismatch gain: the condition fails, with a negative margin.
    let (o, c) = certify_run(&sb, "mountain_certified", &["--mismatch-gain", "0.01"]);
    assert_eq!(c["theorem2_verdict"], "fails");
    assert!(c["theorem2_margin"].as_f64().unwrap() < 0.0);
    assert!(stdout(&o).contains("fails"));
    // An absurd true plant: nothing becomes a gain of 0.
    let (_, c) = certify_run(&sb, "mountain_certified", &["--mismatch", "k=1e308"]);
    assert_eq!(c["theorem2_verdict"], "not_applicable");
    for k in ["plant_gain", "plant_gain_estimate", "mismatch_gain"] {
        assert!(c[k]["value"].is_null(), "{k}: {}", c[k]);
        assert_eq!(kind(&c, k), "not_available");
    }
    // The paper's contractive controller: no certified α(M), no verdict.
    let (_, c) = certify_run(&sb, "mountain", &[]);
    assert!(c["m_gain"]["value"].is_null());
    assert_eq!(kind(&c, "m_gain_estimate"), "estimate");
    assert_eq!(c["theorem2_verdict"], "not_applicable");
    assert_eq!(c["plant_gain_scope"], "model");
    // A foreign file at the output path is refused (before anything is computed).
    sb.write("foreign.json", "{\"mine\": true}");
    let ckpt = Path::new(env!("CARGO_MANIFEST_DIR")).join("results/mountain_certified/best.json");
    let o = sb.rpb(&["certify", ckpt.to_str().unwrap(), "--out", "foreign.json"]);
    assert_refused(&o, "not a certificate written by rpb");
    assert_eq!(sb.read("foreign.json"), "{\"mine\": true}");
    // Bad input: exit 2 with the flag named, nothing run.
    let ck = ckpt.to_str().unwrap();
    for (args, needle) in [
        (vec!["--plant-horizon", "0"], "--plant-horizon"),
        (vec!["--plant-gain", "-1"], "--plant-gain"),
        (vec!["--mismatch-gain", "nan"], "--mismatch-gain"),
        (vec!["--mismatch", "inertia=2"], "--mismatch"),
        (
            vec!["--mismatch", "b2=+30%", "--mismatch-gain", "0.1"],
            "cannot be used with",
        ),
    ] {
        let mut all = vec!["certify", ck, "--out", "never.json"];
        all.extend(args);
        let o = sb.rpb(&all);
        assert_refused(&o, needle);
        assert!(!sb.path("never.json").exists());
    }
}

/// A shipped experiment of a plant other than the robots, made small enough for a test.
fn small(config: &str) -> String {
    let s = config
        .replace("train = 200", "train = 20")
        .replace("validation = 50", "validation = 5")
        .replace("test = 500", "test = 6")
        .replace("epochs = 300", "epochs = 3")
        .replace("eval_horizon = 1200", "eval_horizon = 400");
    assert_ne!(s, config, "the shipped config changed: update small()");
    s
}

#[test]
fn linear_and_pendulum_plants_train_evaluate_compare_certify_and_plot() {
    for (name, text, mismatch, foreign) in [
        ("linear", LINEAR, "B[2][0]=+10%", "mass=+10%"),
        ("pendulum", PENDULUM, "length=-10%", "b2=+10%"),
    ] {
        let sb = Sandbox::new();
        let cfg = sb.write(&format!("{name}.toml"), &small(text));
        let cfg = cfg.to_str().unwrap();
        let o = sb.rpb(&["train", cfg, "--quiet"]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        let run = format!("runs/{name}");
        let o = sb.rpb(&["eval", "--checkpoint", &run]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        let metrics: serde_json::Value =
            serde_json::from_str(&sb.read(&format!("{run}/eval/metrics.json"))).unwrap();
        for absent in [
            "robot_collisions",
            "obstacle_intrusions",
            "min_robot_distance",
            "mean_path_length",
        ] {
            assert!(
                metrics.get(absent).is_none(),
                "{name}: {absent} in {metrics}"
            );
        }
        assert!(metrics["limit_violations"].is_u64(), "{name}: {metrics}");
        assert!(
            metrics["extended_tracking_error"].as_f64().unwrap() < 1e-3,
            "{name}: {metrics}"
        );
        assert!(!stdout(&o).contains("robot_collisions"));
        let traj = sb.read(&format!("{run}/eval/trajectories.csv"));
        assert!(
            traj.starts_with("scenario,t,time,channel,name,unit,output,ref,delta\n"),
            "{name}"
        );
        assert!(
            sb.read(&format!("{run}/eval/states.csv"))
                .starts_with("scenario,t,time,state,name,unit,value\n")
        );
        assert!(
            sb.read(&format!("{run}/eval/limits.csv"))
                .starts_with("state,name,unit,min,max\n")
        );
        assert!(!sb.path(&format!("{run}/eval/obstacles.csv")).exists());
        // Model mismatch by named constants of the kind; another kind's constant is refused.
        let o = sb.rpb(&[
            "eval",
            "--checkpoint",
            &run,
            "--mismatch",
            mismatch,
            "--out",
            "mm",
        ]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        let o = sb.rpb(&[
            "eval",
            "--checkpoint",
            &run,
            "--mismatch",
            foreign,
            "--out",
            "mm2",
        ]);
        assert_refused(&o, &format!("unknown constant of the {name} plant"));
        let o = sb.rpb(&["compare", &run, "--out", "cmp"]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        let md = sb.read("cmp/compare.md");
        assert!(
            md.contains("| limit violations (steps) |") && !md.contains("robot collisions"),
            "{md}"
        );
        let o = sb.rpb(&["plot", "cmp"]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        assert!(sb.path("cmp/compare.svg").is_file() && sb.path("cmp/delta.svg").is_file());
        let o = sb.rpb(&["plot", &run]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        for f in ["states.svg", "outputs.svg", "delta.svg"] {
            assert!(sb.path(&format!("{run}/{f}")).is_file(), "{f}");
        }
        let o = sb.rpb(&["certify", &run, "--horizon", "10", "--restarts", "1"]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
    }
}

#[test]
fn bad_plants_of_the_new_kinds_are_explained_with_file_line_and_column() {
    expect_config_error(
        &LINEAR.replace(
            "gains = \"lqr\"",
            "gains = \"explicit\"\nk_p = [[0.0, 0.0, 0.0, 0.0]]\nk_i = [[0.0]]",
        ),
        &[
            "bad.toml:",
            "base_controller.k_p: the base loop is not Schur stable",
            "help:",
        ],
    );
    expect_config_error(
        "[plant]\nkind = \"linear\"\nA = [[1.0, 0.1], [0.0, 1.0]]\nB = [[0.1]]\nC = [[1.0, 0.0]]\n",
        &[
            "bad.toml:4:5: plant.B: is 1 × 1",
            "expected the input matrix B",
        ],
    );
    expect_config_error(
        &PENDULUM.replace("kind = \"pendulum\"", "kind = \"pendulum\"\nagents = 3"),
        &["plant.agents: is a key of kind robots, not of kind pendulum"],
    );
}

/// The rows of a two-column `metric,value` CSV that have a value (an undefined statistic
/// has an empty cell).
fn metric_rows(text: &str) -> Vec<(String, f64)> {
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("metric,value"));
    lines
        .filter_map(|l| {
            let (k, v) = l.split_once(',').unwrap();
            (!v.is_empty()).then(|| (k.to_string(), v.parse().unwrap()))
        })
        .collect()
}

/// What README.md promises of `eval` (--horizon, --trajectories, metrics.csv, obstacles.csv,
/// settled_fraction), `compare` (compare.md, --mismatch), `plot` and `bench` through the
/// command line, and exit code 1 on an I/O error.
#[test]
fn eval_compare_plot_and_bench_write_what_the_readme_promises() {
    let sb = Sandbox::new();
    // A settling tolerance at which some of the scenarios settle within 70 steps.
    let cfg = sb.write(
        "quick.toml",
        &quick_with(5).replace("horizon = 60\n", "horizon = 60\ntarget_tolerance = 0.03\n"),
    );
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "runs/quick",
        "--scenarios",
        "8",
        "--horizon",
        "70",
        "--trajectories",
        "8",
        "--out",
        "ev",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let m: serde_json::Value = serde_json::from_str(&sb.read("ev/metrics.json")).unwrap();
    assert_eq!(m["eval_horizon"], 70);
    assert_eq!(m["scenarios"], 8);
    // metrics.csv holds exactly metrics.json, key by key.
    // (Every number; the controller's `variant` is a label, not a metric.)
    assert_eq!(m["variant"], "rpb");
    let json: std::collections::BTreeMap<String, f64> = m
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.as_str() != "variant")
        .map(|(k, v)| (k.clone(), v.as_f64().unwrap()))
        .collect();
    let rows = metric_rows(&sb.read("ev/metrics.csv"));
    assert_eq!(rows.len(), json.len(), "{rows:?}");
    assert_eq!(
        rows.into_iter()
            .collect::<std::collections::BTreeMap<_, _>>(),
        json
    );
    // trajectories.csv: 8 scenarios × 70 steps × 2 robots.
    let traj = sb.read("ev/trajectories.csv");
    assert_eq!(traj.lines().count(), 1 + 8 * 70 * 2);
    // settled_fraction and mean_settling_time recomputed from the trajectories: a scenario is
    // settled from the first step after which its largest robot-to-target distance stays
    // within the tolerance.
    let rows = trajectory_rows(&traj);
    let (mut settled, mut time) = (0, 0.0);
    for s in 0..8 {
        let err = |t: usize| {
            (0..2)
                .map(|a| {
                    let r = &rows[&(s, t, a)];
                    ((r[0] - r[4]).powi(2) + (r[1] - r[5]).powi(2)).sqrt()
                })
                .fold(0.0, f64::max)
        };
        if let Some(first) = (0..70).rev().take_while(|&t| err(t) <= 0.03).last() {
            settled += 1;
            time += first as f64 * 0.05;
        }
    }
    assert!(0 < settled && settled < 8, "{settled} of 8 settled");
    assert_eq!(
        m["settled_fraction"].as_f64().unwrap(),
        settled as f64 / 8.0
    );
    let mean = m["mean_settling_time"].as_f64().unwrap();
    assert!((mean - time / settled as f64).abs() < 1e-9, "{mean}");
    // obstacles.csv: the config's four obstacles with the default covariance.
    let obstacles = sb.read("ev/obstacles.csv");
    let mut lines = obstacles.lines();
    assert_eq!(lines.next(), Some("center_x,center_y,cov_x,cov_y,radius"));
    let got: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let centers = [-2.5, 2.5, -1.5, 1.5];
    assert_eq!(got.len(), 4);
    for (row, cx) in got.iter().zip(centers) {
        assert_eq!(&row[..4], &[cx, 0.0, 0.2, 0.2]);
        assert!(row[4] > 0.0 && row[4].is_finite());
    }

    // compare: compare.md is the table of the metrics files; --mismatch changes the plant.
    for (out, extra) in [("cmp", None), ("cmp_mm", Some("b2=+30%"))] {
        let mut args = vec!["compare", "runs/quick", "--scenarios", "4", "--out", out];
        if let Some(spec) = extra {
            args.extend(["--mismatch", spec]);
        }
        let o = sb.rpb(&args);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
        let md = sb.read(&format!("{out}/compare.md"));
        assert!(stdout(&o).starts_with(md.trim_end()), "{}", stdout(&o));
        assert!(md.contains("| metric | base | quick |"), "{md}");
        let metrics = |who: &str| -> serde_json::Value {
            serde_json::from_str(&sb.read(&format!("{out}/metrics_{who}.json"))).unwrap()
        };
        let (base, quick) = (metrics("base"), metrics("quick"));
        for (label, key) in [
            ("robot collisions", "robot_collisions"),
            ("obstacle intrusions", "obstacle_intrusions"),
        ] {
            let line = format!("| {label} | {} | {} |", base[key], quick[key]);
            assert!(md.contains(&line), "{line} not in\n{md}");
        }
        assert!(md.contains("4 scenarios"), "{md}");
    }
    let metrics = |f: &str| -> serde_json::Value { serde_json::from_str(&sb.read(f)).unwrap() };
    for who in ["base", "quick"] {
        let (a, b) = (
            metrics(&format!("cmp/metrics_{who}.json")),
            metrics(&format!("cmp_mm/metrics_{who}.json")),
        );
        assert_ne!(a["mean_loss"], b["mean_loss"], "{who}: --mismatch ignored");
        assert!(b["tail_tracking_error"].is_f64(), "{b}");
    }

    // plot: SVG figures of the run and of the comparison.
    for dir in ["runs/quick", "cmp"] {
        let o = sb.rpb(&["plot", dir]);
        assert_eq!(code(&o), 0, "{dir}: {}", stderr(&o));
        let svgs: Vec<PathBuf> = std::fs::read_dir(sb.path(dir))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "svg"))
            .collect();
        assert!(!svgs.is_empty(), "{dir}: no SVG written");
        for p in &svgs {
            let text = std::fs::read_to_string(p).unwrap();
            assert!(
                text.contains("<svg") && text.trim_end().ends_with("</svg>"),
                "{p:?}"
            );
        }
    }
    assert!(sb.path("runs/quick/loss_curve.svg").is_file());

    // bench: every case with a finite positive median.
    let o = sb.rpb(&[
        "--threads",
        "1",
        "bench",
        cfg.to_str().unwrap(),
        "--out",
        "b",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // The build of the kernels it ran, in the report and in every row.
    let kernels = rpb::core::lanes::Kernels::process_default().name();
    assert!(
        stdout(&o).contains(&format!("kernels: {kernels} (")),
        "{}",
        stdout(&o)
    );
    let bench = sb.read("b/bench.csv");
    let mut lines = bench.lines();
    assert_eq!(
        lines.next(),
        Some(
            "case,threads,median_s,min_s,max_s,repeats,rollouts_per_s,counted_gflop_per_s,kernels"
        )
    );
    let cases: Vec<String> = lines.map(str::to_string).collect();
    // One thread: the epoch once (not again "at all threads", which is the same one).
    assert_eq!(cases.len(), 11, "{bench}");
    assert_eq!(
        cases
            .iter()
            .filter(|c| c.starts_with("\"epoch: 20 rollouts, batch 5\","))
            .count(),
        1,
        "{bench}"
    );
    assert!(cases[5].contains("a disturbance every step"), "{bench}");
    // The multiply-add probe, on one thread, with a rate and no rollouts.
    assert!(
        cases[6].starts_with("multiply-add probe (12 chains of full vectors),1,"),
        "{bench}"
    );
    assert_eq!(cases[6].rsplit(',').nth(2), Some(""), "{bench}");
    // The training step and the one-thread epoch again with the reference-aware M1.
    assert!(
        cases[7].starts_with("\"training step, batch 5, reference-aware M1\""),
        "{bench}"
    );
    assert!(cases[8].contains(", reference-aware M1\",1,"), "{bench}");
    for (case, want) in cases.iter().zip([
        "forward rollout",
        "rollout + gradient",
        "lockstep 8 + gradients",
        "\"training step, batch 5\"",
        "\"epoch",
        "\"epoch",
        "multiply-add probe",
        "\"training step, batch 5, reference-aware M1\"",
        "\"epoch",
    ]) {
        assert!(case.starts_with(want), "{case}");
        assert_eq!(case.rsplit(',').next(), Some(kernels), "{case}");
        let median: f64 = case.rsplit(',').nth(6).unwrap().parse().unwrap();
        assert!(median > 0.0 && median.is_finite(), "{case}");
        // A counted GFLOP/s figure for every case with gradients, none for the forward one.
        let gflops = case.rsplit(',').nth(1).unwrap();
        if want == "forward rollout" {
            assert_eq!(gflops, "", "{case}");
        } else {
            let g: f64 = gflops.parse().unwrap();
            assert!(g > 0.0 && g.is_finite(), "{case}");
        }
    }
    // Last, a step beside its serial parts (what the scaling model starts from), timed
    // without a throughput, and the model's lines in the report: batch 5 is blocks of 4 and 1.
    assert!(
        cases[9].starts_with("\"training step, batch 5, beside its serial parts\",1,"),
        "{bench}"
    );
    assert!(
        cases[10].starts_with("\"serial parts of a training step, batch 5\",1,"),
        "{bench}"
    );
    let serial: f64 = cases[10].rsplit(',').nth(6).unwrap().parse().unwrap();
    let step: f64 = cases[9].rsplit(',').nth(6).unwrap().parse().unwrap();
    assert!(serial > 0.0 && serial < step, "{bench}");
    let report = stdout(&o);
    assert!(
        report.contains(
            "parallel units per step: 2 (the lockstep blocks of a batch of 5: widths 4, 1)"
        ),
        "{report}"
    );
    assert!(
        report.contains("scaling model (an estimate, not a measurement)"),
        "{report}"
    );
    // What the hypervisor took from the machine meanwhile (Linux counts it).
    if cfg!(target_os = "linux") {
        assert!(
            report.contains("% of the time this machine's CPUs had work went to others"),
            "{report}"
        );
    }
    // The probe's roof and the disturbed epoch's ceiling, labelled as a model.
    assert!(
        report.contains("multiply-add roof: the probe reaches "),
        "{report}"
    );
    assert!(
        report.contains("ceiling of that epoch (a model, not a measurement)"),
        "{report}"
    );

    // An I/O error (a folder that cannot be created) is exit code 1, not bad input.
    let o = sb.rpb(&[
        "eval",
        "--checkpoint",
        "runs/quick",
        "--scenarios",
        "2",
        "--out",
        "/proc/rpb-cannot-write-here",
    ]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(stderr(&o).contains("/proc/"), "{}", stderr(&o));
}

/// `nan` and `inf` in a config are refused with file:line:column, the offending line and a
/// hint, like every other config error.
#[test]
fn non_finite_numbers_in_a_config_are_refused_with_the_line_and_a_hint() {
    for (text, at) in [
        ("[training]\nlearning_rate = nan\n", "bad.toml:2:17"),
        ("[plant]\nmass = inf\n", "bad.toml:2:8"),
        ("[loss]\nq = -inf\n", "bad.toml:2:5"),
    ] {
        let line = text.lines().nth(1).unwrap();
        expect_config_error(text, &[at, line, "help:"]);
    }
    // Every error shows its line of the file and a help line.
    expect_config_error(
        "[data]\nhorizon = 0\n",
        &["bad.toml:2:11", "horizon = 0", "help:"],
    );
}

/// `Checkpoint::load` refuses what it cannot use: a non-finite parameter (`1e999` reads as
/// infinity), an Adam state of the wrong length.
#[test]
fn checkpoints_with_non_finite_parameters_or_a_wrong_adam_length_are_refused() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(0));
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let good: serde_json::Value =
        serde_json::from_str(&sb.read("runs/quick/checkpoint.json")).unwrap();
    let load = |name: &str, v: &serde_json::Value| {
        let p = sb.write(name, &v.to_string());
        rpb::experiment::io::Checkpoint::load(&p)
    };
    assert!(load("good.json", &good).is_ok());
    let text = good.to_string();
    let first_x = "\"X\":[[";
    let at = text.find(first_x).unwrap() + first_x.len();
    let end = at + text[at..].find([',', ']']).unwrap();
    let inf = format!("{}1e999{}", &text[..at], &text[end..]);
    let p = sb.write("inf.json", &inf);
    let e = rpb::experiment::io::Checkpoint::load(&p).unwrap_err();
    assert_eq!(e.exit_code(), 2, "{e}");
    let mut short = good.clone();
    short["adam"]["m"].as_array_mut().unwrap().pop();
    let e = load("short.json", &short).unwrap_err();
    assert_eq!(e.exit_code(), 2);
    assert!(e.to_string().contains("short.json"), "{e}");
    let o = sb.rpb(&["eval", "--checkpoint", "short.json"]);
    assert_refused(&o, "short.json");
    let o = sb.rpb(&["eval", "--checkpoint", "inf.json"]);
    assert_refused(&o, "inf.json");
}

/// `true_plant.train = true` trains against the true plant: another run than on the model
/// (which a `[true_plant]` alone does not change), and not the run of a model that *is* that
/// plant (the controller keeps the nominal model).
#[test]
fn true_plant_train_trains_against_the_true_plant() {
    let sb = Sandbox::new();
    let run = |name: &str, text: &str| {
        let cfg = sb.write(&format!("{name}.toml"), text);
        let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--out", name, "--quiet"]);
        assert_eq!(code(&o), 0, "{name}: {}", stderr(&o));
        checkpoint_without_time(&sb.path(name).join("checkpoint.json"))["controller"].clone()
    };
    let base = quick_with(5);
    let nominal = run("nominal", &base);
    let seen = run("seen", &format!("{base}\n[true_plant]\nmass = 1.5\n"));
    let trained = run(
        "trained",
        &format!("{base}\n[true_plant]\nmass = 1.5\ntrain = true\n"),
    );
    let heavy = run("heavy", &format!("{base}\n[plant]\nmass = 1.5\n"));
    assert_eq!(
        nominal, seen,
        "a true plant that is not trained on changes nothing"
    );
    assert_ne!(nominal, trained, "true_plant.train = true was ignored");
    assert_ne!(heavy, trained, "the model must stay the nominal one");
    assert!(sb.read("trained/config.toml").contains("train = true"));
}

/// Issue 23, item 7: an input that is not a regular file of bounded size (a device, a FIFO,
/// a file above the cap) is refused at once with exit 2 and a message naming it — before
/// this, `eval /dev/zero` read until the kernel killed it and a FIFO hung for ever.
#[test]
fn inputs_are_regular_files_of_bounded_size() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let fifo = sb.path("pipe");
    let made = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap();
    assert!(made.success(), "mkfifo");
    let fifo = fifo.to_str().unwrap();
    for (args, needle) in [
        (
            vec!["eval", "/dev/zero"],
            "/dev/zero: cannot read: it is a device",
        ),
        (
            vec!["eval", fifo],
            "it is a FIFO (named pipe), not a regular file",
        ),
        (
            vec!["train", fifo],
            "it is a FIFO (named pipe), not a regular file",
        ),
        (
            vec!["compare", fifo],
            "it is a FIFO (named pipe), not a regular file",
        ),
    ] {
        let start = std::time::Instant::now();
        let o = sb.rpb(&args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{args:?}: {}", stderr(&o));
        assert!(
            start.elapsed().as_secs() < 60,
            "{args:?} took {:?}",
            start.elapsed()
        );
    }
    // Above the cap (lowered here to 100 bytes): refused, with the way to raise it.
    let o = sb
        .command(&["train", cfg.to_str().unwrap(), "--quiet"])
        .env("RPB_MAX_INPUT_BYTES", "100")
        .output()
        .unwrap();
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("more than the 100 rpb reads"),
        "{}",
        stderr(&o)
    );
    assert!(stderr(&o).contains("RPB_MAX_INPUT_BYTES"), "{}", stderr(&o));
    assert!(!sb.path("runs").exists());
}

/// Issue 23, item 12: a run whose loss explodes (learning rate 1e50) is divergence, not a
/// result: it stops at the first epoch whose loss exceeds 10⁶ × the best validation loss,
/// exits 1 naming the epoch, and keeps its last good checkpoint and best.json (epoch 0).
#[test]
fn an_exploding_loss_stops_training_with_exit_1() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(5));
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--quiet",
        "--set",
        "training.learning_rate=1e50",
    ]);
    let err = stderr(&o);
    assert_eq!(code(&o), 1, "{err}");
    assert!(err.contains("diverged"), "{err}");
    assert!(
        err.contains("more than 1e6 × the best") || err.contains("not finite"),
        "{err}"
    );
    let best: serde_json::Value = serde_json::from_str(&sb.read("runs/quick/best.json")).unwrap();
    assert_eq!(best["epoch"], 0, "best.json is the untrained controller's");
    assert!(
        sb.read("runs/quick/train.log")
            .contains("diverged in epoch")
    );
}

/// Issue 23, item 8: `..` in `--out` names the same folder as without it — before, `train
/// --out a/run1/../run1 --force` failed with "cannot flush folder …/run1/.." and left the
/// run renamed aside.
#[test]
fn dot_dot_in_out_is_the_folder_it_names() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let cfg = cfg.to_str().unwrap();
    sb.ok(&["train", cfg, "--quiet", "--out", "a/run1"]);
    sb.ok(&[
        "train",
        cfg,
        "--quiet",
        "--out",
        "a/run1/../run1",
        "--force",
    ]);
    sb.ok(&[
        "eval",
        "a/./run1/../run1",
        "--scenarios",
        "2",
        "--out",
        "a/run1/../run1/eval",
    ]);
    let names: Vec<String> = std::fs::read_dir(sb.path("a"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !n.ends_with(".rpb-lock"))
        .collect();
    assert_eq!(names, ["run1"], "only the run is left in a/");
    assert!(sb.path("a/run1/best.json").is_file());
    assert!(sb.path("a/run1/eval/metrics.json").is_file());
}

/// Issue 23, item 11: an output inside another run's folder is refused (only the run's own
/// `eval/` goes there) — before, `train --out RUN/eval` was accepted and RUN could then be
/// neither resumed nor replaced.
#[test]
fn outputs_do_not_nest_inside_runs() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let cfg = cfg.to_str().unwrap();
    sb.ok(&["train", cfg, "--quiet", "--out", "run"]);
    for args in [
        vec!["train", cfg, "--quiet", "--out", "run/eval"],
        vec!["train", cfg, "--quiet", "--out", "run/inner"],
        vec!["eval", "run", "--scenarios", "2", "--out", "run/other"],
        vec!["compare", "run", "--scenarios", "2", "--out", "run/cmp"],
    ] {
        let o = sb.rpb(&args);
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("is inside run, a run written by rpb"),
            "{}",
            stderr(&o)
        );
    }
    sb.ok(&["eval", "run", "--scenarios", "2"]);
    sb.ok(&[
        "train", cfg, "--quiet", "--out", "run", "--resume", "--epochs", "2",
    ]);
    sb.ok(&["train", cfg, "--quiet", "--out", "run", "--force"]);
}

/// Issue 23, item 9: keys that the given kind would ignore, and an extended horizon below the
/// training horizon (which the metrics silently replaced), are errors at file:line:column —
/// before, each trained with exit 0 and recorded the key in config.toml.
#[test]
fn keys_without_effect_are_errors() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let cfg = cfg.to_str().unwrap();
    for (set, needle) in [
        (
            "data.reference.targets=[[0.0,0.0],[1.0,1.0]]",
            "data.reference.targets: belongs to kind = \"fixed\" of the robots, not to kind = \"box\"",
        ),
        (
            "data.reference.value=[1.0]",
            "data.reference.value: belongs to kind = \"fixed\" of the other plants",
        ),
        (
            "data.eval_horizon=10",
            "data.eval_horizon: is 10, below data.horizon = 60",
        ),
    ] {
        let o = sb.rpb(&["train", cfg, "--quiet", "--set", set]);
        assert_eq!(code(&o), 2, "{set}: {}", stderr(&o));
        assert!(stderr(&o).contains(needle), "{set}: {}", stderr(&o));
    }
    // configs/mountain_waypoints.toml switches at random (switch_range): with switch =
    // "steps", its switch_range would be ignored.
    let w = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/mountain_waypoints.toml");
    let o = sb.rpb(&[
        "train",
        w.to_str().unwrap(),
        "--quiet",
        "--set",
        "data.reference.switch=\"steps\"",
        "--set",
        "data.reference.switch_steps=[100]",
    ]);
    let err = stderr(&o);
    assert_eq!(code(&o), 2, "{err}");
    assert!(
        err.contains("switch_range: belongs to switch = \"random\", not to switch = \"steps\""),
        "{err}"
    );
}

/// Issue 23, item 5: a hidden folder that only looks like rpb's staging folder (a copied
/// marker and an empty seal, a user's file, no checkpoint) is never promoted over a run —
/// before, even a read-only `eval` deleted the run and moved the fake folder in.
#[test]
fn a_forged_staging_folder_is_left_alone() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    sb.ok(&["train", cfg.to_str().unwrap(), "--quiet", "--out", "run"]);
    let best = sb.read("run/best.json");
    let fake = ".run.rpb-staging-12345-678";
    sb.write(&format!("{fake}/.rpb-output"), &sb.read("run/.rpb-output"));
    sb.write(&format!("{fake}/.rpb-sealed"), "");
    sb.write(&format!("{fake}/notes.txt"), "mine\n");
    let o = sb.rpb(&["eval", "run", "--scenarios", "2"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("it was left alone"), "{}", stderr(&o));
    assert_eq!(sb.read("run/best.json"), best, "the run is intact");
    assert!(!sb.path("run/notes.txt").exists());
    assert_eq!(sb.read(&format!("{fake}/notes.txt")), "mine\n");
    // A checkpoint alone does not make it rpb's output either when a user's file is in it.
    sb.write(
        &format!("{fake}/checkpoint.json"),
        &sb.read("run/checkpoint.json"),
    );
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--quiet",
        "--out",
        "run",
        "--force",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(sb.read(&format!("{fake}/notes.txt")), "mine\n");
}

/// Issue 23, item 6: `eval` of a run that `train --force` is replacing fails at once naming
/// the writer — before, it printed "wrote RUN/eval" while RUN/eval was being deleted.
#[test]
fn eval_of_a_run_being_replaced_waits_for_nobody_and_says_who_writes_it() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let cfg = cfg.to_str().unwrap();
    sb.ok(&["train", cfg, "--quiet", "--out", "run"]);
    let mut writer = sb
        .command(&[
            "train", cfg, "--quiet", "--out", "run", "--force", "--epochs", "100000",
        ])
        .spawn()
        .unwrap();
    // Wait until the replacement has started (its staging folder exists).
    let started = std::time::Instant::now();
    while !std::fs::read_dir(sb.root()).unwrap().flatten().any(|e| {
        e.file_name()
            .to_string_lossy()
            .starts_with(".run.rpb-staging-")
    }) {
        assert!(
            started.elapsed().as_secs() < 120,
            "train --force did not start"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let o = sb.rpb(&["eval", "run", "--scenarios", "2"]);
    writer.kill().unwrap();
    writer.wait().unwrap();
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!(
            "run is being written by another rpb (pid {})",
            writer.id()
        )),
        "{}",
        stderr(&o)
    );
    assert!(!sb.path("run/eval").exists());
}

/// Issue 23, item 10: a grid value that makes a run folder's name longer than a file name may
/// be is refused before anything is written, naming the folder and how to shorten it —
/// before, the sweep wrote sweep.toml and then failed with exit 1 "File name too long (os
/// error 36)", naming no path. A `--out` whose name leaves no room for rpb's staging folder
/// beside it is refused the same way.
#[test]
fn a_folder_name_too_long_for_the_filesystem_is_refused_before_anything_is_written() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let cfg = cfg.to_str().unwrap();
    let long = format!("0.00{}1", "0".repeat(300));
    let o = sb.rpb(&[
        "sweep",
        cfg,
        "--seeds",
        "1",
        "--grid",
        &format!("training.learning_rate={long},0.001"),
        "--out",
        "SW",
    ]);
    assert_refused(&o, "SW/learning_rate-0.000");
    assert!(
        stderr(&o).contains("has 319 bytes, more than the"),
        "{}",
        stderr(&o)
    );
    assert!(
        stderr(&o).contains("sweep over shorter values"),
        "{}",
        stderr(&o)
    );
    assert!(!sb.path("SW").exists(), "nothing is written");
    let names: Vec<String> = std::fs::read_dir(sb.root())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["quick.toml"]);
    let out = "r".repeat(240);
    let o = sb.rpb(&["train", cfg, "--quiet", "--out", &out]);
    assert_refused(&o, "has 240 bytes, more than the");
    assert!(
        stderr(&o).contains("choose a shorter --out"),
        "{}",
        stderr(&o)
    );
}

/// Issue 23, item 10: a write that fails (here: the file-size limit, as a full disk would)
/// names the file, exits 1 and leaves no staging folder behind, for a new evaluation, a new
/// run and a replacement (`--force`, which keeps the old run) — before, the message was
/// "File too large (os error 27)" with no path and the staging folder stayed.
#[test]
fn a_failed_write_names_its_file_and_leaves_no_staging_folder() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let cfg = cfg.to_str().unwrap();
    sb.ok(&["train", cfg, "--quiet", "--out", "run"]);
    let best = sb.read("run/best.json");
    let limited = |blocks: u32, args: &str| {
        // `ulimit -f` in 512-byte blocks; SIGXFSZ ignored, so that a write beyond it fails
        // with EFBIG instead of killing rpb.
        Command::new("sh")
            .arg("-c")
            .arg(format!(
                "trap '' XFSZ; ulimit -f {blocks}; exec \"$0\" {args}"
            ))
            .arg(env!("CARGO_BIN_EXE_rpb"))
            .current_dir(sb.root())
            .output()
            .unwrap()
    };
    let hidden = || -> Vec<String> {
        std::fs::read_dir(sb.root())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with('.'))
            .collect()
    };
    for (blocks, args, file) in [
        (8, "eval run --scenarios 2 --out ev", "trajectories.csv"),
        (
            16,
            &format!("train {cfg} --quiet --out new") as &str,
            "best.json",
        ),
        (
            16,
            &format!("train {cfg} --quiet --out run --force"),
            "best.json",
        ),
    ] {
        let o = limited(blocks, args);
        let err = stderr(&o);
        assert_eq!(code(&o), 1, "{args}: {err}");
        assert!(
            err.contains(&format!("/{file}: File too large")),
            "{args}: {err}"
        );
        assert!(err.contains("cannot write "), "{args}: {err}");
        assert_eq!(hidden(), Vec::<String>::new(), "{args}: {err}");
    }
    assert!(!sb.path("ev").exists() && !sb.path("new").exists());
    assert_eq!(sb.read("run/best.json"), best, "the replaced run is kept");
}

/// Issue 23, item 10: a plant whose pair (A, B) is not stabilisable (A = 1.1·I, one input
/// that reaches one state) is refused at plant.A, naming the pair — before, the LQR design's
/// failure was blamed on base_controller.Q.
#[test]
fn a_pair_that_is_not_stabilisable_is_blamed_on_a_and_b() {
    let sb = Sandbox::new();
    let mut text = String::new();
    let mut skipping = false;
    for line in LINEAR.lines() {
        if line.starts_with("A = [") {
            text.push_str("A = [[1.1, 0.0, 0.0, 0.0], [0.0, 1.1, 0.0, 0.0], [0.0, 0.0, 1.1, 0.0], [0.0, 0.0, 0.0, 1.1]]\n");
            skipping = true;
            continue;
        }
        if skipping {
            skipping = line != "]";
            continue;
        }
        let line = if line.starts_with("B = ") {
            "B = [[1.0], [0.0], [0.0], [0.0]]"
        } else if line.starts_with("C = ") {
            "C = [[1.0, 0.0, 0.0, 0.0]]"
        } else {
            line
        };
        text.push_str(line);
        text.push('\n');
    }
    let cfg = sb.write("unstab.toml", &text);
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    assert_refused(
        &o,
        "unstab.toml:18:5: plant.A: the pair (A, B) is not stabilisable",
    );
    let err = stderr(&o);
    assert!(err.contains("λ = 1.100000"), "{err}");
    assert!(err.contains("plant.B is at line 19, column 5"), "{err}");
    assert!(!err.contains("base_controller.Q"), "{err}");
}

/// Issue 23, item 10: a folder given with a trailing `/` (in `RPB_RUNS`, in `--out`) is shown
/// with one separator before what follows — before, "no run under runs// has variant rpb" and
/// "SW//sbatch.sh".
#[test]
fn messages_join_paths_with_one_slash() {
    let sb = Sandbox::new();
    let o = sb
        .command(&["eval", "rpb"])
        .env("RPB_RUNS", "runs/")
        .output()
        .unwrap();
    assert_refused(&o, "no run under runs/ has variant rpb");
    assert!(!stderr(&o).contains("//"), "{}", stderr(&o));
    let cfg = sb.write("quick.toml", &quick_with(1));
    let o = sb.ok(&[
        "sweep",
        cfg.to_str().unwrap(),
        "--seeds",
        "1,2",
        "--out",
        "SW/",
        "--emit",
        "slurm",
    ]);
    let printed = format!("{}{}", stdout(&o), stderr(&o));
    assert!(printed.contains("SW/sbatch.sh"), "{printed}");
    assert!(!printed.contains("//"), "{printed}");
    for script in ["SW/sbatch.sh", "SW/compare.sh"] {
        let text = sb.read(script);
        assert!(!text.contains("//"), "{script}:\n{text}");
    }
}

/// Issue 23, item 11: `--force` replaces a run only if every file in it under one of rpb's
/// names holds what rpb writes there — before, a user's own controller.json in a run folder
/// was deleted with the run.
#[test]
fn force_keeps_a_users_file_under_an_rpb_name() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(1));
    let cfg = cfg.to_str().unwrap();
    sb.ok(&["train", cfg, "--quiet", "--out", "run"]);
    for (name, mine) in [
        ("controller.json", "{\"mine\": true}\n"),
        ("certificate.json", "{\"format\": \"my-own\"}\n"),
        ("eval/metrics.csv", "my,own\n1,2\n"),
    ] {
        if name.starts_with("eval/") {
            sb.ok(&["eval", "run", "--scenarios", "2"]);
        }
        sb.write(&format!("run/{name}"), mine);
        let o = sb.rpb(&["train", cfg, "--quiet", "--out", "run", "--force"]);
        assert_refused(&o, name.rsplit('/').next().unwrap());
        assert!(
            stderr(&o).contains("whose content is not what rpb writes under that name"),
            "{}",
            stderr(&o)
        );
        assert!(stderr(&o).contains("move"), "{}", stderr(&o));
        assert_eq!(sb.read(&format!("run/{name}")), mine, "{name} is kept");
        std::fs::remove_file(sb.path(&format!("run/{name}"))).unwrap();
    }
    // rpb's own outputs under those names are replaced as before.
    sb.ok(&["export", "run", "--format", "json"]);
    sb.ok(&["train", cfg, "--quiet", "--out", "run", "--force"]);
    assert!(!sb.path("run/controller.json").exists());
}
