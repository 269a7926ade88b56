//! Hostile input to `[plant] kind = "equations"`, end to end through `rpb train`: every bad
//! config is refused with exit code 2, its place (file:line:column, inside the expression
//! string where the problem is in one) and how to fix it — never a panic, a stack overflow,
//! an allocation abort or a build that does not end. Also: the places inside strings with
//! escape sequences and in lists written over several lines.

use std::process::{Command, Output};

/// A damped mass on a spring, x = [p, v], the force F its input, p tracked; `equations` is
/// the TOML of the equations list, `extra` more TOML after `[plant]`'s keys.
fn mass(equations: &str, extra: &str) -> String {
    format!(
        "[plant]\nkind = \"equations\"\nh = 0.05\nstates = [\"p\", \"v\"]\ninputs = [\"F\"]\n\
         params = {{ m = 2.0, k = 1.0, b = 0.5 }}\noutputs = [\"p\"]\nvelocities = [1]\n\
         equations = {equations}\n{extra}"
    )
}

const GOOD: &str = "[\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m\"]";

/// `rpb train` on `text` as bad.toml in a fresh folder.
fn train(text: &str) -> Output {
    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("bad.toml"), text).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_rpb"))
        .args(["train", "bad.toml", "--quiet"])
        .current_dir(dir.path())
        .output()
        .expect("run rpb");
    assert!(
        !dir.path().join("runs").exists(),
        "a refused config must not create a run folder"
    );
    o
}

/// `text` is refused with exit code 2, no panic, and a message with every needle; returns
/// the message.
fn refused(text: &str, needles: &[&str]) -> String {
    let o = train(text);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    for n in needles {
        assert!(err.contains(n), "expected {n:?} in:\n{err}");
    }
    err
}

/// The number of problems the message reports.
fn problems(err: &str) -> usize {
    err.lines()
        .next()
        .and_then(|l| l.split(": ").nth(2))
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of problems in:\n{err}"))
}

/// "bad.toml:L:C" of the first occurrence of `needle` in `text` after `after` (C counts
/// characters, 1-based).
fn place(text: &str, after: &str, needle: &str) -> String {
    let start = text.find(after).unwrap();
    let at = start + text[start..].find(needle).unwrap();
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let col = before[before.rfind('\n').map_or(0, |i| i + 1)..]
        .chars()
        .count()
        + 1;
    format!("bad.toml:{line}:{col}")
}

const DEPTH: &str = "nests more than 256 levels deep";

#[test]
fn deeply_nested_expressions_are_refused_with_the_depth_not_a_stack_overflow() {
    let deep = [
        format!("{}v{}", "(".repeat(300), ")".repeat(300)),
        format!("{}v{}", "sin(".repeat(300), ")".repeat(300)),
        format!("{}v", "-".repeat(300)),
        format!("v{}", "^v".repeat(300)),
        vec!["v"; 300].join(" + "),
        vec!["v"; 300].join("*"),
    ];
    for e in &deep {
        let text = mass(&format!("[\"dp/dt = v\", \"dv/dt = {e}\"]"), "");
        let err = refused(
            &text,
            &["plant.equations[1]", DEPTH, "split it into definitions"],
        );
        assert!(err.contains("bad.toml:9:"), "{err}");
    }
    // The same depth reached through a chain of definitions (each shallow).
    let mut eqs: Vec<String> = vec!["a0 = v".into()];
    eqs.extend((1..300).map(|i| format!("a{i} = a{} + 1", i - 1)));
    eqs.push("dp/dt = v".into());
    eqs.push("dv/dt = (F - k*p - b*v)/m + 0*a299".into());
    let list = format!(
        "[{}]",
        eqs.iter()
            .map(|e| format!("\"{e}\""))
            .collect::<Vec<_>>()
            .join(", ")
    );
    refused(
        &mass(&list, ""),
        &[DEPTH, "counted through the definitions it uses"],
    );
    // 256 levels are still accepted (the limit is the one documented, not lower).
    let ok = format!("{}v{}", "(".repeat(200), ")".repeat(200));
    let text = mass(
        &format!("[\"dp/dt = v\", \"dv/dt = (F - k*p - b*{ok})/m\"]"),
        "[loss]\nmin_dist = -1\n",
    );
    let err = refused(&text, &["loss.min_dist"]);
    assert!(!err.contains(DEPTH), "{err}");
}

