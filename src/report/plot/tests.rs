//! `rpb plot` end to end on hand-written CSVs and on a rollout of the library.

use super::loss_curve::{log_tick, log_ticks, wants_log_scale};
use super::style::{Bounds, format_tick, format_value};
use super::*;
use crate::experiment::io::schema::TRAJECTORY_COLUMNS;
use std::fmt::Write as _;

const TRAJECTORY_HEADER: &str = "scenario,t,agent,px,py,vx,vy,ref_x,ref_y,delta_x,delta_y";
const OBSTACLES: &str = "center_x,center_y,cov_x,cov_y,radius\n\
                         -1.5,0,0.2,0.2,0.5\n1.5,0,0.2,0.3,0.5\n";

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(&path, text).unwrap();
    path
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap()
}

fn count(svg: &str, pattern: &str) -> usize {
    svg.matches(pattern).count()
}

fn names(files: &[PathBuf]) -> Vec<String> {
    let name = |f: &PathBuf| f.file_name().unwrap().to_string_lossy().into_owned();
    files.iter().map(name).collect()
}

/// Two robots crossing from (∓2, −2) to (±2, 2) with an offset that decays to zero, in the
/// layout rpb writes (with `time`, h = 0.1 s).
fn trajectories(scenarios: &[u64], steps: usize, delta_scale: f64) -> String {
    let old = trajectories_without_time(scenarios, steps, delta_scale);
    let mut lines = old.lines();
    lines.next();
    let mut csv = format!("{}\n", TRAJECTORY_COLUMNS.join(","));
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let t: f64 = cells[1].parse().unwrap();
        writeln!(
            csv,
            "{},{},{},{}",
            cells[0],
            cells[1],
            0.1 * t,
            cells[2..].join(",")
        )
        .unwrap();
    }
    csv
}

/// As [`trajectories`], in the layout of rpb versions without the `time` column.
fn trajectories_without_time(scenarios: &[u64], steps: usize, delta_scale: f64) -> String {
    let mut csv = format!("{TRAJECTORY_HEADER}\n");
    for &id in scenarios {
        for t in 0..steps {
            let s = t as f64 / (steps - 1) as f64;
            for agent in 0..2 {
                let side = if agent == 0 { -1.0 } else { 1.0 };
                let (x, y) = (side * 2.0 * (1.0 - 2.0 * s), -2.0 + 4.0 * s);
                let delta = delta_scale * (-(t as f64) / 5.0).exp();
                let target = (-side * 2.0 + 0.1 * id as f64, 2.0);
                writeln!(
                    csv,
                    "{id},{t},{agent},{x},{y},0,0,{},{},{delta},{}",
                    target.0, target.1, -delta
                )
                .unwrap();
            }
        }
    }
    csv
}

/// `epochs + 1` rows of a decaying loss from `start` down to about 1; `best_at` flagged.
fn loss_curve(epochs: usize, start: f64, best_at: &[usize]) -> String {
    let mut csv = String::from(
        "epoch,train_loss,val_loss,train_tracking,train_speed,train_control,\
         train_collision,train_obstacle,val_tracking,val_speed,val_control,val_collision,\
         val_obstacle,best,lr,wall_seconds\n",
    );
    for e in 0..=epochs {
        let train = 1.0 + start * (-(e as f64) / 3.0).exp();
        let val = 1.1 * train;
        let best = u8::from(best_at.contains(&e));
        writeln!(
            csv,
            "{e},{train},{val},0,0,0,0,0,0,0,0,0,0,{best},0.001,{e}"
        )
        .unwrap();
    }
    csv
}

fn error_text(result: Result<Vec<PathBuf>>) -> String {
    format!("{:#}", result.expect_err("expected an error"))
}

