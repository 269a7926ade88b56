#!/usr/bin/env python3
"""The study of the mountain-range claim (results/mountain_claim_study/, and the waypoint,
swap12 and corridor variants): per-run crossing splits and the summary tables.

  summarise_claim_study.py split EVAL_DIR MIN_DIST
      Recounts the robot collisions of one evaluation (`rpb eval RUN --horizon T
      --trajectories N --precision 17`, all N test scenarios written) from its
      trajectories.csv: (pair, step) events with distance < MIN_DIST over the first T
      steps, per scenario. Checks the total against metrics.json (exits 1 if it differs) and
      prints one CSV row: collisions and rollouts with a collision in the crossing scenarios
      (two robots whose first targets are in the other order in x than their starts: in the
      mountain range, robot 1 starts on the right, so target1_x < target2_x) and in the
      others; empty fields for more than two robots.

  summarise_claim_study.py summary COMPARE_DIR SPLIT_CSV [--title TEXT] [--outside L1,L2]
      Reads COMPARE_DIR/per_seed.csv (`rpb compare` of the study's sweep folders) and
      SPLIT_CSV (rows of `split`, with the run's controller label and seed in front) and prints
      the study's markdown tables: per factor, mean ± sample std and [min – max] over the
      seeds, and the count of seeds with no robot collision and no intrusion. Controller
      labels are the experiments' names, shown without a `…_study_` prefix; the labels of
      --outside are marked as trained outside the paper's loss weights.

Only the standard library.
"""
import csv
import json
import math
import os
import statistics
import sys
from collections import defaultdict

SPLIT_FIELDS = [
    "crossing_scenarios",
    "noncrossing_scenarios",
    "collisions_crossing",
    "collisions_noncrossing",
    "rollouts_with_collision_crossing",
    "rollouts_with_collision_noncrossing",
]


def split(eval_dir, min_dist):
    with open(os.path.join(eval_dir, "metrics.json")) as f:
        metrics = json.load(f)
    horizon = metrics["horizon"]
    scenarios = metrics["scenarios"]
    pos = defaultdict(dict)  # (scenario, t) -> agent -> (x, y)
    targets = {}  # scenario -> agent -> ref_x at t = 0
    starts = {}  # scenario -> agent -> x after the first step
    with open(os.path.join(eval_dir, "trajectories.csv")) as f:
        for row in csv.DictReader(f):
            s, t, a = int(row["scenario"]), int(row["t"]), int(row["agent"])
            if t == 0:
                targets.setdefault(s, {})[a] = float(row["ref_x"])
                starts.setdefault(s, {})[a] = float(row["px"])
            if t < horizon:
                pos[(s, t)][a] = (float(row["px"]), float(row["py"]))
    if len(targets) != scenarios:
        sys.exit(f"{eval_dir}: trajectories of {len(targets)} of {scenarios} scenarios")
    per = defaultdict(int)
    for (s, t), agents in pos.items():
        ids = sorted(agents)
        for i in range(len(ids)):
            for j in range(i + 1, len(ids)):
                (xi, yi), (xj, yj) = agents[ids[i]], agents[ids[j]]
                if math.hypot(xi - xj, yi - yj) < min_dist:
                    per[s] += 1
    total = sum(per.values())
    if total != metrics.get("robot_collisions"):
        sys.exit(
            f"{eval_dir}: recounted {total} collisions, metrics.json has {metrics.get('robot_collisions')}"
        )
    out = dict.fromkeys(SPLIT_FIELDS, 0)
    if any(len(ref) != 2 for ref in targets.values()):
        print("," * (len(SPLIT_FIELDS) - 1))
        return
    for s, ref in targets.items():
        x0 = starts[s]
        crossing = (ref[0] < ref[1]) != (x0[0] < x0[1])
        kind = "crossing" if crossing else "noncrossing"
        out[f"{kind}_scenarios"] += 1
        out[f"collisions_{kind}"] += per[s]
        out[f"rollouts_with_collision_{kind}"] += int(per[s] > 0)
    print(",".join(str(out[k]) for k in SPLIT_FIELDS))


def fmt(x):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if x == 0:
        return "0"
    if float(x).is_integer() and abs(x) < 1e6:
        return f"{x:.0f}"
    a = abs(x)
    if a >= 1000:
        return f"{x:.0f}"
    if a >= 100:
        return f"{x:.1f}"
    if a >= 1:
        return f"{x:.2f}"
    return f"{x:.3g}"


def spread(values, integer=False):
    """mean ± sample std [min – max] (n = 1: the value)."""
    vals = [v for v in values if v is not None]
    if not vals:
        return "–"
    f = (lambda v: f"{v:.0f}") if integer else fmt
    if len(vals) == 1:
        return f(vals[0])
    m, sd = statistics.mean(vals), statistics.stdev(vals)
    return f"{fmt(m)} ± {fmt(sd)} [{f(min(vals))} – {f(max(vals))}]"