#[test]
fn an_expression_longer_than_a_mebibyte_is_refused_by_its_length() {
    // 2 MiB of a flat sum: the length is what is refused (before any parsing).
    let long = vec!["v"; 1 << 20].join("+");
    assert!(long.len() >= (2 << 20) - 1);
    let text = mass(&format!("[\"dp/dt = v\", \"dv/dt = {long}\"]"), "");
    let err = refused(
        &text,
        &[
            &format!("{}: plant.equations[1]", place(&text, "dv/dt", "dv/dt")),
            "bytes long, more than the 1048576 bytes (1 MiB) read",
            "split it into definitions",
        ],
    );
    assert!(!err.contains(DEPTH), "{err}");
    // The shown line is a window around the place, not the whole 2 MiB.
    assert!(err.len() < 4000, "{} bytes of message", err.len());
}

#[test]
fn places_inside_strings_with_escape_sequences_are_exact() {
    // `\t` and `\u0020` (a space) before the unknown name: the column is the name's in the file.
    let text = mass(
        "[\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m\\t+\\u00200*p + vv\"]",
        "",
    );
    refused(
        &text,
        &[
            &format!(
                "{}: plant.equations[1]: unknown name `vv`",
                place(&text, "dv/dt", "vv")
            ),
            "did you mean `v`?",
        ],
    );
    // `\u00e9`: a parameter named é, used before the unknown name.
    let text = mass(
        "[\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + 0*\\u00e9 + vv\"]",
        "",
    )
    .replace("b = 0.5 }", "b = 0.5, \"é\" = 1.0 }");
    refused(
        &text,
        &[&format!(
            "{}: plant.equations[1]: unknown name `vv`",
            place(&text, "dv/dt", "vv")
        )],
    );
    // A multi-line basic string with a line-ending backslash: the place is on the next line.
    let text = mass(
        "[\"dp/dt = v\", \"\"\"dv/dt = (F - k*p \\\n        - b*vv)/m\"\"\"]",
        "",
    );
    refused(
        &text,
        &[&format!(
            "{}: plant.equations[1]: unknown name `vv`",
            place(&text, "dv/dt", "vv")
        )],
    );
}

#[test]
fn an_entry_of_a_list_written_over_several_lines_is_named_by_its_key() {
    // A number among the equations, on its own line.
    let text = mass("[\n    \"dp/dt = v\",\n    3,\n]", "");
    let err = refused(
        &text,
        &[&format!("{}: plant.equations", place(&text, "dp/dt", "3,"))],
    );
    assert!(!err.contains("plant.3"), "{err}");
    // A row of a matrix written over several lines is not a table header.
    let text = mass(
        GOOD,
        "[base_controller]\ngains = \"explicit\"\nk_p = [\n    [1.0, \"x\"],\n]\nk_i = [[-0.1]]\n",
    );
    let err = refused(
        &text,
        &[&format!(
            "{}: base_controller.k_p",
            place(&text, "k_p", "\"x\"")
        )],
    );
    assert_eq!(problems(&err), 1, "{err}");
}

