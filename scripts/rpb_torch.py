#!/usr/bin/env python3
"""Load a controller exported by `rpb export` into plain PyTorch modules and replay it.

    rpb train configs/quick.toml && rpb export quick
    python3 scripts/rpb_torch.py results/quick/controller.safetensors

prints the modules, loaded with `load_state_dict(strict=True)` (every name and shape
checked). The modules have the structure of the paper authors' code
(DecodEPFL/reference_tracking_PB: controllers/PB_controller.py, contractive_ren.py, MLP.py),
so that their state_dict keys are the export's: a `PerfBoostController` with `c_ren` (a
ContractiveREN: parameters X, Y, B2, C2, D21, D22, D12 and buffers init_x, eye_mask_H,
eye_mask_w) and `MLP` (whose `mlp` is an nn.Sequential of Linear, Sigmoid, ..., Linear: the
Linear layers at indices 0, 2, 4, ...), `output_amplification` a plain attribute. Where the
export says `paper_compatible = true`, the same tensors load into the authors' own
PerfBoostController (drop the `plant.*` keys). Exports that the paper's code cannot express
(naming = "rpb": a Lipschitz REN, tanh, m1_bound, m2_lipschitz, the current-state output)
load into `RpbController` (`m1`, `m2`). The plant and its base controller (`plant.*`) load
into `Robots`, `Linear` or `Pendulums`. Everything is float64 and differentiable: a replay is
a torch graph, for further training in PyTorch.

In your own code:

    import rpb_torch
    ctl, plant, meta = rpb_torch.load("results/quick/controller.safetensors")
    x, v, delta, what = rpb_torch.rollout(ctl, plant, x0, [r], horizon)   # x0 (B, n), r (B, p)

To replay rpb's test scenarios and compare with its trajectories (this needs
scripts/rpb_numpy.py beside this file, for reading rpb's CSV files):

    rpb eval quick --precision 17
    python3 scripts/rpb_torch.py results/quick/controller.safetensors results/quick/eval

The closed loop is rpb's (src/core/rollout; see scripts/rpb_numpy.py and docs/FORMATS.md):
from x = v = delta = 0, (x, v) <- f(x, v, delta, r_t) + (w_t, 0) with w_0 = x0, what = the
difference to the model's prediction, delta = M(what, r_t).

Requirements: torch (numpy for the comparison; safetensors is used when installed, else the
file is read directly).
"""

import json
import os
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

DTYPE = torch.float64
EXPORT_FORMAT = "rpb-torch-export"


# ----------------------------------------------------------------------------- loading


def read_export(path):
    """(tensors: name -> float64 torch tensor, metadata: str -> str)."""
    with open(path, "rb") as f:
        raw = f.read()
    if raw[:1] == b"{":
        doc = json.loads(raw)
        tensors = {t["name"]: torch.tensor(t["data"], dtype=DTYPE).reshape(t["shape"]) for t in doc["tensors"]}
        meta = doc.get("metadata", {})
    else:
        try:
            from safetensors import safe_open

            with safe_open(path, framework="pt") as f:
                meta = dict(f.metadata() or {})
                tensors = {k: f.get_tensor(k) for k in f.keys()}
        except ImportError:  # the format is simple: header length, JSON header, raw data
            n = int.from_bytes(raw[:8], "little")
            header = json.loads(raw[8 : 8 + n])
            meta = header.pop("__metadata__", None) or {}
            tensors = {}
            for name, info in header.items():
                b, e = info["data_offsets"]
                buf = bytearray(raw[8 + n + b : 8 + n + e])
                tensors[name] = torch.frombuffer(buf, dtype=DTYPE).reshape(info["shape"]).clone()
    if meta.get("format") != EXPORT_FORMAT:
        raise SystemExit(f"{path}: not an rpb export (format {meta.get('format')!r})")
    return tensors, meta


# ----------------------------------------------------------------------------- REN


