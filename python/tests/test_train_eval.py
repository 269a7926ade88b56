"""rpb.train / rpb.evaluate / Controller.rollout give what the command line gives, bit for
bit."""

import csv
import json

import numpy as np
import pytest

import rpb
from conftest import QUICK, cli, load_json


def test_train_gives_the_cli_best_controller_bit_for_bit(runs):
    py, cl = load_json(runs["py"].best), load_json(runs["cli"] / "best.json")
    assert py["epoch"] == cl["epoch"]
    # JSON floats are written with the shortest round-trip digits: equal text is equal bits.
    assert json.dumps(py["controller"], sort_keys=True) == json.dumps(cl["controller"], sort_keys=True)
    assert load_json(runs["py"].checkpoint)["controller"] == load_json(runs["cli"] / "checkpoint.json")["controller"]


def test_run_record(runs):
    run = runs["py"]
    assert run.epochs == 20 and run.best_epoch == run.loss_curve["epoch"][run.loss_curve["best"] == 1][-1]
    assert run.config["experiment"]["name"] == "quick"
    assert run.config["training"]["epochs"] == 20
    curve = run.loss_curve
    assert list(curve["epoch"]) == list(range(21))
    assert np.isnan(curve["val_loss"][1]) and np.isfinite(curve["val_loss"][5])
    cli_rows = list(csv.DictReader(open(runs["cli"] / "loss_curve.csv")))
    assert [float(r["train_loss"]) for r in cli_rows] == list(curve["train_loss"])
    assert run.best_val_loss == np.nanmin(curve["val_loss"][curve["epoch"] % 5 == 0])


def test_evaluate_gives_the_cli_metrics(runs):
    m = rpb.evaluate(runs["py"])
    expected = load_json(runs["cli"] / "eval" / "metrics.json")
    m.pop("checkpoint")
    assert m == expected
    # Runs are named by folder, Run, checkpoint file or Controller alike.
    assert rpb.evaluate(runs["cli"] / "best.json")["final_tracking_error"] == expected["final_tracking_error"]
    assert rpb.evaluate(rpb.Controller.load(runs["py"]), threads=1)["mean_loss"] == expected["mean_loss"]


def read_trajectories(path):
    """trajectories.csv (robots) as (states, references, delta), each (K, T, dim)."""
    rows = list(csv.DictReader(open(path)))
    k = 1 + max(int(r["scenario"]) for r in rows)
    t = 1 + max(int(r["t"]) for r in rows)
    agents = 1 + max(int(r["agent"]) for r in rows)
    x = np.zeros((k, t, 4 * agents))
    ref = np.zeros((k, t, 2 * agents))
    d = np.zeros((k, t, 2 * agents))
    for r in rows:
        s, step, a = int(r["scenario"]), int(r["t"]), int(r["agent"])
        x[s, step, 4 * a:4 * a + 4] = [float(r[c]) for c in ("px", "py", "vx", "vy")]
        ref[s, step, 2 * a:2 * a + 2] = [float(r["ref_x"]), float(r["ref_y"])]
        d[s, step, 2 * a:2 * a + 2] = [float(r["delta_x"]), float(r["delta_y"])]
    return x, ref, d


def test_rollouts_equal_eval_trajectories(runs):
    x, ref, d = read_trajectories(runs["cli"] / "eval" / "trajectories.csv")
    ctl = rpb.Controller.load(runs["py"])
    sc = ctl.test_scenarios()
    k = x.shape[0]
    out = ctl.rollout(sc["x0"][:k], sc["reference"][:k],
                      None if sc["disturbance"] is None else sc["disturbance"][:k],
                      horizon=ctl.eval_horizon)
    assert out["states"].shape == (k, ctl.eval_horizon, ctl.state_dim) == x.shape
    np.testing.assert_array_equal(out["states"], x)
    np.testing.assert_array_equal(out["references"], ref)
    np.testing.assert_array_equal(out["delta"], d)
    # The trajectories of rpb.evaluate are the same rollouts.
    ev = rpb.evaluate(runs["py"], trajectories=k)["trajectories"]
    for key in ("states", "controller_states", "outputs", "references", "delta", "w_hat", "inputs"):
        np.testing.assert_array_equal(ev[key], out[key], err_msg=key)
    assert out["loss"].shape == (k,) and np.all(np.isfinite(out["loss"]))


