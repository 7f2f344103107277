"""A sweep's summary: summary.json with every member's final evaluation, the alpha ablation (final nominal
return against alpha, mean and 95% CI over seeds) and the learning curves over seeds, and their figures."""

from __future__ import annotations

import os

import numpy as np


def seed_mean_curve(rows_per_seed: list) -> dict:
    """The evaluation return of one (ratio, alpha) over training: mean and 95% CI over seeds at each
    evaluation point, against env steps and wall time, and the best point of the mean. The seeds of a
    chunk share one schedule, so their evaluation rows line up; a point missing for a seed is dropped."""
    from arjax.stats import bootstrap_ci
    n = min(len(rows) for rows in rows_per_seed)
    if n == 0:
        return {}
    first = rows_per_seed[0][:n]
    returns = np.asarray([[r["eval/return"] for r in rows[:n]] for rows in rows_per_seed])  # seeds x points
    mean, lo, hi = bootstrap_ci(returns)
    best = int(np.argmax(mean))
    curve = {"env_steps": [int(r.get("eval/env_steps", r["env_steps"])) for r in first],
             "wall_time": [float(r["wall_time"]) for r in first],
             "mean": mean.tolist(), "ci_low": lo.tolist(), "ci_high": hi.tolist()}
    curve["best"] = {k: curve[k][best] for k in ("env_steps", "wall_time", "mean")}
    return curve


def summarise(all_folders, out) -> dict:
    """summary.json, the alpha-ablation figure (final nominal return vs alpha, mean and 95% CI) and the
    learning curves (mean and 95% CI over seeds against env steps and wall time)."""
    from arjax.stats import bootstrap_ci
    from arjax.plots import plot_alpha_ablation, plot_learning_curves
    from arjax.run_io import read_metrics, write_json_atomic
    summary = {"members": {}, "ablation": {}, "curves": {}}
    by_line, eval_rows = {}, {}
    for ratio, folders in all_folders.items():
        for key, (folder, cfg) in folders.items():
            a, s = key[:2]
            rows = [r for r in read_metrics(os.path.join(folder, "metrics.jsonl")) if "eval/return" in r]
            final = rows[-1]["eval/return"] if rows else float("nan")
            summary["members"][os.path.basename(folder)] = {
                "alpha": a, "seed": s, "ratio": ratio, "actor_lr": cfg.actor_lr, "critic_lr": cfg.critic_lr,
                "final_eval": final}
            # one ablation line per ratio, and per learning rates where the sweep spans several
            line = f"N={ratio}" + (f" lr={cfg.actor_lr:g}/{cfg.critic_lr:g}" if len(key) > 2 else "")
            by_line.setdefault(line, {}).setdefault(a, []).append(final)
            eval_rows.setdefault(f"{line} alpha={a:g}", []).append(rows)
    for label, rows_per_seed in eval_rows.items():
        curve = seed_mean_curve(rows_per_seed)
        if curve:
            summary["curves"][label] = curve
    for line, per_alpha in by_line.items():
        alphas = sorted(per_alpha)
        stats = [bootstrap_ci(np.asarray(per_alpha[a])[:, None]) for a in alphas]
        summary["ablation"][line] = {"alphas": alphas, "mean": [float(m[0]) for m, _, _ in stats],
                                     "ci_low": [float(lo[0]) for _, lo, _ in stats],
                                     "ci_high": [float(hi[0]) for _, _, hi in stats]}
    write_json_atomic(os.path.join(out, "summary.json"), summary)
    any_cfg = next(cfg for folders in all_folders.values() for _, cfg in folders.values())
    what = f"{any_cfg.env} {any_cfg.method}"
    n_seeds = len({m["seed"] for m in summary["members"].values()})
    plot_alpha_ablation(summary["ablation"], os.path.join(out, "alpha_ablation.png"),
                        f"{what}: final nominal return against alpha, mean and 95% CI over {n_seeds} seeds")
    plot_learning_curves(summary["curves"], os.path.join(out, "learning_curves.png"),
                         f"{what}: deterministic return during training, mean and 95% CI over {n_seeds} seeds")
    return summary
