#!/usr/bin/env python3
"""Plot the CSV files that `rpb` writes with matplotlib (the figures of `rpb plot`, for users
who plot externally).

    python3 scripts/plot.py RUN_OR_EVAL_OR_COMPARE_DIR_OR_CSV [--out DIR] [--format png|pdf|svg]
                            [--scenarios 0,3,7]

Input kinds (told apart by the files present; a single CSV by its header):
- a run folder (loss_curve.csv, maybe eval/trajectories.csv): loss_curve.<fmt> plus the eval
  figures below;
- an eval folder or a trajectories CSV (with obstacles.csv next to it):
  trajectories[_<label>]_s<id>.<fmt> for the first 4 scenarios (or --scenarios) and
  delta[_<label>]_s<id>.<fmt> (offset delta and distance to target against time) for the first;
- a compare folder (compare.csv, trajectories_<controller>.csv): compare_s<id>.<fmt>, one panel
  per controller in the order of compare.csv, and delta_<controller>_s<id>.<fmt>;
- a lone obstacles.csv: obstacles.<fmt>.

`python3 scripts/plot.py --self-test` plots synthetic CSVs of every kind in a temporary folder
and checks the files written. Only the standard library and matplotlib are needed. Figures go to --out (default: the input
folder, or the folder of the input file); the files written are printed one per line.
"""

import argparse
import csv
import math
import os
import sys

DEFAULT_SCENARIOS = 4
MAX_AGENTS = 64

TRAJECTORY_COLUMNS = ["scenario", "t", "agent", "px", "py", "ref_x", "ref_y", "delta_x", "delta_y"]
OBSTACLE_COLUMNS = ["center_x", "center_y", "cov_x", "cov_y", "radius"]
LOSS_COLUMNS = ["epoch", "train_loss", "val_loss", "best"]

# Robot 1 blue, robot 2 orange (as in the paper), then the rest of the tab10 palette.
AGENT_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"]
OBSTACLE_COLOR = "#505050"


class PlotError(Exception):
    """A problem with the input, reported as one line naming the file."""


# --------------------------------------------------------------------------------------------
# Reading the CSVs
# --------------------------------------------------------------------------------------------


def read_header(path):
    try:
        with open(path, newline="", encoding="utf-8") as f:
            header = next(csv.reader(f), [])
    except OSError as e:
        raise PlotError(f"cannot open {path}: {e.strerror}") from e
    except (UnicodeDecodeError, csv.Error) as e:
        raise PlotError(f"{path}: cannot read the header row: {e}") from e
    header = [h.strip() for h in header]
    if not any(header):
        raise PlotError(f"{path}: the file is empty (no header row)")
    return header


def read_table(path, columns, optional=()):
    """Rows (line number, [floats of `columns`, then of `optional`]); an empty cell or an
    absent optional column reads as NaN."""
    header = read_header(path)
    missing = [c for c in columns if c not in header]
    if missing:
        raise PlotError(
            f"{path}: missing column(s) {', '.join(missing)} (the header is `{','.join(header)}`)"
        )
    names = list(columns) + list(optional)
    index = [header.index(c) if c in header else None for c in names]
    rows = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.reader(f)
            next(reader)
            for record in reader:
                line = reader.line_num
                if not record:
                    continue
                if len(record) != len(header):
                    raise PlotError(
                        f"{path}: malformed CSV: line {line} has {len(record)} fields, "
                        f"the header has {len(header)}"
                    )
                rows.append(
                    (
                        line,
                        [
                            math.nan if i is None else parse_cell(path, line, c, record[i])
                            for c, i in zip(names, index)
                        ],
                    )
                )
    except (UnicodeDecodeError, csv.Error) as e:
        raise PlotError(f"{path}: malformed CSV: {e}") from e
    if not rows:
        raise PlotError(f"{path}: no data rows after the header")
    return rows


def parse_cell(path, line, column, text):
    text = text.strip()
    if not text:
        return math.nan
    try:
        return float(text)
    except ValueError:
        raise PlotError(
            f"{path}: line {line}, column `{column}`: `{text}` is not a number"
        ) from None


def as_index(path, line, column, value):
    if not (math.isfinite(value) and value >= 0 and value == int(value) and value < 1e15):
        raise PlotError(
            f"{path}: line {line}, column `{column}`: expected a non-negative integer, found {value}"
        )
    return int(value)


