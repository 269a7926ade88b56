//! `rpb sweep` on a cluster: the tasks of an array job started at once into a folder the
//! scheduler has already put its log files in, some of them killed and re-run, give the local
//! sweep's runs bit for bit; a sweep killed at start-up or while staging a run resumes with
//! the same command (for every `--task`); another plan in the same folder is refused naming
//! the difference; the Slurm scripts run from anywhere and chain `rpb compare`.

use crate::common;

use common::{Sandbox, code, stderr, stdout};
use std::path::Path;
use std::process::{Child, Stdio};
use std::time::Duration;

const QUICK: &str = include_str!("../configs/quick.toml");

/// The quick config with more epochs, so that a kill can land in the middle of a run.
fn longer_quick() -> String {
    QUICK.replace("epochs = 20", "epochs = 120")
}

/// A checkpoint's JSON without its wall-clock field.
fn checkpoint(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v.as_object_mut().unwrap().remove("wall_seconds");
    v
}

/// The six runs of [`plan`]: 2 grid points × 3 seeds.
const RUNS: [&str; 6] = [
    "alpha_col-100/seed1",
    "alpha_col-100/seed2",
    "alpha_col-100/seed3",
    "alpha_col-1000/seed1",
    "alpha_col-1000/seed2",
    "alpha_col-1000/seed3",
];

fn plan<'a>(cfg: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "sweep",
        cfg,
        "--seeds",
        "1,2,3",
        "--grid",
        "loss.alpha_col=100,1000",
        "--out",
        out,
    ]
}

/// One `--task` of the plan, one thread, started now.
fn start_task(sb: &Sandbox, cfg: &str, out: &str, task: usize) -> Child {
    let task = task.to_string();
    sb.command(
        &[
            vec!["--threads", "1"],
            plan(cfg, out),
            vec!["--task", &task],
        ]
        .concat(),
    )
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .expect("spawn rpb")
}

/// Asserts that every run of `out` is the local sweep's, checkpoint and best bit for bit
/// (but for the wall clock).
fn assert_same_runs(sb: &Sandbox, out: &str, local: &str) {
    for run in RUNS {
        for f in ["checkpoint.json", "best.json"] {
            assert_eq!(
                checkpoint(&sb.path(&format!("{out}/{run}/{f}"))),
                checkpoint(&sb.path(&format!("{local}/{run}/{f}"))),
                "{out}/{run}/{f}"
            );
        }
    }
}

/// What rpb leaves only while it writes: staging and old folders and the temporary files of
/// atomic writes (`.NAME.tmp-…`, which a resumed run removes) at any depth, and hidden files
/// at the sweep folder's top level; its write locks stay by design.
fn leftovers(dir: &Path) -> Vec<String> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let staging = name.contains(".rpb-staging-")
                || name.contains(".rpb-old-")
                || (name.starts_with('.') && name.contains(".tmp-"));
            let top = d == dir
                && name.starts_with('.')
                && !name.ends_with(".rpb-lock")
                && name != ".rpb-output";
            if staging || top {
                found.push(e.path().display().to_string());
            }
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            }
        }
    }
    found
}

