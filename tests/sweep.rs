//! `rpb sweep` and seed statistics end to end: a local sweep equals its tasks run one by one,
//! a half-done sweep resumes to the same runs, `compare` aggregates over seeds on one test
//! set, `--set` and `--grid` keys are checked like config keys.

use crate::common;

use common::{Sandbox, stdout};
use std::path::Path;

const QUICK: &str = include_str!("../configs/quick.toml");

/// A checkpoint's JSON without its wall-clock field.
fn checkpoint(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.as_object_mut().unwrap().remove("wall_seconds");
    v
}

const RUNS: [&str; 4] = [
    "alpha_col-100/seed1",
    "alpha_col-100/seed2",
    "alpha_col-1000/seed1",
    "alpha_col-1000/seed2",
];

fn sweep_args<'a>(cfg: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "sweep",
        cfg,
        "--seeds",
        "1,2",
        "--grid",
        "loss.alpha_col=100,1000",
        "--out",
        out,
    ]
}

#[test]
fn tasks_run_separately_and_a_resumed_sweep_equal_the_local_sweep() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    sb.ok(&sweep_args(cfg, "local"));
    // --list: one command per run, each a --task of the same sweep.
    let list = stdout(&sb.ok(&[sweep_args(cfg, "tasks"), vec!["--list"]].concat()));
    let commands: Vec<&str> = list.lines().collect();
    assert_eq!(commands.len(), 4, "{list}");
    for (i, c) in commands.iter().enumerate() {
        assert!(c.ends_with(&format!("--out tasks --task {i}")), "{c}");
        assert!(c.contains("--grid loss.alpha_col=100,1000"), "{c}");
    }
    // The tasks one by one, in another order, each with one thread.
    for i in ["3", "0", "2", "1"] {
        sb.ok(&[
            vec!["--threads", "1"],
            sweep_args(cfg, "tasks"),
            vec!["--task", i],
        ]
        .concat());
    }
    // A half-done sweep: run 0 complete, run 1 trained to epoch 10 by hand, the rest absent.
    sb.ok(&[sweep_args(cfg, "half"), vec!["--task", "0"]].concat());
    sb.ok(&[
        "train",
        cfg,
        "--seed",
        "2",
        "--set",
        "loss.alpha_col=100",
        "--epochs",
        "10",
        "--out",
        "half/alpha_col-100/seed2",
        "--quiet",
    ]);
    let o = sb.ok(&sweep_args(cfg, "half"));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("complete, skipped"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    for run in RUNS {
        let want = checkpoint(&sb.path(&format!("local/{run}/checkpoint.json")));
        for other in ["tasks", "half"] {
            for f in ["checkpoint.json", "best.json"] {
                assert_eq!(
                    checkpoint(&sb.path(&format!("{other}/{run}/{f}"))),
                    checkpoint(&sb.path(&format!("local/{run}/{f}"))),
                    "{other}/{run}/{f}"
                );
            }
        }
        // The grid value and the seed are in the run's resolved config.
        let config = sb.read(&format!("local/{run}/config.toml"));
        let (point, seed) = run.split_once('/').unwrap();
        assert!(
            config.contains(&format!("alpha_col = {}", &point["alpha_col-".len()..])),
            "{config}"
        );
        assert!(
            config.contains(&format!("seed = {}", &seed[4..])),
            "{config}"
        );
        assert_eq!(want["epoch"], 20);
    }
    // Another plan in the same folder is refused; --task out of range too.
    let o = sb.rpb(&["sweep", cfg, "--seeds", "1,2,3", "--out", "local"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("another sweep"));
    let o = sb.rpb(&[sweep_args(cfg, "local"), vec!["--task", "4"]].concat());
    assert_eq!(o.status.code(), Some(2));
    // A Slurm array script.
    sb.ok(&[sweep_args(cfg, "local"), vec!["--emit", "slurm"]].concat());
    let script = sb.read("local/sbatch.sh");
    assert!(script.contains("#SBATCH --array=0-3"), "{script}");
    assert!(
        script.contains("--task \"$SLURM_ARRAY_TASK_ID\""),
        "{script}"
    );
}

#[test]
fn compare_aggregates_a_sweep_over_seeds_on_one_test_set() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    sb.ok(&sweep_args(cfg, "sw"));
    let o = sb.ok(&["compare", "sw", "--scenarios", "6"]);
    let md = stdout(&o);
    assert!(
        md.contains("| metric | base | alpha_col-100 | alpha_col-1000 |"),
        "{md}"
    );
    assert!(md.contains("| training seeds | – | 2 | 2 |"), "{md}");
    assert!(md.contains(" ± "), "{md}");
    assert!(md.contains("seeds with 0 robot collisions"), "{md}");
    // The per-seed values are those of evaluating each run alone on the same scenarios (a
    // metric that does not depend on the loss weights: compare uses the first run's loss).
    let per_seed = sb.read("sw/compare/per_seed.csv");
    assert!(per_seed.starts_with("controller,seed,metric,value\n"));
    for (point, seed) in [("alpha_col-100", 1), ("alpha_col-1000", 2)] {
        sb.ok(&[
            "eval",
            "--checkpoint",
            &format!("sw/{point}/seed{seed}"),
            "--scenarios",
            "6",
            "--out",
            &format!("ev_{point}_{seed}"),
        ]);
        let m: serde_json::Value =
            serde_json::from_str(&sb.read(&format!("ev_{point}_{seed}/metrics.json"))).unwrap();
        let row = format!(
            "{point},{seed},mean_path_length,{}",
            m["mean_path_length"].as_f64().unwrap()
        );
        assert!(per_seed.contains(&row), "{row} not in per_seed.csv");
    }
    // aggregate.csv: n, mean, std, min, max and the t-interval of the mean, per metric.
    let agg = sb.read("sw/compare/aggregate.csv");
    assert!(agg.starts_with("controller,metric,n,mean,std,min,max,ci95_low,ci95_high\n"));
    let loss: Vec<f64> = per_seed
        .lines()
        .filter(|l| l.starts_with("alpha_col-1000,") && l.contains(",mean_loss,"))
        .map(|l| l.rsplit(',').next().unwrap().parse().unwrap())
        .collect();
    assert_eq!(loss.len(), 2);
    let mean = (loss[0] + loss[1]) / 2.0;
    let std = (loss[0] - loss[1]).abs() / 2f64.sqrt();
    let row = agg
        .lines()
        .find(|l| l.starts_with("alpha_col-1000,mean_loss,"))
        .unwrap();
    let cells: Vec<f64> = row.split(',').skip(2).map(|c| c.parse().unwrap()).collect();
    assert_eq!(cells[0], 2.0);
    assert!((cells[1] - mean).abs() <= 1e-9 * mean, "{row}");
    assert!((cells[2] - std).abs() <= 1e-9 * mean, "{row}");
    // t₀.₉₇₅ with one degree of freedom is 12.7062.
    let half = 12.706204736174698 * std / 2f64.sqrt();
    assert!((cells[6] - (mean + half)).abs() <= 1e-4 * half, "{row}");
    // The figures of the comparison still draw, labelled by grid point.
    sb.ok(&["plot", "sw/compare"]);
    assert!(sb.path("sw/compare/compare.svg").is_file());
}