def read_trajectories(path):
    """[(scenario id, [agent steps])] in order of first appearance; steps are dicts sorted by t."""
    scenarios = {}
    for line, v in read_table(path, TRAJECTORY_COLUMNS, optional=("time",)):
        sid = as_index(path, line, "scenario", v[0])
        t = as_index(path, line, "t", v[1])
        agent = as_index(path, line, "agent", v[2])
        if agent >= MAX_AGENTS:
            raise PlotError(
                f"{path}: line {line}, column `agent`: {agent} is not a plausible agent index "
                f"(at most {MAX_AGENTS - 1})"
            )
        agents = scenarios.setdefault(sid, [])
        while len(agents) <= agent:
            agents.append([])
        agents[agent].append(
            {
                "t": t,
                "time": v[9],
                "p": (v[3], v[4]),
                "target": (v[5], v[6]),
                "delta": (v[7], v[8]),
            }
        )
    for agents in scenarios.values():
        for steps in agents:
            steps.sort(key=lambda s: s["t"])
    return list(scenarios.items())


def read_obstacles(path):
    obstacles = []
    for line, v in read_table(path, OBSTACLE_COLUMNS):
        if not all(math.isfinite(x) for x in v) or min(v[2], v[3], v[4]) < 0:
            raise PlotError(
                f"{path}: line {line}: an obstacle needs finite values and non-negative "
                "cov_x, cov_y, radius"
            )
        obstacles.append(
            {"center": (v[0], v[1]), "sigma": (math.sqrt(v[2]), math.sqrt(v[3])), "radius": v[4]}
        )
    return obstacles


def read_obstacles_next_to(path):
    """obstacles.csv in the folder of `path`, or none if there is no such file."""
    other = os.path.join(os.path.dirname(path) or ".", "obstacles.csv")
    return read_obstacles(other) if os.path.isfile(other) else []


def read_loss_curve(path):
    curve = {"epoch": [], "train": [], "val": [], "best": []}
    for line, v in read_table(path, LOSS_COLUMNS):
        curve["epoch"].append(as_index(path, line, "epoch", v[0]))
        curve["train"].append(v[1])
        curve["val"].append(v[2])
        curve["best"].append(v[3] == 1.0)
    return curve


def read_controllers(path):
    header = read_header(path)
    if header[0] != "controller":
        raise PlotError(f"{path}: the first column must be `controller`, found `{header[0]}`")
    labels = []
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        next(reader)
        for record in reader:
            if not record:
                continue
            label, line = record[0].strip(), reader.line_num
            ok = label not in ("", ".", "..") and all(c.isalnum() or c in "-_.+" for c in label)
            if not ok or not label.isascii():
                raise PlotError(
                    f"{path}: line {line}: `{label}` is not a usable controller label "
                    "(letters, digits, - _ . + only)"
                )
            if label in labels:
                raise PlotError(f"{path}: line {line}: controller `{label}` is listed twice")
            labels.append(label)
    if not labels:
        raise PlotError(f"{path}: no controllers listed")
    return labels


# --------------------------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------------------------


def classify(header, path):
    has = lambda cols: all(c in header for c in cols)  # noqa: E731
    if header[0] == "controller":
        return "compare"
    if has(TRAJECTORY_COLUMNS):
        return "trajectories"
    if has(LOSS_COLUMNS):
        return "loss"
    if has(OBSTACLE_COLUMNS):
        return "obstacles"
    # A known file name with a damaged header: reading it names the missing columns.
    name = os.path.basename(path)
    known = {"loss_curve.csv": "loss", "obstacles.csv": "obstacles", "compare.csv": "compare"}
    if name in known:
        return known[name]
    if name.startswith("trajectories") and name.endswith(".csv"):
        return "trajectories"
    return None


class Job:
    def __init__(self, plt, out, fmt, scenarios):
        self.plt, self.out, self.fmt, self.scenarios = plt, out, fmt, scenarios

    def file(self, stem):
        return os.path.join(self.out, f"{stem}.{self.fmt}")

    def save(self, fig, stem):
        path = self.file(stem)
        try:
            fig.savefig(path, dpi=120)
        except OSError as e:
            raise PlotError(f"cannot write {path}: {e.strerror}") from e
        finally:
            self.plt.close(fig)
        return path


def plot_input(path, job):
    if os.path.isdir(path):
        return plot_folder(path, job)
    if os.path.isfile(path):
        return plot_csv(path, job)
    raise PlotError(f"{path}: no such file or folder")


