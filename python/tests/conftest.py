"""Shared fixtures: the repository, the `rpb` command line (RPB_BIN, set by run_tests.sh),
and a quick run trained once by the command line and once by rpb.train."""

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "configs" / "quick.toml"


def rpb_bin() -> str:
    path = os.environ.get("RPB_BIN")
    if not path or not os.access(path, os.X_OK):
        raise RuntimeError("RPB_BIN must name the rpb binary (python/run_tests.sh sets it)")
    return path


def cli(*args, cwd=None, check=True):
    """Runs the command line; returns the CompletedProcess."""
    p = subprocess.run([rpb_bin(), *map(str, args)], cwd=cwd, capture_output=True, text=True)
    if check and p.returncode != 0:
        raise AssertionError(f"rpb {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p


@pytest.fixture(scope="session")
def runs(tmp_path_factory):
    """quick.toml trained by the CLI (and evaluated with --precision 17) and by rpb.train."""
    import rpb

    base = tmp_path_factory.mktemp("runs")
    cli("train", QUICK, "--out", base / "cli", "--quiet")
    cli("eval", base / "cli", "--precision", "17", "--trajectories", "4")
    run = rpb.train(QUICK, out=base / "py", progress=False)
    return {"base": base, "cli": base / "cli", "py": run}


def load_json(path):
    with open(path) as f:
        return json.load(f)
