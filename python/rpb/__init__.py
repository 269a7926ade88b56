"""rpb from Python: train, evaluate, compare, sweep and certify reference-tracking
performance-boosting controllers with the rpb library (Rust), in this process.

    import rpb
    run = rpb.train("configs/quick.toml")              # a Run: .path, .config, .loss_curve
    metrics = rpb.evaluate(run)                         # the numbers of metrics.json
    ctl = rpb.Controller.load(run)
    out = ctl.rollout(x0, reference, horizon=240)       # dict of numpy arrays (B, T, dim)

Every function runs the same code as the `rpb` command line (no subprocess) with the GIL
released; errors are `rpb.ConfigError`, `rpb.InputError`, `rpb.CheckpointError`,
`rpb.RunError` (`rpb.DivergedError`), all `rpb.RpbError`, carrying the command line's
messages (file:line:column and help for a config). Ctrl-C stops training after the epoch it
is in and leaves the run folder resumable (`rpb.train(..., resume=True)`).

Arrays are numpy float64, C order; time is the second axis of a batch: (B, T, dim).
"""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Mapping, Optional, Sequence, Union

import numpy as np

from . import _rpb
from ._rpb import (
    CheckpointError,
    ConfigError,
    DivergedError,
    InputError,
    RpbError,
    RunError,
)

__version__ = _rpb.__version__

__all__ = [
    "train",
    "evaluate",
    "compare",
    "sweep",
    "certify",
    "Run",
    "Controller",
    "Results",
    "resolve_config",
    "RpbError",
    "ConfigError",
    "InputError",
    "CheckpointError",
    "RunError",
    "DivergedError",
]

PathLike = Union[str, "os.PathLike[str]"]
ConfigLike = Union[PathLike, Mapping[str, Any]]
Progress = Union[None, bool, Callable[[int, Dict[str, Any]], Any]]


# ----------------------------------------------------------------------------- arrays


def _array(raw) -> np.ndarray:
    """A numpy array of the native module's (bytes, shape)."""
    data, shape = raw
    return np.frombuffer(data, dtype="<f8").reshape(shape).astype(np.float64, copy=True)


def _bytes_of(name: str, value, ndim: Sequence[int]):
    """(bytes, shape) of an array-like as float64 C order, with `ndim` one of the accepted
    numbers of dimensions."""
    a = np.ascontiguousarray(np.asarray(value, dtype=np.float64))
    if a.ndim not in ndim:
        want = " or ".join(f"{n}-d" for n in ndim)
        raise InputError(f"{name} has shape {a.shape}: expected a {want} array")
    return a.astype("<f8", copy=False).tobytes(), list(a.shape)


# ----------------------------------------------------------------------------- results


class Results(dict):
    """A dict of results (metrics, a comparison, a certificate) with `.to_pandas()`."""

    def to_pandas(self):
        """A pandas DataFrame of these results (pandas must be installed)."""
        try:
            import pandas as pd
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("to_pandas() needs pandas: pip install pandas") from e
        rows = self.get("_rows")
        if rows is not None:
            return pd.DataFrame(rows).set_index(self.get("_index", "controller"))
        flat = {k: v for k, v in self.items() if not isinstance(v, (dict, list, np.ndarray))}
        return pd.DataFrame([flat])


def _config_args(config: ConfigLike):
    if isinstance(config, Mapping):
        return None, json.dumps(config, allow_nan=False)
    return os.fspath(config), None


def _sets(overrides: Optional[Union[Mapping[str, Any], Iterable[str]]]) -> List[str]:
    """`--set` arguments of a dict {key: value} (values as TOML) or of KEY=VALUE strings."""
    if overrides is None:
        return []
    if isinstance(overrides, Mapping):
        return [f"{k}={_toml_value(v)}" for k, v in overrides.items()]
    return [str(s) for s in overrides]


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v) if not isinstance(v, float) or math.isfinite(v) else str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise InputError(f"overrides: {v!r} has no TOML form\n  help: use str, int, float, bool or lists of them")


def resolve_config(config: ConfigLike, *, overrides=None, epochs: Optional[int] = None,
                   seed: Optional[int] = None) -> Dict[str, Any]:
    """The config with every default filled in (what a run records in config.toml), as a
    dict; raises ConfigError for a bad one."""
    path, js = _config_args(config)
    text = _rpb.resolve_config(path, js, _sets(overrides), epochs, seed)
    return json.loads(_rpb.toml_to_json(text))


def _read_curve(path: Path) -> Dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header, body = rows[0], rows[1:]
    cols: Dict[str, np.ndarray] = {}
    for i, name in enumerate(header):
        cells = [r[i] if i < len(r) else "" for r in body]
        values = np.array([float(c) if c != "" else math.nan for c in cells], dtype=np.float64)
        cols[name] = values.astype(np.int64) if name in ("epoch", "best") else values
    return cols


