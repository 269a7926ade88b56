#!/usr/bin/env python3
"""Summarise the model-mismatch experiment (scripts/reproduce.sh mismatch): for every
perturbed plant, the tracking, collisions and loss of each controller (compare.csv) and what
`rpb certify` says (certificate_<run>.json), as markdown tables. Standard library only.

    python3 scripts/summarise_mismatch.py results/mountain_mismatch
"""
import csv
import json
import pathlib
import sys

ORDER = ["nominal", "massminus30", "massminus10", "mass10", "mass30",
         "b2minus30", "b2minus10", "b210", "b230"]
LABEL = {"nominal": "nominal", "massminus30": "mass −30 %", "massminus10": "mass −10 %",
         "mass10": "mass +10 %", "mass30": "mass +30 %", "b2minus30": "drag −30 %",
         "b2minus10": "drag −10 %", "b210": "drag +10 %", "b230": "drag +30 %"}


def fmt(v):
    if v is None:
        return "–"
    v = float(v)
    if v != v:
        return "NaN"
    if v.is_integer() and abs(v) < 1e12:
        return f"{v:.0f}"
    return f"{v:.3g}" if abs(v) < 1e-2 or abs(v) >= 1e4 else f"{v:.4g}"


def num(q, tag=True):
    """A certificate quantity: its value with its kind ("bound", "exact", "given",
    "estimate"), or why it is not available."""
    if q.get("value") is None:
        how = q.get("how", "")
        return "unbounded" if how.startswith("unbounded") else "n/a"
    kind = {"bound": "", "exact": " (exact)", "given": " (given)", "estimate": " (est.)"}
    return fmt(q["value"]) + (kind.get(q["kind"], "") if tag else "")


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    root = pathlib.Path(sys.argv[1])
    conds = [c for c in ORDER if (root / c / "compare.csv").exists()]
    if not conds:
        print(f"no */compare.csv under {root}", file=sys.stderr)
        return 1
    print("| true plant | controller | loss | robot collisions | obstacle intrusions "
          "| tracking error at end | tail tracking error | tail max ‖δ‖ |")
    print("|---|---|---:|---:|---:|---:|---:|---:|")
    for c in conds:
        with (root / c / "compare.csv").open() as f:
            for r in csv.DictReader(f):
                print(f"| {LABEL[c]} | {r['controller']} | {fmt(r['mean_loss'])} "
                      f"| {fmt(r['robot_collisions'])} | {fmt(r['obstacle_intrusions'])} "
                      f"| {fmt(r['extended_tracking_error'])} | {fmt(r['tail_tracking_error'])} "
                      f"| {fmt(r['tail_max_abs_delta'])} |")
    print()
    print("| true plant | controller | α(M) (bound) | α(M) (est.) | α_Δ | α(Fˣ) | α(Fˣ) (est.) "
          "| Theorem 2 limit | margin | verdict |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for c in conds:
        for cert_path in sorted((root / c).glob("certificate_*.json")):
            run = cert_path.stem.removeprefix("certificate_")
            k = json.loads(cert_path.read_text())
            print(f"| {LABEL[c]} | {run} | {num(k['m_gain'], False)} | {num(k['m_gain_estimate'], False)} "
                  f"| {num(k['mismatch_gain']) if k.get('mismatch') else '–'} | {num(k['plant_gain'])} "
                  f"| {num(k['plant_gain_estimate'], False)} "
                  f"| {num(k['theorem2_limit']) if k.get('mismatch') else '–'} "
                  f"| {fmt(k.get('theorem2_margin'))} | {k['theorem2_verdict']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