#[test]
fn an_array_job_started_at_once_with_two_tasks_killed_and_rerun_equals_the_local_sweep() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &longer_quick());
    let cfg = cfg.to_str().unwrap();
    let o = sb.ok(&plan(cfg, "local"));
    assert!(
        stdout(&o).contains("local: 6 runs complete"),
        "{}",
        stdout(&o)
    );
    // Two rounds: the kills land at start-up (the folder and its plan being made, a first
    // staging folder) and in the middle of training.
    for (round, kill_after) in [(0, [3u64, 12]), (1, [150, 500])] {
        let out = format!("array{round}");
        // The scheduler creates the sweep folder's log files before any task starts.
        let logs: Vec<String> = (0..6).map(|i| format!("{out}/slurm-77_{i}.out")).collect();
        for l in &logs {
            sb.write(l, "slurm log of the task\n");
        }
        sb.write(&format!("{out}/slurm-77_0.err"), "");
        let mut children: Vec<Child> = (0..6).map(|i| start_task(&sb, cfg, &out, i)).collect();
        // Tasks 1 and 4 are killed part-way.
        let started = std::time::Instant::now();
        for (task, ms) in [(1usize, kill_after[0]), (4, kill_after[1])] {
            let wait = Duration::from_millis(ms).saturating_sub(started.elapsed());
            std::thread::sleep(wait);
            let _ = children[task].kill();
        }
        for (i, child) in children.into_iter().enumerate() {
            let o = child.wait_with_output().unwrap();
            if i == 1 || i == 4 {
                continue;
            }
            assert_eq!(code(&o), 0, "round {round}, task {i}: {}", stderr(&o));
            let line = stdout(&o);
            assert!(
                line.contains(&format!("task {i} ({}) complete; ", RUNS[i]))
                    && (line.contains(" of 6 runs complete") || line.contains(" 6 runs complete")),
                "{line}"
            );
        }
        // The killed tasks, re-run with the same command, finish.
        for i in [1, 4] {
            let o = start_task(&sb, cfg, &out, i).wait_with_output().unwrap();
            assert_eq!(
                code(&o),
                0,
                "round {round}, rerun of task {i}: {}",
                stderr(&o)
            );
        }
        // The whole sweep: every run complete, skipped.
        let o = sb.ok(&plan(cfg, &out));
        assert!(
            stdout(&o).contains(&format!("{out}: 6 runs complete")),
            "{}",
            stdout(&o)
        );
        assert_eq!(
            stderr(&o).matches("complete, skipped").count(),
            6,
            "{}",
            stderr(&o)
        );
        assert_same_runs(&sb, &out, "local");
        for l in &logs {
            assert_eq!(sb.read(l), "slurm log of the task\n", "{l}");
        }
        assert!(sb.path(&format!("{out}/slurm-77_0.err")).is_file());
        let left = leftovers(&sb.path(&out));
        assert!(left.is_empty(), "round {round}: {left:?}");
        let md = stdout(&sb.ok(&["compare", &out, "--scenarios", "3"]));
        assert!(md.contains("| training seeds | – | 3 | 3 |"), "{md}");
        let per_seed = sb.read(&format!("{out}/compare/per_seed.csv"));
        for run in RUNS {
            let (point, seed) = run.split_once("/seed").unwrap();
            assert!(
                per_seed.contains(&format!("\n{point},{seed},mean_loss,")),
                "{run} not in per_seed.csv"
            );
        }
    }
}

