#!/usr/bin/env python3
"""Plot the CSV files that `rpb` writes with matplotlib: the figures of `rpb plot`, as PDF
(default), PNG or SVG, for papers and for users who plot externally.

    python3 scripts/plot.py RUN_OR_EVAL_OR_COMPARE_DIR_OR_CSV [--out DIR] [--format pdf|png|svg]
                            [--scenarios 0,3,7] [--label NAME=TEXT ...]

Input kinds (told apart by the files present; a single CSV by its header). Every figure
overlays the plotted scenarios (default: every scenario in the file, at most 25):
- a run folder (loss_curve.csv, maybe eval/trajectories.csv): loss_curve.<fmt> (training loss
  of every epoch, validation loss of the log epochs, log axis) plus the eval figures below;
- an eval folder or a trajectories CSV of the robots (with obstacles.csv next to it):
  trajectories[_<label>].<fmt> (the paths over the obstacle field, metres) and
  delta[_<label>].<fmt> (the decay of the offset norm and of the tracking error, log axes);
- a trajectories CSV of another plant (one row per output channel): outputs[_<label>].<fmt>
  and delta[_<label>].<fmt>;
- a compare folder (compare.csv, trajectories_<controller>.csv): compare.<fmt>, one panel per
  controller in the order of compare.csv (robots) or every controller's outputs on shared axes,
  and delta.<fmt>, every controller's decay;
- a lone obstacles.csv: obstacles.<fmt>.

Controllers are named by their method (base, bPB, rPB: compare.csv's `variant` column, or an
evaluation's metrics.json), the run's name added where two share one; `--label corridor=rPB`
names one yourself. Time axes are in seconds (the `time` column: t * h of the run's own h).

`python3 scripts/plot.py --self-test` plots synthetic CSVs of every kind in a temporary folder
and checks the files written. Only the standard library and matplotlib are needed. Figures go to
--out (default: the input folder, or the folder of the input file); the files written are
printed one per line.
"""

import argparse
import csv
import math
import os
import sys

DEFAULT_SCENARIOS = 25
MAX_AGENTS = 64

TRAJECTORY_COLUMNS = ["scenario", "t", "agent", "px", "py", "ref_x", "ref_y", "delta_x", "delta_y"]
OBSTACLE_COLUMNS = ["center_x", "center_y", "cov_x", "cov_y", "radius"]
LOSS_COLUMNS = ["epoch", "train_loss", "val_loss", "best"]
OUTPUT_COLUMNS = ["scenario", "t", "channel", "output", "ref", "delta"]
METHOD_COLORS = {"base": "#6e6e6e", "bPB": "#d62728", "rPB": "#1f77b4"}
OTHER_COLORS = ["#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf"]
METHODS = {"base": "base", "bpb": "bPB", "rpb": "rPB"}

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
    """[(label, variant or None)] of compare.csv, in its order."""
    header = read_header(path)
    if header[0] != "controller":
        raise PlotError(f"{path}: the first column must be `controller`, found `{header[0]}`")
    variant_at = header.index("variant") if "variant" in header else None
    rows = []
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
            if label in [r[0] for r in rows]:
                raise PlotError(f"{path}: line {line}: controller `{label}` is listed twice")
            variant = record[variant_at].strip() if variant_at is not None and variant_at < len(record) else None
            rows.append((label, variant))
    if not rows:
        raise PlotError(f"{path}: no controllers listed")
    return rows


def read_outputs(path):
    """[(scenario id, [channel steps])] of a trajectories CSV of a plant other than the robots."""
    scenarios = {}
    for line, v in read_table(path, OUTPUT_COLUMNS, optional=("time",)):
        sid = as_index(path, line, "scenario", v[0])
        channel = as_index(path, line, "channel", v[2])
        chans = scenarios.setdefault(sid, [])
        while len(chans) <= channel:
            chans.append([])
        chans[channel].append({"t": as_index(path, line, "t", v[1]), "time": v[6], "y": v[3], "r": v[4], "delta": v[5]})
    for chans in scenarios.values():
        for steps in chans:
            steps.sort(key=lambda s: s["t"])
    return list(scenarios.items())


def metrics_variant(path):
    try:
        import json

        with open(path, encoding="utf-8") as f:
            return json.load(f).get("variant")
    except (OSError, ValueError):
        return None


# --------------------------------------------------------------------------------------------
# Dispatch
# --------------------------------------------------------------------------------------------