def plot_csv(path, job):
    header = read_header(path)
    kind = classify(header, path)
    if kind == "trajectories":
        return plot_trajectory_file(path, job)
    if kind == "loss":
        return plot_loss_file(path, job)
    if kind == "obstacles":
        return plot_obstacle_file(path, job)
    if kind == "compare":
        return plot_compare(os.path.dirname(path) or ".", job)
    raise PlotError(
        f"{path}: unrecognised CSV header `{','.join(header)}`; expected a trajectories, "
        "obstacles, loss_curve or compare CSV written by rpb"
    )


def plot_folder(folder, job):
    if os.path.isfile(os.path.join(folder, "compare.csv")):
        return plot_compare(folder, job)
    written = []
    loss = os.path.join(folder, "loss_curve.csv")
    if os.path.isfile(loss):
        written += plot_loss_file(loss, job)
    for trajectories in (
        os.path.join(folder, "trajectories.csv"),
        os.path.join(folder, "eval", "trajectories.csv"),
    ):
        if os.path.isfile(trajectories):
            written += plot_trajectory_file(trajectories, job)
    if not written:
        raise PlotError(
            f"{folder}: not a run, eval or compare folder (none of compare.csv, loss_curve.csv, "
            "trajectories.csv, eval/trajectories.csv is there)"
        )
    return written


def trajectory_label(path):
    """trajectories_rpb.csv -> 'rpb', trajectories.csv -> None."""
    stem = os.path.splitext(os.path.basename(path))[0]
    if stem.startswith("trajectories"):
        stem = stem[len("trajectories") :]
    return stem.lstrip("_") or None


def select_scenarios(scenarios, wanted, path):
    if not wanted:
        return scenarios[:DEFAULT_SCENARIOS]
    by_id = dict(scenarios)
    missing = [i for i in wanted if i not in by_id]
    if missing:
        present = ", ".join(str(i) for i, _ in scenarios)
        raise PlotError(f"{path}: there is no scenario {missing[0]} (present: {present})")
    return [(i, by_id[i]) for i in wanted]


def plot_trajectory_file(path, job):
    label = trajectory_label(path)
    obstacles = read_obstacles_next_to(path)
    selected = select_scenarios(read_trajectories(path), job.scenarios, path)
    suffix = f"_{label}" if label else ""
    prefix = f"{label}: " if label else ""
    written = []
    for sid, agents in selected:
        title = f"{prefix}closed-loop trajectories, scenario {sid}"
        fig = field_figure(job.plt, title, [("", agents)], obstacles)
        written.append(job.save(fig, f"trajectories{suffix}_s{sid}"))
    if selected:
        sid, agents = selected[0]
        title = f"{prefix}offset δ and distance to target, scenario {sid}"
        written.append(job.save(delta_figure(job.plt, title, agents), f"delta{suffix}_s{sid}"))
    return written


def plot_loss_file(path, job):
    return [job.save(loss_figure(job.plt, read_loss_curve(path)), "loss_curve")]


def plot_obstacle_file(path, job):
    fig = field_figure(job.plt, "obstacle field", [("", None)], read_obstacles(path))
    return [job.save(fig, "obstacles")]


def plot_compare(folder, job):
    labels = read_controllers(os.path.join(folder, "compare.csv"))
    obstacles_path = os.path.join(folder, "obstacles.csv")
    obstacles = read_obstacles(obstacles_path) if os.path.isfile(obstacles_path) else []
    runs = []
    for label in labels:
        path = os.path.join(folder, f"trajectories_{label}.csv")
        if not os.path.isfile(path):
            raise PlotError(
                f"{folder}: controller `{label}` is listed in compare.csv but {path} is missing"
            )
        runs.append((label, dict(read_trajectories(path)), path))
    first = read_trajectories(runs[0][2])
    ids = [sid for sid, _ in select_scenarios(first, job.scenarios, runs[0][2])]
    written = []
    for sid in ids:
        panels = [(label, run.get(sid)) for label, run, _ in runs]
        title = f"scenario {sid}: {' vs '.join(labels)}"
        fig = field_figure(job.plt, title, panels, obstacles)
        written.append(job.save(fig, f"compare_s{sid}"))
    if ids:
        sid = ids[0]
        for label, run, _ in runs:
            if sid in run:
                title = f"{label}: offset δ and distance to target, scenario {sid}"
                fig = delta_figure(job.plt, title, run[sid])
                written.append(job.save(fig, f"delta_{label}_s{sid}"))
    return written