#[test]
fn eval_folder_overlays_its_scenarios_and_draws_their_decay() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "trajectories.csv",
        &trajectories(&[0, 1, 2, 3, 4, 5], 30, 0.5),
    );
    write(dir.path(), "obstacles.csv", OBSTACLES);
    write(
        dir.path(),
        "metrics.json",
        "{\"variant\": \"rpb\", \"scenarios\": 6}",
    );
    let files = plot_path(dir.path(), None).unwrap();
    assert_eq!(names(&files), ["trajectories.svg", "delta.svg"]);
    for file in &files {
        assert_eq!(file.parent(), Some(dir.path()));
    }
    let svg = read(&files[0]);
    assert!(svg.starts_with("<svg"));
    // Drawn at 4 × and declared at the nominal size: quarter-pixel coordinates.
    assert!(
        svg.starts_with("<svg width=\"680\" height=\"520\" viewBox=\"0 0 2720 2080\""),
        "{}",
        &svg[..120]
    );
    assert!(svg.contains("rPB: closed-loop trajectories"));
    // The caption names the file, its folder and the scenarios drawn.
    let folder = std::fs::canonicalize(dir.path()).unwrap();
    let folder = folder.file_name().unwrap().to_string_lossy();
    assert!(
        svg.contains(&format!("trajectories.csv of {folder}, test scenarios 0–5")),
        "{svg:.2000}"
    );
    for label in [
        "robot 1",
        "robot 2",
        "start",
        "target",
        "obstacle (radius)",
        ">\nx [m]\n<",
        ">\ny [m]\n<",
    ] {
        assert!(svg.contains(label), "missing {label:?}");
    }
    // Robot 1 blue, robot 2 orange.
    assert!(svg.contains("#1F77B4") && svg.contains("#FF7F0E"));
    // 2 obstacles × (2σ halo + radius disc) + 6 × 2 target stars + the legend's star.
    assert_eq!(count(&svg, "<polygon"), 4 + 12 + 1);
    // 6 × 2 starts (fill + outline) + legend: start (2) and the two obstacle discs.
    assert_eq!(count(&svg, "<circle"), 24 + 4);
    let delta = read(&files[1]);
    for label in [
        "offset ‖δ‖ [m]",
        "tracking error [m]",
        "time [s]",
        "rPB",
        "1e-1",
    ] {
        assert!(delta.contains(label), "missing {label:?}");
    }
    // The time axis ends at the last step's time (h = 0.1 s, 30 steps: 2.9 s).
    assert!(delta.contains(">\n2.5\n<"), "a tick at 2.5 s");
}

#[test]
fn trajectories_without_a_time_column_are_plotted_against_steps() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "trajectories.csv",
        &trajectories_without_time(&[0], 30, 0.5),
    );
    let files = plot_path(dir.path(), None).unwrap();
    let delta = read(files.last().unwrap());
    assert!(delta.contains(">\nstep\n<") && !delta.contains("time [s]"));
}