def classify(header, path):
    has = lambda cols: all(c in header for c in cols)  # noqa: E731
    if header[0] == "controller":
        return "compare"
    if has(TRAJECTORY_COLUMNS):
        return "trajectories"
    if has(OUTPUT_COLUMNS):
        return "outputs"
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
    def __init__(self, plt, out, fmt, scenarios, labels=None):
        self.plt, self.out, self.fmt, self.scenarios = plt, out, fmt, scenarios
        self.labels = labels or {}

    def file(self, stem):
        return os.path.join(self.out, f"{stem}.{self.fmt}")

    def save(self, fig, stem):
        path = self.file(stem)
        try:
            fig.savefig(path, dpi=150, bbox_inches="tight")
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
    if kind == "outputs":
        return plot_output_file(path, job)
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
            written += plot_csv(trajectories, job)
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


def count_text(n):
    return "1 test scenario" if n == 1 else f"{n} test scenarios"


def method_color(method, k):
    return METHOD_COLORS.get(method, OTHER_COLORS[k % len(OTHER_COLORS)])


def file_method(path, job):
    """(legend label, method) of a single trajectories file."""
    label = trajectory_label(path)
    metrics = os.path.join(os.path.dirname(path) or ".", f"metrics_{label}.json" if label else "metrics.json")
    method = METHODS.get(metrics_variant(metrics) or "")
    shown = job.labels.get(label or "") or method or label or ""
    return shown, method or ""


def method_labels(job, rows):
    """[(legend label, method)] of compare.csv's controllers (see the module doc)."""
    methods = []
    for label, variant in rows:
        m = METHODS.get(variant or "")
        if m is None:
            m = "base" if label == "base" else ("bPB" if "bpb" in label else None)
        methods.append(m)
    out = []
    for (label, _), m in zip(rows, methods):
        if label in job.labels:
            shown = job.labels[label]
        elif m is not None and methods.count(m) == 1:
            shown = m
        elif m is not None:
            shown = f"{m} ({label})"
        else:
            shown = label
        out.append((shown, m or ""))
    return out


def robot_decay(agents):
    """{'time', 'delta', 'error'} of one scenario: |delta| over all robots, the largest
    distance to target."""
    n = max((len(s) for s in agents), default=0)
    seconds = all(math.isfinite(s["time"]) for steps in agents for s in steps)
    d = {"time": [], "delta": [], "error": []}
    for k in range(n):
        sq, err, t = 0.0, 0.0, math.nan
        for steps in agents:
            if k < len(steps):
                s = steps[k]
                t = s["time"] if seconds else s["t"]
                sq += s["delta"][0] ** 2 + s["delta"][1] ** 2
                err = max(err, math.hypot(s["p"][0] - s["target"][0], s["p"][1] - s["target"][1]))
        d["time"].append(t)
        d["delta"].append(math.sqrt(sq))
        d["error"].append(err)
    return d, seconds


def output_decay(chans):
    n = max((len(s) for s in chans), default=0)
    seconds = all(math.isfinite(s["time"]) for steps in chans for s in steps)
    d = {"time": [], "delta": [], "error": []}
    for k in range(n):
        sq, err, t = 0.0, 0.0, math.nan
        for steps in chans:
            if k < len(steps):
                s = steps[k]
                t = s["time"] if seconds else s["t"]
                sq += s["delta"] ** 2
                err = max(err, abs(s["r"] - s["y"]))
        d["time"].append(t)
        d["delta"].append(math.sqrt(sq))
        d["error"].append(err)
    return d, seconds


def plot_trajectory_file(path, job):
    label = trajectory_label(path)
    shown, method = file_method(path, job)
    obstacles = read_obstacles_next_to(path)
    selected = select_scenarios(read_trajectories(path), job.scenarios, path)
    suffix = f"_{label}" if label else ""
    prefix = f"{shown}: " if shown else ""
    count = count_text(len(selected))
    fig = field_figure(job.plt, f"{prefix}closed-loop trajectories, {count}", [("", [a for _, a in selected])], obstacles)
    written = [job.save(fig, f"trajectories{suffix}")]
    decays = [robot_decay(a) for _, a in selected]
    seconds = all(s for _, s in decays)
    runs = [(shown or "controller", method_color(method, 0), [d for d, _ in decays])]
    fig = decay_figure(job.plt, f"{prefix}decay of the offset and of the tracking error, {count}", runs, seconds, "m")
    written.append(job.save(fig, f"delta{suffix}"))
    return written