#[test]
fn a_sweep_killed_at_start_up_or_while_staging_a_run_resumes_with_the_same_command() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    sb.ok(&plan(cfg, "local"));
    // Killed after making the folder, with the marker half-written: any task continues.
    sb.write("a/..rpb-output.tmp-4242-0", "{\"format\":");
    sb.ok(&[plan(cfg, "a"), vec!["--task", "5"]].concat());
    // Killed after the marker, with the plan half-written: the whole sweep continues.
    sb.write(
        "b/.rpb-output",
        "{\"format\":\"rpb-output\",\"kind\":\"sweep\",\"rpb_version\":\"0.1.0\"}",
    );
    sb.write("b/.sweep.toml.tmp-4242-1", "format = \"rpb-");
    sb.ok(&plan(cfg, "b"));
    assert_same_runs(&sb, "b", "local");
    // Killed right after making a run's staging folder (empty) and while writing the first
    // file of another (only its temporary file): the tasks of other runs, the killed runs'
    // own tasks and the whole sweep continue, and repair them as `train` does.
    sb.ok(&[plan(cfg, "c"), vec!["--task", "0"]].concat());
    std::fs::create_dir_all(sb.path("c/alpha_col-100/.seed2.rpb-staging-4242-1")).unwrap();
    sb.write(
        "c/alpha_col-1000/.seed3.rpb-staging-4242-2/..rpb-output.tmp-4242-3",
        "",
    );
    sb.ok(&[plan(cfg, "c"), vec!["--task", "3"]].concat());
    sb.ok(&[plan(cfg, "c"), vec!["--task", "1"]].concat());
    let o = sb.ok(&plan(cfg, "c"));
    assert!(stdout(&o).contains("c: 6 runs complete"), "{}", stdout(&o));
    assert_same_runs(&sb, "c", "local");
    let left = leftovers(&sb.path("c"));
    assert!(left.is_empty(), "{left:?}");
    let md = stdout(&sb.ok(&["compare", "c", "--scenarios", "3"]));
    assert!(md.contains("| training seeds | – | 3 | 3 |"), "{md}");
    // "k of n" until the last run is complete.
    let o = sb.ok(&[plan(cfg, "d"), vec!["--task", "2"]].concat());
    assert!(
        stdout(&o).contains("d: task 2 (alpha_col-100/seed3) complete; 1 of 6 runs complete"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn a_sweep_killed_at_any_instant_resumes_to_the_local_sweep() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &QUICK.replace("epochs = 20", "epochs = 60"));
    let cfg = cfg.to_str().unwrap();
    let args = |out: &str| -> Vec<String> {
        ["sweep", cfg, "--seeds", "1,2", "--jobs", "2", "--out", out]
            .map(String::from)
            .to_vec()
    };
    let o = sb.rpb(&args("local").iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let (mut killed, mut finished) = (0, 0);
    for (k, ms) in [0u64, 1, 2, 3, 4, 6, 9, 14, 20, 30, 45, 70, 110, 180, 300]
        .into_iter()
        .enumerate()
    {
        let out = format!("s{k}");
        let a = args(&out);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        let mut child = sb
            .command(&a)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        if child.try_wait().unwrap().is_some() {
            finished += 1;
        } else {
            killed += 1;
        }
        let _ = child.kill();
        let _ = child.wait();
        // The same command, then a task of each run: all succeed.
        let o = sb.rpb(&a);
        assert_eq!(code(&o), 0, "after a kill at {ms} ms: {}", stderr(&o));
        assert!(stdout(&o).contains("2 runs complete"), "{}", stdout(&o));
        for task in ["0", "1"] {
            let o = sb.rpb(&[a.clone(), vec!["--task", task]].concat());
            assert_eq!(code(&o), 0, "task {task} after {ms} ms: {}", stderr(&o));
        }
        for seed in ["seed1", "seed2"] {
            for f in ["checkpoint.json", "best.json"] {
                assert_eq!(
                    checkpoint(&sb.path(&format!("{out}/{seed}/{f}"))),
                    checkpoint(&sb.path(&format!("local/{seed}/{f}"))),
                    "{out}/{seed}/{f} after a kill at {ms} ms"
                );
            }
        }
        let left = leftovers(&sb.path(&out));
        assert!(left.is_empty(), "after {ms} ms: {left:?}");
        sb.ok(&["compare", &out, "--scenarios", "2"]);
    }
    eprintln!("kills: {killed} killed, {finished} had finished");
    assert!(killed > 0);
}

#[test]
fn another_plan_in_the_same_folder_is_refused_naming_the_difference() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let cfg = cfg.to_str().unwrap();
    // --emit makes the folder and its plan without training.
    sb.ok(&[
        "sweep", cfg, "--seeds", "1,2", "--out", "s", "--emit", "slurm",
    ]);
    let plan_before = sb.read("s/sweep.toml");
    for (args, needle) in [
        (vec!["--seeds", "1,2,3"], "seeds 1,2,3 vs 1,2"),
        (
            vec!["--seeds", "1,2", "--grid", "loss.alpha_col=100,1000"],
            "--grid loss.alpha_col=100,1000 vs no grid",
        ),
    ] {
        let o = sb.rpb(
            &[
                vec!["sweep", cfg],
                args.clone(),
                vec!["--out", "s", "--task", "0"],
            ]
            .concat(),
        );
        assert_eq!(code(&o), 2, "{args:?}: {}", stderr(&o));
        assert!(
            stderr(&o).contains(needle) && stderr(&o).contains("another sweep"),
            "{args:?}: expected {needle:?} in {}",
            stderr(&o)
        );
    }
    let other = sb.write("other/quick.toml", QUICK);
    let o = sb.rpb(&[
        "sweep",
        other.to_str().unwrap(),
        "--seeds",
        "1,2",
        "--out",
        "s",
    ]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("config "), "{}", stderr(&o));
    assert_eq!(sb.read("s/sweep.toml"), plan_before);
    // The same plan, the config named another way (relative, absolute): the same sweep.
    sb.ok(&[
        "sweep",
        "./quick.toml",
        "--seeds",
        "1,2",
        "--out",
        "s",
        "--emit",
        "slurm",
    ]);
    // Two different plans started at once into a new folder: one wins, the other is refused.
    let start = |seeds: &str| {
        sb.command(&[
            "sweep", cfg, "--seeds", seeds, "--out", "race", "--emit", "slurm",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
    };
    let (a, b) = (start("1,2"), start("1,2,3"));
    let codes = [a, b].map(|c| code(&c.wait_with_output().unwrap()));
    assert!(codes == [0, 2] || codes == [2, 0], "{codes:?}");
    // A scheduler's logs at the top level are allowed; a user's file anywhere else is not.
    sb.write("s/slurm-9_0.out", "");
    sb.write("s/job.log", "");
    sb.ok(&[
        "sweep", cfg, "--seeds", "1,2", "--out", "s", "--emit", "slurm",
    ]);
    for user_file in ["s/notes.txt", "s/seed1/slurm-9_1.out"] {
        sb.write(user_file, "mine\n");
        let o = sb.rpb(&[
            "sweep", cfg, "--seeds", "1,2", "--out", "s", "--emit", "slurm",
        ]);
        assert_eq!(code(&o), 2, "{user_file}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("not a sweep of rpb's"),
            "{}",
            stderr(&o)
        );
        std::fs::remove_file(sb.path(user_file)).unwrap();
    }
    // A folder of the user's without a plan is not made a sweep.
    sb.user_folder("mine");
    let o = sb.rpb(&["sweep", cfg, "--seeds", "1", "--out", "mine", "--task", "0"]);
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(!sb.path("mine/sweep.toml").exists());
}

#[test]
fn the_slurm_scripts_run_from_anywhere_with_the_tasks_threads_and_chain_compare() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", QUICK);
    let o = sb.ok(&[
        "sweep",
        "quick.toml",
        "--seeds",
        "1,2",
        "--out",
        "sw",
        "--emit",
        "slurm",
    ]);
    let abs = |rel: &str| sb.root().join(rel).display().to_string();
    let said = stdout(&o);
    assert!(
        said.contains(&format!(
            "jobid=$(sbatch --parsable {}/sbatch.sh)",
            abs("sw")
        )) && said.contains(&format!(
            "sbatch --dependency=afterok:\"${{jobid%%;*}}\" {}/compare.sh",
            abs("sw")
        )),
        "{said}"
    );
    let script = sb.read("sw/sbatch.sh");
    for needle in [
        "#SBATCH --array=0-1\n".to_string(),
        format!("#SBATCH --chdir={}\n", sb.root().display()),
        format!("#SBATCH --output={}/slurm-%A_%a.out\n", abs("sw")),
        "--threads \"${SLURM_CPUS_PER_TASK:-1}\" sweep ".to_string(),
        format!(
            " sweep {} --seeds 1,2 --out {} --task \"$SLURM_ARRAY_TASK_ID\"\n",
            cfg.display(),
            abs("sw")
        ),
    ] {
        assert!(script.contains(&needle), "{needle:?} not in\n{script}");
    }
    let compare = sb.read("sw/compare.sh");
    for needle in [
        format!("#SBATCH --chdir={}\n", sb.root().display()),
        format!("#SBATCH --output={}/slurm-compare-%j.out\n", abs("sw")),
        format!(
            "--threads \"${{SLURM_CPUS_PER_TASK:-1}}\" compare {}\n",
            abs("sw")
        ),
    ] {
        assert!(compare.contains(&needle), "{needle:?} not in\n{compare}");
    }
    // The program is the binary itself, by its absolute path.
    let program = script.lines().last().unwrap().split(' ').next().unwrap();
    assert!(Path::new(program).is_absolute(), "{program}");
    // The scripts, run as Slurm would (another working folder, its environment variables,
    // the log file created first), train every run and then compare them.
    let elsewhere = tempfile::tempdir().unwrap();
    for task in ["1", "0"] {
        let log = sb.path(&format!("sw/slurm-5_{task}.out"));
        let o = std::process::Command::new("bash")
            .arg(abs("sw/sbatch.sh"))
            .current_dir(elsewhere.path())
            .env("SLURM_ARRAY_TASK_ID", task)
            .env("SLURM_CPUS_PER_TASK", "1")
            .stdout(std::fs::File::create(&log).unwrap())
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        assert_eq!(code(&o), 0, "task {task}: {}", stderr(&o));
    }
    assert!(
        std::fs::read_to_string(sb.path("sw/slurm-5_0.out"))
            .unwrap()
            .contains("2 runs complete")
    );
    let o = std::process::Command::new("bash")
        .arg(abs("sw/compare.sh"))
        .current_dir(elsewhere.path())
        .env("SLURM_CPUS_PER_TASK", "1")
        .output()
        .unwrap();
    assert_eq!(code(&o), 0, "compare: {}", stderr(&o));
    assert!(sb.path("sw/compare/aggregate.csv").is_file());
    assert!(
        std::fs::read_dir(elsewhere.path())
            .unwrap()
            .next()
            .is_none()
    );
}

/// The hidden lock files (`.NAME.rpb-lock`) under `dir`, at any depth, relative to it.
fn lock_files(dir: &Path) -> Vec<String> {
    let mut found = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.ends_with(".rpb-lock") {
                let rel = e.path().strip_prefix(dir).unwrap().display().to_string();
                found.push(rel);
            }
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            }
        }
    }
    found.sort();
    found
}

