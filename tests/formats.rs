//! docs/FORMATS.md against the files rpb really writes: a short training run and evaluation
//! of the robots (explicit gains) and of the pendulum (with limits), and a comparison, in a
//! temporary folder. Every CSV's header must be a column list the document gives (so a
//! column documented and not written, or written and not documented, fails), every
//! metrics.json key must be documented and every documented one written by some plant, and
//! the document's formula for row t = 0 of the trajectories must reproduce the file.

use crate::common;

use common::Sandbox;
use std::collections::BTreeSet;

fn doc() -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/FORMATS.md")).unwrap()
}

/// The text of the section of `doc` whose heading starts with `heading`, to the next
/// heading of the same level.
fn section<'a>(doc: &'a str, heading: &str) -> &'a str {
    let start = doc
        .find(&format!("\n{heading}"))
        .unwrap_or_else(|| panic!("FORMATS.md has no heading {heading:?}"));
    let body = &doc[start + 1..];
    let level = heading.split(' ').next().unwrap();
    let end = body[level.len()..]
        .find(&format!("\n{level} "))
        .map_or(body.len(), |e| e + level.len());
    &body[..end]
}

/// Every backticked span of `text`.
fn code_spans(text: &str) -> Vec<String> {
    text.split('`')
        .enumerate()
        .filter(|(i, _)| i % 2 == 1)
        .map(|(_, s)| s.to_string())
        .collect()
}

/// The backticked column lists of the document: spans of two or more comma-separated names.
fn documented_headers(doc: &str) -> BTreeSet<String> {
    code_spans(doc)
        .into_iter()
        .filter(|s| {
            s.contains(',')
                && s.split(',').all(|c| {
                    !c.is_empty()
                        && c.chars()
                            .all(|ch| ch.is_ascii_lowercase() || ch.is_ascii_digit() || ch == '_')
                })
        })
        .collect()
}

/// The names in the first cell of each row of the first table of `text`.
fn first_cells(text: &str) -> Vec<String> {
    text.lines()
        .filter(|l| l.starts_with("| `"))
        .flat_map(|l| code_spans(l.split('|').nth(1).unwrap_or("")))
        .collect()
}

fn header(sb: &Sandbox, rel: &str) -> String {
    sb.read(rel).lines().next().unwrap_or("").to_string()
}

fn assert_documented(sb: &Sandbox, rel: &str, documented: &BTreeSet<String>) {
    let h = header(sb, rel);
    assert!(
        documented.contains(&h),
        "{rel}: its header `{h}` is not a column list of docs/FORMATS.md (documented: {documented:#?})"
    );
}

/// The robots' quick config with explicit gains (so that the test knows K_i).
const ROBOTS: &str = r#"
[experiment]
name = "formats_robots"
seed = 1

[base_controller]
gains = "explicit"
k_p = [[21.3057, -0.0524, 7.3152, -0.0094], [-0.0523, 22.0227, -0.0093, 7.4428]]
k_i = [[-0.9614, 0.0036], [0.0036, -1.0101]]

[data]
horizon = 30
train = 4
validation = 2
test = 3
initial_positions = [[-2.0, -2.0], [2.0, -2.0]]
initial_noise = 0.5
initial_velocity_noise = 0.3

[data.reference]
kind = "box"
x = [-2.0, 2.0]
y = [2.0, 2.0]
min_separation = 1.0

[[loss.obstacles]]
center = [-2.5, 0.0]

[training]
epochs = 2
batch_size = 2
log_interval = 1
"#;