#[test]
fn the_test_set_does_not_move_with_the_training_seed() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    for seed in ["1", "2"] {
        sb.ok(&[
            "train",
            cfg,
            "--seed",
            seed,
            "--out",
            &format!("s{seed}"),
            "--quiet",
        ]);
        sb.ok(&[
            "eval",
            "--checkpoint",
            &format!("s{seed}"),
            "--scenarios",
            "3",
        ]);
    }
    // The first row of every test scenario (t = 0: x0 plus one plant step with δ = 0) and
    // the references are the same for both training seeds (δ₀, the last two columns, is the
    // controller's).
    let rows = |seed: &str| -> Vec<String> {
        sb.read(&format!("s{seed}/eval/trajectories.csv"))
            .lines()
            .filter(|l| l.split(',').nth(1) == Some("0"))
            .map(|l| l.split(',').take(10).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(rows("1").len(), 3 * 2);
    assert_eq!(rows("1"), rows("2"));
    // The training sets differ (the runs are not the same run).
    assert_ne!(
        checkpoint(&sb.path("s1/best.json"))["controller"],
        checkpoint(&sb.path("s2/best.json"))["controller"]
    );
}

#[test]
fn set_and_grid_keys_are_checked_like_config_keys() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    sb.ok(&[
        "train",
        cfg,
        "--set",
        "loss.alpha_col=1000",
        "--set",
        "controller.variant=bpb",
        "--quiet",
        "--out",
        "r",
    ]);
    let config = sb.read("r/config.toml");
    assert!(config.contains("alpha_col = 1000"), "{config}");
    assert!(config.contains("variant = \"bpb\""), "{config}");
    for (args, needle) in [
        (
            vec!["train", cfg, "--set", "loss.alpha_cl=3"],
            "did you mean `alpha_col`?",
        ),
        (
            vec!["train", cfg, "--set", "loss.alpha_col=-3"],
            "loss.alpha_col",
        ),
        (vec!["train", cfg, "--set", "loss.alpha_col"], "KEY=VALUE"),
        (
            vec!["sweep", cfg, "--seeds", "1", "--grid", "loss.alpha_cl=1,2"],
            "did you mean `alpha_col`?",
        ),
        (
            vec![
                "sweep",
                cfg,
                "--seeds",
                "1",
                "--grid",
                "training.batch_size=5,500",
            ],
            "larger than the training set",
        ),
        (vec!["sweep", cfg, "--seeds", "1,1"], "a seed twice"),
    ] {
        let o = sb.rpb(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains(needle),
            "{args:?}: expected {needle:?} in {err}"
        );
    }
}

