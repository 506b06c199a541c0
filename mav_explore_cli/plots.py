"""PNG pictures of what people look at: coverage over time and trajectories over a map."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mav_explore_mapper.cells import FREE, OCCUPIED  # noqa: E402


def coverage_plot(curves: dict[str, np.ndarray], path: Path, title: str = "Coverage") -> Path:
    """One line per run: coverage (fraction of reachable free cells observed) against steps."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, coverage in curves.items():
        ax.plot(np.arange(len(coverage)), coverage, label=label)
    ax.set(xlabel="step", ylabel="coverage", title=title, ylim=(0, 1))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def trajectory_plot(truth: np.ndarray | None, known: np.ndarray, origin: tuple[float, float], resolution: float,
                    trajectory: np.ndarray, path: Path, title: str = "Trajectory") -> Path:
    """The known map (white free, black occupied, grey unknown) with the true walls faint beneath, and the path."""
    image = np.full(known.shape + (3,), 0.6)
    if truth is not None:
        image[truth] = 0.45
    image[known == FREE] = 1.0
    image[known == OCCUPIED] = 0.0
    rows, cols = known.shape
    extent = (origin[0], origin[0] + cols * resolution, origin[1], origin[1] + rows * resolution)
    fig, ax = plt.subplots(figsize=(8, 8 * rows / max(cols, 1) + 0.6))
    ax.imshow(image, origin="lower", extent=extent, interpolation="nearest")
    ax.plot(trajectory[:, 0], trajectory[:, 1], color="tab:red", linewidth=1.0)
    ax.plot(*trajectory[0, :2], "o", color="tab:green", label="start")
    ax.plot(*trajectory[-1, :2], "s", color="tab:blue", label="end")
    ax.set(xlabel="x [m]", ylabel="y [m]", title=title)
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
