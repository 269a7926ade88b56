#!/usr/bin/env python3
"""The corridor comparison of the paper from Python: train rPB (configs/corridor.toml) and
bPB (configs/corridor_bpb.toml), compare them with the base controller on the same test
scenarios, and plot the robots' paths and the offsets δ (matplotlib, written to a PNG; no
window).

    pip install ./python matplotlib
    python examples/python/quickstart.py

Environment (all optional): RPB_QUICKSTART_EPOCHS (default: the configs' 300 epochs; e.g. 5
for a smoke run), RPB_QUICKSTART_SCENARIOS (test scenarios, default the configs' 500),
RPB_QUICKSTART_OUT (the folder for the runs, the comparison and quickstart.png; default
runs/quickstart).
"""

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import rpb  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]


def main():
    epochs = os.environ.get("RPB_QUICKSTART_EPOCHS")
    epochs = int(epochs) if epochs else None
    scenarios = os.environ.get("RPB_QUICKSTART_SCENARIOS")
    scenarios = int(scenarios) if scenarios else None
    out = Path(os.environ.get("RPB_QUICKSTART_OUT", "runs/quickstart"))

    runs = {}
    for label, config in (("rPB", "corridor.toml"), ("bPB", "corridor_bpb.toml")):
        run = rpb.train(ROOT / "configs" / config, out=out / label, epochs=epochs, force=True,
                        progress=lambda e, l, label=label: e % 50 == 0 and print(
                            f"  {label} epoch {e}: train loss {l['train_loss']:.4g}"))
        print(f"{label}: {run.epochs} epochs, best validation loss {run.best_val_loss:.4g} "
              f"at epoch {run.best_epoch} ({run.path})")
        runs[label] = run

    cmp = rpb.compare([runs["rPB"], runs["bPB"]], scenarios=scenarios, out=out / "compare",
                      force=True)
    names = {"base": "base", "rPB": "rPB", "bPB": "bPB"}
    print(f"\n{'controller':<10} {'mean loss':>12} {'collisions':>11} {'final error':>12}")
    for label, entry in cmp["controllers"].items():
        m = entry["metrics"]
        print(f"{names.get(label, label):<10} {m['mean_loss']:>12.4g} "
              f"{m['rollouts_with_collision']:>11.0f} {m['final_tracking_error']:>12.4g}")

    # The paths of the first test scenario and the offsets δ over time.
    fig, (ax_xy, ax_d) = plt.subplots(1, 2, figsize=(11, 4.5))
    first = None
    for label, run in runs.items():
        ctl = rpb.Controller.load(run)
        sc = ctl.test_scenarios(1)
        r = ctl.rollout(sc["x0"], sc["reference"], sc["disturbance"], horizon=ctl.eval_horizon)
        x, d = r["states"][0], r["delta"][0]
        for a in range(ctl.state_dim // 4):
            ax_xy.plot(x[:, 4 * a], x[:, 4 * a + 1], label=f"{label}, robot {a + 1}")
        t = np.arange(d.shape[0])
        ax_d.plot(t, np.linalg.norm(d, axis=1), label=label)
        first = r
    obstacles = runs["rPB"].config["loss"]["obstacles"]
    for o in obstacles:
        ax_xy.add_patch(plt.Circle(o["center"], o.get("radius", 0.45), color="grey", alpha=0.3))
    ref = first["references"][0, 0]
    ax_xy.plot(ref[0::2], ref[1::2], "k*", markersize=12, label="targets")
    ax_xy.set_aspect("equal")
    ax_xy.set_title("corridor: test scenario 0")
    ax_xy.legend(fontsize=7)
    ax_d.set_xlabel("step")
    ax_d.set_ylabel("|δ|")
    ax_d.set_title("offset added to the reference")
    ax_d.legend()
    fig.tight_layout()
    png = out / "quickstart.png"
    fig.savefig(png, dpi=120)
    print(f"\nwrote {png} and {cmp['path']}")


if __name__ == "__main__":
    main()