def ren_step(module, m, u):
    """One step of a REN in implicit form for a batch u (B, dim_in), as the paper's
    ContractiveREN.forward: the equilibrium layer row by row, then E xi+ = F xi + B1 w + B2 u."""
    x = module.x
    w = torch.zeros(u.shape[0], module.dim_nl, dtype=DTYPE)
    for i in range(module.dim_nl):
        v = F.linear(x, m["C1"][i : i + 1]) + F.linear(w, m["D11"][i : i + 1]) + F.linear(u, m["D12"][i : i + 1])
        w = w + F.one_hot(torch.tensor(i), module.dim_nl).to(DTYPE) * torch.tanh(v / m["Lambda"][i])
    rhs = F.linear(x, m["F"]) + F.linear(w, m["B1"]) + F.linear(u, m["B2"])
    x_next = torch.linalg.solve(m["E"], rhs.T).T
    y = F.linear(x_next if module.updated_state else x, m["C2"]) + F.linear(w, m["D21"]) + F.linear(u, m["D22"])
    module.x = x_next
    return y


class ContractiveREN(nn.Module):
    """The paper code's acyclic contractive REN (direct parametrization, no biases).
    `updated_state`: y = C2 xi+ + D21 w + D22 u (the paper code's), else y = C2 xi + ... .
    With paper_buffers it holds the paper's buffers init_x, eye_mask_H, eye_mask_w too."""

    def __init__(self, dim_in, dim_out, dim_internal, dim_nl, posdef_tol=1e-3, contraction_rate_lb=1.0,
                 updated_state=True, paper_buffers=True):
        super().__init__()
        n, l = dim_internal, dim_nl
        self.dim_in, self.dim_out, self.dim_internal, self.dim_nl = dim_in, dim_out, n, l
        self.epsilon, self.contraction_rate_lb, self.updated_state = posdef_tol, contraction_rate_lb, updated_state
        shapes = {"X": (2 * n + l, 2 * n + l), "Y": (n, n), "B2": (n, dim_in), "C2": (dim_out, n),
                  "D21": (dim_out, l), "D22": (dim_out, dim_in), "D12": (l, dim_in)}
        for name, shape in shapes.items():
            setattr(self, name, nn.Parameter(torch.zeros(shape, dtype=DTYPE)))
        if paper_buffers:
            self.register_buffer("init_x", torch.zeros(1, 1, n, dtype=DTYPE))
            self.register_buffer("eye_mask_H", torch.eye(2 * n + l, dtype=DTYPE))
            self.register_buffer("eye_mask_w", torch.eye(l, dtype=DTYPE))
        self.reset()

    def implicit(self):
        n, l = self.dim_internal, self.dim_nl
        H = self.X.T @ self.X + self.epsilon * torch.eye(2 * n + l, dtype=DTYPE)
        H11, H21, H22 = H[:n, :n], H[n : n + l, :n], H[n : n + l, n : n + l]
        H31, H32, H33 = H[n + l :, :n], H[n + l :, n : n + l], H[n + l :, n + l :]
        return dict(E=0.5 * (H11 + self.contraction_rate_lb * H33 + self.Y - self.Y.T), F=H31, B1=H32, B2=self.B2,
                    Lambda=0.5 * torch.diag(H22), C1=-H21, D11=-torch.tril(H22, diagonal=-1), D12=self.D12,
                    C2=self.C2, D21=self.D21, D22=self.D22)

    def reset(self, batch=1):
        self.x = torch.zeros(batch, self.dim_internal, dtype=DTYPE)

    def forward(self, u):
        return ren_step(self, self.implicit(), u)


