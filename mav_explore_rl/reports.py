"""What reports show, for training and the command line alike: the statistics of evaluated episodes (means with
their intervals) and PNG pictures of what people look at (coverage over time, trajectories over a map, intervals,
learning curves).

The interval is a percentile bootstrap of the mean (10,000 resamples, seeded): world kinds have few episodes
and skewed coverage, where a normal interval would be too narrow.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mav_explore_mapper.cells import FREE, OCCUPIED  # noqa: E402
from mav_explore_mapper.worlds import World  # noqa: E402


BOOTSTRAP_RESAMPLES = 10_000


def interval(values, confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean and its percentile-bootstrap interval."""
    values = np.asarray(values, dtype=np.float64)
    if values.size < 2:
        mean = float(values.mean()) if values.size else float("nan")
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = values[rng.integers(values.size, size=(BOOTSTRAP_RESAMPLES, values.size))].mean(axis=1)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [tail, 1.0 - tail])
    return float(values.mean()), float(low), float(high)


def summarise(results: list[dict]) -> dict:
    """Per world kind and over all: episodes, mean final coverage with its 95 % interval, collisions per 100
    steps."""
    def block(rows) -> dict:
        mean, low, high = interval([r["final_coverage"] for r in rows])
        steps = sum(r["steps"] for r in rows)
        return {"episodes": len(rows), "mean": round(mean, 4), "low": round(low, 4), "high": round(high, 4),
                "collisions_per_100_steps": round(100.0 * sum(r["collisions"] for r in rows) / max(steps, 1), 2)}
    kinds = sorted({r["kind"] for r in results})
    return {"all": block(results), **{kind: block([r for r in results if r["kind"] == kind]) for kind in kinds}}


def _curves_plot(lines: dict[str, tuple], path: Path, xlabel: str, ylabel: str, title: str,
                 baselines: dict[str, tuple] | None = None) -> Path:
    """Lines of coverage (0..1) against steps, baselines dashed and grey, the legend beside the axes (where it
    hides no curve)."""
    fig, ax = plt.subplots(figsize=(9, 4), layout="constrained")
    for label, (steps, values) in lines.items():
        ax.plot(steps, values, label=label)
    for label, (steps, values) in (baselines or {}).items():
        ax.plot(steps, values, label=label, linestyle="--", color="grey")
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title, ylim=(0, 1))
    ax.grid(alpha=0.3)
    fig.legend(loc="outside right upper")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def coverage_plot(curves: dict[str, np.ndarray], path: Path, title: str = "Coverage",
                  baselines: dict[str, np.ndarray] | None = None) -> Path:
    """One line per run: coverage (observed share of the observable free space) against steps; baselines (what a
    run is judged against) dashed."""
    def steps_and_values(lines):
        return {label: (np.arange(len(c)), c) for label, c in (lines or {}).items()}
    return _curves_plot(steps_and_values(curves), path, "step", "coverage", title, steps_and_values(baselines))


def _extent(shape: tuple[int, int], origin: tuple[float, float], resolution: float) -> tuple[float, ...]:
    rows, cols = shape
    return (origin[0], origin[0] + cols * resolution, origin[1], origin[1] + rows * resolution)


# The trajectory pictures' colours: the known map, and what the robot has not seen yet (the true world shows
# through there, a shade darker where it is a wall).
FREE_COLOUR, OCCUPIED_COLOUR, UNKNOWN_GREY, UNSEEN_WALL_GREY = (1.0, 1.0, 1.0), (0.0, 0.0, 0.0), 0.6, 0.45
PATH_COLOUR, START_COLOUR, END_COLOUR = "tab:red", "tab:green", "tab:blue"


PLAN_COLOURS = {"best-position": "tab:purple", "frontier": "tab:orange", "home": "tab:cyan"}