/// Two sweeps without a grid, of two experiments: each column is labelled by its own sweep's
/// experiment (a regression: both were once labelled by the first one's, "quick" and
/// "quick-2").
#[test]
fn compare_labels_each_sweep_by_its_own_experiment() {
    let sb = Sandbox::new();
    let a = sb.write("quick.toml", QUICK);
    let b = sb.write(
        "other.toml",
        &QUICK.replacen("name = \"quick\"", "name = \"other\"", 1),
    );
    for (cfg, out) in [(&a, "sa"), (&b, "sb")] {
        sb.ok(&["sweep", cfg.to_str().unwrap(), "--seeds", "1", "--out", out]);
    }
    let md = stdout(&sb.ok(&["compare", "sa", "sb", "--scenarios", "3", "--out", "cmp"]));
    assert!(md.contains("| metric | base | quick | other |"), "{md}");
}

/// `--grid controller.m1_inputs=…` (list values separated by `;`): the default point trains
/// exactly what a plain run trains, the other a reference-aware M1 (REN of 8 + 4 inputs, the
/// names in its checkpoint and resolved config); `compare` aggregates both, `plot` draws them,
/// `export` refuses the reference-aware run with exit code 2 and says why.
#[test]
fn a_sweep_over_m1_inputs_trains_the_default_and_the_reference_aware_m1() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    sb.ok(&[
        "sweep",
        cfg,
        "--seeds",
        "1",
        "--grid",
        "controller.m1_inputs=[\"w_hat\"];[\"w_hat\", \"reference_change\"]",
        "--out",
        "sw",
    ]);
    let points: Vec<String> = std::fs::read_dir(sb.path("sw"))
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(points.len(), 2, "{points:?}");
    let aware = points.iter().find(|p| p.contains("reference")).unwrap();
    let plain = points.iter().find(|p| !p.contains("reference")).unwrap();
    sb.ok(&["train", cfg, "--seed", "1", "--out", "alone", "--quiet"]);
    // The default point is the plain run, bit for bit (but for the resolved config, which
    // records the grid value).
    let mut a = checkpoint(&sb.path(&format!("sw/{plain}/seed1/best.json")));
    let mut b = checkpoint(&sb.path("alone/best.json"));
    for v in [&mut a, &mut b] {
        v.as_object_mut().unwrap().remove("config");
    }
    assert_eq!(a, b);
    let ck = checkpoint(&sb.path(&format!("sw/{aware}/seed1/best.json")));
    assert_eq!(
        ck["controller"]["m1_inputs"],
        serde_json::json!(["w_hat", "reference_change"])
    );
    assert_eq!(ck["controller"]["ren"]["dims"]["ren_in"], 12);
    assert!(
        sb.read(&format!("sw/{aware}/seed1/config.toml"))
            .contains("m1_inputs = [\"w_hat\", \"reference_change\"]")
    );
    assert!(b.get("controller").unwrap().get("m1_inputs").is_none());
    let md = stdout(&sb.ok(&["compare", "sw", "--scenarios", "6", "--trajectories", "2"]));
    assert!(
        md.contains(aware.as_str()) && md.contains(plain.as_str()),
        "{md}"
    );
    sb.ok(&["plot", "sw/compare"]);
    let o = sb.rpb(&["export", &format!("sw/{aware}/seed1")]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("M1 receives the reference's change") && err.contains("help:"),
        "{err}"
    );
    sb.ok(&["export", &format!("sw/{plain}/seed1")]);
}
