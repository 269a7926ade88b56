#!/usr/bin/env python3
"""Replay an exported rpb controller with numpy alone (no rpb, no torch, no safetensors).

Reads what `rpb export` writes (controller.safetensors, or the same content as .json; both
are described in docs/FORMATS.md) and replays the closed loop exactly as rpb does
(src/core/rollout), on the scenarios of an evaluation (`scenarios.csv`, written by
`rpb eval` and `rpb compare` at full precision), and compares the result with rpb's own
trajectories there (`trajectories*.csv`, and `states*.csv` for plants other than the
robots). Without model mismatch the internal model reconstructs the true disturbance:

  from x = 0, v = 0, delta = 0 and the REN state xi = 0, for t = 0 .. T-1:
    1. (x, v) <- f(x, v, delta, r_t) + (w_t, 0)     w_0 = x0, w_t = disturbance t (t >= 1)
    2. what   =  x - f_x(x_prev, v_prev, delta_prev, r_t)        (the internal model)
    3. delta  =  a * M1(what) (.) M2([what, r_t])    rpb;  a * M1(what) bpb;  0 base
    4. row t of trajectories.csv: x, r_t, delta      (so row 0 is x0 + f(0), not x0)

f is the plant with its integral base controller (the export's `plant_step` metadata):
  robots:   v+ = v + (r + delta - p); F = -K_p x - K_i v+; p+ = p + h q;
            q+ = q + h(-k/m p - b/m q) - h b2/m tanh(q) + h/m F     (per agent and axis)
  linear:   v+ = v + (r + delta - C x); u = -K x - K_i v+; x+ = A x + B u
  pendulum: v+ = v + (r + delta - theta); tau = -k_p theta - k_d omega - k_i v+;
            theta+ = theta + h omega; omega+ = omega + h(-(g/l) sin theta - b/(m l^2) omega + tau/(m l^2))

M1 is the paper code's contractive REN (H = X^T X + eps I; E, F, B1, Lambda, D11, C1 read off
H) or rpb's Lipschitz (gamma-) REN, optionally saturated (m1_bound: y -> A tanh(y / A)); M2 a
sigmoid or tanh MLP, optionally Lipschitz by construction (m2_lipschitz).

Usage:
  rpb train configs/quick.toml && rpb export quick && rpb eval quick --precision 17
  python3 scripts/rpb_numpy.py results/quick/controller.safetensors results/quick/eval
  # a comparison folder: name the controller's trajectory file
  python3 scripts/rpb_numpy.py CONTROLLER results/compare_x --trajectories trajectories_x.csv
  # replay without comparing, over H steps; write the replayed signals
  python3 scripts/rpb_numpy.py CONTROLLER results/quick/eval/scenarios.csv --horizon 400 --out replay.csv

Exit status: 0 when the replay agrees with rpb's trajectories within --tol, 1 when not, 2 on
bad input. Requires Python 3.9+ and numpy.
"""

import argparse
import csv
import json
import math
import os
import sys

import numpy as np

EXPORT_FORMAT = "rpb-torch-export"
EXPORT_VERSION = "1"


# ----------------------------------------------------------------------------- loading


def read_safetensors(path):
    """(tensors, metadata) of a .safetensors file, read with numpy alone: an 8-byte
    little-endian header length, a JSON header (name -> dtype, shape, data_offsets, and
    __metadata__), then the raw little-endian data."""
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 8:
        raise SystemExit(f"{path}: not a safetensors file (too short)")
    n = int.from_bytes(data[:8], "little")
    try:
        header = json.loads(data[8 : 8 + n])
    except ValueError:
        raise SystemExit(f"{path}: not a safetensors file (no JSON header)")
    meta = header.pop("__metadata__", None) or {}
    tensors = {}
    for name, info in header.items():
        if info["dtype"] != "F64":
            raise SystemExit(f"{path}: tensor {name} is {info['dtype']}, rpb writes F64")
        begin, end = info["data_offsets"]
        raw = data[8 + n + begin : 8 + n + end]
        tensors[name] = np.frombuffer(raw, dtype="<f8").astype(np.float64).reshape(info["shape"])
    return tensors, meta