#[test]
fn run_folder_gives_log_scale_loss_curve_and_eval_figures() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "loss_curve.csv",
        &loss_curve(20, 5000.0, &[0, 3, 9, 17]),
    );
    write(dir.path(), "config.toml", "");
    write(
        dir.path(),
        "eval/trajectories.csv",
        &trajectories(&[7], 10, 0.0),
    );
    write(dir.path(), "eval/obstacles.csv", OBSTACLES);
    // The evaluation's record of what it evaluated, which the figures repeat.
    let mut evaluated = crate::experiment::io::provenance::Provenance::now("evaluation").scenarios(
        "test",
        5,
        1,
        10,
        Some(10),
    );
    evaluated
        .inputs
        .push(crate::experiment::io::provenance::InputRun {
            label: "run".into(),
            folder: "runs/some_run".into(),
            checkpoint: "runs/some_run/best.json".into(),
            checkpoint_sha256: "ab".repeat(32),
            seed: None,
        });
    evaluated.write_into(&dir.path().join("eval")).unwrap();
    let out = dir.path().join("figures");
    let files = plot_path(dir.path(), Some(&out)).unwrap();
    assert_eq!(
        names(&files),
        ["loss_curve.svg", "trajectories.svg", "delta.svg"]
    );
    assert!(files.iter().all(|f| f.starts_with(&out) && f.is_file()));
    let svg = read(&files[0]);
    for label in [
        "training and validation loss",
        "loss (log scale)",
        "train",
        "validation",
        "epoch",
    ] {
        assert!(svg.contains(label), "missing {label:?}");
    }
    // What drew it: version, commit and command, as the other outputs' provenance.
    assert!(
        svg.contains(
            "<metadata id=\"rpb-provenance\">{\"format\":\"rpb-provenance\",\"output\":\"figure\""
        ),
        "no provenance"
    );
    assert!(
        svg.contains(&format!("<desc>rpb {}", env!("CARGO_PKG_VERSION"))),
        "no description"
    );
    // ... and what it draws: the evaluated run's checkpoint and hash, the scenario set.
    for f in &files {
        let svg = read(f);
        let meta = svg
            .split("<metadata id=\"rpb-provenance\">")
            .nth(1)
            .and_then(|m| m.split("</metadata>").next())
            .unwrap();
        let record: serde_json::Value = serde_json::from_str(meta).unwrap();
        assert_eq!(
            record["inputs"][0]["checkpoint"], "runs/some_run/best.json",
            "{f:?}"
        );
        assert_eq!(record["inputs"][0]["checkpoint_sha256"], "ab".repeat(32));
        assert_eq!(record["scenarios"]["seed"], 5);
    }
    // The caption is a line of its own, after the title.
    assert!(svg.contains("loss_curve.csv of "), "no caption");
    // The title once (an earlier caption repeated it, joined to the file name).
    assert_eq!(svg.matches("training and validation loss").count(), 1);
    // The last flagged row is the overall best.
    assert!(svg.contains("best: epoch 17"));
    assert!(
        svg.contains(">\n1000\n<"),
        "decade tick labels on the log axis"
    );
    // The base controller's δ is identically zero: said so on the figure.
    assert!(read(&files[2]).contains("0 throughout"));
}

#[test]
fn a_positive_loss_is_on_a_log_axis_and_the_rest_on_a_linear_one() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "loss_curve.csv", &loss_curve(10, 20.0, &[0, 4]));
    let files = plot_path(&path, None).unwrap();
    assert_eq!(names(&files), ["loss_curve.svg"]);
    let svg = read(&files[0]);
    assert!(svg.contains("loss (log scale)"));
    assert!(svg.contains("best: epoch 4"));
    // Epochs without a validation (empty cells) keep their training loss.
    let text = loss_curve(10, 20.0, &[0]);
    let lines: Vec<String> = text
        .lines()
        .enumerate()
        .map(|(i, l)| {
            if i > 0 && i % 2 == 0 {
                let mut c: Vec<&str> = l.split(',').collect();
                c[2] = "";
                c.join(",")
            } else {
                l.to_string()
            }
        })
        .collect();
    let path = write(dir.path(), "loss_curve.csv", &(lines.join("\n") + "\n"));
    assert_eq!(names(&plot_path(&path, None).unwrap()), ["loss_curve.svg"]);
}

