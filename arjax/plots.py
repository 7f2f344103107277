"""matplotlib figures in the paper's conventions. Headless (Agg); every function writes a PNG."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import FuncFormatter  # noqa: E402


def _short(x, _pos=None) -> str:
    """Tick labels that stay short: 2.5M, 400k, 12."""
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:g}{suffix}"
    return f"{x:g}"


SHORT_TICKS = FuncFormatter(_short)


def _legend_below(fig, axes, ncol: int = 2) -> None:
    """One legend for the figure, under the axes, where it covers no curve."""
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        fig.legend(handles, labels, loc="lower center", ncol=min(ncol, len(handles)), fontsize=7, frameon=False)
        fig.tight_layout(rect=(0, 0.06 + 0.05 * ((len(handles) - 1) // ncol), 1, 1))
    else:
        fig.tight_layout()


def plot_curve(rows: list, path: str, title: str = "") -> None:
    """Learning curve of one run: evaluation (and training) return against env steps and wall time."""
    if not rows:
        return
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, x_key, x_label in ((axes[0], "env_steps", "env steps"), (axes[1], "wall_time", "wall time [s]")):
        xs = [r[x_key] for r in rows]
        train = [r.get("training/return", float("nan")) for r in rows]
        ax.plot(xs, train, color="0.6", lw=1, label="training return (with exploration and adversary)")
        # An inline evaluation is reported after its window; its policy is the one at eval/env_steps.
        ev = [(r.get("eval/env_steps", r[x_key]) if x_key == "env_steps" else r[x_key], r["eval/return"])
              for r in rows if "eval/return" in r]
        if ev:
            ax.plot(*zip(*ev), color="C0", lw=2, label="deterministic return, nominal mass")
        ax.set_xlabel(x_label)
        ax.set_ylabel("return")
        ax.xaxis.set_major_formatter(SHORT_TICKS)
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    _legend_below(fig, axes)
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path + ".tmp.png", dpi=110)
    plt.close(fig)
    os.replace(path + ".tmp.png", path)


# Matplotlib's default colour cycle: more curves than this on one axes would repeat colours.
COLOURS = 10


def curve_panels(labels: list) -> dict:
    """{panel title: labels} for a grid's curves: one untitled panel, unless the curves outnumber the colours
    and their labels are alpha sweeps ("<arm> a=<alpha>"), which then get a panel per arm."""
    from arjax.run_io import split_member_label
    arms = [split_member_label(label) for label in labels]
    if len(labels) <= COLOURS or not all(alpha for _, alpha in arms):
        return {"": labels}
    panels = {}
    for label, (arm, _) in zip(labels, arms):
        panels.setdefault(arm, []).append(label)
    return panels


def plot_grid(results: dict, path: str) -> None:
    """The paper's robustness figures: return vs relative mass (one curve per method, 95% CI band),
    return vs noise probability, or the mass x noise heatmap (x relative mass, y noise probability)."""
    import numpy as np
    masses, probs = results["masses"], results["noise_probs"]
    methods = results["methods"]
    heatmap = len(masses) > 1 and len(probs) > 1
    if heatmap:
        # rows of at most three panels on one colour scale, so that a colour means one return in every panel
        cols = min(3, len(methods))
        rows = -(-len(methods) // cols)
        fig, axes = plt.subplots(rows, cols, figsize=(3.8 * cols + 0.8, 3.3 * rows), squeeze=False)
        means = {label: np.asarray(m["mean"]).T for label, m in methods.items()}
        vmin, vmax = min(v.min() for v in means.values()), max(v.max() for v in means.values())
        for ax in axes.ravel()[len(methods):]:
            ax.set_visible(False)
        for ax, (label, mean) in zip(axes.ravel(), means.items()):
            im = ax.imshow(mean, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax,
                           extent=(-0.5, len(masses) - 0.5, -0.5, len(probs) - 0.5))
            ax.set_xticks(range(len(masses)), [f"{x:g}" for x in masses], fontsize=6, rotation=90)
            ax.set_yticks(range(len(probs)), [f"{x:g}" for x in probs], fontsize=6)
            ax.set_xlabel("relative mass", fontsize=8)
            ax.set_ylabel("noise probability", fontsize=8)
            ax.set_title(f"{label} ({len(methods[label]['seeds'])} seeds)", fontsize=9)
        fig.subplots_adjust(wspace=0.35, hspace=0.55, top=1 - 0.6 / (3.3 * rows))  # room for both titles
        fig.colorbar(im, ax=axes.ravel().tolist(), label="return", shrink=0.9)
    else:
        along_mass = len(masses) > 1
        xs = masses if along_mass else probs
        groups = curve_panels(list(methods))
        fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 3.6), sharey=True, squeeze=False)
        for ax, (group, labels) in zip(axes[0], groups.items()):
            for label in labels:
                m = methods[label]
                mean, lo, hi = (np.asarray(m[k]).reshape(-1) for k in ("mean", "ci_low", "ci_high"))
                name = label[len(group):].strip()  # the panel's title names the arm
                ax.plot(xs, mean, lw=2, label=f"{name} ({len(m['seeds'])} seeds)")
                ax.fill_between(xs, lo, hi, alpha=0.25)
            ax.set_xlabel("relative mass" if along_mass else "noise probability")
            ax.grid(alpha=0.3)
            if group:  # each panel's legend under it, where it covers no curve
                ax.set_title(group, fontsize=9)
                ax.legend(fontsize=7, frameon=False, ncol=3, loc="upper center", bbox_to_anchor=(0.5, -0.2))
        axes[0, 0].set_ylabel("return")
    device = f", {results['device']}" if results.get("device") else ""
    fig.suptitle(f"{results.get('env', '')}: {results['grid']} ({results['episodes']} episodes per point{device})",
                 fontsize=9)
    if not heatmap:  # the heatmaps' shared colour bar spaces them itself
        if len(groups) > 1:  # each panel holds its own legend
            fig.tight_layout()
        else:
            _legend_below(fig, axes[0])
    fig.savefig(path + ".tmp.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(path + ".tmp.png", path)


def plot_learning_curves(curves: dict, path: str, title: str = "",
                         x_axes=(("env_steps", "env steps"), ("wall_time", "wall time [s]"))) -> None:
    """Several runs' deterministic nominal return over training, mean and 95% CI over seeds (one line
    per label), one panel per (key, axis label) of ``x_axes``: by default against env steps and against
    wall time."""
    if not curves:
        return
    fig, axes = plt.subplots(1, len(x_axes), figsize=(5 * len(x_axes), 3.6), squeeze=False)
    axes = axes[0]
    for ax, (x_key, x_label) in zip(axes, x_axes):
        for label, c in curves.items():
            ax.plot(c[x_key], c["mean"], lw=2, label=label)
            ax.fill_between(c[x_key], c["ci_low"], c["ci_high"], alpha=0.25)
        ax.set_xlabel(x_label)
        ax.set_ylabel("return (nominal mass, deterministic)")
        ax.xaxis.set_major_formatter(SHORT_TICKS)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title, fontsize=10)
    _legend_below(fig, axes, ncol=3)
    fig.savefig(path + ".tmp.png", dpi=110)
    plt.close(fig)
    os.replace(path + ".tmp.png", path)


def plot_mass_panels(panels: dict, path: str, title: str = "") -> None:
    """One panel per domain ({domain: {arm: (masses, mean, ci_low, ci_high)}}): return against relative
    mass, one line and 95% CI band per arm, the same colour for an arm in every panel."""
    names = list(dict.fromkeys(name for arms in panels.values() for name in arms))
    cols = min(4, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    for ax, (domain, arms) in zip(axes.ravel(), panels.items()):
        for name, (masses, mean, lo, hi) in arms.items():
            colour = f"C{names.index(name)}"
            ax.plot(masses, mean, lw=1.6, color=colour, label=name)
            ax.fill_between(masses, lo, hi, color=colour, alpha=0.2)
        ax.set_title(domain, fontsize=9)
        ax.set_xlabel("relative mass", fontsize=8)
        ax.set_ylabel("return", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    handles = {}
    for ax in axes.ravel()[:len(panels)]:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(3, len(handles)), fontsize=7,
               frameon=False)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.04 + 0.035 * ((len(handles) - 1) // 3) * (2 / rows), 1, 1))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    # a tight box, since with one or two panels the title and legend are wider than the panels
    fig.savefig(path + ".tmp.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(path + ".tmp.png", path)


def plot_alpha_ablation(ablation: dict, path: str, title: str = "") -> None:
    """Return at nominal mass vs alpha: mean and 95% CI over seeds, one line per ratio/exploration."""
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for label, a in ablation.items():
        ax.plot(a["alphas"], a["mean"], marker="o", lw=2, label=label)
        ax.fill_between(a["alphas"], a["ci_low"], a["ci_high"], alpha=0.25)
    ax.set_xlabel("alpha")
    ax.set_ylabel("return (nominal mass, deterministic)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    import textwrap
    ax.set_title(textwrap.fill(title or "return at nominal mass against alpha", 62), fontsize=8)
    fig.tight_layout()
    fig.savefig(path + ".tmp.png", dpi=110)
    plt.close(fig)
    os.replace(path + ".tmp.png", path)