class LipschitzREN(nn.Module):
    """rpb's Lipschitz (gamma-) REN (src/core/ren/lipschitz.rs): incremental l2 gain <= gamma
    for any parameters; y = C2 xi + D21 w + D22 u. Parameters X Y X3 Y3 Z3 B2 C2 D21 D12."""

    def __init__(self, dim_in, dim_out, dim_internal, dim_nl, gamma, posdef_tol=1e-3):
        super().__init__()
        n, l, m, q = dim_internal, dim_nl, dim_in, dim_out
        d = min(m, q)
        self.dim_in, self.dim_out, self.dim_internal, self.dim_nl = m, q, n, l
        self.epsilon, self.updated_state = posdef_tol, False
        shapes = {"X": (2 * n + l, 2 * n + l), "Y": (n, n), "X3": (d, d), "Y3": (d, d), "Z3": (abs(m - q), d),
                  "B2": (n, m), "C2": (q, n), "D21": (q, l), "D12": (l, m)}
        for name, shape in shapes.items():
            setattr(self, name, nn.Parameter(torch.zeros(shape, dtype=DTYPE)))
        self.register_buffer("gamma", torch.tensor(float(gamma), dtype=DTYPE))
        self.reset()

    def implicit(self):
        n, l, m, q = self.dim_internal, self.dim_nl, self.dim_in, self.dim_out
        d, g, eps = min(m, q), self.gamma, self.epsilon
        eye = lambda k: torch.eye(k, dtype=DTYPE)  # noqa: E731
        K = torch.linalg.inv(self.X3.T @ self.X3 + self.Z3.T @ self.Z3 + self.Y3 - self.Y3.T + (1 + eps) * eye(d))
        if q >= m:  # N = 2 [I; -Z3] K - [I; 0]
            D22 = 2 * torch.cat([eye(d), -self.Z3], 0) @ K
        else:  # N = 2 K [I, -Z3^T] - [I, 0]
            D22 = 2 * K @ torch.cat([eye(d), -self.Z3.T], 1)
        D22 = g * (D22 - torch.eye(q, m, dtype=DTYPE))
        C = torch.cat([self.C2, self.D21, torch.zeros(q, n, dtype=DTYPE)], 1)
        U = -(C.T @ D22) / g + torch.cat([torch.zeros(n, m, dtype=DTYPE), -self.D12, self.B2], 0)
        R = -(D22.T @ D22) / g + g * eye(m)
        H = self.X.T @ self.X + eps * eye(2 * n + l) + (C.T @ C) / g + U @ torch.linalg.inv(R) @ U.T
        H = 0.5 * (H + H.T)
        H22 = H[n : n + l, n : n + l]
        return dict(E=0.5 * (H[:n, :n] + H[n + l :, n + l :] + self.Y - self.Y.T), F=H[n + l :, :n],
                    B1=H[n + l :, n : n + l], B2=self.B2, Lambda=0.5 * torch.diag(H22), C1=-H[n : n + l, :n],
                    D11=-torch.tril(H22, diagonal=-1), D12=self.D12, C2=self.C2, D21=self.D21, D22=D22)

    def reset(self, batch=1):
        self.x = torch.zeros(batch, self.dim_internal, dtype=DTYPE)

    def forward(self, u):
        return ren_step(self, self.implicit(), u)


# ----------------------------------------------------------------------------- MLP


class MLP(nn.Module):
    """The paper code's MLP: `self.mlp`, an nn.Sequential (Linear, act, Linear, act, ..., Linear)."""

    def __init__(self, widths, activation="sigmoid"):
        super().__init__()
        act = {"sigmoid": nn.Sigmoid, "tanh": nn.Tanh}[activation]
        mods = []
        for i in range(len(widths) - 1):
            mods.append(nn.Linear(widths[i], widths[i + 1], dtype=DTYPE))
            if i + 2 < len(widths):
                mods.append(act())
        self.mlp = nn.Sequential(*mods)

    def forward(self, x):
        return self.mlp(x)