#[test]
fn formats_md_describes_every_column_and_metric_rpb_writes_and_the_first_row() {
    let doc = doc();
    let documented = documented_headers(&doc);
    let sb = Sandbox::new();
    sb.write("robots.toml", ROBOTS);
    sb.ok(&["train", "robots.toml", "--out", "robots", "--quiet"]);
    sb.ok(&[
        "eval",
        "robots",
        "--out",
        "robots_eval",
        "--precision",
        "17",
    ]);
    let pendulum = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/configs/pendulum.toml"
    ))
    .unwrap();
    sb.write("pendulum.toml", &pendulum);
    sb.ok(&[
        "train",
        "pendulum.toml",
        "--out",
        "pendulum",
        "--epochs",
        "1",
        "--quiet",
        "--set",
        "data.train=4",
        "--set",
        "data.validation=2",
        "--set",
        "data.test=3",
        "--set",
        "training.batch_size=2",
    ]);
    sb.ok(&["eval", "pendulum", "--out", "pendulum_eval"]);
    sb.ok(&["compare", "robots", "--out", "cmp"]);

    // Every CSV header is one of the document's column lists.
    for rel in [
        "robots_eval/trajectories.csv",
        "robots_eval/decay.csv",
        "robots_eval/signals.csv",
        "robots_eval/obstacles.csv",
        "robots_eval/metrics.csv",
        "pendulum_eval/trajectories.csv",
        "pendulum_eval/states.csv",
        "pendulum_eval/limits.csv",
        "pendulum_eval/decay.csv",
        "pendulum_eval/signals.csv",
    ] {
        assert_documented(&sb, rel, &documented);
    }
    // The comparison's files of every controller (named by its label).
    let mut per_controller = 0;
    for entry in std::fs::read_dir(sb.path("cmp")).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        if name.ends_with(".csv")
            && (name.starts_with("trajectories_") || name.starts_with("decay_"))
        {
            assert_documented(&sb, &format!("cmp/{name}"), &documented);
            per_controller += 1;
        }
    }
    assert_eq!(
        per_controller, 4,
        "base and the run: trajectories and decay each"
    );
    for rel in ["cmp/scenarios.csv", "cmp/signals.csv", "cmp/obstacles.csv"] {
        assert!(sb.path(rel).is_file(), "{rel}");
    }
    // scenarios.csv: the rows of its table, in order.
    let scenario_columns = first_cells(section(&doc, "## `scenarios.csv`"));
    for rel in ["robots_eval/scenarios.csv", "pendulum_eval/scenarios.csv"] {
        assert_eq!(header(&sb, rel), scenario_columns.join(","), "{rel}");
    }
    // loss_curve.csv: the template with the robots' and the pendulum's (limit) terms.
    let loss = section(&doc, "## `loss_curve.csv`");
    let template = code_spans(loss)
        .into_iter()
        .find(|s| s.starts_with("epoch,"))
        .expect("the loss_curve.csv columns");
    let robot_terms = code_spans(loss.split("robots:").nth(1).unwrap())[0].clone();
    let expand = |terms: &[&str]| {
        let each = |set: &str| {
            terms
                .iter()
                .map(|t| format!("{set}_{t}"))
                .collect::<Vec<_>>()
                .join(",")
        };
        template
            .replace("train_<term>…", &each("train"))
            .replace("val_<term>…", &each("val"))
    };
    let robot_terms: Vec<&str> = robot_terms.split(',').collect();
    assert_eq!(header(&sb, "robots/loss_curve.csv"), expand(&robot_terms));
    assert_eq!(
        header(&sb, "pendulum/loss_curve.csv"),
        expand(&["tracking", "speed", "control", "limit"])
    );
    // compare.csv: controller, variant, then the metrics.
    let compare = section(&doc, "## Comparison folder");
    assert!(compare.contains("`compare.csv`: `controller,variant,` then one column per metric"));
    let robot_metrics: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&sb.read("robots_eval/metrics.json")).unwrap();
    let compare_header = header(&sb, "cmp/compare.csv");
    let mut columns = compare_header.split(',');
    assert_eq!(
        (columns.next(), columns.next()),
        (Some("controller"), Some("variant"))
    );
    for c in columns {
        assert!(
            robot_metrics.contains_key(c),
            "compare.csv column {c} is no metric"
        );
    }

    // metrics.json: every key written is documented, every documented key is written by
    // one of the runs (or needs a changing reference, which these do not have).
    let table: BTreeSet<String> = first_cells(section(&doc, "## `metrics.json` and `metrics.csv`"))
        .into_iter()
        .collect();
    let pendulum_metrics: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&sb.read("pendulum_eval/metrics.json")).unwrap();
    let written: BTreeSet<String> = robot_metrics
        .keys()
        .chain(pendulum_metrics.keys())
        .cloned()
        .collect();
    for key in &written {
        assert!(
            table.contains(key),
            "metrics.json key {key} is not in FORMATS.md"
        );
    }
    let waypoints_only = [
        "reference_switches",
        "mean_last_switch_time",
        "segment_settled_fraction",
        "mean_segment_settling_time",
    ];
    for key in &table {
        assert!(
            written.contains(key) || waypoints_only.contains(&key.as_str()),
            "FORMATS.md documents metric {key}, which no evaluation wrote"
        );
    }
    // metrics.csv holds the same numbers (the variant, a name, is in metrics.json alone).
    let csv_keys: BTreeSet<String> = sb
        .read("robots_eval/metrics.csv")
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().to_string())
        .collect();
    assert_eq!(
        csv_keys,
        robot_metrics
            .keys()
            .filter(|k| *k != "variant")
            .cloned()
            .collect::<BTreeSet<_>>()
    );

    // Row t = 0: positions of x₀, velocities of x₀ plus ∓(h/m)·K_i r₀, the sign as the
    // document writes it.
    let closed_loop = section(&doc, "## The closed loop, and what row t = 0 is");
    let sign = if closed_loop.contains("−(h/m)·K_i r₀") {
        -1.0
    } else {
        assert!(
            closed_loop.contains("(h/m)·K_i r₀"),
            "the t = 0 formula is gone"
        );
        1.0
    };
    let (h, m) = (0.05, 1.0); // the robots' defaults
    let k_i = [[-0.9614, 0.0036], [0.0036, -1.0101]];
    let scenarios = sb.read("robots_eval/scenarios.csv");
    let value = |signal: &str, component: usize| -> f64 {
        scenarios
            .lines()
            .map(|l| l.split(',').collect::<Vec<_>>())
            .find(|c| c[0] == "0" && c[1] == signal && c[2] == "0" && c[3] == component.to_string())
            .map(|c| c[4].parse().unwrap())
            .unwrap()
    };
    let trajectories = sb.read("robots_eval/trajectories.csv");
    let mut checked = 0;
    for row in trajectories.lines().skip(1) {
        let c: Vec<f64> = row.split(',').map(|v| v.parse().unwrap()).collect();
        if c[0] != 0.0 || c[1] != 0.0 {
            continue;
        }
        let a = c[3] as usize;
        let r = [value("reference", 2 * a), value("reference", 2 * a + 1)];
        for axis in 0..2 {
            let position = value("x0", 4 * a + axis);
            let push = sign * (h / m) * (k_i[axis][0] * r[0] + k_i[axis][1] * r[1]);
            let velocity = value("x0", 4 * a + 2 + axis) + push;
            assert_eq!(c[4 + axis], position, "agent {a} axis {axis}: position");
            let got = c[6 + axis];
            assert!(
                (got - velocity).abs() <= 1e-12 * velocity.abs().max(1.0),
                "agent {a} axis {axis}: velocity {got}, the formula gives {velocity}"
            );
        }
        checked += 1;
    }
    assert_eq!(checked, 2, "both robots' first rows");
}
