"""Errors arrive as the package's exceptions with the command line's messages."""

import json

import pytest

import rpb
from conftest import QUICK, cli


def test_bad_config_file_names_file_line_and_column(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(QUICK.read_text().replace("epochs = 20", "epochs = -1"))
    with pytest.raises(rpb.ConfigError) as e:
        rpb.train(bad, out=tmp_path / "x")
    msg = str(e.value)
    line = 1 + QUICK.read_text().split("\n").index("epochs = 20")
    assert f"bad.toml:{line}:" in msg
    # The same text as the command line's `error: …`.
    p = cli("train", bad, "--out", tmp_path / "y", check=False)
    assert p.returncode == 2
    assert p.stderr.strip() == "error: " + msg
    assert not (tmp_path / "x").exists()


def test_bad_config_dict_has_positions_and_help():
    cfg = json.loads(rpb._rpb.toml_to_json(QUICK.read_text()))
    cfg["training"]["epochs"] = -1
    cfg["data"]["trian"] = 3
    with pytest.raises(rpb.ConfigError) as e:
        rpb.resolve_config(cfg)
    msg = str(e.value)
    assert "<config dict>:" in msg and "trian" in msg and "epochs" in msg
    assert "help" in msg or "did you mean" in msg


def test_unknown_override_key():
    with pytest.raises(rpb.ConfigError, match="alpha_coll"):
        rpb.resolve_config(QUICK, overrides={"loss.alpha_coll": 1})


def test_none_in_a_config_dict_is_refused():
    with pytest.raises(rpb.InputError, match="None"):
        rpb.resolve_config({"experiment": {"name": None}})


def test_other_errors(tmp_path):
    with pytest.raises(rpb.InputError):
        rpb.evaluate(tmp_path / "no_such_run")
    with pytest.raises(rpb.InputError, match="threads=0"):
        rpb.train(QUICK, out=tmp_path / "t", threads=0)
    with pytest.raises(rpb.InputError, match="cannot read config"):
        rpb.train(tmp_path / "missing.toml")
    broken = tmp_path / "broken" / "best.json"
    broken.parent.mkdir()
    broken.write_text("{}")
    with pytest.raises(rpb.CheckpointError):
        rpb.Controller.load(broken)
    # Every exception is an RpbError; DivergedError is a RunError.
    assert issubclass(rpb.DivergedError, rpb.RunError)
    for cls in (rpb.ConfigError, rpb.InputError, rpb.CheckpointError, rpb.RunError):
        assert issubclass(cls, rpb.RpbError)
    with pytest.raises(rpb.DivergedError, match="training diverged in epoch 3"):
        rpb._rpb.raise_error("diverged")


def test_existing_run_folder_is_refused(runs):
    with pytest.raises(rpb.InputError):
        rpb.train(QUICK, out=runs["py"].path, progress=False)