class Run:
    """A run folder written by `rpb train` (or `rpb.train`).

    path         the folder (Path)
    config       the resolved config (dict, from its config.toml)
    loss_curve   loss_curve.csv as {column: numpy array} (epoch, train_loss, val_loss (NaN
                 where not validated), train_<term>, val_<term>, best, lr, wall_seconds)
    best         best.json, the best controller's checkpoint (Path)
    checkpoint   checkpoint.json, the last one, to resume from (Path)
    epochs, best_epoch, best_val_loss, wall_seconds   what the training reported (None for
                 a run opened with Run(path))
    """

    def __init__(self, path: PathLike, *, epochs=None, best_epoch=None, best_val_loss=None,
                 wall_seconds=None):
        self.path = Path(path)
        if not (self.path / "config.toml").is_file():
            raise InputError(f"{self.path} is not a run folder (it has no config.toml)\n"
                             "  help: pass a folder written by rpb train")
        self.epochs = epochs
        self.best_epoch = best_epoch
        self.best_val_loss = best_val_loss
        self.wall_seconds = wall_seconds

    @property
    def config(self) -> Dict[str, Any]:
        return json.loads(_rpb.toml_to_json((self.path / "config.toml").read_text()))

    @property
    def loss_curve(self) -> Dict[str, np.ndarray]:
        return _read_curve(self.path / "loss_curve.csv")

    @property
    def best(self) -> Path:
        return self.path / "best.json"

    @property
    def checkpoint(self) -> Path:
        return self.path / "checkpoint.json"

    def controller(self) -> "Controller":
        """The best controller (best.json)."""
        return Controller.load(self)

    def __fspath__(self) -> str:
        return str(self.path)

    def __repr__(self) -> str:
        extra = ""
        if self.best_epoch is not None:
            extra = f", best_epoch={self.best_epoch}, best_val_loss={self.best_val_loss:.6e}"
        return f"Run({str(self.path)!r}{extra})"


def _run_arg(run) -> str:
    if isinstance(run, Controller):
        return run.path
    return os.fspath(run)


# ----------------------------------------------------------------------------- train


def train(config: ConfigLike, *, out: Optional[PathLike] = None,
          overrides: Optional[Union[Mapping[str, Any], Iterable[str]]] = None,
          epochs: Optional[int] = None, seed: Optional[int] = None,
          threads: Optional[int] = None, resume: bool = False, force: bool = False,
          progress: Progress = None) -> Run:
    """Trains a controller, as `rpb train`, and returns its Run.

    config     a TOML file, or a dict with the TOML's structure (sections as dicts,
               [[arrays]] as lists of dicts; a plant of any kind as its [plant] dict)
    out        the run folder (default: runs/<experiment.name>, as the command line; RPB_RUNS moves runs/)
    overrides  the `--set` keys: {"loss.alpha_col": 1000} or ["loss.alpha_col=1000"]
    epochs, seed   override training.epochs and experiment.seed
    threads    worker threads (default: all cores; results do not depend on it)
    resume     continue the run in `out` from its checkpoint (the same result as one run)
    force      replace an existing run folder (kept until the new one is complete)
    progress   None: the command line's log lines and bar on stderr when it is a terminal,
               nothing otherwise; False: nothing; True: the log lines always;
               a callable progress(epoch, losses): called after every epoch (epoch 0 is the
               untrained controller) with the losses under loss_curve.csv's column names
               (val_* None when the epoch is not validated); an exception it raises stops the
               run, resumable, and is raised.

    Ctrl-C stops the run after the epoch it is in and raises KeyboardInterrupt; the run
    folder is then resumable with resume=True (or absent, if it was stopped before its first
    checkpoint).
    """
    path, js = _config_args(config)
    callback = None
    if callable(progress):
        callback, quiet = progress, True
    elif progress is None:
        quiet = not (hasattr(sys.stderr, "isatty") and sys.stderr.isatty())
    else:
        quiet = not progress
    out_s = None if out is None else os.fspath(out)
    try:
        folder, n, best_epoch, best_val, wall = _rpb.train(
            path, js, _sets(overrides), epochs, seed, out_s, resume, force, quiet, threads, callback)
    except KeyboardInterrupt:
        target = out_s or os.path.join(_rpb.RUNS_DIR, "<experiment.name>")
        if out_s is None or os.path.exists(os.path.join(out_s, "checkpoint.json")):
            print(f"rpb: training stopped; continue it with rpb.train(..., out={target!r}, "
                  "resume=True)", file=sys.stderr)
        raise
    return Run(folder, epochs=n, best_epoch=best_epoch, best_val_loss=best_val, wall_seconds=wall)