#[test]
fn compare_folder_gives_one_panel_per_controller_in_compare_order() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "compare.csv",
        "controller,variant,loss\nbase,base,3\ncorridor,rpb,1\ncorridor_bpb,bpb,2\n",
    );
    write(dir.path(), "compare.md", "");
    write(dir.path(), "obstacles.csv", OBSTACLES);
    for (label, scale) in [("base", 0.0), ("corridor", 0.5)] {
        let name = format!("trajectories_{label}.csv");
        write(dir.path(), &name, &trajectories(&[0, 1], 20, scale));
    }
    // corridor_bpb lacks scenario 1: its panel shows one.
    write(
        dir.path(),
        "trajectories_corridor_bpb.csv",
        &trajectories(&[0], 20, 1.0),
    );
    let files = plot_path(dir.path(), None).unwrap();
    assert_eq!(names(&files), ["compare.svg", "delta.svg"]);
    let svg = read(&files[0]);
    assert!(
        svg.contains("closed-loop trajectories: base vs rPB (corridor) vs bPB (corridor_bpb)")
            && svg.contains("test scenarios 0–1"),
        "{svg:.600}"
    );
    let at = |label: &str| svg.find(&format!(">\n{label}\n<")).unwrap();
    assert!(at("base") < at("rPB") && at("rPB") < at("bPB"));
    // Three panels of 2 obstacles × 2 discs, 2 + 2 + 1 scenarios' two stars, the legend's.
    assert_eq!(count(&svg, "<polygon"), 3 * 4 + 5 * 2 + 1);
    let delta = read(&files[1]);
    assert!(delta.contains("rPB") && delta.contains("bPB"));
    assert!(
        delta.contains("base: 0 throughout"),
        "the base controller has δ = 0"
    );
    // Passing compare.csv itself plots the same folder.
    let again = plot_path(&dir.path().join("compare.csv"), None).unwrap();
    assert_eq!(names(&again), names(&files));
    // Labels asked for replace the methods' names; an older compare.csv without variants
    // gets them from its labels.
    let options = PlotOptions {
        labels: vec![("corridor".into(), "rPB, corridor".into())],
        ..PlotOptions::default()
    };
    plot_with(dir.path(), &options).unwrap();
    assert!(read(&files[0]).contains("base vs rPB, corridor vs bPB (corridor_bpb)"));
    write(
        dir.path(),
        "compare.csv",
        "controller,loss\nbase,3\ncorridor,1\ncorridor_bpb,2\n",
    );
    plot_path(dir.path(), None).unwrap();
    assert!(read(&files[0]).contains("base vs corridor vs bPB"));
}

#[test]
fn single_csv_files_are_dispatched_on_their_header() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let obstacles = write(dir.path(), "obstacles.csv", OBSTACLES);
    let files = plot_path(&obstacles, Some(&out)).unwrap();
    assert_eq!(names(&files), ["obstacles.svg"]);
    assert!(read(&files[0]).contains("obstacle field"));
    // A trajectories file under any name; its label comes from `trajectories_<label>`.
    let rpb = write(
        dir.path(),
        "trajectories_rpb.csv",
        &trajectories(&[3], 12, 0.2),
    );
    let files = plot_path(&rpb, Some(&out)).unwrap();
    assert_eq!(names(&files), ["trajectories_rpb.svg", "delta_rpb.svg"]);
    assert!(read(&files[0]).contains("rpb: closed-loop trajectories"));
    assert!(read(&files[0]).contains("trajectories_rpb.csv of "));
    assert!(read(&files[0]).contains(", test scenario 3\n"));
    let odd = write(dir.path(), "mine.csv", &trajectories(&[0], 5, 0.0));
    let files = plot_path(&odd, Some(&out)).unwrap();
    assert_eq!(names(&files), ["trajectories_mine.svg", "delta_mine.svg"]);
}

#[test]
fn chosen_scenarios_are_plotted_in_order_and_unknown_ones_rejected() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "trajectories.csv",
        &trajectories(&[0, 2, 5], 8, 0.1),
    );
    let options = PlotOptions {
        scenarios: vec![5, 2],
        ..PlotOptions::default()
    };
    let files = plot_with(dir.path(), &options).unwrap().files;
    assert_eq!(names(&files), ["trajectories.svg", "delta.svg"]);
    let svg = read(&files[0]);
    assert!(svg.contains("test scenarios 5, 2"));
    // Without obstacles.csv the paths are still drawn, and no obstacle legend entry.
    assert!(!svg.contains("obstacle (radius)"));
    let options = PlotOptions {
        scenarios: vec![9],
        ..PlotOptions::default()
    };
    let message = error_text(plot_with(dir.path(), &options).map(|p| p.files));
    assert!(message.contains("trajectories.csv") && message.contains("no scenario 9"));
    assert!(message.contains("present: 0, 2, 5"), "{message}");
}

