"""rpb.compare, rpb.sweep, rpb.certify and Controller.to_torch against the command line."""

import importlib.util
import json

import pytest

import rpb
from conftest import QUICK, cli, load_json


def test_compare_gives_the_cli_table(runs, tmp_path):
    cmp = rpb.compare([runs["py"]], out=tmp_path / "cmp", precision=17)
    cli("compare", runs["cli"], "--out", tmp_path / "cmp_cli", "--precision", "17")
    # Columns are labelled by run folder: "py" here, "cli" from the command line.
    assert set(cmp["controllers"]) == {"base", "py"}
    assert cmp["controllers"]["py"]["metrics"] == load_json(tmp_path / "cmp_cli" / "metrics_cli.json")
    assert cmp["controllers"]["base"]["metrics"] == load_json(tmp_path / "cmp_cli" / "metrics_base.json")
    assert (tmp_path / "cmp" / "compare.md").read_text() == cmp["markdown"]
    m = rpb.evaluate(runs["py"])
    assert cmp["controllers"]["py"]["stats"]["final_tracking_error"]["mean"] == m["final_tracking_error"]
    # In memory without out.
    assert rpb.compare([runs["py"]])["path"] is None


def test_sweep_and_its_comparison(tmp_path):
    res = rpb.sweep(QUICK, seeds=[1, 2], grid={"training.epochs": [3]}, out=tmp_path / "sw", jobs=1)
    assert res["failed"] == {} and len(res["runs"]) == 2
    cli("sweep", QUICK, "--seeds", "1,2", "--grid", "training.epochs=3", "--out", tmp_path / "sw_cli",
        "--jobs", "1")
    for py_run in res["runs"]:
        rel = py_run[len(str(tmp_path / "sw")):]
        assert load_json(py_run + "/best.json")["controller"] == \
            load_json(str(tmp_path / "sw_cli") + rel + "/best.json")["controller"]
    cmp = rpb.compare([res["path"]])
    (label,) = [k for k in cmp["controllers"] if k != "base"]
    entry = cmp["controllers"][label]
    assert set(entry["seeds"]) == {1, 2} and entry["stats"]["mean_loss"]["n"] == 2


def test_certify_gives_the_cli_certificate(runs, tmp_path):
    cert = rpb.certify(runs["py"], mismatch_gain=0.0, restarts=1, horizon=10, plant_horizon=50)
    cli("certify", runs["cli"], "--mismatch-gain", "0", "--restarts", "1", "--horizon", "10",
        "--plant-horizon", "50", "--out", tmp_path / "cert.json")
    expected = load_json(tmp_path / "cert.json")
    # Everything but the solvers' timings and the provenance (the command and date differ).
    timing = {"seconds", "solver_seconds", "provenance"}

    def untimed(d):
        if isinstance(d, dict):
            return {k: untimed(v) for k, v in d.items() if k not in timing}
        if isinstance(d, list):
            return [untimed(v) for v in d]
        return d

    assert untimed(dict(cert)) == untimed(expected)
    assert cert["format"] == "rpb-certificate"
    # The command line's certificate records what made it: the run and its checkpoint.
    assert expected["provenance"]["inputs"][0]["folder"].endswith("cli")


def test_to_torch(runs):
    ctl = rpb.Controller.load(runs["py"])
    if importlib.util.find_spec("torch") is None:
        with pytest.raises(ImportError, match="pip install torch"):
            ctl.to_torch()
        return
    import numpy as np
    import torch

    module, plant, meta = ctl.to_torch()
    sc = ctl.test_scenarios(2)
    from rpb import _torch

    x0 = torch.tensor(sc["x0"])
    refs = [torch.tensor(sc["reference"][:, k]) for k in range(sc["reference"].shape[1])]
    with torch.no_grad():
        x, _, delta, _ = _torch.rollout(module, plant, x0, refs, 30)
    ours = ctl.rollout(sc["x0"], sc["reference"], horizon=30)
    np.testing.assert_allclose(x.numpy(), ours["states"], rtol=1e-9, atol=1e-9)
    assert meta["variant"] == ctl.variant


def test_to_pandas(runs):
    m = rpb.evaluate(runs["py"])
    if importlib.util.find_spec("pandas") is None:
        with pytest.raises(ImportError, match="pip install pandas"):
            m.to_pandas()
        return
    assert m.to_pandas()["final_tracking_error"].iloc[0] == m["final_tracking_error"]


def test_quickstart_example(tmp_path):
    import os
    import subprocess
    import sys
    from conftest import ROOT

    env = dict(os.environ, RPB_QUICKSTART_EPOCHS="2", RPB_QUICKSTART_SCENARIOS="20",
               RPB_QUICKSTART_OUT=str(tmp_path / "qs"))
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "python" / "quickstart.py")],
                       env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "qs" / "quickstart.png").stat().st_size > 10_000
    assert "rPB" in p.stdout and "bPB" in p.stdout and "base" in p.stdout