/// Issue 23, item 10: a complete sweep leaves no lock files — neither those its runs took
/// (released, they are removed) nor those a killed task left (removed when the sweep is
/// complete, when no rpb holds them), run locally or task by task — before, every run left
/// its `.seedN.rpb-lock`. The comparison leaves none either.
#[test]
fn a_complete_sweep_leaves_no_lock_files() {
    let sb = Sandbox::new();
    let cfg = sb.write("quick.toml", &QUICK.replace("epochs = 20", "epochs = 1"));
    let cfg = cfg.to_str().unwrap();
    sb.ok(&plan(cfg, "local"));
    assert_eq!(lock_files(sb.root()), Vec::<String>::new());
    sb.ok(&["compare", "local", "--scenarios", "2"]);
    assert_eq!(lock_files(sb.root()), Vec::<String>::new());
    // Task by task, with the lock files of killed tasks (empty, as the operating system
    // leaves them) already there.
    let task = |i: usize| sb.ok(&[plan(cfg, "SW"), vec!["--task", &i.to_string()]].concat());
    for i in 0..RUNS.len() - 1 {
        let o = task(i);
        let said = format!("{}{}", stdout(&o), stderr(&o));
        assert!(
            said.contains(&format!("{} of 6 runs complete", i + 1)),
            "{said}"
        );
    }
    // Left by an rpb killed while it held the lock of a run that is complete (an `eval`, a
    // `train --resume`): nothing re-uses them, so the sweep removes them once it is complete.
    sb.write("SW/alpha_col-100/.seed2.rpb-lock", "");
    sb.write("SW/alpha_col-1000/.seed1.rpb-lock", "12345");
    let o = task(RUNS.len() - 1);
    let said = format!("{}{}", stdout(&o), stderr(&o));
    assert!(said.contains("6 runs complete"), "{said}");
    assert_eq!(lock_files(sb.root()), Vec::<String>::new());
}