def load_export(path):
    """(tensors: name -> float64 ndarray, metadata: str -> str) of an rpb export."""
    with open(path, "rb") as f:
        head = f.read(1)
    if head == b"{":
        with open(path) as f:
            doc = json.load(f)
        tensors = {
            t["name"]: np.array(t["data"], dtype=np.float64).reshape(t["shape"]) for t in doc["tensors"]
        }
        meta = doc.get("metadata", {})
    else:
        tensors, meta = read_safetensors(path)
    if meta.get("format") != EXPORT_FORMAT:
        raise SystemExit(f"{path}: not an rpb export (format {meta.get('format')!r})")
    if meta.get("format_version") != EXPORT_VERSION:
        raise SystemExit(
            f"{path}: export format version {meta.get('format_version')}, this script reads {EXPORT_VERSION}"
        )
    return tensors, meta


def meta_float(meta, key):
    v = meta.get(key, "none")
    return None if v == "none" else float(v)


def ren_prefix(meta):
    return "c_ren" if meta["naming"] == "paper" else "m1"


def mlp_layer_names(meta, tensors):
    """[(weight name, bias name)] in layer order."""
    layers, k = [], 0
    while True:
        if meta["naming"] == "paper":
            w, b = f"MLP.mlp.{2 * k}.weight", f"MLP.mlp.{2 * k}.bias"
        else:
            w, b = f"m2.{k}.weight", f"m2.{k}.bias"
        if w not in tensors:
            return layers
        layers.append((w, b))
        k += 1


# ----------------------------------------------------------------------------- REN


def contractive_implicit(p, n, l, posdef_tol, rate):
    """The paper code's ContractiveREN._update_model_param."""
    X, Y = p["X"], p["Y"]
    H = X.T @ X + posdef_tol * np.eye(2 * n + l)
    H11, H21, H22 = H[:n, :n], H[n : n + l, :n], H[n : n + l, n : n + l]
    H31, H32, H33 = H[n + l :, :n], H[n + l :, n : n + l], H[n + l :, n + l :]
    return {
        "E": 0.5 * (H11 + rate * H33 + Y - Y.T),
        "F": H31,
        "B1": H32,
        "B2": p["B2"],
        "Lambda": 0.5 * np.diag(H22),
        "C1": -H21,
        "D11": -np.tril(H22, -1),
        "D12": p["D12"],
        "C2": p["C2"],
        "D21": p["D21"],
        "D22": p["D22"],
    }


def lipschitz_implicit(p, n, l, m, q, gamma, eps):
    """rpb's Lipschitz (gamma-) REN (src/core/ren/lipschitz.rs): D22 = gamma N with
    ||N|| < 1 (a Cayley transform), H = X^T X + eps I + C^T C / gamma + U R^-1 U^T, the
    blocks read off H with rate 1."""
    d = min(m, q)
    X3, Y3, Z3 = p["X3"], p["Y3"], p["Z3"].reshape(abs(m - q), d)
    K = np.linalg.inv(X3.T @ X3 + Z3.T @ Z3 + Y3 - Y3.T + (1.0 + eps) * np.eye(d))
    A = np.zeros((q, m))
    A[:d, :d] = np.eye(d)
    if q >= m:
        A[m:, :] = -Z3
        D22 = 2.0 * (A @ K)
    else:
        A[:, q:] = -Z3.T
        D22 = 2.0 * (K @ A)
    D22[np.arange(d), np.arange(d)] -= 1.0
    D22 = gamma * D22
    C = np.zeros((q, 2 * n + l))
    C[:, :n] = p["C2"]
    C[:, n : n + l] = p["D21"]
    U = -(C.T @ D22) / gamma
    U[n : n + l] -= p["D12"]
    U[n + l :] += p["B2"]
    R = -(D22.T @ D22) / gamma + gamma * np.eye(m)
    H = p["X"].T @ p["X"] + eps * np.eye(2 * n + l)
    H = H + (C.T @ C) / gamma + U @ np.linalg.inv(R) @ U.T
    H = 0.5 * (H + H.T)
    Y, H22 = p["Y"], H[n : n + l, n : n + l]
    return {
        "E": 0.5 * (H[:n, :n] + H[n + l :, n + l :] + Y - Y.T),
        "F": H[n + l :, :n],
        "B1": H[n + l :, n : n + l],
        "B2": p["B2"],
        "Lambda": 0.5 * np.diag(H22),
        "C1": -H[n : n + l, :n],
        "D11": -np.tril(H22, -1),
        "D12": p["D12"],
        "C2": p["C2"],
        "D21": p["D21"],
        "D22": D22,
    }