#[test]
fn names_counts_and_empty_strings_are_refused_at_their_place() {
    let text = mass("[\"dp/dt = v\", \"dv/dt = (F - k*p - b*vel)/m\"]", "");
    refused(
        &text,
        &[
            &format!(
                "{}: plant.equations[1]: unknown name `vel`",
                place(&text, "dv/dt", "vel")
            ),
            "did you mean `v`?",
        ],
    );
    refused(
        &mass("[\"dp/dt = v\", \"dv/dt = tanhh(v) + F\"]", ""),
        &["unknown function `tanhh`", "did you mean `tanh`?"],
    );
    refused(
        &mass("[\"dp/dt = v\"]", ""),
        &["plant.equations: 1 state equation for 2 states: no equation for `v`"],
    );
    refused(
        &mass("[\"dp/dt = v\", \"dv/dt = F\", \"dq/dt = F\"]", ""),
        &["plant.equations[2]: `q` is not a state (the states: p, v)"],
    );
    refused(
        &mass("[\"dp/dt = v\", \"\"]", ""),
        &["plant.equations[1]: expected an equation `lhs = rhs`, found no `=`"],
    );
    refused(
        &mass("[\"dp/dt = v\", \"dv/dt =   \"]", ""),
        &["plant.equations[1]: expected an expression, found nothing"],
    );
    refused(
        &mass("[]", "").replace("states = [\"p\", \"v\"]", "states = []"),
        &["no states"],
    );
    // A bad state name is the one problem reported, not what the equations then say of it.
    for states in ["[\"p\", \"\"]", "[\"p\", \"p\"]", "[\"p\", \"2v\"]"] {
        let err = refused(
            &mass(GOOD, "").replace("states = [\"p\", \"v\"]", &format!("states = {states}")),
            &["plant.states[1]"],
        );
        assert_eq!(problems(&err), 1, "{err}");
    }
    refused(
        &mass(GOOD, "").replace("outputs = [\"p\"]", "outputs = [\"\"]"),
        &["plant.outputs[0]", "expected an expression, found nothing"],
    );
}

#[test]
fn recursive_definitions_are_refused_with_the_cycle() {
    refused(
        &mass(
            "[\"a = c\", \"c = a\", \"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + a\"]",
            "",
        ),
        &["is defined in terms of itself", "a → c → a"],
    );
    refused(
        &mass(
            "[\"a = a\", \"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + a\"]",
            "",
        ),
        &[
            "plant.equations[0]",
            "`a` is defined in terms of itself (a → a)",
        ],
    );
    // A definition named as a parameter is a clash, not a cycle.
    refused(
        &mass(
            "[\"a = b\", \"b = a\", \"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + a\"]",
            "",
        ),
        &["plant.equations[1]: `b` cannot be defined"],
    );
}

#[test]
fn non_finite_values_at_the_initial_state_and_the_operating_point_are_found_at_their_character() {
    // At x₀.
    let text = mass(
        "[\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + 0.1/(p - 1)\"]",
        "[base_controller]\nx_op = [2.0, 0.0]\n[data]\ninitial_state = [1.0, 0.0]\n",
    );
    refused(
        &text,
        &[&format!(
            "{}: plant.equations[1]: a division by zero at the initial state",
            place(&text, "dv/dt", "0.1/")
        )],
    );
    // At the operating point (where the base controller is designed), the character too.
    let text = mass("[\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + 0.1/p\"]", "");
    refused(
        &text,
        &[
            &format!(
                "{}: plant.equations[1]: a division by zero at the operating point",
                place(&text, "dv/dt", "0.1/")
            ),
            "base_controller.x_op",
        ],
    );
    let text = mass(
        "[\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/m + log(p - 1)\"]",
        "",
    );
    refused(
        &text,
        &[&format!(
            "{}: plant.equations[1]: `log(…)` is NaN at the operating point",
            place(&text, "dv/dt", "log(")
        )],
    );
    // A parameter that divides by zero.
    let text = mass("[\"dp/dt = v\", \"dv/dt = (F - k*p - b*v)/(m - 2)\"]", "");
    refused(&text, &["plant.equations[1]", "at the operating point"]);
}

