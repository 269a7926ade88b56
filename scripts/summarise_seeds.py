#!/usr/bin/env python3
"""Mean, standard deviation and range over training seeds of a compare.csv written by
`rpb compare base? RUN_s1 RUN_s2 …`: rows whose labels differ only by trailing primes (rpb's
way of making repeated run names unique) are one controller trained with several seeds.
Prints a markdown table (the base controller, which does not train, as a single value).

    python3 scripts/summarise_seeds.py results/linear_seeds/compare/compare.csv
"""
import csv
import math
import sys

METRICS = [
    ("mean_loss", "loss"),
    ("loss_limit", "limit term"),
    ("limit_violations", "limit violations (steps)"),
    ("rollouts_with_violation", "rollouts w/ violation"),
    ("max_limit_violation", "max limit violation"),
    ("final_tracking_error", "tracking error at T"),
    ("max_extended_tracking_error", "max tracking error at end"),
    ("extended_max_abs_delta", "max ‖δ‖ at end"),
    ("settled_fraction", "settled fraction"),
    ("mean_settling_time", "mean settling time [s]"),
]


def fmt(v):
    if v != v:
        return "–"
    if v == int(v) and abs(v) < 1e9:
        return f"{int(v)}"
    if abs(v) < 1e-3 or abs(v) >= 1e4:
        return f"{v:.2e}"
    return f"{v:.4f}"


def main(path):
    rows = list(csv.DictReader(open(path)))
    groups = {}
    for r in rows:
        groups.setdefault(r["controller"].rstrip("'"), []).append(r)
    names = list(groups)
    seeds = max(len(g) for g in groups.values())
    print(f"| metric | " + " | ".join(
        n if len(groups[n]) == 1 else f"{n} (mean ± std, min–max over {len(groups[n])} seeds)"
        for n in names) + " |")
    print("|---|" + "---:|" * len(names))
    for key, label in METRICS:
        if key not in rows[0]:
            continue
        cells = []
        for n in names:
            vals = [float(r[key]) for r in groups[n]]
            if len(vals) == 1:
                cells.append(fmt(vals[0]))
                continue
            mean = sum(vals) / len(vals)
            std = math.sqrt(sum((v - mean) ** 2 for v in vals) / (len(vals) - 1))
            cells.append(f"{fmt(mean)} ± {fmt(std)} ({fmt(min(vals))}–{fmt(max(vals))})")
        print(f"| {label} | " + " | ".join(cells) + " |")
    n = rows[0]["scenarios"]
    print(f"\n{int(float(n))} test scenarios, the same for every run; {seeds} training seeds per controller.")


if __name__ == "__main__":
    main(sys.argv[1])