class Ren:
    """A REN in implicit form, stepped as rpb's compiled REN is (E solved once): the
    equilibrium layer row by row, w_i = tanh((C1 xi + D11 w + D12 u)_i / Lambda_i), then
    xi+ = E^-1 (F xi + B1 w + B2 u) and y = C2 xi+ (updated_state) or C2 xi, + D21 w + D22 u."""

    def __init__(self, imp, updated_state):
        self.n, self.l = imp["F"].shape[0], imp["D11"].shape[0]
        E = imp["E"]
        self.AF = np.linalg.solve(E, imp["F"])
        self.AB1 = np.linalg.solve(E, imp["B1"])
        self.AB2 = np.linalg.solve(E, imp["B2"])
        lam = imp["Lambda"][:, None]
        self.C1, self.D11, self.D12 = imp["C1"] / lam, imp["D11"] / lam, imp["D12"] / lam
        self.C2, self.D21, self.D22 = imp["C2"], imp["D21"], imp["D22"]
        self.updated_state = updated_state
        self.reset()

    def reset(self):
        self.xi = np.zeros(self.n)

    def step(self, u):
        z = self.C1 @ self.xi + self.D12 @ u
        w = np.zeros(self.l)
        for i in range(self.l):
            w[i] = math.tanh(z[i] + self.D11[i, :i] @ w[:i])
        xi_next = self.AF @ self.xi + self.AB2 @ u + self.AB1 @ w
        y = self.C2 @ (xi_next if self.updated_state else self.xi) + self.D22 @ u + self.D21 @ w
        self.xi = xi_next
        return y


# ----------------------------------------------------------------------------- MLP


def sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


class Mlp:
    """Hidden layers with sigmoid or tanh, a linear output layer; weights (out, in) as in
    PyTorch (y = W x + b). With m2_lipschitz = L every layer's [W | b] is scaled onto the
    Frobenius ball of radius (L / slope^(n-1))^(1/n) when outside it (src/core/mlp.rs)."""

    def __init__(self, layers, activation, lipschitz=None):
        self.act = {"sigmoid": sigmoid, "tanh": np.tanh}[activation]
        if lipschitz is not None:
            slope = 0.25 if activation == "sigmoid" else 1.0
            radius = (lipschitz / slope ** (len(layers) - 1)) ** (1.0 / len(layers))
            scaled = []
            for W, b in layers:
                norm = math.sqrt(float(np.sum(W * W) + np.sum(b * b)))
                s = radius / norm if norm > radius else 1.0
                scaled.append((W * s, b * s) if s != 1.0 else (W, b))
            layers = scaled
        self.layers = layers

    def __call__(self, x):
        for i, (W, b) in enumerate(self.layers):
            x = W @ x + b
            if i + 1 < len(self.layers):
                x = self.act(x)
        return x


# ----------------------------------------------------------------------------- controller


class Controller:
    """delta = a * M1(what) (.) M2([what, r]) (rpb), a * M1(what) (bpb), 0 (base)."""

    def __init__(self, tensors, meta):
        self.variant = meta["variant"]
        self.a = float(meta["amplification"])
        self.nr = int(meta["reference_dim"])
        self.ren, self.mlp = None, None
        self.bound = meta_float(meta, "m1_bound")
        if self.variant == "base":
            return
        pre = ren_prefix(meta)
        p = {k[len(pre) + 1 :]: v for k, v in tensors.items() if k.startswith(pre + ".")}
        n, l = int(meta["ren_state"]), int(meta["ren_nl"])
        m, q = int(meta["ren_in"]), int(meta["ren_out"])
        eps = float(meta["posdef_tol"])
        if meta["m1"] == "contractive":
            imp = contractive_implicit(p, n, l, eps, float(meta["contraction_rate_lb"]))
        elif meta["m1"] == "lipschitz":
            imp = lipschitz_implicit(p, n, l, m, q, float(meta["gamma"]), eps)
        else:
            raise SystemExit(f"unknown M1 kind {meta['m1']!r}")
        self.ren = Ren(imp, meta["output"] == "updated_state")
        if self.variant == "rpb":
            layers = [(tensors[w], tensors[b]) for w, b in mlp_layer_names(meta, tensors)]
            self.mlp = Mlp(layers, meta["mlp_activation"], meta_float(meta, "m2_lipschitz"))

    def reset(self):
        if self.ren is not None:
            self.ren.reset()

    def step(self, what, r):
        if self.ren is None:
            return np.zeros(self.nr)
        y = self.ren.step(what)
        if self.bound is not None:
            y = self.bound * np.tanh(y / self.bound)
        if self.mlp is not None:
            return self.a * y * self.mlp(np.concatenate([what, r]))
        return self.a * y