def trajectory_plot(truth: World | None, known: np.ndarray, origin: tuple[float, float], resolution: float,
                    trajectory: np.ndarray, path: Path, title: str = "Trajectory",
                    segments: list | None = None) -> Path:
    """The known map over the true world (at the world's own resolution) and the path, with a legend of every
    colour beside the map (where it hides nothing). `segments`: (first step, last step, plan kind) of the steps
    flown from a global plan (MissionResult.planned_segments), drawn over the path in the plan's colour."""
    from matplotlib.patches import Patch
    rows, cols = known.shape
    fig, ax = plt.subplots(figsize=(10, 8 * rows / max(cols, 1) + 0.6), layout="constrained")
    if truth is not None:
        ax.imshow(np.where(truth.occupied, UNSEEN_WALL_GREY, UNKNOWN_GREY), cmap="gray", vmin=0.0, vmax=1.0,
                  origin="lower", extent=_extent(truth.shape, truth.origin, truth.resolution),
                  interpolation="nearest")
    image = np.zeros(known.shape + (4,))  # RGBA: unknown cells let the world show through
    image[..., :3] = UNKNOWN_GREY
    image[..., 3] = 0.0 if truth is not None else 1.0
    image[known == FREE] = (*FREE_COLOUR, 1.0)
    image[known == OCCUPIED] = (*OCCUPIED_COLOUR, 1.0)
    ax.imshow(image, origin="lower", extent=_extent(known.shape, origin, resolution), interpolation="nearest")
    ax.plot(trajectory[:, 0], trajectory[:, 1], color=PATH_COLOUR, linewidth=1.0,
            label="path (local agent)" if segments else "path")
    drawn = set()
    for first, last, kind in segments or ():
        ax.plot(trajectory[first - 1:last + 1, 0], trajectory[first - 1:last + 1, 1], linewidth=1.6,
                color=PLAN_COLOURS.get(kind, "tab:brown"), label=None if kind in drawn else f"{kind} plan")
        drawn.add(kind)
    ax.plot(*trajectory[0, :2], "o", color=START_COLOUR, label="start")
    ax.plot(*trajectory[-1, :2], "s", color=END_COLOUR, label="end")
    cells = [Patch(facecolor=FREE_COLOUR, edgecolor="black", linewidth=0.5, label="free (known)"),
             Patch(facecolor=OCCUPIED_COLOUR, label="occupied (known)")]
    grey = str(UNKNOWN_GREY)
    cells += [Patch(facecolor=grey, label="unknown: free in the world"),
              Patch(facecolor=str(UNSEEN_WALL_GREY), label="unknown: wall in the world")] if truth is not None \
        else [Patch(facecolor=grey, label="unknown")]
    ax.set(xlabel="x [m]", ylabel="y [m]")
    ax.set_title(title, wrap=True, fontsize="medium")  # a long title wraps instead of running off the figure
    fig.legend(handles=cells + ax.get_legend_handles_labels()[0], loc="outside right center")  # clear of the title
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def interval_bars(summaries: dict[str, dict], path: Path, title: str) -> Path:
    """One group of bars per world kind (and all), one bar per policy: its mean with the 95 % interval."""
    kinds = [k for k in next(iter(summaries.values())) if k != "all"] + ["all"]
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(kinds) * len(summaries) / 2), 4), layout="constrained")
    width = 0.8 / len(summaries)
    for k, (label, summary) in enumerate(summaries.items()):
        means = np.array([summary[kind]["mean"] for kind in kinds])
        errors = np.array([[summary[kind]["mean"] - summary[kind]["low"] for kind in kinds],
                           [summary[kind]["high"] - summary[kind]["mean"] for kind in kinds]])
        ax.bar(np.arange(len(kinds)) + (k - (len(summaries) - 1) / 2) * width, means, width, yerr=errors,
               capsize=3, label=label)
    ax.set_xticks(np.arange(len(kinds)), kinds)
    ax.set(ylabel="mean final coverage", title=title, ylim=(0, 1))
    ax.grid(alpha=0.3, axis="y")
    fig.legend(loc="outside right upper")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def learning_curve_bands(runs: dict[str, tuple[list[int], list[float], list[float], list[float]]],
                         levels: dict[str, float], path: Path, title: str) -> Path:
    """Evaluation coverage against environment steps: each run's mean with its 95 % interval as a band, and the
    baselines' levels on the same episodes as dashed lines."""
    fig, ax = plt.subplots(figsize=(9, 4), layout="constrained")
    for label, (steps, means, lows, highs) in runs.items():
        line, = ax.plot(steps, means, marker="o", label=label)
        ax.fill_between(steps, lows, highs, color=line.get_color(), alpha=0.2)
    for (label, level), style in zip(levels.items(), ("--", ":", "-.")):
        ax.axhline(level, color="grey", linestyle=style, label=label)
    ax.set(xlabel="environment steps", ylabel="mean coverage at the episode's end", title=title, ylim=(0, 1))
    ax.grid(alpha=0.3)
    fig.legend(loc="outside right upper")
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


STEP_KINDS = (("local agent, discovering", "tab:red"), ("local agent, idle", "mistyrose"),
              ("global plan, discovering", "tab:purple"), ("global plan, idle", "thistle"))


def steps_plot(episodes: dict[str, tuple[np.ndarray, np.ndarray]], path: Path, title: str = "Where the steps went",
               marks: dict[str, int | None] | None = None) -> Path:
    """A timeline per episode, step by step: chosen by the local agent or flown from a global plan, and whether
    it discovered voxels or was idle (`episodes`: name -> (planned, idle), a flag of each per step); `marks` a
    step per episode drawn as a tick (steps to 90 %)."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch
    names = list(episodes)
    longest = max((len(planned) for planned, _ in episodes.values()), default=1)
    grid = np.full((len(names), longest), np.nan)
    for row, (planned, idle) in enumerate(episodes.values()):
        grid[row, :len(planned)] = 2 * np.asarray(planned, dtype=int) + np.asarray(idle, dtype=int)
    fig, ax = plt.subplots(figsize=(10, 0.35 * len(names) + 1.3), layout="constrained")
    colours = ListedColormap([colour for _, colour in STEP_KINDS])
    ax.imshow(grid, cmap=colours, vmin=-0.5, vmax=3.5, aspect="auto", interpolation="nearest",
              extent=(0.5, longest + 0.5, len(names) - 0.5, -0.5))
    handles = [Patch(facecolor=colour, label=label) for label, colour in STEP_KINDS]
    ticks = [(row, (marks or {}).get(name)) for row, name in enumerate(names)]
    for row, step in ticks:
        if step is not None:
            ax.plot([step, step], [row - 0.45, row + 0.45], color="black", linewidth=2)
    if any(step is not None for _, step in ticks):
        handles.append(plt.Line2D([], [], color="black", linewidth=2, label="90 % coverage"))
    ax.set_yticks(range(len(names)), names)
    ax.set(xlabel="step", title=title)
    fig.legend(handles=handles, loc="outside right upper")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