#[test]
fn garbled_csvs_are_errors_naming_the_file_line_and_column() {
    let dir = tempfile::tempdir().unwrap();
    let mut text = trajectories_without_time(&[0], 4, 0.0);
    text = text.replacen("\n0,1,0,", "\n0,1,0,abc", 1);
    let path = write(dir.path(), "trajectories.csv", &text);
    let message = error_text(plot_path(&path, None));
    assert!(message.contains(&path.display().to_string()), "{message}");
    assert!(
        message.contains("line 4") && message.contains("`px`"),
        "{message}"
    );
    assert!(message.contains("not a number"), "{message}");

    let path = write(
        dir.path(),
        "short.csv",
        &format!("{TRAJECTORY_HEADER}\n0,0,0,1,2\n"),
    );
    let message = error_text(plot_path(&path, None));
    assert!(message.contains("short.csv") && message.contains("malformed CSV"));

    let path = write(
        dir.path(),
        "agent.csv",
        &format!("{TRAJECTORY_HEADER}\n0,0,1.5,0,0,0,0,0,0,0,0\n"),
    );
    let message = error_text(plot_path(&path, None));
    assert!(
        message.contains("agent.csv") && message.contains("`agent`"),
        "{message}"
    );

    // A bad obstacles.csv next to good trajectories is reported by its own name.
    let eval = dir.path().join("eval");
    write(&eval, "trajectories.csv", &trajectories(&[0], 4, 0.0));
    write(
        &eval,
        "obstacles.csv",
        "center_x,center_y,cov_x,cov_y,radius\n0,0,-1,0.2,0.5\n",
    );
    let message = error_text(plot_path(&eval, None));
    assert!(
        message.contains("obstacles.csv") && message.contains("line 2"),
        "{message}"
    );

    // A known file name with a damaged header: the missing columns are named.
    let path = write(
        dir.path(),
        "loss_curve.csv",
        "epoch,train_loss,val_loss\n0,1,1\n",
    );
    let message = error_text(plot_path(&path, None));
    assert!(message.contains("loss_curve.csv"), "{message}");
    assert!(message.contains("missing column(s) best"), "{message}");
}

#[test]
fn unknown_inputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let message = error_text(plot_path(&dir.path().join("nope"), None));
    assert!(message.contains("nope") && message.contains("no such file"));
    let message = error_text(plot_path(dir.path(), None));
    assert!(
        message.contains("not a run, eval or compare folder"),
        "{message}"
    );
    let path = write(dir.path(), "other.csv", "a,b\n1,2\n");
    let message = error_text(plot_path(&path, None));
    assert!(
        message.contains("other.csv") && message.contains("`a,b`"),
        "{message}"
    );
    let path = write(dir.path(), "empty.csv", "");
    let message = error_text(plot_path(&path, None));
    assert!(
        message.contains("empty.csv") && message.contains("empty"),
        "{message}"
    );
    let path = write(
        dir.path(),
        "header_only.csv",
        &format!("{TRAJECTORY_HEADER}\n"),
    );
    let message = error_text(plot_path(&path, None));
    assert!(message.contains("no data rows"), "{message}");
}

#[test]
fn compare_folder_problems_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    write(
        dir.path(),
        "compare.csv",
        "controller,loss\nbase,1\nrpb,2\n",
    );
    write(
        dir.path(),
        "trajectories_base.csv",
        &trajectories(&[0], 4, 0.0),
    );
    let message = error_text(plot_path(dir.path(), None));
    assert!(message.contains("`rpb`") && message.contains("trajectories_rpb.csv"));
    write(dir.path(), "compare.csv", "controller,loss\n../x,1\n");
    let message = error_text(plot_path(dir.path(), None));
    assert!(
        message.contains("compare.csv") && message.contains("`../x`"),
        "{message}"
    );
}

