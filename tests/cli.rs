//! The command line end to end, in one test binary with a temporary folder per test:
//! train → eval → compare, the error messages and exit codes of bad input, thread-count
//! independence, resume = uninterrupted run, checkpoint round trip, divergence handling.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const QUICK: &str = include_str!("../configs/quick.toml");
const LINEAR: &str = include_str!("../configs/linear.toml");
const PENDULUM: &str = include_str!("../configs/pendulum.toml");

struct Sandbox {
    dir: tempfile::TempDir,
}

impl Sandbox {
    fn new() -> Self {
        Self {
            dir: tempfile::tempdir().expect("temp dir"),
        }
    }

    fn path(&self, rel: &str) -> PathBuf {
        self.dir.path().join(rel)
    }

    fn write(&self, rel: &str, text: &str) -> PathBuf {
        let p = self.path(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    fn read(&self, rel: &str) -> String {
        std::fs::read_to_string(self.path(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
    }

    fn rpb(&self, args: &[&str]) -> Output {
        Command::new(env!("CARGO_BIN_EXE_rpb"))
            .args(args)
            .current_dir(self.dir.path())
            .output()
            .expect("run rpb")
    }
}

fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or(-1)
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

/// The command was refused as bad input (exit code 2) with a message containing `needle`.
fn assert_refused(o: &Output, needle: &str) {
    assert_eq!(code(o), 2, "{}", stderr(o));
    assert!(stderr(o).contains(needle), "{}", stderr(o));
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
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
        assert!(sb.path("results/quick").join(f).exists(), "missing {f}");
    }
    let curve = sb.read("results/quick/loss_curve.csv");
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

    let o = sb.rpb(&["eval", "--checkpoint", "results/quick"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stdout(&o).contains("robot_collisions"));
    let m: serde_json::Value =
        serde_json::from_str(&sb.read("results/quick/eval/metrics.json")).unwrap();
    assert_eq!(m["scenarios"], 20);
    assert_eq!(m["eval_horizon"], 240);
    // Tracking is kept: at 4T the robots are on their targets and δ has vanished.
    assert!(m["extended_tracking_error"].as_f64().unwrap() < 1e-6, "{m}");
    assert!(m["extended_max_abs_delta"].as_f64().unwrap() < 1e-6, "{m}");
    let traj = sb.read("results/quick/eval/trajectories.csv");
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
    assert!(sb.path("results/quick/eval/scenarios.csv").exists());
    let o = sb.rpb(&["eval", "rpb", "--scenarios", "3", "--out", "by_variant"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("the rpb run under results/ trained last is results/quick"),
        "{}",
        stderr(&o)
    );
    let o = sb.rpb(&["eval", "bpb"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("no run under results/ has variant bpb"),
        "{}",
        stderr(&o)
    );
    let o = sb.rpb(&["export", "quick"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // Resuming to more epochs improves the validation loss: best.json is replaced.
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet", "--resume"]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let log = sb.read("results/quick/train.log");
    assert!(log.contains("it evaluated the previous best.json"), "{log}");
    assert!(log.contains("removed controller.safetensors"), "{log}");
    assert!(!sb.path("results/quick/eval").exists());
    assert!(!sb.path("results/quick/controller.safetensors").exists());
    assert!(sb.path("results/quick/best.json").exists());
}

#[test]
fn thread_count_does_not_change_the_run() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &quick_with(10));
    for (t, out) in [("1", "one"), ("2", "two")] {
        let o = sb.rpb(&[
            "train",
            cfg.to_str().unwrap(),
            "--threads",
            t,
            "--out",
            out,
            "--quiet",
        ]);
        assert_eq!(code(&o), 0, "{}", stderr(&o));
    }
    assert_eq!(
        curve_without_time(&sb.read("one/loss_curve.csv")),
        curve_without_time(&sb.read("two/loss_curve.csv"))
    );
    for f in ["checkpoint.json", "best.json"] {
        assert_eq!(
            checkpoint_without_time(&sb.path("one").join(f)),
            checkpoint_without_time(&sb.path("two").join(f))
        );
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

#[test]
fn resumed_run_equals_uninterrupted_run() {
    let sb = Sandbox::new();
    let full = sb.write("full.toml", &quick_with(20));
    let o = sb.rpb(&[
        "train",
        full.to_str().unwrap(),
        "--out",
        "straight",
        "--quiet",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    // "Interrupted" after 10 epochs, then resumed to 20.
    let o = sb.rpb(&[
        "train",
        full.to_str().unwrap(),
        "--out",
        "split",
        "--epochs",
        "10",
        "--quiet",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let o = sb.rpb(&[
        "train",
        full.to_str().unwrap(),
        "--out",
        "split",
        "--resume",
        "--quiet",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_eq!(
        curve_without_time(&sb.read("straight/loss_curve.csv")),
        curve_without_time(&sb.read("split/loss_curve.csv"))
    );
    let a = checkpoint_without_time(&sb.path("straight/checkpoint.json"));
    let b = checkpoint_without_time(&sb.path("split/checkpoint.json"));
    assert_eq!(a["controller"], b["controller"]);
    assert_eq!(a["adam"], b["adam"]);
    assert_eq!(a["rng"], b["rng"]);
    assert_eq!(a["epoch"], 20);
    // A different config is refused on resume.
    let other = sb.write(
        "other.toml",
        &quick_with(20).replace("learning_rate = 2e-3", "learning_rate = 1e-3"),
    );
    let o = sb.rpb(&[
        "train",
        other.to_str().unwrap(),
        "--out",
        "split",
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
    let ck = rpb::experiment::io::Checkpoint::load(&sb.path("results/quick/best.json")).unwrap();
    ck.save(&sb.path("copy.json")).unwrap();
    let again = rpb::experiment::io::Checkpoint::load(&sb.path("copy.json")).unwrap();
    assert_eq!(ck, again);
    for (ckp, out) in [("results/quick/best.json", "e1"), ("copy.json", "e2")] {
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
        !sb.path("results").exists(),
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
    let text = sb.read("results/quick/best.json");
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
        "results/quick",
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
    let before = sb.read("results/quick/checkpoint.json");
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    assert_eq!(code(&o), 2);
    assert!(
        stderr(&o).contains("already exists") && stderr(&o).contains("--force"),
        "{}",
        stderr(&o)
    );
    assert_eq!(before, sb.read("results/quick/checkpoint.json"));
    // A forced run with a bad config fails before touching the old run.
    let bad = sb.write(
        "bad.toml",
        "[data]\nhorizon = 0\n[experiment]\nname = \"quick\"\n",
    );
    assert_eq!(
        code(&sb.rpb(&["train", bad.to_str().unwrap(), "--force"])),
        2
    );
    assert_eq!(before, sb.read("results/quick/checkpoint.json"));
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--force",
        "--quiet",
        "--seed",
        "9",
    ]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert_ne!(before, sb.read("results/quick/checkpoint.json"));
    assert!(!sb.path("results/quick.staging").exists());
    let o = sb.rpb(&[
        "train",
        cfg.to_str().unwrap(),
        "--resume",
        "--out",
        "elsewhere",
    ]);
    assert_refused(&o, "cannot resume");
}

#[test]
fn divergence_stops_with_exit_1_and_keeps_the_last_good_checkpoint() {
    let sb = Sandbox::new();
    // An absurd learning rate blows the parameters up within a few steps.
    let cfg = sb.write(
        "blow.toml",
        &quick_with(20).replace("learning_rate = 2e-3", "learning_rate = 1e300"),
    );
    let o = sb.rpb(&["train", cfg.to_str().unwrap(), "--quiet"]);
    assert_eq!(code(&o), 1, "{}", stderr(&o));
    assert!(
        stderr(&o).contains("training diverged in epoch"),
        "{}",
        stderr(&o)
    );
    let ck = rpb::experiment::io::Checkpoint::load(&sb.path("results/quick/checkpoint.json"))
        .expect("last good checkpoint");
    assert!(ck.controller.flat_params().iter().all(|x| x.is_finite()));
}

#[test]
fn shipped_configs_are_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            rpb::experiment::io::read_config(&path, &Default::default())
                .unwrap_or_else(|e| panic!("{e}"));
            n += 1;
        }
    }
    assert!(
        n >= 5,
        "configs/ should hold the example and the paper's experiments"
    );
    // The documented example is the defaults, apart from what it names explicitly.
    let ex =
        rpb::experiment::io::read_config(&dir.join("example.toml"), &Default::default()).unwrap();
    let dflt = rpb::experiment::config::Experiment::from_str("", "empty.toml", "example").unwrap();
    // The plant: physics and base gains.
    assert_eq!(ex.plant, dflt.plant);
    assert_eq!(ex.controller, dflt.controller);
    assert_eq!(ex.training, dflt.training);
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
        "results/quick",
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
        "results/quick",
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
    // A small mismatch with a trained (small-gain) controller: tracking survives.
    assert!(mm["tail_tracking_error"].as_f64().unwrap() < 1e-3, "{mm}");
    for bad in ["mass", "mass=-200%", "inertia=2", "mass=abc"] {
        let o = sb.rpb(&["eval", "--checkpoint", "results/quick", "--mismatch", bad]);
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
    let mut v: serde_json::Value =
        serde_json::from_str(&sb.read("results/quick/best.json")).unwrap();
    // Version 1 had an untagged (always contractive) REN.
    v["version"] = 1.into();
    v["controller"]["ren"]
        .as_object_mut()
        .unwrap()
        .remove("kind");
    sb.write("v1.json", &v.to_string());
    let new = rpb::experiment::io::Checkpoint::load(&sb.path("results/quick/best.json")).unwrap();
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
        let run = format!("results/{name}");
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
            traj.starts_with("scenario,t,time,channel,output,ref,delta\n"),
            "{name}"
        );
        assert!(
            sb.read(&format!("{run}/eval/states.csv"))
                .starts_with("scenario,t,time,state,value\n")
        );
        assert!(
            sb.read(&format!("{run}/eval/limits.csv"))
                .starts_with("state,min,max\n")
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