# ----------------------------------------------------------------------------- evaluate


def _trajectories(arrays) -> Dict[str, np.ndarray]:
    return {k: _array(v) for k, v in arrays.items()}


def evaluate(run, *, scenarios: Optional[int] = None, horizon: Optional[int] = None,
             config: Optional[PathLike] = None, mismatch: Optional[str] = None,
             trajectories: int = 0, threads: Optional[int] = None) -> Results:
    """Evaluates a trained controller on its test scenarios, as `rpb eval` (nothing is
    written).

    run           a Run, a run folder, a name (runs/NAME, else the shipped results/NAME), a checkpoint file or a
                  Controller
    scenarios     number of test scenarios (default data.test)
    horizon       the extended horizon of the tracking metrics (default data.eval_horizon)
    config        take the scenarios from this config instead of the run's own
    mismatch      a true plant that differs from the model, e.g. "mass=+10%,b2=-30%"
    trajectories  return the first K rollouts too, under "trajectories": a dict of arrays
                  (K, T, dim) with T = the extended horizon: states (n), controller_states,
                  outputs (p), references (p), delta (p), w_hat (n) — eval's trajectories —
                  and inputs (m), the base controller's u_t

    Returns the numbers of metrics.json (a dict; `.to_pandas()` gives a one-row frame) and
    "checkpoint", the file evaluated.
    """
    cfg = None if config is None else os.fspath(config)
    metrics, arrays, ckpt = _rpb.evaluate(_run_arg(run), cfg, scenarios, horizon, mismatch,
                                          trajectories, threads)
    r = Results(json.loads(metrics))
    r["checkpoint"] = ckpt
    if trajectories:
        r["trajectories"] = _trajectories(arrays)
    return r


# ----------------------------------------------------------------------------- controller


class Controller:
    """A trained controller with the experiment it was trained on.

    Controller.load(run)    a Run, run folder (its best.json), name (runs/NAME, else results/NAME) or
                            checkpoint file
    .variant, .epoch, .experiment, .config, .state_dim (n), .reference_dim (p),
    .horizon (training), .eval_horizon, .num_params, .path
    """

    def __init__(self, native):
        self._native = native

    @classmethod
    def load(cls, run) -> "Controller":
        return cls(_rpb.Controller.load(_run_arg(run)))

    path = property(lambda self: self._native.path)
    variant = property(lambda self: self._native.variant)
    epoch = property(lambda self: self._native.epoch)
    experiment = property(lambda self: self._native.experiment)
    state_dim = property(lambda self: self._native.state_dim)
    reference_dim = property(lambda self: self._native.reference_dim)
    horizon = property(lambda self: self._native.horizon)
    eval_horizon = property(lambda self: self._native.eval_horizon)
    num_params = property(lambda self: self._native.num_params)

    @property
    def config(self) -> Dict[str, Any]:
        return json.loads(_rpb.toml_to_json(self._native.config_toml))

    def rollout(self, x0, reference, disturbance=None, horizon: Optional[int] = None, *,
                threads: Optional[int] = None) -> Dict[str, np.ndarray]:
        """Closed-loop rollouts of a batch on the nominal plant, as rpb simulates them.

        x0           (B, n) initial states (they enter as the disturbance w_0)
        reference    (B, p) constant references, or (B, Tr, p): r_t = reference[:, min(t, Tr-1)]
        disturbance  None, or (B, Td, n): w_t for t = 1..Td (zero after)
        horizon      steps T (default: the training horizon)

        Returns numpy arrays: states (B, T, n), controller_states (B, T, base-controller
        dim), outputs (B, T, p) (the tracked outputs y_t), references (B, T, p), delta
        (B, T, p) (the offset added to the reference), w_hat (B, T, n) (the reconstructed
        disturbance), inputs (B, T, m) (the base controller's input u_t, with which the step
        from t moves the state: the robots' forces, the pendulum's torques, a linear or an
        equations plant's u; m = 0 for a plant that does not report it) and loss (B,) (each
        rollout's loss, mean over the horizon).
        """
        h = self.horizon if horizon is None else int(horizon)
        x = _bytes_of("x0", x0, (2,))
        r = _bytes_of("reference", reference, (2, 3))
        d = None if disturbance is None else _bytes_of("disturbance", disturbance, (3,))
        arrays, loss = self._native.rollout(x, r, d, h, threads)
        out = _trajectories(arrays)
        out["loss"] = _array(loss)
        return out

    def test_scenarios(self, scenarios: Optional[int] = None) -> Dict[str, Any]:
        """The experiment's test scenarios (the ones `evaluate` runs): x0 (B, n), reference
        (B, Tr, p) and disturbance (B, Td, n) or None, ready for `rollout`."""
        raw = self._native.test_scenarios(scenarios)
        return {k: (None if v is None else _array(v)) for k, v in raw.items()}

    def to_torch(self):
        """(controller, plant, metadata): the PyTorch modules of scripts/rpb_torch.py with
        this controller's weights, loaded with strict=True (torch must be installed)."""
        try:
            import torch  # noqa: F401
        except ImportError as e:  # pragma: no cover - depends on the environment
            raise ImportError("to_torch() needs torch: pip install torch") from e
        from . import _torch

        with tempfile.TemporaryDirectory() as d:
            path = os.path.join(d, "controller.json")
            self._native.export_json(path)
            return _torch.load(path)

    def __repr__(self) -> str:
        return (f"Controller({self.path!r}: {self.variant} of {self.experiment}, "
                f"epoch {self.epoch}, {self.num_params} parameters)")