#[test]
fn rollout_of_the_library_plots() {
    use crate::core::controller::Variant;
    use crate::core::rollout::{ClosedLoop, Trajectory};
    use crate::experiment::bench::cases::Problem;
    let p = Problem::paper(Variant::Rpb, 60, 2, 1);
    let compiled = p.controller.compile();
    let closed_loop = ClosedLoop {
        plant: &p.plant,
        model: &p.plant,
        controller: &compiled,
        loss: &p.loss,
    };
    let mut csv = format!("{TRAJECTORY_HEADER}\n");
    for (id, scenario) in p.scenarios.iter().enumerate() {
        let mut tr = Trajectory::default();
        closed_loop.simulate(scenario, p.horizon, Some(&mut tr));
        for t in 0..tr.horizon {
            let x = &tr.x[t * 8..t * 8 + 8];
            let (d, r) = (&tr.delta[t * 4..t * 4 + 4], &tr.r[t * 4..t * 4 + 4]);
            for a in 0..2 {
                let (x, d, r) = (&x[4 * a..], &d[2 * a..], &r[2 * a..]);
                let row = [x[0], x[1], x[2], x[3], r[0], r[1], d[0], d[1]];
                let row: Vec<String> = row.iter().map(f64::to_string).collect();
                writeln!(csv, "{id},{t},{a},{}", row.join(",")).unwrap();
            }
        }
    }
    let mut obstacles = String::from("center_x,center_y,cov_x,cov_y,radius\n");
    for o in &p.loss.obstacles {
        let [cx, cy] = o.center;
        let [sx, sy] = o.cov;
        writeln!(obstacles, "{cx},{cy},{sx},{sy},{}", o.radius).unwrap();
    }
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "trajectories.csv", &csv);
    write(dir.path(), "obstacles.csv", &obstacles);
    let files = plot_path(dir.path(), None).unwrap();
    assert_eq!(files.len(), 2);
    let svg = read(&files[0]);
    // 4 obstacles × 2 discs, 2 targets per scenario, the legend's star.
    assert_eq!(count(&svg, "<polygon"), 8 + 2 * p.scenarios.len() + 1);
}

#[test]
fn equal_aspect_gives_one_scale_on_both_axes() {
    let b = Bounds {
        x: (-1.0, 1.0),
        y: (0.0, 4.0),
    };
    let fitted = b.fit_aspect((300, 200));
    let per_pixel_x = (fitted.x.1 - fitted.x.0) / 300.0;
    let per_pixel_y = (fitted.y.1 - fitted.y.0) / 200.0;
    assert!((per_pixel_x - per_pixel_y).abs() < 1e-12);
    assert!(fitted.x.0 <= -1.0 && fitted.x.1 >= 1.0 && fitted.y == (0.0, 4.0));
}

#[test]
fn log_scale_and_tick_text() {
    assert!(wants_log_scale(&[0.5, 1.0, 60.0]));
    // A log axis for every positive loss, also within a decade ...
    assert!(wants_log_scale(&[0.5, 1.0, 5.1]));
    assert!(wants_log_scale(&[0.5, 1.0, 4.9]));
    assert!(wants_log_scale(&[0.61, 0.6]));
    assert!(!wants_log_scale(&[0.0, 1.0, 1e6]));
    // ... with at least four ticks, of 1, 2, 5 or finer steps.
    assert_eq!(
        log_ticks(0.9, 120.0),
        [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0]
    );
    let ticks = log_ticks(0.15, 0.45);
    assert_eq!(
        ticks.iter().map(|t| log_tick(*t)).collect::<Vec<_>>(),
        ["0.2", "0.3", "0.4"]
    );
    let fine = log_ticks(0.601, 0.648);
    assert!(
        fine.len() >= 4 && fine.iter().all(|t| (0.601..=0.648).contains(t)),
        "{fine:?}"
    );
    assert_eq!(log_tick(0.025), "0.025");
    assert_eq!(log_tick(0.0025), "2.5e-3");
    assert_eq!(log_tick(2.5e-5), "2.5e-5");
    assert_eq!(log_tick(0.62000000001), "0.62");
    assert!(!wants_log_scale(&[f64::NAN]));
    assert_eq!(format_tick(3.0), "3");
    assert_eq!(format_tick(-0.5), "-0.5");
    assert_eq!(format_tick(-0.0), "0");
    assert_eq!(format_tick(1e6), "1e6");
    assert_eq!(format_value(1167.1588), "1167");
    assert_eq!(format_value(12.2895), "12.29");
    assert_eq!(format_value(0.012345), "0.01235");
    assert_eq!(format_value(2.5e7), "2.500e7");
}