def short(label):
    return label.split("_study_", 1)[-1]


def summary(compare_dir, split_csv, title, outside=()):
    base = "base"
    per_seed = defaultdict(dict)  # (controller, seed) -> metric -> value
    order = []
    with open(os.path.join(compare_dir, "per_seed.csv")) as f:
        for row in csv.DictReader(f):
            key = (row["controller"], row["seed"])
            if row["controller"] not in order:
                order.append(row["controller"])
            try:
                per_seed[key][row["metric"]] = float(row["value"])
            except ValueError:
                pass
    splits = {}
    if os.path.exists(split_csv):
        with open(split_csv) as f:
            for row in csv.DictReader(f):
                if all(row[k] != "" for k in SPLIT_FIELDS):
                    splits[(row["controller"], row["seed"])] = {
                        k: int(row[k]) for k in SPLIT_FIELDS
                    }
    seeds_of = defaultdict(list)
    for c, s in per_seed:
        seeds_of[c].append(s)
    lines = [f"# {title}", ""]
    lines.append(
        f"Generated by `scripts/summarise_claim_study.py summary` from `{os.path.basename(os.path.normpath(compare_dir))}/per_seed.csv` and "
        f"`{os.path.basename(split_csv)}` (do not edit). Every entry: mean ± sample standard deviation over the "
        "training seeds [min – max]; each run on the same test scenarios. Collisions, intrusions, "
        "path length (summed over the robots) and loss over the training horizon T."
    )
    lines.append("")
    have_split = bool(splits)
    head = ["controller", "seeds", "robot collisions", "rollouts w/ collision"]
    if have_split:
        head += ["… crossing", "… not crossing"]
    head += [
        "obstacle intrusions",
        "min robot distance [m]",
        "path length [m]",
        "loss",
        "tracking error at the end [m] (worst seed)",
        "seeds with 0 collisions",
        "seeds with 0 collisions and 0 intrusions",
    ]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))
    for c in order:
        seeds = sorted(seeds_of[c], key=lambda s: (s == "", s))
        rows = [per_seed[(c, s)] for s in seeds]
        get = lambda m: [r.get(m) for r in rows]
        n = len([s for s in seeds if s != ""]) or 1
        no_collision = sum(1 for r in rows if r.get("robot_collisions") == 0)
        clean = sum(
            1
            for r in rows
            if r.get("robot_collisions") == 0 and r.get("obstacle_intrusions", 0) == 0
        )
        name = short(c) if c != base else "base controller alone"
        if c in outside:
            name += " (**not** the paper's loss weights)"
        cells = [
            name,
            str(n) if seeds != [""] else "–",
            spread(get("robot_collisions"), True),
            spread(get("rollouts_with_collision"), True),
        ]
        if have_split:
            sp = [splits.get((c, s)) for s in seeds]
            if all(sp):
                for kind in ["crossing", "noncrossing"]:
                    n_kind = sp[0][f"{kind}_scenarios"]
                    cells.append(
                        spread([x[f"rollouts_with_collision_{kind}"] for x in sp], True)
                        + f" of {n_kind}"
                        if n_kind
                        else "– (no such scenario)"
                    )
            else:
                cells += ["–", "–"]
        cells += [
            spread(get("obstacle_intrusions"), True),
            spread(get("min_robot_distance")),
            spread(get("mean_path_length")),
            spread(get("mean_loss")),
            fmt(max(v for v in get("extended_tracking_error") if v is not None))
            if any(v is not None for v in get("extended_tracking_error"))
            else "–",
            f"{no_collision} of {len(rows)}",
            f"{clean} of {len(rows)}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Per seed (robot collisions / rollouts with a collision / obstacle intrusions):")
    lines.append("")
    for c in order:
        seeds = sorted(seeds_of[c], key=lambda s: (s == "", s))
        if seeds == [""]:
            continue
        parts = []
        for s in seeds:
            r = per_seed[(c, s)]
            parts.append(
                f"seed {s}: {fmt(r.get('robot_collisions'))} / {fmt(r.get('rollouts_with_collision'))} / {fmt(r.get('obstacle_intrusions'))}"
            )
        lines.append(f"- {short(c)}: " + "; ".join(parts))
    print("\n".join(lines))


def main():
    args = sys.argv[1:]
    if len(args) == 3 and args[0] == "split":
        split(args[1], float(args[2]))
    elif len(args) >= 3 and args[0] == "summary":
        title, outside = "Study", []
        rest = args[3:]
        while rest:
            if rest[0] == "--title" and len(rest) > 1:
                title, rest = rest[1], rest[2:]
            elif rest[0] == "--outside" and len(rest) > 1:
                outside, rest = rest[1].split(","), rest[2:]
            else:
                sys.exit(f"unknown option {rest[0]}")
        summary(args[1], args[2], title, outside)
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