# ----------------------------------------------------------------------------- compare, sweep, certify


def compare(runs: Sequence[Any], *, config: Optional[PathLike] = None,
            scenarios: Optional[int] = None, horizon: Optional[int] = None,
            mismatch: Optional[str] = None, out: Optional[PathLike] = None, force: bool = False,
            trajectories: int = 10, precision: int = 8, threads: Optional[int] = None) -> Results:
    """Evaluates the base controller and each run on identical test scenarios, as
    `rpb compare` (runs: Runs, run folders, names, checkpoints, sweep folders, "rpb"/"bpb").

    Returns {"controllers": {label: {"variant", "metrics" (one run) or "seeds" ({seed:
    metrics}, a sweep's grid point), "stats" ({metric: n, mean, std, min, max, ci95_low,
    ci95_high})}}, "markdown": the table, "path": the folder written (with `out`) or None}.
    `.to_pandas()`: one row per controller, the mean of each metric.
    """
    cfg = None if config is None else os.fspath(config)
    out_s = None if out is None else os.fspath(out)
    groups, md, written = _rpb.compare([_run_arg(r) for r in runs], cfg, scenarios, horizon,
                                       mismatch, out_s, force, trajectories, precision, threads)
    controllers = {}
    rows = []
    for label, variant, members, stats in groups:
        entry: Dict[str, Any] = {"variant": variant, "stats": stats}
        parsed = [(seed, json.loads(m)) for seed, m in members]
        if len(parsed) == 1 and parsed[0][0] is None:
            entry["metrics"] = parsed[0][1]
        else:
            entry["seeds"] = {seed: m for seed, m in parsed}
        controllers[label] = entry
        row = {"controller": label, "variant": variant}
        row.update({k: s["mean"] for k, s in stats.items()})
        rows.append(row)
    return Results(controllers=controllers, markdown=md, path=written, _rows=rows,
                   _index="controller")


def sweep(config: PathLike, *, seeds: Sequence[int], grid: Optional[Mapping[str, Sequence[Any]]] = None,
          out: Optional[PathLike] = None, jobs: Optional[int] = None,
          threads: Optional[int] = None) -> Results:
    """Trains `config` over `seeds` and the product of `grid` ({key: [values]}), as
    `rpb sweep` (every run here; resumable: a run already complete is kept).

    Returns {"path": the sweep folder, "runs": [run folders], "failed": {run folder: error
    message}, "summary": the command line's text}; compare its runs with
    rpb.compare([result["path"]]).
    """
    axes = []
    for key, values in (grid or {}).items():
        if isinstance(values, (str, bytes)) or not isinstance(values, Iterable):
            raise InputError(f"grid[{key!r}]: expected a list of values\n  help: e.g. grid={{{key!r}: [1, 2]}}")
        values = list(values)
        sep = ";" if any(isinstance(v, (list, tuple)) for v in values) else ","
        axes.append(f"{key}=" + sep.join(_toml_value(v) for v in values))
    folder, runs, failed, text = _rpb.sweep(os.fspath(config), [int(s) for s in seeds], axes,
                                            None if out is None else os.fspath(out), jobs, threads)
    return Results(path=folder, runs=runs, failed=dict(failed), summary=text)


def certify(run, *, mismatch_gain: Optional[float] = None, mismatch: Optional[str] = None,
            plant_gain: Optional[float] = None, horizon: int = 40, plant_horizon: int = 400,
            restarts: int = 8, out: Optional[PathLike] = None,
            threads: Optional[int] = None) -> Results:
    """Certificates of a trained controller, as `rpb certify` (written to `out` when given,
    nothing otherwise): the certificate.json document as a dict."""
    text = _rpb.certify(_run_arg(run), mismatch_gain, mismatch, plant_gain, horizon,
                        plant_horizon, restarts, None if out is None else os.fspath(out), threads)
    return Results(json.loads(text))