/// A pendulum's evaluation through the library's writers and a comparison folder of two
/// controllers: outputs, states with their limit, and the comparison on shared axes.
#[test]
fn plants_other_than_the_robots_plot_their_outputs_states_and_limits() {
    use crate::core::controller::{Controller, ControllerSpec, Variant};
    use crate::core::loss::{LossConfig, StateLimit};
    use crate::core::plant::{BuiltinPlant, Pendulums};
    use crate::core::rng::Rng;
    use crate::core::rollout::Scenario;
    use crate::experiment::eval::{EvalSettings, evaluate_plant};
    use crate::experiment::io::schema::{write_rollouts, write_signal_rollouts};
    use crate::experiment::signals::{KindSignals, SignalNames};
    let plant = BuiltinPlant::Pendulum(Pendulums::with_default_gains(2).unwrap());
    let pendulum_names = SignalNames::defaults(KindSignals::Pendulum { links: 2 });
    let mut loss = LossConfig::quadratic(1.0, 0.0, 0.0);
    loss.limits.push(StateLimit {
        state: 0,
        min: Some(-0.6),
        max: Some(1.1),
        weight: 1.0,
        margin: 0.0,
    });
    let set: Vec<Scenario> = (0..3)
        .map(|i| Scenario::constant(vec![-0.5, 0.0, 0.2, 0.0], vec![1.0, 0.1 * i as f64]))
        .collect();
    let settings = EvalSettings {
        target_tolerance: 0.01,
        time_step: 0.01,
    };
    let rpb = Controller::random(
        &ControllerSpec::paper(Variant::Rpb),
        4,
        2,
        &mut Rng::seed_from_u64(2),
    );
    let dir = tempfile::tempdir().unwrap();
    let eval = dir.path().join("eval");
    let cmp = dir.path().join("cmp");
    std::fs::create_dir_all(&eval).unwrap();
    std::fs::create_dir_all(&cmp).unwrap();
    let mut rows = String::from("controller,variant,mean_loss\n");
    for (label, c) in [("base", Controller::base()), ("rpb", rpb)] {
        let (m, trs) = evaluate_plant(&plant, &plant, &c, &loss, &set, 100, 200, 2, &settings);
        write_rollouts(
            &cmp,
            &format!("_{label}"),
            &plant,
            &pendulum_names,
            &loss,
            &trs,
            8,
        )
        .unwrap();
        writeln!(rows, "{label},{label},{}", m.mean_loss.unwrap()).unwrap();
        if label == "rpb" {
            write_signal_rollouts(&eval, "", &plant, 0.01, &loss, &trs, 8).unwrap();
        }
    }
    write(&cmp, "compare.csv", &rows);
    // A plant rpb knows nothing of has numbered signals without units ...
    assert!(
        read(&eval.join("trajectories.csv"))
            .starts_with("scenario,t,time,channel,name,unit,output,ref,delta\n0,0,0,0,y0,,")
    );
    assert!(
        read(&eval.join("states.csv"))
            .starts_with("scenario,t,time,state,name,unit,value\n0,0,0,0,x0,,")
    );
    assert_eq!(
        read(&eval.join("limits.csv")),
        "state,name,unit,min,max\n0,x0,,-0.6,1.1\n"
    );
    // ... the pendulum's are its angles and rates.
    assert_eq!(
        read(&cmp.join("limits.csv")),
        "state,name,unit,min,max\n0,θ0,rad,-0.6,1.1\n"
    );
    assert!(read(&cmp.join("states_rpb.csv")).contains("\n0,0,0,1,ω0,rad/s,"));
    assert!(read(&cmp.join("signals.csv")).contains("\ninput,1,τ1,N·m\n"));
    assert!(
        read(&cmp.join("decay_rpb.csv"))
            .starts_with("scenario,t,time,delta_norm,tracking_error\n0,0,0,")
    );
    let files = plot_path(dir.path(), None).unwrap();
    assert_eq!(names(&files), ["outputs.svg", "states.svg", "delta.svg"]);
    let states = read(&dir.path().join("states.svg"));
    assert!(
        states.contains("limit 1.100") && states.contains("limit -0.600"),
        "the limits are drawn"
    );
    assert!(states.contains("test scenarios 0–1"));
    let outputs = read(&dir.path().join("outputs.svg"));
    assert!(outputs.contains("δ of y1") && outputs.contains("reference"));
    let files = plot_path(&cmp, None).unwrap();
    assert_eq!(names(&files), ["compare.svg", "delta.svg"]);
    let svg = read(&cmp.join("compare.svg"));
    assert!(svg.contains("base vs rPB (rpb)") && svg.contains("limit 1.100"));
    // The pendulum's comparison names its angles in radians.
    assert!(
        svg.contains("θ0 [rad]") && svg.contains("θ1 [rad]"),
        "{svg:.3000}"
    );
    assert!(read(&cmp.join("delta.svg")).contains("tracking error [rad]"));
    // Single files: the states CSV alone is plotted, limits alone are refused clearly.
    let files = plot_path(&eval.join("states.csv"), Some(&dir.path().join("single"))).unwrap();
    assert_eq!(names(&files), ["states.svg"]);
    let err = error_text(plot_path(&eval.join("limits.csv"), None));
    assert!(
        err.contains("limits are drawn with the states they bound"),
        "{err}"
    );
    // A bad cell is named by file, line and column.
    write(
        &eval,
        "trajectories.csv",
        "scenario,t,time,channel,output,ref,delta\n0,0,0,0,x,1,0\n",
    );
    let err = error_text(plot_path(&eval.join("trajectories.csv"), None));
    assert!(
        err.contains("line 2, column `output`: `x` is not a number"),
        "{err}"
    );
}