# --------------------------------------------------------------------------------------------
# Figures
# --------------------------------------------------------------------------------------------


def agent_color(i):
    return AGENT_COLORS[i % len(AGENT_COLORS)]


def field_limits(panels, obstacles):
    """The box holding every path, target and obstacle (out to 2 sigma), padded."""
    xs, ys = [], []
    for o in obstacles:
        reach = max(o["radius"], 2 * max(o["sigma"]))
        xs += [o["center"][0] - reach, o["center"][0] + reach]
        ys += [o["center"][1] - reach, o["center"][1] + reach]
    for _, agents in panels:
        for steps in agents or []:
            for s in steps:
                for x, y in (s["p"], s["target"]):
                    if math.isfinite(x) and math.isfinite(y):
                        xs.append(x)
                        ys.append(y)
    if not xs:
        return (-1, 1), (-1, 1)
    pad = max(0.06 * max(max(xs) - min(xs), max(ys) - min(ys)), 0.5)
    return (min(xs) - pad, max(xs) + pad), (min(ys) - pad, max(ys) + pad)


def field_figure(plt, title, panels, obstacles):
    """Trajectory panels side by side on the same, equally scaled axes; one legend."""
    from matplotlib.patches import Ellipse

    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n + 1.9, 5.0), squeeze=False)
    xlim, ylim = field_limits(panels, obstacles)
    agents_max = 0
    for ax, (caption, agents) in zip(axes[0], panels):
        for o in obstacles:
            sx, sy = o["sigma"]
            ax.add_patch(
                Ellipse(o["center"], 4 * sx, 4 * sy, color=OBSTACLE_COLOR, alpha=0.16, lw=0)
            )
            d = 2 * o["radius"]
            ax.add_patch(Ellipse(o["center"], d, d, color=OBSTACLE_COLOR, alpha=0.55, lw=0))
        if agents is not None:
            agents_max = max(agents_max, len(agents))
            draw_paths(ax, agents)
        elif caption:
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.grid(color="#e4e4e4", lw=0.8)
        ax.set_axisbelow(True)
        if caption:
            ax.set_title(caption)
    handles = field_legend(agents_max, bool(obstacles))
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1 - 1.9 / (4.6 * n + 1.9), 1))
    if handles:
        fig.legend(handles=handles, loc="center right", frameon=False)
    for ax in axes[0]:
        fit_equal(fig, ax, xlim, ylim)
    return fig


def fit_equal(fig, ax, xlim, ylim):
    """Widens the short side of the limits so that one unit is as long on both axes, in the
    box the layout gave the axes (so the axes keep their size)."""
    box = ax.get_window_extent(fig.canvas.get_renderer())
    w, h = max(box.width, 1.0), max(box.height, 1.0)
    per_pixel = max((xlim[1] - xlim[0]) / w, (ylim[1] - ylim[0]) / h)

    def grow(lim, pixels):
        extra = (per_pixel * pixels - (lim[1] - lim[0])) / 2
        return lim[0] - extra, lim[1] + extra

    ax.set_xlim(*grow(xlim, w))
    ax.set_ylim(*grow(ylim, h))
    ax.set_aspect("equal", adjustable="box")


def field_legend(agents, with_obstacles):
    from matplotlib.lines import Line2D

    def mark(**style):
        return Line2D([], [], ls="", **style)

    handles = [
        Line2D([], [], color=agent_color(i), lw=2.5, label=f"robot {i + 1}") for i in range(agents)
    ]
    if agents:
        handles.append(mark(marker="o", mfc="#969696", mec="black", ms=8, label="start"))
        handles.append(mark(marker="*", mfc="#969696", mec="black", ms=13, label="target"))
    if with_obstacles:
        disc = dict(marker="o", color=OBSTACLE_COLOR, ms=13)
        handles.append(mark(alpha=0.55, label="obstacle (radius)", **disc))
        handles.append(mark(alpha=0.16, label="Gaussian bump (2σ)", **disc))
    return handles


def draw_paths(ax, agents):
    for i, steps in enumerate(agents):
        if not steps:
            continue
        color = agent_color(i)
        ax.plot([s["p"][0] for s in steps], [s["p"][1] for s in steps], color=color, lw=2, zorder=3)
    for i, steps in enumerate(agents):
        if not steps:
            continue
        color = agent_color(i)
        ax.plot(*steps[0]["p"], marker="o", ms=8, mfc=color, mec="black", zorder=4)
        ax.plot(*steps[-1]["target"], marker="*", ms=15, mfc=color, mec="black", zorder=4)


