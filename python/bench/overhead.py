#!/usr/bin/env python3
"""Python's overhead against the command line, on the same work in the same sitting:
a quick training run (configs/quick.toml, --epochs N) and a 500-scenario evaluation.

    python python/bench/overhead.py RPB_BIN [--repeats 7] [--epochs 20]

Each repeat times, alternating, `rpb train` / `rpb eval` as a process (wall time, process
start included) and `rpb.train` / `rpb.evaluate` as calls in this process (the interpreter
start and `import rpb` are paid once and left out); prints the medians and their ratio.
The command line's eval also writes its files (metrics, scenarios.csv, 10 trajectories);
rpb.evaluate writes nothing.
"""

import argparse
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import rpb

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "configs" / "quick.toml"


def timed(f):
    t = time.perf_counter()
    f()
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("rpb_bin")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--scenarios", type=int, default=500)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        rows = {"train cli": [], "train py": [], "eval cli": [], "eval py": []}
        for _ in range(a.repeats):
            rows["train cli"].append(timed(lambda: subprocess.run(
                [a.rpb_bin, "train", QUICK, "--out", d / "cli", "--epochs", str(a.epochs), "--force",
                 "--quiet"], check=True)))
            rows["train py"].append(timed(lambda: rpb.train(
                QUICK, out=d / "py", epochs=a.epochs, force=True, progress=False)))
        for _ in range(a.repeats):
            rows["eval cli"].append(timed(lambda: subprocess.run(
                [a.rpb_bin, "eval", d / "cli", "--scenarios", str(a.scenarios), "--out", d / "ev",
                 "--force"], check=True, stdout=subprocess.DEVNULL)))
            rows["eval py"].append(timed(lambda: rpb.evaluate(d / "py", scenarios=a.scenarios)))
        med = {k: statistics.median(v) for k, v in rows.items()}
        for k, v in rows.items():
            print(f"{k:<10} median {med[k]:.4f} s  (min {min(v):.4f}, max {max(v):.4f}, n={len(v)})")
        for what in ("train", "eval"):
            print(f"{what}: python / cli = {med[what + ' py'] / med[what + ' cli']:.4f}")


if __name__ == "__main__":
    main()
