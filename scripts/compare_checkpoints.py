#!/usr/bin/env python3
"""Compares the trained controllers of two runs number by number.

    scripts/compare_checkpoints.py RUN_A RUN_B [--tolerance 1e-9]

RUN_A and RUN_B are run folders (or checkpoint.json files). For checkpoint.json and best.json
of both, every number of the controller, of Adam's moments and the best validation loss is
compared; prints the worst relative difference |a − b| / max(|a|, |b|, 1e-300) of each file
and of the loss curves (loss_curve.csv, every column but wall_seconds), and exits 1 if any
exceeds the tolerance. Used to check that configs/corridor_equations.toml (the robots written
as equations) trains to the checkpoint of configs/corridor.toml.
"""
import csv
import json
import sys
from pathlib import Path


def numbers(value, path=""):
    """Every number in a JSON value, with its path."""
    if isinstance(value, bool):
        return
    if isinstance(value, (int, float)):
        yield path, float(value)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from numbers(v, f"{path}[{i}]")
    elif isinstance(value, dict):
        for k in sorted(value):
            yield from numbers(value[k], f"{path}.{k}")


def rel(a, b):
    if a == b:
        return 0.0
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def compare_json(a, b, keys):
    worst, where = 0.0, ""
    for key in keys:
        na, nb = list(numbers(a.get(key), key)), list(numbers(b.get(key), key))
        if [p for p, _ in na] != [p for p, _ in nb]:
            raise SystemExit(f"{key}: the two files hold different structures")
        for (p, x), (_, y) in zip(na, nb):
            e = rel(x, y)
            if e > worst:
                worst, where = e, p
    return worst, where


def main():
    args = sys.argv[1:]
    tol = 1e-9
    if "--tolerance" in args:
        i = args.index("--tolerance")
        tol = float(args[i + 1])
        del args[i : i + 2]
    if len(args) != 2:
        print(__doc__)
        return 2
    dirs = [Path(a) if Path(a).is_dir() else Path(a).parent for a in args]
    failed = False
    for name in ["checkpoint.json", "best.json"]:
        a, b = (json.loads((d / name).read_text()) for d in dirs)
        worst, where = compare_json(a, b, ["controller", "adam", "best_val_loss", "epoch", "best_epoch"])
        ok = worst <= tol
        failed |= not ok
        print(f"{name}: worst relative difference {worst:.3e} ({where or 'all equal'}) {'ok' if ok else 'EXCEEDS ' + str(tol)}")
    rows = [list(csv.DictReader(open(d / "loss_curve.csv"))) for d in dirs]
    worst, where = 0.0, ""
    for ra, rb in zip(*rows):
        for k in ra:
            if k == "wall_seconds" or ra[k] == "" or rb.get(k, "") == "":
                continue
            e = rel(float(ra[k]), float(rb[k]))
            if e > worst:
                worst, where = e, f"epoch {ra.get('epoch')} {k}"
    ok = worst <= tol and len(rows[0]) == len(rows[1])
    failed |= not ok
    print(f"loss_curve.csv: {len(rows[0])} rows, worst relative difference {worst:.3e} ({where or 'all equal'}) {'ok' if ok else 'EXCEEDS ' + str(tol)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