def delta_figure(plt, title, agents):
    """Offset delta (x solid, y dashed) and |e| = |p - target| of each agent against time."""
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    all_zero = True
    # Seconds from the `time` column (t·h) when the file has it, else step indices.
    seconds = all(math.isfinite(s["time"]) for steps in agents for s in steps)
    for i, steps in enumerate(agents):
        if not steps:
            continue
        color = agent_color(i)
        time = [s["time"] if seconds else s["t"] for s in steps]
        dx = [s["delta"][0] for s in steps]
        dy = [s["delta"][1] for s in steps]
        all_zero = all_zero and all(v == 0 for v in dx + dy)
        top.plot(time, dx, color=color, lw=2, label=f"robot {i + 1} δx")
        top.plot(time, dy, color=color, lw=2, ls="--", label=f"robot {i + 1} δy")
        e = [math.hypot(s["p"][0] - s["target"][0], s["p"][1] - s["target"][1]) for s in steps]
        bottom.plot(time, e, color=color, lw=2, label=f"robot {i + 1} |e|")
    if all_zero:
        top.set_ylim(-0.5, 0.5)
        top.text(0.5, 0.6, "δ = 0 throughout (no offset)", transform=top.transAxes, ha="center")
    top.axhline(0, color="black", lw=0.6)
    top.set_ylabel("offset δ")
    bottom.set_ylabel("distance to target |e|")
    bottom.set_ylim(bottom=0)
    bottom.set_xlabel("time [s]" if seconds else "step")
    for ax in (top, bottom):
        ax.grid(color="#e4e4e4", lw=0.8)
        ax.legend(loc="upper right")
        ax.set_xlim(left=0)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def wants_log_scale(values):
    finite = [v for v in values if math.isfinite(v)]
    return bool(finite) and min(finite) > 0 and max(finite) / min(finite) > 100


def best_point(curve):
    """The last row flagged best (the overall best), else the lowest validation loss."""
    flagged = [i for i, b in enumerate(curve["best"]) if b]
    finite = [i for i, v in enumerate(curve["val"]) if math.isfinite(v)]
    if flagged:
        i = flagged[-1]
    elif finite:
        i = min(finite, key=lambda k: curve["val"][k])
    else:
        return None
    return (curve["epoch"][i], curve["val"][i]) if math.isfinite(curve["val"][i]) else None


def loss_figure(plt, curve):
    log = wants_log_scale(curve["train"] + curve["val"])
    fig, ax = plt.subplots(figsize=(9, 5.6))
    ax.plot(curve["epoch"], curve["train"], color="#1f77b4", lw=2, label="train")
    ax.plot(curve["epoch"], curve["val"], color="#d62728", lw=2, label="validation")
    best = best_point(curve)
    if best:
        epoch, val = best
        ax.axvline(epoch, color="gray", ls="--", lw=1)
        ax.plot(epoch, val, "o", color="black", ms=8, label=f"best: epoch {epoch}, val {val:.4g}")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss")
    ax.set_xlim(left=min(0, min(curve["epoch"])))
    ax.grid(color="#e4e4e4", lw=0.8, which="major")
    ax.legend(loc="upper right")
    ax.set_title("loss per epoch (log scale)" if log else "loss per epoch")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def parse_scenarios(text):
    try:
        ids = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated scenario ids, got `{text}`"
        ) from None
    if any(i < 0 for i in ids):
        raise argparse.ArgumentTypeError("scenario ids are non-negative")
    return ids