def plot_output_file(path, job):
    label = trajectory_label(path)
    shown, method = file_method(path, job)
    selected = select_scenarios(read_outputs(path), job.scenarios, path)
    suffix = f"_{label}" if label else ""
    prefix = f"{shown}: " if shown else ""
    count = count_text(len(selected))
    runs = [(shown or "controller", method_color(method, 0), [c for _, c in selected])]
    written = [job.save(outputs_figure(job.plt, f"{prefix}outputs and offset δ, {count}", runs, True), f"outputs{suffix}")]
    decays = [output_decay(c) for _, c in selected]
    seconds = all(s for _, s in decays)
    runs = [(shown or "controller", method_color(method, 0), [d for d, _ in decays])]
    fig = decay_figure(job.plt, f"{prefix}decay of the offset and of the tracking error, {count}", runs, seconds, "")
    written.append(job.save(fig, f"delta{suffix}"))
    return written


def plot_loss_file(path, job):
    return [job.save(loss_figure(job.plt, read_loss_curve(path)), "loss_curve")]


def plot_obstacle_file(path, job):
    fig = field_figure(job.plt, "obstacle field", [("", None)], read_obstacles(path))
    return [job.save(fig, "obstacles")]


def plot_compare(folder, job):
    rows = read_controllers(os.path.join(folder, "compare.csv"))
    names = method_labels(job, rows)
    obstacles_path = os.path.join(folder, "obstacles.csv")
    obstacles = read_obstacles(obstacles_path) if os.path.isfile(obstacles_path) else []
    paths = []
    for label, _ in rows:
        path = os.path.join(folder, f"trajectories_{label}.csv")
        if not os.path.isfile(path):
            raise PlotError(
                f"{folder}: controller `{label}` is listed in compare.csv but {path} is missing"
            )
        paths.append(path)
    outputs = classify(read_header(paths[0]), paths[0]) == "outputs"
    reader = read_outputs if outputs else read_trajectories
    runs = [dict(reader(p)) for p in paths]
    first = reader(paths[0])
    ids = [sid for sid, _ in select_scenarios(first, job.scenarios, paths[0])]
    count = count_text(len(ids))
    title = f"{' vs '.join(n for n, _ in names)}, {count}"
    if outputs:
        shown = [(n, method_color(m, k), [run[i] for i in ids if i in run]) for k, ((n, m), run) in enumerate(zip(names, runs))]
        written = [job.save(outputs_figure(job.plt, title, shown, False), "compare")]
        decay_of = output_decay
        unit = ""
    else:
        panels = [(n, [run[i] for i in ids if i in run]) for (n, _), run in zip(names, runs)]
        written = [job.save(field_figure(job.plt, title, panels, obstacles), "compare")]
        decay_of = robot_decay
        unit = "m"
    decays, seconds = [], True
    for k, ((n, m), run) in enumerate(zip(names, runs)):
        ds = [decay_of(run[i]) for i in ids if i in run]
        seconds = seconds and all(s for _, s in ds)
        decays.append((n, method_color(m, k), [d for d, _ in ds]))
    fig = decay_figure(job.plt, f"decay of the offset and of the tracking error, {count}", decays, seconds, unit)
    written.append(job.save(fig, "delta"))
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
    for _, scenarios in panels:
        for agents in scenarios or []:
            for steps in agents:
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
    """Trajectory panels side by side on the same, equally scaled axes, every scenario of a
    panel overlaid; one legend. `panels`: [(caption, [agents of each scenario] or None)]."""
    from matplotlib.patches import Ellipse

    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n + 1.8, 4.6), squeeze=False)
    xlim, ylim = field_limits(panels, obstacles)
    agents_max = 0
    for ax, (caption, scenarios) in zip(axes[0], panels):
        for o in obstacles:
            sx, sy = o["sigma"]
            ax.add_patch(Ellipse(o["center"], 4 * sx, 4 * sy, color=OBSTACLE_COLOR, alpha=0.16, lw=0))
            d = 2 * o["radius"]
            ax.add_patch(Ellipse(o["center"], d, d, color=OBSTACLE_COLOR, alpha=0.55, lw=0))
        if scenarios:
            agents_max = max(agents_max, max(len(a) for a in scenarios))
            draw_paths(ax, scenarios)
        elif caption:
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(color="#e4e4e4", lw=0.6)
        ax.set_axisbelow(True)
        if caption:
            ax.set_title(caption)
    handles = field_legend(agents_max, bool(obstacles))
    fig.suptitle(title)
    fig.tight_layout(rect=(0, 0, 1 - 1.8 / (4.2 * n + 1.8), 1))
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

    handles = [Line2D([], [], color=agent_color(i), lw=2, label=f"robot {i + 1}") for i in range(agents)]
    if agents:
        handles.append(mark(marker="o", mfc="#969696", mec="black", ms=6, label="start"))
        handles.append(mark(marker="*", mfc="#969696", mec="black", ms=11, label="target"))
    if with_obstacles:
        disc = dict(marker="o", color=OBSTACLE_COLOR, ms=11)
        handles.append(mark(alpha=0.55, label="obstacle (radius)", **disc))
        handles.append(mark(alpha=0.16, label="Gaussian bump (2σ)", **disc))
    return handles