def test_rollout_shapes_and_inputs(runs):
    ctl = rpb.Controller.load(runs["py"])
    n, p = ctl.state_dim, ctl.reference_dim
    x0 = np.zeros((3, n))
    x0[:, 0] = [-2.0, -1.5, -2.5]
    r = np.tile([-2.0, 2.0, 2.0, 2.0], (3, 1))
    a = ctl.rollout(x0, r, horizon=7)
    assert a["states"].shape == (3, 7, n) and a["delta"].shape == (3, 7, p)
    assert a["outputs"].shape == (3, 7, p) and a["w_hat"].shape == (3, 7, n)
    # inputs: the force on each robot's axis with which the step from t moves it, by the
    # paper's robot dynamics (the quick config's plant: h = 0.05, m = k = b = 1, b2 = 0.1).
    u, x = a["inputs"], a["states"]
    assert u.shape == (3, 7, p) and np.all(np.isfinite(u)) and np.any(u != 0.0)
    h, m, k, b, b2 = 0.05, 1.0, 1.0, 1.0, 0.1
    for i in range(p):
        pos, vel = x[:, :, 4 * (i // 2) + i % 2], x[:, :, 4 * (i // 2) + i % 2 + 2]
        vel_next = vel + h * (-k / m * pos - b / m * vel) - h * b2 / m * np.tanh(vel) + h / m * u[:, :, i]
        np.testing.assert_allclose(x[:, 1:, 4 * (i // 2) + i % 2 + 2], vel_next[:, :-1],
                                   rtol=1e-12, atol=1e-12, err_msg=f"axis {i}")
    # A constant reference equals the same reference given per step; lists work too.
    b = ctl.rollout(x0.tolist(), np.repeat(r[:, None, :], 7, axis=1), horizon=7)
    np.testing.assert_array_equal(a["states"], b["states"])
    # A zero disturbance changes nothing; a non-zero one does.
    w = np.zeros((3, 4, n))
    np.testing.assert_array_equal(ctl.rollout(x0, r, w, horizon=7)["states"], a["states"])
    w[:, 1, 2] = 0.1
    assert not np.array_equal(ctl.rollout(x0, r, w, horizon=7)["states"], a["states"])
    assert ctl.rollout(x0, r)["states"].shape[1] == ctl.horizon
    with pytest.raises(rpb.InputError, match="x0 has 3 columns"):
        ctl.rollout(np.zeros((2, 3)), r[:2], horizon=3)
    with pytest.raises(rpb.InputError, match="reference"):
        ctl.rollout(x0, r[:2], horizon=3)


def test_dict_config_trains_as_the_file(runs, tmp_path):
    cfg = json.loads(rpb._rpb.toml_to_json(QUICK.read_text()))
    run = rpb.train(cfg, out=tmp_path / "dict", epochs=5, progress=False)
    cli("train", QUICK, "--out", tmp_path / "cli5", "--epochs", "5", "--quiet")
    assert load_json(run.best)["controller"] == load_json(tmp_path / "cli5" / "best.json")["controller"]
    # Overrides are the --set keys, recorded in the run's config.
    run2 = rpb.train(cfg, out=tmp_path / "set", epochs=2, seed=3, progress=False,
                     overrides={"loss.alpha_col": 250.0, "training.shuffle": False})
    cli("train", QUICK, "--out", tmp_path / "cliset", "--epochs", "2", "--seed", "3", "--quiet",
        "--set", "loss.alpha_col=250.0", "--set", "training.shuffle=false")
    assert run2.config["loss"]["alpha_col"] == 250.0 and run2.config["experiment"]["seed"] == 3
    assert load_json(run2.best)["controller"] == load_json(tmp_path / "cliset" / "best.json")["controller"]


def test_progress_callback_sees_every_epoch(tmp_path):
    seen = []
    run = rpb.train(QUICK, out=tmp_path / "p", epochs=6, progress=lambda e, l: seen.append((e, dict(l))))
    assert [e for e, _ in seen] == list(range(7))
    assert seen[0][1]["val_loss"] is not None and seen[1][1]["val_loss"] is None
    assert seen[5][1]["val_loss"] is not None and seen[6][1]["val_loss"] is not None
    curve = run.loss_curve
    assert [l["train_loss"] for _, l in seen] == list(curve["train_loss"])
    assert {"train_tracking", "val_obstacle", "lr", "best", "wall_seconds"} <= set(seen[0][1])


def test_stopped_run_resumes_to_the_uninterrupted_result(runs, tmp_path):
    class Stop(Exception):
        pass

    def stop_at_8(epoch, losses):
        if epoch == 8:
            raise Stop()

    out = tmp_path / "stopped"
    with pytest.raises(Stop):
        rpb.train(QUICK, out=out, progress=stop_at_8)
    ck = load_json(out / "checkpoint.json")
    assert ck["epoch"] == 5  # the last log epoch before the stop
    assert "stopped: interrupted" in (out / "train.log").read_text()
    run = rpb.train(QUICK, out=out, resume=True, progress=False)
    assert run.epochs == 20
    assert load_json(run.best)["controller"] == load_json(runs["cli"] / "best.json")["controller"]
    assert list(run.loss_curve["train_loss"]) == list(runs["py"].loss_curve["train_loss"])


def test_a_run_stopped_before_its_first_checkpoint_leaves_nothing(tmp_path):
    def stop(epoch, losses):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        rpb.train(QUICK, out=tmp_path / "none", progress=stop)
    # Nothing at all: no run folder, no staging folder, and no lock file beside it (a lock
    # whose run was never made is removed, as the command line's).
    assert [p.name for p in tmp_path.iterdir()] == []