class RpbMLP(nn.Module):
    """rpb's M2 under rpb's names: Linear layers `0`, `1`, ... with the activation between
    them; with a Lipschitz constant L (the 0-d tensor `lipschitz`) every layer's [W | b] is
    scaled onto the Frobenius ball of radius (L / slope^(n-1))^(1/n) when outside it."""

    def __init__(self, widths, activation, lipschitz=None):
        super().__init__()
        for i in range(len(widths) - 1):
            self.add_module(str(i), nn.Linear(widths[i], widths[i + 1], dtype=DTYPE))
        self.n_layers = len(widths) - 1
        self.act = {"sigmoid": torch.sigmoid, "tanh": torch.tanh}[activation]
        self.slope = 0.25 if activation == "sigmoid" else 1.0
        if lipschitz is None:
            self.lipschitz = None
        else:
            self.register_buffer("lipschitz", torch.tensor(float(lipschitz), dtype=DTYPE))

    def forward(self, x):
        radius = None
        if self.lipschitz is not None:
            radius = (self.lipschitz / self.slope ** (self.n_layers - 1)) ** (1.0 / self.n_layers)
        for i in range(self.n_layers):
            lin = getattr(self, str(i))
            W, b = lin.weight, lin.bias
            if radius is not None:
                norm = torch.sqrt(torch.sum(W * W) + torch.sum(b * b))
                s = torch.where(norm > radius, radius / norm, torch.ones((), dtype=DTYPE))
                W, b = W * s, b * s
            x = F.linear(x, W, b)
            if i + 1 < self.n_layers:
                x = self.act(x)
        return x


# ----------------------------------------------------------------------------- controllers


def _ren_args(meta):
    return int(meta["ren_in"]), int(meta["ren_out"]), int(meta["ren_state"]), int(meta["ren_nl"])


class PerfBoostController(nn.Module):
    """The paper code's structure: delta = output_amplification * c_ren(what) * MLP([what, r])
    (no MLP for bPB). The internal model is in rollout(), which reconstructs what."""

    def __init__(self, meta):
        super().__init__()
        self.output_amplification = float(meta["amplification"])
        self.c_ren = ContractiveREN(*_ren_args(meta), float(meta["posdef_tol"]), float(meta["contraction_rate_lb"]),
                                    meta["output"] == "updated_state")
        if meta["variant"] == "rpb":
            self.MLP = MLP([int(w) for w in meta["mlp_widths"].split(",")], meta["mlp_activation"])
        else:
            self.MLP = None

    def reset(self, batch=1):
        self.c_ren.reset(batch)

    def forward(self, what, r):
        y = self.c_ren(what)
        if self.MLP is not None:
            y = y * self.MLP(torch.cat([what, r], dim=-1))
        return self.output_amplification * y


class RpbController(nn.Module):
    """Controllers the paper's code cannot express, under rpb's names: m1 (contractive or
    Lipschitz REN; `m1.bound` saturates its output, y -> A tanh(y / A)) and m2."""

    def __init__(self, meta):
        super().__init__()
        self.variant, self.amplification = meta["variant"], float(meta["amplification"])
        self.nr = int(meta["reference_dim"])
        self.m1 = self.m2 = None
        if self.variant == "base":
            return
        if meta["m1"] == "contractive":
            self.m1 = ContractiveREN(*_ren_args(meta), float(meta["posdef_tol"]), float(meta["contraction_rate_lb"]),
                                     meta["output"] == "updated_state", paper_buffers=False)
        else:
            self.m1 = LipschitzREN(*_ren_args(meta), float(meta["gamma"]), float(meta["posdef_tol"]))
        if meta["m1_bound"] != "none":
            self.m1.register_buffer("bound", torch.tensor(float(meta["m1_bound"]), dtype=DTYPE))
        else:
            self.m1.bound = None
        if self.variant == "rpb":
            lip = None if meta["m2_lipschitz"] == "none" else float(meta["m2_lipschitz"])
            self.m2 = RpbMLP([int(w) for w in meta["mlp_widths"].split(",")], meta["mlp_activation"], lip)

    def reset(self, batch=1):
        if self.m1 is not None:
            self.m1.reset(batch)

    def forward(self, what, r):
        if self.m1 is None:
            return torch.zeros(what.shape[0], self.nr, dtype=DTYPE)
        y = self.m1(what)
        if self.m1.bound is not None:
            y = self.m1.bound * torch.tanh(y / self.m1.bound)
        if self.m2 is not None:
            y = y * self.m2(torch.cat([what, r], dim=-1))
        return self.amplification * y