def import_pyplot():
    """matplotlib's pyplot on the file-only Agg backend, or None if matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def self_test(plt):
    """Plots synthetic CSVs of every kind in a temporary folder and checks what comes out."""
    import tempfile

    header = "scenario,t,agent,px,py,vx,vy,ref_x,ref_y,delta_x,delta_y"
    obstacles = "center_x,center_y,cov_x,cov_y,radius\n-1.5,0,0.2,0.2,0.5\n1.5,0,0.2,0.3,0.5\n"

    def trajectories(ids, steps, scale):
        rows = [header]
        for sid in ids:
            for t in range(steps):
                s = t / (steps - 1)
                for agent, side in enumerate((-1, 1)):
                    delta = scale * math.exp(-t / 5)
                    p = (side * 2 * (1 - 2 * s), -2 + 4 * s)
                    rows.append(f"{sid},{t},{agent},{p[0]},{p[1]},0,0,{-2 * side},2,{delta},0")
        return "\n".join(rows) + "\n"

    loss = ["epoch,train_loss,val_loss,best"]
    loss += [
        f"{e},{1 + 5000 * math.exp(-e / 3)},{1.1 + 5000 * math.exp(-e / 3)},1" for e in range(21)
    ]
    files = {
        "run/loss_curve.csv": "\n".join(loss) + "\n",
        "run/eval/trajectories.csv": trajectories(range(6), 30, 0.5),
        "run/eval/obstacles.csv": obstacles,
        "cmp/compare.csv": "controller,loss\nbase,2\nrpb,1\n",
        "cmp/obstacles.csv": obstacles,
        "cmp/trajectories_base.csv": trajectories([0, 1], 20, 0.0),
        "cmp/trajectories_rpb.csv": trajectories([0, 1], 20, 0.5),
        "bad/trajectories.csv": header + "\n0,0,0,abc,0,0,0,0,0,0,0\n",
    }
    expected = {
        "run": ["loss_curve", "trajectories_s0", "trajectories_s1", "trajectories_s2"]
        + ["trajectories_s3", "delta_s0"],
        "cmp": ["compare_s0", "compare_s1", "delta_base_s0", "delta_rpb_s0"],
    }
    failures = []
    with tempfile.TemporaryDirectory() as root:
        for name, text in files.items():
            os.makedirs(os.path.dirname(os.path.join(root, name)), exist_ok=True)
            with open(os.path.join(root, name), "w", encoding="utf-8") as f:
                f.write(text)
        for folder, stems in expected.items():
            for fmt in ("png", "svg"):
                out = os.path.join(root, f"out_{folder}_{fmt}")
                os.makedirs(out)
                written = plot_input(os.path.join(root, folder), Job(plt, out, fmt, []))
                want = [os.path.join(out, f"{stem}.{fmt}") for stem in stems]
                if written != want or not all(os.path.getsize(w) > 0 for w in want):
                    failures.append(f"{folder} ({fmt}): wrote {written}")
        try:
            plot_input(os.path.join(root, "bad"), Job(plt, root, "png", []))
            failures.append("a garbled CSV was plotted")
        except PlotError as e:
            if "bad/trajectories.csv: line 2, column `px`" not in str(e):
                failures.append(f"unclear error for a garbled CSV: {e}")
    for failure in failures:
        print(f"self-test: FAILED: {failure}", file=sys.stderr)
    checks = 2 * len(expected) + 1
    print(f"self-test: {checks - len(failures)} passed, {len(failures)} failed")
    return 1 if failures else 0


def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Plot rpb's CSV files (run, eval or compare folder, or one CSV) with matplotlib."
    )
    parser.add_argument(
        "input", nargs="?", help="run, eval or compare folder, or a CSV file written by rpb"
    )
    parser.add_argument("--out", help="output folder (default: the input folder)")
    parser.add_argument("--format", choices=["png", "pdf", "svg"], default="png")
    parser.add_argument(
        "--scenarios",
        type=parse_scenarios,
        default=[],
        help=f"comma-separated scenario ids (default: the first {DEFAULT_SCENARIOS} present)",
    )
    parser.add_argument(
        "--self-test", action="store_true", help="plot synthetic CSVs in a temporary folder"
    )
    args = parser.parse_args(argv)
    if args.input is None and not args.self_test:
        parser.error("the input folder or CSV file is required")
    plt = import_pyplot()
    if plt is None:
        print(
            "plot.py: error: matplotlib is not installed; install it with "
            "`python3 -m pip install matplotlib` (or use `rpb plot`, which needs nothing)",
            file=sys.stderr,
        )
        return 1
    if args.self_test:
        return self_test(plt)
    if os.path.isdir(args.input):
        default_out = args.input
    else:
        default_out = os.path.dirname(args.input) or "."
    out = args.out or default_out
    try:
        if os.path.exists(args.input):
            os.makedirs(out, exist_ok=True)
        written = plot_input(args.input, Job(plt, out, args.format, args.scenarios))
    except (PlotError, OSError) as e:
        print(f"plot.py: error: {e}", file=sys.stderr)
        return 1
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
