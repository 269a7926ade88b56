//! The PyTorch export end to end, as a researcher runs it: `rpb train` → `rpb export`
//! (safetensors and JSON) → `rpb eval --precision 17` (scenarios.csv, trajectories.csv) →
//! `scripts/rpb_numpy.py` replays the scenarios with numpy alone and must reproduce rpb's
//! trajectories to a relative error of 1e-10; `scripts/rpb_torch.py` does the same in torch
//! where torch is installed.
//!
//! Python: `$RPB_PYTHON` (CI sets it to a venv with numpy, see `.ci/run`: then a missing
//! numpy is a failure), else `.venv/bin/python` in the project, else `python3`; without
//! numpy there these tests print why and do nothing. Torch: `$RPB_TORCH_PYTHON`, else the
//! same Python if it imports torch (CI installs no torch: it is too big).

use rpb::report::export::{Export, read_export};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn imports(py: &Path, modules: &str) -> bool {
    Command::new(py)
        .args(["-c", &format!("import {modules}")])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The Python with numpy, or `None` (the test is skipped, with a note) when none is found
/// and `RPB_PYTHON` does not name one.
fn numpy_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("RPB_PYTHON") {
        let p = PathBuf::from(p);
        assert!(
            imports(&p, "numpy"),
            "RPB_PYTHON={} cannot import numpy: `{} -m pip install numpy`",
            p.display(),
            p.display()
        );
        return Some(p);
    }
    for p in [root().join(".venv/bin/python"), PathBuf::from("python3")] {
        if imports(&p, "numpy") {
            return Some(p);
        }
    }
    eprintln!(
        "note: export replay tests skipped: no Python with numpy (set RPB_PYTHON, or \
         `python3 -m venv .venv && .venv/bin/pip install -r scripts/requirements-export.txt`)"
    );
    None
}

fn torch_python() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("RPB_TORCH_PYTHON") {
        let p = PathBuf::from(p);
        assert!(
            imports(&p, "numpy, torch"),
            "RPB_TORCH_PYTHON cannot import torch"
        );
        return Some(p);
    }
    let p = numpy_python()?;
    if imports(&p, "torch") {
        return Some(p);
    }
    eprintln!(
        "note: torch replay skipped: {} cannot import torch",
        p.display()
    );
    None
}

fn rpb(dir: &Path, args: &[&str]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_rpb"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run rpb");
    assert!(
        o.status.success(),
        "rpb {args:?}:\n{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn script(py: &Path, name: &str, dir: &Path, args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(py)
        .arg(root().join("scripts").join(name))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run python");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    (o.status.code(), text)
}

fn assert_replays(py: &Path, name: &str, dir: &Path, args: &[&str]) -> String {
    let (code, out) = script(py, name, dir, args);
    assert_eq!(code, Some(0), "{name} {args:?}:\n{out}");
    assert!(out.contains(": ok"), "{name} {args:?}:\n{out}");
    eprintln!("{name} {}: {}", args[0], out.trim());
    out
}

/// A run folder of `results/<name>` trained in `dir` from `config` with `sets`.
fn train(dir: &Path, config: &str, name: &str, epochs: &str, sets: &[&str]) {
    let mut args = vec!["train", config, "--quiet", "--epochs", epochs, "--set"];
    let experiment = format!("experiment.name={name}");
    args.push(&experiment);
    for s in sets {
        args.push("--set");
        args.push(s);
    }
    rpb(dir, &args);
}

fn copy_config(dir: &Path, name: &str) -> String {
    let path = dir.join(name);
    std::fs::write(
        &path,
        std::fs::read(root().join("configs").join(name)).unwrap(),
    )
    .unwrap();
    name.to_string()
}