# ----------------------------------------------------------------------------- plants


class Robots(nn.Module):
    """N point masses with spring, damping and drag under the integral base controller
    (buffers K_p, K_i), batched (B, dim)."""

    def __init__(self, meta):
        super().__init__()
        N = int(meta["agents"])
        self.h, self.m = float(meta["h"]), float(meta["mass"])
        self.k, self.b, self.b2 = float(meta["k"]), float(meta["b"]), float(meta["b2"])
        self.register_buffer("K_p", torch.zeros(2 * N, 4 * N, dtype=DTYPE))
        self.register_buffer("K_i", torch.zeros(2 * N, 2 * N, dtype=DTYPE))
        self.pos = [4 * (i // 2) + i % 2 for i in range(2 * N)]
        self.vel = [p + 2 for p in self.pos]

    def forward(self, x, v, delta, r):
        h, m, k, b, b2 = self.h, self.m, self.k, self.b, self.b2
        p, q = x[:, self.pos], x[:, self.vel]
        v_next = v + (r + delta - p)
        force = F.linear(x, self.K_p) + F.linear(v_next, self.K_i)  # F = -force
        x_next = torch.zeros_like(x)
        x_next[:, self.pos] = p + h * q
        x_next[:, self.vel] = q + h * (-k / m * p - b / m * q) - h * b2 / m * torch.tanh(q) - h / m * force
        return x_next, v_next


class Linear(nn.Module):
    """x+ = A x + B u, u = -K x - K_i v+, v+ = v + (r + delta - C x) (buffers A B C K K_i)."""

    def __init__(self, meta, tensors):
        super().__init__()
        for name in ("A", "B", "C", "K", "K_i"):
            self.register_buffer(name, torch.zeros_like(tensors["plant." + name]))

    def forward(self, x, v, delta, r):
        v_next = v + (r + delta - F.linear(x, self.C))
        acl = self.A - self.B @ self.K
        return F.linear(x, acl) + F.linear(v_next, -(self.B @ self.K_i)), v_next


class Pendulums(nn.Module):
    """N damped pendulums under a PI-D controller (buffer gains = [k_p, k_d, k_i])."""

    def __init__(self, meta):
        super().__init__()
        self.h, self.m = float(meta["h"]), float(meta["mass"])
        self.l, self.b, self.g = float(meta["length"]), float(meta["b"]), float(meta["g"])
        self.register_buffer("gains", torch.zeros(3, dtype=DTYPE))

    def forward(self, x, v, delta, r):
        kp, kd, ki = self.gains
        theta, omega = x[:, 0::2], x[:, 1::2]
        v_next = v + (r + delta - theta)
        tau = -kp * theta - kd * omega - ki * v_next
        inv_inertia = 1.0 / (self.m * self.l * self.l)
        x_next = torch.zeros_like(x)
        x_next[:, 0::2] = theta + self.h * omega
        x_next[:, 1::2] = omega + self.h * (-(self.g / self.l) * torch.sin(theta) - self.b * inv_inertia * omega
                                           + tau * inv_inertia)
        return x_next, v_next


# ----------------------------------------------------------------------------- load, rollout


def load(path):
    """(controller, plant, metadata) from an export, loaded with strict=True."""
    tensors, meta = read_export(path)
    paper = meta["naming"] == "paper"
    ctl = PerfBoostController(meta) if paper else RpbController(meta)
    ctl.load_state_dict({k: v for k, v in tensors.items() if not k.startswith("plant.")}, strict=True)
    # The export lists its tensors in state_dict order (a safetensors file sorts them by name).
    order = [k for k in meta["tensors"].split(",") if k and not k.startswith("plant.")]
    if list(ctl.state_dict()) != order:
        raise SystemExit(f"state_dict order {list(ctl.state_dict())} differs from the export's {order}")
    kind = meta["plant"]
    plant_sd = {k[len("plant."):]: v for k, v in tensors.items() if k.startswith("plant.")}
    plant = {"robots": lambda: Robots(meta), "linear": lambda: Linear(meta, tensors),
             "pendulum": lambda: Pendulums(meta)}[kind]()
    plant.load_state_dict(plant_sd, strict=True)
    return ctl, plant, meta


def rollout(ctl, plant, x0, refs, horizon, disturbances=()):
    """rpb's closed loop for a batch: x0 (B, n), refs a list of (B, p) (r_t =
    refs[min(t, len - 1)]), disturbances a list of (B, n) for t = 1, 2, ... . Returns x, v,
    delta, what, each (B, T, dim)."""
    B, nr = x0.shape[0], refs[0].shape[-1]
    x = torch.zeros_like(x0)
    v = torch.zeros(B, nr, dtype=DTYPE)
    delta = torch.zeros(B, nr, dtype=DTYPE)
    ctl.reset(B)
    logs = {s: [] for s in ("x", "v", "delta", "what")}
    for t in range(horizon):
        r = refs[min(t, len(refs) - 1)]
        x_next, v_next = plant(x, v, delta, r)
        predicted = x_next
        w = x0 if t == 0 else (disturbances[t - 1] if t - 1 < len(disturbances) else None)
        if w is not None:
            x_next = x_next + w
        what = x_next - predicted
        x, v = x_next, v_next
        delta = ctl(what, r)
        for s, val in zip(("x", "v", "delta", "what"), (x, v, delta, what)):
            logs[s].append(val)
    return tuple(torch.stack(logs[s], dim=1) for s in ("x", "v", "delta", "what"))


def torch_replay(path):
    """replay(scenario, horizon) in torch, for rpb_numpy.run_cli."""
    ctl, plant, _ = load(path)

    def run(sc, horizon):
        t = lambda a: torch.tensor(a, dtype=DTYPE).reshape(1, -1)  # noqa: E731
        refs = [t(r) for r in sc["reference"]]
        with torch.no_grad():
            x, v, delta, what = rollout(ctl, plant, t(sc["x0"]), refs, horizon, [t(w) for w in sc["disturbances"]])
        r = torch.cat([refs[min(k, len(refs) - 1)] for k in range(horizon)], 0)
        return {"x": x[0].numpy(), "v": v[0].numpy(), "delta": delta[0].numpy(), "r": r.numpy(),
                "what": what[0].numpy()}

    return run


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) == 1 and not argv[0].startswith("-"):
        ctl, plant, meta = load(argv[0])
        print(f"loaded {type(ctl).__name__} with strict=True ({meta['variant']}, naming {meta['naming']}, "
              f"paper_compatible {meta['paper_compatible']}):")
        print(ctl)
        for k, v in ctl.state_dict().items():
            print(f"  {k:20s} {tuple(v.shape)}")
        print(f"plant {type(plant).__name__} ({meta['plant']}): {', '.join(plant.state_dict())}")
        if meta["paper_compatible"] != "true":
            print(f"not the paper code's module: {meta['paper_incompatible']}")
        return 0
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import rpb_numpy  # reading rpb's CSV files, comparing

    args = rpb_numpy.argument_parser(__doc__.splitlines()[0]).parse_args(argv)
    ctl, _, meta = load(args.export)
    print(f"loaded {type(ctl).__name__} with strict=True ({meta['variant']}, naming {meta['naming']})")
    return rpb_numpy.run_cli(args, torch_replay, "torch")


if __name__ == "__main__":
    sys.exit(main())
