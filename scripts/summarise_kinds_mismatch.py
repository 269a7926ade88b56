#!/usr/bin/env python3
"""One table of the model-mismatch comparisons of a plant kind: for each true plant (a
subfolder written by `rpb compare --mismatch … --horizon 4000`) and controller, the rollouts
that violate the limit, and the largest tracking error and ‖δ‖ over the last quarter of the
horizon (whether tracking survived).

    python3 scripts/summarise_kinds_mismatch.py results/pendulum_mismatch
"""
import csv
import pathlib
import sys


def fmt(v):
    v = float(v)
    if v == int(v) and abs(v) < 1e9:
        return f"{int(v)}"
    return f"{v:.3g}" if abs(v) >= 1e-3 else f"{v:.2e}"


def main(root):
    root = pathlib.Path(root)
    print("| true plant | controller | rollouts w/ violation | limit violations (steps) | tail tracking error | tail max ‖δ‖ |")
    print("|---|---|---:|---:|---:|---:|")
    for d in sorted(root.iterdir(), key=lambda p: (p.name != "nominal", p.name)):
        path = d / "compare.csv"
        if not path.is_file():
            continue
        label = (d / "condition.txt").read_text().strip() if (d / "condition.txt").is_file() else d.name
        for r in csv.DictReader(open(path)):
            print(f"| {label} | {r['controller']} | {fmt(r['rollouts_with_violation'])} | "
                  f"{fmt(r['limit_violations'])} | {fmt(r['tail_tracking_error'])} | {fmt(r['tail_max_abs_delta'])} |")


if __name__ == "__main__":
    main(sys.argv[1])