def draw_paths(ax, scenarios):
    many = len(scenarios) > 1
    alpha, lw, ms, star = (0.6, 1.0, 4, 9) if many else (1.0, 1.8, 6, 13)
    for agents in scenarios:
        for i, steps in enumerate(agents):
            if steps:
                ax.plot([s["p"][0] for s in steps], [s["p"][1] for s in steps], color=agent_color(i),
                        lw=lw, alpha=alpha, zorder=3)
    for agents in scenarios:
        for i, steps in enumerate(agents):
            if steps:
                color = agent_color(i)
                ax.plot(*steps[0]["p"], marker="o", ms=ms, mfc=color, mec="black", mew=0.6, zorder=4)
                ax.plot(*steps[-1]["target"], marker="*", ms=star, mfc=color, mec="black", mew=0.6, zorder=4)


def decay_figure(plt, title, runs, seconds, unit):
    """|delta| and the tracking error against time on log axes, every scenario of every
    controller overlaid. `runs`: [(label, colour, [decay dicts])]."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.2), sharex=True)
    u = f" [{unit}]" if unit else ""
    t_end = max((t for _, _, ds in runs for d in ds for t in d["time"] if math.isfinite(t)), default=1.0)
    for ax, key, name in ((axes[0], "delta", f"offset ‖δ‖{u}"), (axes[1], "error", f"tracking error{u}")):
        top = max((v for _, _, ds in runs for d in ds for v in d[key] if math.isfinite(v)), default=0.0)
        floor = top * 1e-16
        silent = []
        for label, color, ds in runs:
            drawn = False
            for d in ds:
                pts = [(t, v) for t, v in zip(d["time"], d[key]) if math.isfinite(t) and math.isfinite(v) and v > floor]
                if pts:
                    ax.plot([p[0] for p in pts], [p[1] for p in pts], color=color, lw=0.8, alpha=0.6,
                            label=None if drawn else label)
                    drawn = True
            if not drawn:
                silent.append(label)
        if top > 0:
            ax.set_yscale("log")
            ax.legend(loc="upper right")
        if silent:
            ax.text(0.02, 0.04, f"{', '.join(silent)}: 0 throughout (not on a log axis)", transform=ax.transAxes)
        ax.set_ylabel(name)
        ax.grid(color="#e4e4e4", lw=0.6, which="major")
        ax.set_xlim(0, t_end if t_end > 0 else 1.0)
    axes[1].set_xlabel("time [s]" if seconds else "step")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def outputs_figure(plt, title, runs, by_channel):
    """Outputs (solid) and references (dashed, black) against time, every scenario overlaid;
    one panel per output channel, and the offsets. `runs`: [(label, colour, [channels of each
    scenario])]; `by_channel`: colour by channel (one controller) instead of by controller."""
    channels = max((len(c) for _, _, sc in runs for c in sc), default=1)
    fig, axes = plt.subplots(channels + 1, 1, figsize=(7.5, 2.6 * (channels + 1)), sharex=True, squeeze=False)
    axes = axes[:, 0]
    seconds = all(math.isfinite(s["time"]) for _, _, sc in runs for c in sc for steps in c for s in steps)
    x = lambda steps: [s["time"] if seconds else s["t"] for s in steps]  # noqa: E731
    for k, (label, color, scenarios) in enumerate(runs):
        for j, chans in enumerate(scenarios):
            for ch, steps in enumerate(chans):
                c = agent_color(ch) if by_channel else color
                name = (f"output y{ch}" if by_channel else label) if j == 0 and (by_channel or ch == 0) else None
                axes[ch].plot(x(steps), [s["y"] for s in steps], color=c, lw=1.0, alpha=0.7, label=name)
                if k == 0:
                    axes[ch].plot(x(steps), [s["r"] for s in steps], color="black", lw=0.8, ls="--",
                                  label="reference" if j == 0 else None)
                axes[-1].plot(x(steps), [s["delta"] for s in steps], color=c, lw=1.0, alpha=0.7,
                              label=(f"δ{ch}" if by_channel else label) if j == 0 and (by_channel or ch == 0) else None)
    for ch in range(channels):
        axes[ch].set_ylabel(f"output y{ch}")
    axes[-1].set_ylabel("offset δ (units of y)")
    axes[-1].set_xlabel("time [s]" if seconds else "step")
    for ax in axes:
        ax.grid(color="#e4e4e4", lw=0.6)
        ax.legend(loc="upper right")
        ax.set_xlim(left=0)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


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
    values = [v for v in curve["train"] + curve["val"] if math.isfinite(v)]
    log = bool(values) and min(values) > 0 and max(values) > 10 * min(values)
    fig, ax = plt.subplots(figsize=(7.5, 4.4))
    ax.plot(curve["epoch"], curve["train"], color="#1f77b4", lw=1.5, label="train")
    val = [(e, v) for e, v in zip(curve["epoch"], curve["val"]) if math.isfinite(v)]
    ax.plot([e for e, _ in val], [v for _, v in val], color="#d62728", lw=1.5, marker="." if len(val) < 60 else None,
            label="validation")
    best = best_point(curve)
    if best:
        epoch, v = best
        ax.axvline(epoch, color="gray", ls="--", lw=1)
        ax.plot(epoch, v, "o", color="black", ms=6, label=f"best: epoch {epoch}, val {v:.4g}")
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (log scale)" if log else "loss")
    ax.set_xlim(min(0, min(curve["epoch"])), max(curve["epoch"]))
    ax.grid(color="#e4e4e4", lw=0.6, which="major")
    ax.legend(loc="upper right")
    ax.set_title("training and validation loss")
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
        "cmp/compare.csv": "controller,variant,loss\nbase,base,2\nrpb,rpb,1\n",
        "cmp/obstacles.csv": obstacles,
        "cmp/trajectories_base.csv": trajectories([0, 1], 20, 0.0),
        "cmp/trajectories_rpb.csv": trajectories([0, 1], 20, 0.5),
        "bad/trajectories.csv": header + "\n0,0,0,abc,0,0,0,0,0,0,0\n",
    }
    outputs = ["scenario,t,time,channel,output,ref,delta"]
    outputs += [f"{sid},{t},{0.1 * t},0,{1 - math.exp(-t / 4)},1,{0.3 * math.exp(-t / 3)}" for sid in range(3) for t in range(30)]
    files["lin/trajectories.csv"] = "\n".join(outputs) + "\n"
    expected = {
        "run": ["loss_curve", "trajectories", "delta"],
        "cmp": ["compare", "delta"],
        "lin": ["outputs", "delta"],
    }
    failures = []
    with tempfile.TemporaryDirectory() as root:
        for name, text in files.items():
            os.makedirs(os.path.dirname(os.path.join(root, name)), exist_ok=True)
            with open(os.path.join(root, name), "w", encoding="utf-8") as f:
                f.write(text)
        for folder, stems in expected.items():
            for fmt in ("pdf", "svg"):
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
    parser.add_argument("--format", choices=["pdf", "png", "svg"], default="pdf")
    parser.add_argument(
        "--label",
        action="append",
        default=[],
        metavar="NAME=TEXT",
        help="a legend label instead of the method's name (the controller's label in compare.csv)",
    )
    parser.add_argument(
        "--scenarios",
        type=parse_scenarios,
        default=[],
        help=f"comma-separated scenario ids to overlay (default: every one present, at most {DEFAULT_SCENARIOS})",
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
        labels = {}
        for item in args.label:
            if "=" not in item:
                raise PlotError(f"--label {item}: expected NAME=TEXT")
            k, v = item.split("=", 1)
            labels[k.strip()] = v
        written = plot_input(args.input, Job(plt, out, args.format, args.scenarios, labels))
    except (PlotError, OSError) as e:
        print(f"plot.py: error: {e}", file=sys.stderr)
        return 1
    for path in written:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