#[test]
fn a_run_without_obstacles_is_plotted_with_every_target_of_its_robots() {
    let dir = tempfile::tempdir().unwrap();
    // The header alone: what a config without obstacles writes.
    write(
        dir.path(),
        "obstacles.csv",
        "center_x,center_y,cov_x,cov_y,radius\n",
    );
    // Two robots whose target changes halfway (waypoints).
    let mut csv = String::from(TRAJECTORY_HEADER);
    csv.push('\n');
    for t in 0..20 {
        for a in 0..2 {
            let target = if t < 10 {
                1.0 + a as f64
            } else {
                -3.0 - a as f64
            };
            csv.push_str(&format!(
                "0,{t},{a},{},{},0,0,{target},{target},0,0\n",
                0.1 * t as f64,
                0.05 * t as f64
            ));
        }
    }
    write(dir.path(), "trajectories.csv", &csv);
    let files = plot_path(dir.path(), None).unwrap();
    let svg = read(&files[0]);
    // Two stars per robot: a star is a 10-point polygon, drawn filled and outlined.
    let stars = svg.matches("<polygon").count();
    let starts_only = {
        let mut single = csv.clone();
        single = single
            .lines()
            .map(|l| l.replace(",-3,-3,", ",1,1,").replace(",-4,-4,", ",2,2,"))
            .collect::<Vec<_>>()
            .join("\n");
        write(dir.path(), "trajectories.csv", &single);
        let files = plot_path(dir.path(), None).unwrap();
        read(&files[0]).matches("<polygon").count()
    };
    assert_eq!(stars, starts_only + 2, "{stars} vs {starts_only}");
}
