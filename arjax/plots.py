"""matplotlib figures in the paper's conventions. Headless (Agg); every function writes a PNG."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def plot_curve(rows: list, path: str, title: str = "") -> None:
    """Learning curve of one run: evaluation (and training) return against env steps and wall time."""
    if not rows:
        return
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, x_key, x_label in ((axes[0], "env_steps", "env steps"), (axes[1], "wall_time", "wall time [s]")):
        xs = [r[x_key] for r in rows]
        train = [r.get("training/return", float("nan")) for r in rows]
        ax.plot(xs, train, color="0.6", lw=1, label="training return (with exploration and adversary)")
        ev = [(r[x_key], r["eval/return"]) for r in rows if "eval/return" in r]
        if ev:
            ax.plot(*zip(*ev), color="C0", lw=2, label="deterministic return, nominal mass")
        ax.set_xlabel(x_label)
        ax.set_ylabel("return")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path + ".tmp.png", dpi=110)
    plt.close(fig)
    os.replace(path + ".tmp.png", path)