/// The researcher's path: train, export, evaluate at full precision, replay.
#[test]
fn a_trained_controller_replays_outside_rpb() {
    let Some(py) = numpy_python() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let cfg = copy_config(dir, "quick.toml");
    train(dir, &cfg, "quick", "20", &[]);
    let out = rpb(dir, &["export", "quick"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("loads with strict=True"), "{stdout}");
    rpb(dir, &["export", "runs/quick", "--format", "json"]);
    let st = dir.join("runs/quick/controller.safetensors");
    let js = dir.join("runs/quick/controller.json");
    let e = read_export(&st).unwrap();
    assert_eq!(e.metadata["naming"], "paper");
    assert_eq!(e.metadata["paper_compatible"], "true");
    assert_eq!(e.metadata["experiment"], "quick");
    assert_eq!(e.metadata["checkpoint"], "best.json");
    // Both exports describe the same controller; only their provenance (the
    // command that wrote each one, and when) differs.
    let mut st_meta = e.metadata.clone();
    let mut js_meta = read_export(&js).unwrap().metadata;
    let st_prov = st_meta
        .remove("provenance")
        .expect("provenance in metadata");
    let js_prov = js_meta
        .remove("provenance")
        .expect("provenance in metadata");
    assert_eq!(js_meta, st_meta);
    assert!(st_prov.contains(r#""export","quick"]"#), "{st_prov}");
    assert!(
        js_prov.contains(r#""export","runs/quick","--format","json"]"#),
        "{js_prov}"
    );
    // The run folder still belongs to rpb alone: it can be replaced.
    rpb(
        dir,
        &["train", &cfg, "--quiet", "--epochs", "20", "--force"],
    );
    rpb(dir, &["export", "quick"]);
    rpb(
        dir,
        &["export", "quick", "--out", "runs/quick/controller.json"],
    );

    // Twice the training horizon, so that the extended horizon is replayed too.
    rpb(
        dir,
        &[
            "eval",
            "quick",
            "--precision",
            "17",
            "--trajectories",
            "4",
            "--horizon",
            "120",
        ],
    );
    for file in [
        "runs/quick/controller.safetensors",
        "runs/quick/controller.json",
    ] {
        assert_replays(&py, "rpb_numpy.py", dir, &[file, "runs/quick/eval"]);
    }
    // Trajectories of 8 digits are compared to their precision, and say so.
    rpb(
        dir,
        &["eval", "quick", "--trajectories", "2", "--out", "eval8"],
    );
    let out = assert_replays(
        &py,
        "rpb_numpy.py",
        dir,
        &["runs/quick/controller.json", "eval8"],
    );
    assert!(out.contains("8 significant digits"), "{out}");

    // The comparison can fail: one MLP bias changed by 1e-9 (relative) is caught.
    let mut off: Export = read_export(&js).unwrap();
    let bias = off
        .tensors
        .iter_mut()
        .find(|t| t.name == "MLP.mlp.6.bias")
        .unwrap();
    bias.data[0] *= 1.0 + 1e-9;
    off.write_json(&dir.join("perturbed.json")).unwrap();
    let (code, out) = script(
        &py,
        "rpb_numpy.py",
        dir,
        &["perturbed.json", "runs/quick/eval"],
    );
    assert_eq!(code, Some(1), "{out}");
    assert!(out.contains("FAILED"), "{out}");

    if let Some(tpy) = torch_python() {
        let (code, out) = script(
            &tpy,
            "rpb_torch.py",
            dir,
            &["runs/quick/controller.safetensors"],
        );
        assert_eq!(code, Some(0), "{out}");
        assert!(
            out.contains("loaded PerfBoostController with strict=True"),
            "{out}"
        );
        assert!(out.contains("MLP.mlp.6.weight"), "{out}");
        let out = assert_replays(
            &tpy,
            "rpb_torch.py",
            dir,
            &["runs/quick/controller.safetensors", "runs/quick/eval"],
        );
        assert!(out.contains("torch replay"), "{out}");
    }
}

/// Every kind of controller and plant rpb has: bPB, the base controller, a γ-REN with a
/// saturated output and a Lipschitz MLP, tanh with the current-state output and other
/// sizes, the linear plant and the pendulums; one or two epochs each.
#[test]
fn every_controller_kind_replays_outside_rpb() {
    let Some(py) = numpy_python() else { return };
    let torch = torch_python();
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let quick = copy_config(dir, "quick.toml");
    let linear = copy_config(dir, "linear.toml");
    let pendulum = copy_config(dir, "pendulum.toml");
    let small = [
        "data.train=10",
        "data.validation=5",
        "data.test=4",
        "data.horizon=50",
        "data.eval_horizon=100",
        "training.batch_size=5",
    ];
    let cases: [(&str, &str, Vec<&str>, &str); 6] = [
        ("bpb", &quick, vec!["controller.variant=bpb"], "paper"),
        ("base", &quick, vec!["controller.variant=base"], "rpb"),
        (
            "lipschitz_bounded",
            &quick,
            vec![
                "controller.m1=lipschitz",
                "controller.gamma=0.8",
                "controller.m1_bound=0.3",
                "controller.m2_lipschitz=2.0",
            ],
            "rpb",
        ),
        (
            "tanh_current_state",
            &quick,
            vec![
                "controller.mlp_activation=tanh",
                "controller.output=current_state",
                "controller.ren_state=5",
                "controller.ren_nl=3",
                "controller.mlp_hidden=[7]",
            ],
            "rpb",
        ),
        ("linear", &linear, small.to_vec(), "paper"),
        ("pendulum", &pendulum, small.to_vec(), "paper"),
    ];
    for (name, config, sets, naming) in cases {
        train(dir, config, name, "2", &sets);
        rpb(dir, &["export", name]);
        let e = read_export(&dir.join("runs").join(name).join("controller.safetensors")).unwrap();
        assert_eq!(e.metadata["naming"], naming, "{name}");
        assert_eq!(e.metadata["paper_compatible"], "false", "{name}");
        assert!(!e.metadata["paper_incompatible"].is_empty(), "{name}");
        rpb(
            dir,
            &["eval", name, "--precision", "17", "--trajectories", "3"],
        );
        let file = format!("runs/{name}/controller.safetensors");
        let eval = format!("runs/{name}/eval");
        assert_replays(&py, "rpb_numpy.py", dir, &[&file, &eval]);
        if let Some(tpy) = &torch {
            assert_replays(tpy, "rpb_torch.py", dir, &[&file, &eval]);
        }
    }
}

/// `rpb import` of an export gives back the run's controller bit for bit, in a run folder
/// that eval accepts (the same metrics as the original's) and whose provenance names the
/// file; a file without the MLP is refused with exit 2 and the reason.
#[test]
fn an_exported_controller_imports_back_into_a_run_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let config = copy_config(d, "quick.toml");
    train(d, &config, "q", "2", &[]);
    rpb(d, &["export", "runs/q"]);
    rpb(
        d,
        &["export", "runs/q", "--format", "json", "--out", "q.json"],
    );
    for (file, out) in [
        ("runs/q/controller.safetensors", "runs/from_safetensors"),
        ("q.json", "runs/from_json"),
    ] {
        rpb(
            d,
            &[
                "import",
                file,
                "--config",
                "runs/q/config.toml",
                "--out",
                out,
            ],
        );
        let controller = |run: &str| -> serde_json::Value {
            let text = std::fs::read_to_string(d.join(run).join("best.json")).unwrap();
            serde_json::from_str::<serde_json::Value>(&text).unwrap()["controller"].clone()
        };
        assert_eq!(controller(out), controller("runs/q"), "{file}");
        let provenance: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(d.join(out).join("provenance.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(provenance["inputs"][0]["label"], "imported");
        assert_eq!(provenance["inputs"][0]["checkpoint"], file);
        rpb(d, &["eval", out, "--scenarios", "8"]);
    }
    rpb(d, &["eval", "runs/q", "--scenarios", "8"]);
    let metrics = |run: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(d.join(run).join("eval/metrics.json")).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
        v.as_object_mut().unwrap().remove("provenance");
        v
    };
    assert_eq!(metrics("runs/from_safetensors"), metrics("runs/q"));
    assert_eq!(metrics("runs/from_json"), metrics("runs/q"));
    // The REN alone, as the paper authors' best_model.pth holds it.
    let text = std::fs::read_to_string(d.join("q.json")).unwrap();
    let mut e: serde_json::Value = serde_json::from_str(&text).unwrap();
    e["tensors"]
        .as_array_mut()
        .unwrap()
        .retain(|t| !t["name"].as_str().unwrap().starts_with("MLP."));
    std::fs::write(d.join("ren_only.json"), e.to_string()).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_rpb"))
        .args(["import", "ren_only.json", "--config", "runs/q/config.toml"])
        .current_dir(d)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("holds M1 (the REN) but not M2 (the MLP"),
        "{err}"
    );
    assert!(!d.join("runs/q_imported").exists());
}