#[test]
fn nan_and_infinite_parameters_are_one_problem_each() {
    for (v, shown) in [("nan", "NaN"), ("inf", "inf"), ("-inf", "-inf")] {
        let text = mass(GOOD, "").replace("m = 2.0", &format!("m = {v}"));
        let err = refused(
            &text,
            &[&format!(
                "{}: plant.params.m: is {shown}, expected a finite number",
                place(&text, "params", v)
            )],
        );
        assert_eq!(problems(&err), 1, "{err}");
    }
}

#[test]
fn huge_sizes_are_refused_before_anything_is_built() {
    for (n, shown) in [
        (
            "1000000000",
            "is 1000000000, expected a whole number in 1 … 10000",
        ),
        ("10001", "is 10001, expected a whole number in 1 … 10000"),
        ("0", "is 0, expected a whole number in 1 … 10000"),
    ] {
        let text = mass(GOOD, &format!("substeps = {n}"));
        let err = refused(
            &text,
            &[&format!(
                "{}: plant.substeps: {shown}",
                place(&text, "substeps", n)
            )],
        );
        assert_eq!(problems(&err), 1, "{err}");
    }
    refused(
        &mass(GOOD, "substeps = 18446744073709551615"),
        &["bad.toml:10:12", "TOML integers are 64-bit"],
    );
    refused(
        &mass(GOOD, "substeps = -1"),
        &["plant.substeps", "expected usize"],
    );
    // 100 000 states: refused at `states` by their count, at once.
    let n = 100_000;
    let states: Vec<String> = (0..n).map(|i| format!("\"x{i}\"")).collect();
    let eqs: Vec<String> = (0..n)
        .map(|i| format!("\"x{i}⁺ = 0.5*x{i} + F\""))
        .collect();
    let text = format!(
        "[plant]\nkind = \"equations\"\nh = 0.05\nstates = [{}]\ninputs = [\"F\"]\n\
         outputs = [\"x0\"]\nequations = [{}]\n",
        states.join(", "),
        eqs.join(", ")
    );
    let started = std::time::Instant::now();
    let err = refused(
        &text,
        &[
            "bad.toml:4:10: plant.states: has 100000 names, more than the 256 an equations plant may have",
        ],
    );
    assert_eq!(problems(&err), 1, "{err}");
    // Not a speed claim: a refusal that built the model would take hours, not a minute.
    assert!(started.elapsed().as_secs() < 60);
    let inputs: Vec<String> = (0..300).map(|i| format!("\"u{i}\"")).collect();
    refused(
        &mass(GOOD, "").replace(
            "inputs = [\"F\"]",
            &format!("inputs = [{}]", inputs.join(", ")),
        ),
        &["plant.inputs: has 300 names, more than the 256"],
    );
}

#[test]
fn a_base_controller_written_as_equations_that_leaves_something_out_is_refused_there() {
    let text = mass(
        GOOD,
        "[base_controller]\ngains = \"equations\"\nstates = [\"z\"]\nequations = [\"z⁺ = z + (r + δ - p)\"]\n",
    );
    refused(
        &text,
        &[
            &format!(
                "{}: base_controller.equations: the base controller does not give the input `F`",
                place(&text, "[base_controller]", "[\"z⁺")
            ),
            "one `z⁺ = …` per controller state",
        ],
    );
    let text = mass(
        GOOD,
        "[base_controller]\ngains = \"equations\"\nstates = [\"z\"]\nequations = [\"F = -4*p - 3*v\"]\n",
    );
    refused(
        &text,
        &["base_controller.equations: the base controller has no equation for its state `z`"],
    );
}

#[test]
fn a_step_so_large_that_the_linearisation_overflows_is_refused() {
    let text = mass(GOOD, "").replace("h = 0.05", "h = 1e308");
    refused(&text, &["base_controller.gains", "not finite", "overflows"]);
}