# ----------------------------------------------------------------------------- plants


class Robots:
    """N point masses with spring, damping and drag under the integral base controller."""

    def __init__(self, tensors, meta):
        self.N = int(meta["agents"])
        self.h, self.m = float(meta["h"]), float(meta["mass"])
        self.k, self.b, self.b2 = float(meta["k"]), float(meta["b"]), float(meta["b2"])
        self.K_p, self.K_i = tensors["plant.K_p"], tensors["plant.K_i"]
        self.pos = np.array([4 * (i // 2) + i % 2 for i in range(2 * self.N)])

    def step(self, x, v, delta, r):
        h, m, k, b, b2 = self.h, self.m, self.k, self.b, self.b2
        p, q = x[self.pos], x[self.pos + 2]
        v_next = v + (r + delta - p)
        force = self.K_p @ x + self.K_i @ v_next  # F = -force
        x_next = np.empty_like(x)
        x_next[self.pos] = p + h * q
        x_next[self.pos + 2] = q + h * (-k / m * p - b / m * q) - h * b2 / m * np.tanh(q) - h / m * force
        return x_next, v_next


class Linear:
    """x+ = A x + B u under u = -K x - K_i v+, v+ = v + (r + delta - C x)."""

    def __init__(self, tensors, meta):
        A, B = tensors["plant.A"], tensors["plant.B"]
        self.C = tensors["plant.C"]
        self.acl = A - B @ tensors["plant.K"]
        self.nbki = -(B @ tensors["plant.K_i"])

    def step(self, x, v, delta, r):
        v_next = v + (r + delta - self.C @ x)
        return self.acl @ x + self.nbki @ v_next, v_next


class Pendulums:
    """N damped pendulums under a PI-D controller with integral action."""

    def __init__(self, tensors, meta):
        self.h, self.m = float(meta["h"]), float(meta["mass"])
        self.l, self.b, self.g = float(meta["length"]), float(meta["b"]), float(meta["g"])
        self.kp, self.kd, self.ki = (float(v) for v in tensors["plant.gains"])

    def step(self, x, v, delta, r):
        theta, omega = x[0::2], x[1::2]
        v_next = v + (r + delta - theta)
        tau = -self.kp * theta - self.kd * omega - self.ki * v_next
        inv_inertia = 1.0 / (self.m * self.l * self.l)
        x_next = np.empty_like(x)
        x_next[0::2] = theta + self.h * omega
        x_next[1::2] = omega + self.h * (
            -(self.g / self.l) * np.sin(theta) - self.b * inv_inertia * omega + tau * inv_inertia
        )
        return x_next, v_next


PLANTS = {"robots": Robots, "linear": Linear, "pendulum": Pendulums}


def make_plant(tensors, meta):
    kind = meta["plant"]
    if kind not in PLANTS:
        raise SystemExit(f"plant kind {kind!r}: this script knows {', '.join(PLANTS)}")
    return PLANTS[kind](tensors, meta)


# ----------------------------------------------------------------------------- rollout


SIGNALS = ("x", "v", "delta", "r", "what")


def replay(controller, plant, scenario, horizon):
    """One rollout as src/core/rollout simulates it: {signal: array (T, dim)}."""
    x0 = np.asarray(scenario["x0"], dtype=np.float64)
    refs = [np.asarray(r, dtype=np.float64) for r in scenario["reference"]]
    dist = [np.asarray(w, dtype=np.float64) for w in scenario["disturbances"]]
    nr = refs[0].size
    x, v, delta = np.zeros(x0.size), np.zeros(nr), np.zeros(nr)
    controller.reset()
    log = {s: [] for s in SIGNALS}
    for t in range(horizon):
        r = refs[min(t, len(refs) - 1)]
        x_next, v_next = plant.step(x, v, delta, r)
        what = x_next.copy()  # the model's prediction is x_next itself: what = w_t
        w = x0 if t == 0 else (dist[t - 1] if t - 1 < len(dist) else None)
        if w is not None:
            x_next = x_next + w
        what = x_next - what
        x, v = x_next, v_next
        delta = np.asarray(controller.step(what, r), dtype=np.float64)
        for s, val in zip(SIGNALS, (x, v, delta, r, what)):
            log[s].append(val)
    return {s: np.array(log[s]) for s in SIGNALS}


# ----------------------------------------------------------------------------- rpb's files


def read_scenarios(path):
    """scenarios.csv -> [{x0, reference, disturbances}] (lists of floats)."""
    out = {}
    with open(path, newline="") as f:
        rows = csv.DictReader(f)
        if rows.fieldnames != ["scenario", "signal", "t", "component", "value"]:
            raise SystemExit(f"{path}: not a scenarios.csv of rpb's (columns {rows.fieldnames})")
        for row in rows:
            sc = out.setdefault(int(row["scenario"]), {"x0": [], "reference": [], "disturbances": []})
            t, v = int(row["t"]), float(row["value"])
            if row["signal"] == "x0":
                sc["x0"].append(v)
                continue
            lst, k = (sc["reference"], t) if row["signal"] == "reference" else (sc["disturbances"], t - 1)
            while len(lst) <= k:
                lst.append([])
            lst[k].append(v)
    return [out[k] for k in sorted(out)]


def significant_digits(cell):
    mantissa = cell.lower().split("e")[0].lstrip("+-")
    return sum(ch.isdigit() for ch in mantissa.lstrip("0."))


def read_trajectories(path, nx, nr):
    """rpb's trajectories*.csv (with states*.csv beside it for plants other than the robots)
    -> ({scenario: {"x": (T, nx), "delta": (T, nr)}}, significant digits)."""
    runs, digits = {}, 17

    def slot(s, t):
        run = runs.setdefault(s, {"x": {}, "delta": {}})
        run["x"].setdefault(t, np.full(nx, np.nan))
        run["delta"].setdefault(t, np.full(nr, np.nan))
        return run["x"][t], run["delta"][t]

    with open(path, newline="") as f:
        rows = csv.DictReader(f)
        robots = "agent" in rows.fieldnames
        for row in rows:
            x, d = slot(int(row["scenario"]), int(row["t"]))
            if robots:
                a = int(row["agent"])
                x[4 * a : 4 * a + 4] = [float(row[c]) for c in ("px", "py", "vx", "vy")]
                d[2 * a : 2 * a + 2] = [float(row["delta_x"]), float(row["delta_y"])]
                digits = min(digits, significant_digits(row["px"]))
            else:
                d[int(row["channel"])] = float(row["delta"])
                digits = min(digits, significant_digits(row["delta"]))
    if not robots:
        folder, name = os.path.split(path)
        states = os.path.join(folder, "states" + name[len("trajectories") :])
        if not os.path.exists(states):
            raise SystemExit(f"{states} is missing: the states of {path} are there")
        with open(states, newline="") as f:
            for row in csv.DictReader(f):
                x, _ = slot(int(row["scenario"]), int(row["t"]))
                x[int(row["state"])] = float(row["value"])
    out = {}
    for s, run in runs.items():
        T = max(run["x"]) + 1
        out[s] = {k: np.array([run[k][t] for t in range(T)]) for k in ("x", "delta")}
    return out, digits


def max_rel_error(mine, ref):
    """max over x and delta of |a - b| / max(|b|, 1e-3 max|b of that signal|): relative, with
    entries that cross or approach zero (a velocity or an offset that decays) measured against
    a thousandth of the signal's largest entry."""
    worst = 0.0
    for s in ("x", "delta"):
        a, b = mine[s][: len(ref[s])], ref[s]
        if a.shape != b.shape or np.isnan(b).any():
            return math.inf
        scale = float(np.max(np.abs(b))) if b.size else 0.0
        den = np.maximum(np.abs(b), 1e-3 * scale)
        diff = np.abs(a - b)
        if np.any((den == 0) & (diff > 0)) or not np.all(np.isfinite(a)):
            return math.inf
        rel = np.where(den > 0, diff / np.where(den > 0, den, 1.0), 0.0)
        worst = max(worst, float(np.max(rel)) if rel.size else 0.0)
    return worst


def find_inputs(args):
    """(scenarios.csv, trajectories csv or None) from the DATA argument and --trajectories."""
    data = args.data
    if os.path.isdir(data):
        scenarios = os.path.join(data, "scenarios.csv")
        traj = args.trajectories
        if traj is None:
            found = sorted(n for n in os.listdir(data) if n.startswith("trajectories") and n.endswith(".csv"))
            if "trajectories.csv" in found:
                traj = "trajectories.csv"
            elif found and args.horizon is None:
                raise SystemExit(f"{data} holds {', '.join(found)}: choose one with --trajectories")
        if traj is not None and not os.path.isabs(traj) and not os.path.exists(traj):
            traj = os.path.join(data, traj)
    else:
        scenarios, traj = data, args.trajectories
    if not os.path.exists(scenarios):
        raise SystemExit(f"{scenarios} does not exist: `rpb eval` and `rpb compare` write it")
    return scenarios, traj


def numpy_replay(export_path):
    """replay(scenario, horizon) of the controller in `export_path`, in numpy."""
    tensors, meta = load_export(export_path)
    controller, plant = Controller(tensors, meta), make_plant(tensors, meta)
    return lambda sc, horizon: replay(controller, plant, sc, horizon)


def run_cli(args, make_replay, backend):
    """Replay, compare, write: shared by this script and rpb_torch.py. `make_replay(path)`
    returns replay(scenario, horizon) -> {signal: array (T, dim)}."""
    run = make_replay(args.export)
    scenarios_path, traj_path = find_inputs(args)
    scenarios = read_scenarios(scenarios_path)
    nx, nr = len(scenarios[0]["x0"]), len(scenarios[0]["reference"][0])
    reference, digits = ({}, 17) if traj_path is None else read_trajectories(traj_path, nx, nr)
    which = sorted(reference) if reference else range(len(scenarios))
    ok, worst, replayed = True, 0.0, {}
    for s in which:
        if s >= len(scenarios):
            raise SystemExit(f"{traj_path} has scenario {s}, {scenarios_path} only {len(scenarios)}")
        horizon = args.horizon or (len(reference[s]["x"]) if reference else None)
        if horizon is None:
            raise SystemExit("give --horizon, or trajectories to compare with")
        replayed[s] = run(scenarios[s], horizon)
        if reference:
            worst = max(worst, max_rel_error(replayed[s], reference[s]))
    if reference:
        tol = args.tol if args.tol is not None else (1e-10 if digits >= 17 else 10.0 ** (1 - digits))
        ok = worst <= tol
        print(
            f"{backend} replay vs rpb ({os.path.basename(traj_path)}, {len(replayed)} scenarios, "
            f"{max(len(r['x']) for r in replayed.values())} steps): max relative error {worst:.3e} "
            f"(tolerance {tol:.0e}): {'ok' if ok else 'FAILED'}"
        )
        if digits < 17:
            print(f"note: {traj_path} has {digits} significant digits; `rpb eval --precision 17` writes the exact values")
    if args.out:
        with open(args.out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["scenario", "t", "signal", "component", "value"])
            for s, run in replayed.items():
                for t in range(len(run["x"])):
                    for sig in SIGNALS:
                        for i, v in enumerate(run[sig][t]):
                            w.writerow([s, t, sig, i, repr(float(v))])
        print(f"wrote {args.out}")
    if not (args.out or reference):
        for s, run in replayed.items():
            print(f"scenario {s}: x at t = {len(run['x']) - 1}: {run['x'][-1].tolist()}")
    return 0 if ok else 1


def argument_parser(description):
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("export", help="the controller: the .safetensors or .json that `rpb export` wrote")
    ap.add_argument("data", help="an eval or compare folder, or a scenarios.csv")
    ap.add_argument("--trajectories", help="rpb's trajectory file to compare with (default: the folder's trajectories.csv)")
    ap.add_argument("--horizon", type=int, help="steps to replay (default: those of the trajectory file)")
    ap.add_argument("--out", help="write the replayed x, v, delta, r, what as CSV (scenario,t,signal,component,value)")
    ap.add_argument("--tol", type=float, help="relative tolerance (default 1e-10 for 17-digit trajectories)")
    return ap


def main(argv=None):
    args = argument_parser(__doc__.splitlines()[0]).parse_args(argv)
    return run_cli(args, numpy_replay, "numpy")


if __name__ == "__main__":
    sys.exit(main())