/// Every parameter tensor of a checkpoint's controller (its path in the JSON, its numbers).
fn tensors(v: &serde_json::Value, path: String, out: &mut Vec<(String, Vec<f64>)>) {
    fn flat(v: &serde_json::Value, out: &mut Vec<f64>) {
        match v {
            serde_json::Value::Array(a) => a.iter().for_each(|w| flat(w, out)),
            serde_json::Value::Number(n) => out.push(n.as_f64().unwrap()),
            _ => {}
        }
    }
    match v {
        serde_json::Value::Object(m) => {
            for (k, w) in m {
                tensors(w, format!("{path}.{k}"), out);
            }
        }
        serde_json::Value::Array(a) if a.iter().any(serde_json::Value::is_object) => {
            for (i, w) in a.iter().enumerate() {
                tensors(w, format!("{path}[{i}]"), out);
            }
        }
        serde_json::Value::Array(_) | serde_json::Value::Number(_) => {
            let mut numbers = Vec::new();
            flat(v, &mut numbers);
            if !numbers.is_empty() {
                out.push((path, numbers));
            }
        }
        _ => {}
    }
}

/// The controller's and the optimiser's tensors of the checkpoint.json and best.json that
/// `rpb train config extra…` writes (the config's 300 epochs unless `extra` says otherwise).
fn trained(config: &str, extra: &[&str]) -> Vec<(String, Vec<f64>)> {
    let dir = tempfile::tempdir().expect("temp dir");
    let cfg = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("configs")
        .join(config);
    let mut args = vec![
        "--threads",
        "1",
        "train",
        cfg.to_str().unwrap(),
        "--quiet",
        "--out",
        "run",
    ];
    args.extend(extra);
    let o = Command::new(env!("CARGO_BIN_EXE_rpb"))
        .args(&args)
        .current_dir(dir.path())
        .output()
        .expect("run rpb");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut out = Vec::new();
    for file in ["checkpoint.json", "best.json"] {
        let text = std::fs::read_to_string(dir.path().join("run").join(file)).unwrap();
        let ck: serde_json::Value = serde_json::from_str(&text).unwrap();
        let before = out.len();
        tensors(&ck["controller"], format!("{file}: controller"), &mut out);
        let n: usize = out[before..].iter().map(|(_, t)| t.len()).sum();
        assert!(n > 1000, "{file}: {n} numbers");
        tensors(&ck["adam"], format!("{file}: adam"), &mut out);
        for key in ["epoch", "best_epoch", "best_val_loss"] {
            out.push((format!("{file}: {key}"), vec![ck[key].as_f64().unwrap()]));
        }
    }
    out
}

/// Training configs/corridor_equations.toml gives configs/corridor.toml's checkpoint and best
/// controller to the bit, over the full 300 epochs: the equations plant's step and VJP are
/// the built-in robots' operations in their order (src/core/plant/equations/mod.rs,
/// `build_vjp`), and any last-bit difference would be amplified by the training (before the
/// VJP followed the robots' order, 2 epochs left 1.1e-5 and 300 epochs 9e-3 relative).
#[test]
fn the_corridor_as_equations_trains_to_the_corridors_checkpoint_bit_for_bit() {
    let (a, b) = (
        trained("corridor.toml", &[]),
        trained("corridor_equations.toml", &[]),
    );
    assert_eq!(a.len(), b.len());
    for ((name, x), (other, y)) in a.iter().zip(&b) {
        assert_eq!(name, other);
        assert_eq!(x.len(), y.len(), "{name}");
        for (i, (&p, &q)) in x.iter().zip(y).enumerate() {
            assert_eq!(p.to_bits(), q.to_bits(), "{name}[{i}]: {p} vs {q}");
        }
    }
    // The comparison can fail: another seed's controller is far from this one.
    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
    let other = trained("corridor_equations.toml", &["--seed", "6", "--epochs", "1"]);
    let first = trained("corridor_equations.toml", &["--epochs", "1"]);
    assert!(
        first
            .iter()
            .zip(&other)
            .filter(|(n, _)| n.0.contains("controller"))
            .any(|((_, x), (_, y))| x.iter().zip(y).any(|(&p, &q)| rel(p, q) > 1e-3))
    );
}
