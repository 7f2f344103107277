"""RESULTS.md from every ``results/**/summary.json``: the figures, and a table per experiment and domain
(nominal return, mean and worst over the mass grid, mean and worst over the noise grid; each the mean
over seeds with its 95% bootstrap interval), with the command that regenerates it.

    python -m experiments.report [--results results] [--out RESULTS.md]

Where the paper makes a qualitative claim (PR above the DDPG baseline across the mass grid everywhere
except InvertedPendulum, where it is below; PR's best alpha in [0.1, 0.15]; Section 6.3's off-policy and
MaxMin twins against the MinMax run), the report checks it against the numbers and says whether they
agree. Nothing in the file is typed by hand.
"""

from __future__ import annotations

import glob
import json
import os
import sys
from typing import Optional

import numpy as np

from arjax.run_io import split_member_label
from experiments.common import experiment_parser

COLUMNS = (("nominal", "nominal (m=1)"), ("mass_mean", "mass-grid mean"), ("mass_worst", "mass-grid worst"),
           ("noise_mean", "noise-grid mean"), ("noise_worst", "noise-grid worst"))
FIGURES = ("alpha_ablation.png", "eval_mass.png", "eval_noise.png", "eval_mass_noise.png")
# The seeds a check against the paper needs before it counts as a claim rather than an indication.
CLAIM_SEEDS = 5
# The paper's Section 6.2: PR beats the baseline across masses, except on InvertedPendulum.
PAPER_PR_ABOVE_BASELINE = {"inverted_pendulum": False}
# A verdict needs a baseline that learned: DDPG's nominal return above what the domain pays a policy that
# survives the 1000-step episode without moving forward (brax's healthy_reward per step: 1 for Hopper,
# Walker2d and Ant, 5 for Humanoid). HalfCheetah and Swimmer have no survival term, so the bar is a mean
# forward speed over the episode (1 m/s and 0.1 m/s: their reward per step is the forward speed less a
# small control cost); InvertedPendulum pays 1 per upright step, so 900 is upright for 90% of it.
BASELINE_LEARNED = {"hopper": 1000.0, "walker2d": 1000.0, "ant": 1000.0, "humanoid": 5000.0,
                    "halfcheetah": 1000.0, "swimmer": 100.0, "inverted_pendulum": 900.0}
NOT_LEARNED = "no verdict: the baseline has not learned at this budget"
# Said once under any section where a check disagrees with the paper: the simulator is a cause the budget
# alone does not rule out.
PHYSICS_NOTE = ("Where a check disagrees with the paper, the physics may be why as much as the budget: the paper "
                "ran gym's MuJoCo -v2 tasks, and these are brax's MJX versions of them (MuJoCo's solver in JAX, "
                "brax's model files and solver settings, the line search capped where `--ls-iterations` is given), "
                "so their dynamics at a given mass need not match; nothing here tells the two causes apart.")


def cell(stat) -> str:
    if not stat:
        return ""
    return f"{stat['mean']:.0f} [{stat['ci_low']:.0f}, {stat['ci_high']:.0f}]"


def _apart(a: dict, b: dict) -> bool:
    return a["ci_low"] > b["ci_high"] or b["ci_low"] > a["ci_high"]


def pr_against_baseline(summary: dict):
    """(PR above DDPG on the mass-grid mean?, intervals apart?, the paper's claim (above?), verdict), or
    None where the summary lacks either arm's mass grid."""
    arms = summary["arms"]
    pr = next((a for label, a in arms.items() if label.startswith("PR") and "mass_mean" in a), None)
    ddpg = arms.get("DDPG")
    if pr is None or ddpg is None or "mass_mean" not in ddpg:
        return None
    claim = PAPER_PR_ABOVE_BASELINE.get(summary["env"], True)
    above, separated, verdict = verdict_against(pr["mass_mean"], ddpg["mass_mean"], claim, baseline_learned(summary))
    return above, separated, claim, verdict


def verdict_against(stat: dict, baseline: dict, claim_above: bool, learned: bool = True) -> tuple:
    """(``stat``'s mean above ``baseline``'s?, intervals apart?, the verdict on a paper's claim that it is above,
    or below where not ``claim_above``): NOT_LEARNED where the baseline did not learn."""
    above, apart = stat["mean"] > baseline["mean"], _apart(stat, baseline)
    if not learned:
        verdict = NOT_LEARNED
    elif not apart:  # overlapping intervals neither confirm nor contradict a direction
        verdict = "is inconclusive against"
    else:
        verdict = "agrees with" if above == claim_above else "**disagrees** with"
    return above, apart, verdict


def baseline_learned(summary: dict) -> bool:
    """Whether DDPG's nominal return passes its domain's BASELINE_LEARNED bar; True where the summary has
    no nominal return or the domain no bar (nothing to judge by)."""
    nominal = summary["arms"].get("DDPG", {}).get("nominal")
    bar = BASELINE_LEARNED.get(summary.get("env"))
    return nominal is None or bar is None or nominal["mean"] > bar


def paper_check(summary: dict) -> str:
    found = pr_against_baseline(summary)
    if found is None:
        return ""
    above, separated, claim, verdict = found
    if verdict == NOT_LEARNED:
        return (f"DDPG's nominal return {summary['arms']['DDPG']['nominal']['mean']:.0f} is not above "
                f"{BASELINE_LEARNED[summary['env']]:.0f}, the bar for a baseline that learned this domain "
                f"(experiments/report.py): {NOT_LEARNED}.")
    return (f"PR's mass-grid mean is {'above' if above else 'below'} DDPG's "
            f"({'intervals apart' if separated else 'intervals overlap'}): at this training budget, this "
            f"{verdict} the paper, which reports PR {'above' if claim else 'below'} the baseline here.")


def updates_note(summary: dict) -> str:
    """", <n> critic updates" per run (or "<lo>-<hi>" over the arms' runs); empty for summaries written
    before the runs' metrics counted their updates."""
    counts = [n for a in summary["arms"].values() for n in a.get("critic_updates", []) if n is not None]
    if not counts:
        return ""
    lo, hi = min(counts), max(counts)
    return f", {lo:,} critic updates" if lo == hi else f", {lo:,}-{hi:,} critic updates"


def overview_rows(summaries: list, prefix: str, header: str, separator: str, row) -> list:
    """A first table of RESULTS.md: one row per domain for each summary of the experiment (``prefix``), in
    the order of its budget, with ``row(summary)`` (its cells after the domain's) and "not run yet" for a
    domain with none, so that what is missing is as plain as what is there."""
    from arjax.config import ENVS
    columns = separator.count("|") - 1
    rows = [header, separator]
    for env in ENVS:
        runs = [s for s in summaries if s.get("experiment", "").startswith(prefix) and s["env"] == env]
        if not runs:
            rows.append(f"| {env} | not run yet |" + " |" * (columns - 2))
        rows += [f"| {env} | " + " | ".join(row(s)) + " |" for s in sorted(runs, key=lambda s: s["total_steps"])]
    return rows


def domains_overview(summaries: list) -> list:
    """One row per domain of the paper's Fig. 2, with each ``domains`` summary run for it (budget, device,
    the arms' mass-grid means, the paper check)."""
    def row(s):
        means = {label.split(" ", 1)[0]: a.get("mass_mean") for label, a in s["arms"].items()}
        found = pr_against_baseline(s)
        missing = [m for m in ("DDPG", "PR") if m not in means]
        check = f"no {' or '.join(missing)} arm at this budget" if missing else ""
        if found is not None:
            above, separated, claim, verdict = found
            check = (f"{'above' if above else 'below'} (intervals {'apart' if separated else 'overlap'}): "
                     + (NOT_LEARNED if verdict == NOT_LEARNED else
                        f"{verdict.removeprefix('is ')} the paper's {'above' if claim else 'below'}"))
        return ([f"{s['total_steps']:,} steps x {len(s['seeds'])} seeds{updates_note(s)}", s.get("device", "?")]
                + [cell(means[m]) if m in means else "not run" for m in ("DDPG", "NR", "PR")] + [check])
    return overview_rows(summaries, "domains", "| domain | budget | device | DDPG | NR | PR | PR against DDPG "
                                               "(mass-grid mean) |", "|---|---|---|---:|---:|---:|---|", row)


# The paper's Section 6.3 (Hopper), per method: (twin arm's suffix, what the paper saw of it against the
# MinMax on-policy run). Off-policy: NR's gain comes from the operator (the twin is about equal), PR needs
# the adversary's exploration too (the twin is below). MaxMin: below for both, against the theory's
# "equal for PR".
PAPER_DEEPER = {"PR": ((" off-policy", "below"), (" MaxMin", "below")),
                "NR": ((" off-policy", "about equal"), (" MaxMin", "below"))}


def deeper_checks(summary: dict) -> list:
    """One line per twin arm of the deeper experiment: its mass-grid mean against the MinMax run's, and
    whether that agrees with what the paper reports on Hopper."""
    if summary.get("experiment") != "deeper":
        return []
    arms, lines = summary["arms"], []
    twin_suffixes = tuple({suffix for twins in PAPER_DEEPER.values() for suffix, _ in twins})
    for base, a in arms.items():
        method = base.split(" ", 1)[0]
        if method not in PAPER_DEEPER or base.endswith(twin_suffixes) or "mass_mean" not in a:
            continue
        for suffix, claim in PAPER_DEEPER[method]:
            twin = arms.get(base + suffix)
            if twin is None or "mass_mean" not in twin:
                continue
            t, b = twin["mass_mean"], a["mass_mean"]
            side, apart = ("below" if t["mean"] < b["mean"] else "above"), _apart(t, b)
            if apart:
                seen, verdict = side, ("agrees with" if side == claim else "**disagrees** with")
            elif claim == "about equal":
                seen, verdict = "no difference these seeds can tell", "is consistent with"
            else:  # overlapping intervals neither confirm nor contradict a direction
                seen, verdict = f"{side}, but not resolved by these seeds", "is inconclusive against"
            lines.append(f"{base + suffix}: mass-grid mean {t['mean']:.0f} against {b['mean']:.0f} for {base} "
                         f"({'intervals apart' if apart else 'intervals overlap'}: {seen}); at this "
                         f"training budget, this {verdict} the paper, which reports it {claim} on Hopper.")
    return lines


# The paper's Section 6.1 (Hopper): PR's optimum is at alpha in [0.1, 0.15] and it deteriorates away from
# that range; NR shows no clear pattern, so only PR is checked.
PAPER_PR_BEST_ALPHAS = (0.1, 0.15)


def ablation_checks(summary: dict) -> list:
    """One line per PR arm group of the alpha ablation (e.g. "PR N=10 param"): the alpha with the best
    mass-grid mean (nominal where there is no grid), and whether it sits where the paper's optimum does.
    The paper's grid has no alpha 0, so its claim is checked among the alphas above 0."""
    if summary.get("experiment") != "hopper_ablation":
        return []
    groups = {}
    for label, a in summary["arms"].items():
        if label.startswith("PR") and " a=" in label and a["alpha"] > 0:
            groups.setdefault(split_member_label(label)[0], []).append(a)
    lines = []
    lo, hi = PAPER_PR_BEST_ALPHAS
    inside = lambda a: lo - 1e-9 <= a["alpha"] <= hi + 1e-9
    for group, arms in groups.items():
        if len(arms) < 2:  # one alpha (a study of N or exploration): nothing to place against the paper's range
            continue
        key = "mass_mean" if all("mass_mean" in a for a in arms) else "nominal"
        best = max(arms, key=lambda a: a[key]["mean"])
        rivals = [a for a in arms if inside(a) != inside(best)]  # the alphas on the other side of the range
        beaten = [a for a in rivals if _apart(best[key], a[key])]
        if inside(best):
            verdict = "agrees with" if beaten else "is inconclusive against"
        else:
            verdict = "**disagrees** with" if rivals and len(beaten) == len(rivals) else "is inconclusive against"
        where = "outside" if inside(best) else "inside"
        beaten_alphas = ", ".join(f"{a['alpha']:g}" for a in beaten)
        apart = (f"its interval is apart from those of alpha {beaten_alphas}" if beaten
                 else "its interval overlaps those of every alpha")
        lines.append(f"{group}: the best {dict(COLUMNS)[key]} is at alpha {best['alpha']:g} ({cell(best[key])}); "
                     f"{apart} {where} [{lo:g}, {hi:g}]. At this "
                     f"training budget, this {verdict} the paper, which finds PR's optimum in [{lo:g}, {hi:g}] "
                     f"on Hopper.")
    return lines


def no_noise_checks(summary: dict, fair: Optional[dict]) -> list:
    """One line per PR arm of an ablation that explores with no noise (e.g. "PR N=10 none"): its mass-grid mean
    against the tuned DDPG of ``fair`` (the fair comparison's summary of the same domain and budget, or None),
    the baseline on equal terms. The paper's Section 6.1 finds PR without exploration noise above its baseline
    on Hopper: the adversary explores enough."""
    if summary.get("experiment") != "hopper_ablation" or fair is None:
        return []
    ddpg = fair["arms"].get("DDPG", {})
    if "mass_mean" not in ddpg or fair.get("total_steps") != summary.get("total_steps"):
        return []
    lines = []
    for label, a in summary["arms"].items():
        if not (label.startswith("PR") and split_member_label(label)[0].endswith(" none")) or "mass_mean" not in a:
            continue
        _, apart, verdict = verdict_against(a["mass_mean"], ddpg["mass_mean"], True, baseline_learned(fair))
        found = (f"{label}: mass-grid mean {a['mass_mean']['mean']:.0f} against {ddpg['mass_mean']['mean']:.0f} for "
                 f"the tuned DDPG of {fair['experiment']} at the same budget ({'intervals apart' if apart else 'intervals overlap'})")
        lines.append(f"{found}: {NOT_LEARNED}." if verdict == NOT_LEARNED else
                     f"{found}; at this training budget, this {verdict} the paper, which finds PR without "
                     "exploration noise above its baseline on Hopper.")
    return lines


# experiments.fair's arms in the order its tables list them: (label, name in RESULTS.md). The robust arms
# are compared with every baseline, and each with its own twin at alpha 0 (the same schedule).
FAIR_BASELINES = (("DDPG", "DDPG, tuned schedule"), ("DDPG domain-randomised", "DR-DDPG, tuned schedule"),
                  ("NR a=0.0 N=1", "NR's twin at alpha 0"), ("PR a=0.0 N=10", "PR's twin at alpha 0"))
FAIR_ROBUST = (("NR a=0.1 N=1", "NR alpha 0.1, N 1"), ("PR a=0.1 N=10", "PR alpha 0.1, N 10"))
FAIR_TWIN = {"NR a=0.1 N=1": "NR a=0.0 N=1", "PR a=0.1 N=10": "PR a=0.0 N=10"}
# Budget rule for a fair summary: the tuned DDPG's nominal return has stopped rising when the seed mean of
# its last fifth of evaluations is below 1.05 x that of the fifth before.
PLATEAU_GAIN = 0.05
MIN_STEPS = 5_000_000
# The most a policy can return where the domain caps it: InvertedPendulum pays 1 per upright step of the
# 1000-step episode. Within 1/1.05 of the cap a further 5% rise cannot happen, so the rule counts as met.
RETURN_CEILING = {"inverted_pendulum": 1000.0}


def estimate_cell(e, digits: int = 0) -> str:
    """"value [lo, hi]", or "-" where the statistic says nothing (a ratio over a return that is not positive)."""
    value, lo, hi = e
    if value != value:
        return "-"
    bounds = "" if lo != lo else f" [{lo:.{digits}f}, {hi:.{digits}f}]"
    return f"{value:.{digits}f}{bounds}"


def fair_statistics(entry: dict) -> dict:
    """The fair table's columns that the summary does not hold: the IQM of the seeds x masses grid with its
    stratified bootstrap interval (tasks: the mass points), and the relative robustness (mass-grid mean
    over the arm's own nominal return, runs resampled in pairs). Empty without a mass grid."""
    from arjax import stats
    if "mass_grid" not in entry:
        return {}
    return {"mass_iqm": stats.interval(entry["mass_grid"]["per_seed"], stats.iqm),
            "relative": stats.ratio_interval(entry["mass_mean"]["per_seed"], entry["nominal"]["per_seed"])}


def summary_grids(summary: dict, grid: str) -> dict:
    """{label: seeds x points returns} of every arm whose summary holds ``grid`` ("mass_grid", "noise_grid")."""
    return {label: a[grid]["per_seed"] for label, a in summary["arms"].items() if grid in a}


def fair_improvements(summary: dict, grids: Optional[dict] = None) -> dict:
    """{robust label: {baseline label: Estimate of P(robust > baseline)}} over ``grids`` ({label: seeds x
    points returns}; default: the summary's mass grids)."""
    from arjax import stats
    if grids is None:
        grids = summary_grids(summary, "mass_grid")
    return {label: {b: stats.poi_interval(grids[label], grids[b]) for b, _ in FAIR_BASELINES if b in grids}
            for label, _ in FAIR_ROBUST if label in grids}


def grid_improvements(summary: dict) -> dict:
    """{"mass": ..., "noise": ...}: ``fair_improvements`` over the summary's mass and noise grids ({} for a
    grid it lacks), computed once for a section's tables and lines."""
    return {grid: fair_improvements(summary, summary_grids(summary, f"{grid}_grid")) for grid in ("mass", "noise")}


def heatmap_grids(folder: str) -> dict:
    """{label: seeds x (masses x noise probabilities) mean returns} from the folder's eval_mass_noise.npz, or {}
    where it has none."""
    path = os.path.join(folder, "eval_mass_noise.npz")
    if not os.path.exists(path):
        return {}
    with np.load(path) as z:
        return {str(label): z[f"returns_{j}"].mean(axis=-1).reshape(z[f"returns_{j}"].shape[0], -1)
                for j, label in enumerate(z["labels"])}


def poi_side(e) -> str:
    """Which way a probability of improvement's interval points: "above", "below" or "" (it holds 0.5)."""
    return "above" if e.lo > 0.5 else "below" if e.hi < 0.5 else ""


def paper_agreement(summary: dict, mass_improvements: Optional[dict] = None) -> Optional[tuple]:
    """(P(PR > tuned DDPG) on the mass grid, its side, the paper's side, and "agrees", "disagrees",
    "inconclusive" or "not learned"), or None without both arms; ``mass_improvements`` as fair_improvements
    gives them, else computed."""
    if mass_improvements is None:
        mass_improvements = fair_improvements(summary)
    poi = mass_improvements.get("PR a=0.1 N=10", {}).get("DDPG")
    if poi is None:
        return None
    claim = "above" if PAPER_PR_ABOVE_BASELINE.get(summary["env"], True) else "below"
    side = poi_side(poi)
    bar = BASELINE_LEARNED.get(summary["env"])
    if bar is not None and summary["arms"]["DDPG"]["nominal"]["mean"] <= bar:
        word = "not learned"
    else:
        word = "inconclusive" if not side else "agrees" if side == claim else "disagrees"
    return poi, side, claim, word


def fair_verdict(summary: dict, mass_improvements: Optional[dict] = None) -> str:
    """PR against the tuned DDPG by the probability of improvement on the mass grid, checked against the
    paper's claim where the tuned DDPG learned (paper_agreement)."""
    agreement = paper_agreement(summary, mass_improvements)
    if agreement is None:
        return ""
    poi, side, claim, word = agreement
    found = (f"P(PR > tuned DDPG) on the mass grid is {estimate_cell(poi, 2)}: PR is "
             + (f"{side} the tuned DDPG (the interval excludes 0.5)" if side else "not told apart from the tuned DDPG "
                "(the interval holds 0.5)"))
    if word == "not learned":
        nominal, bar = summary["arms"]["DDPG"]["nominal"]["mean"], BASELINE_LEARNED[summary["env"]]
        return f"{found}. The tuned DDPG's nominal return {nominal:.0f} is not above {bar:.0f}: {NOT_LEARNED}."
    verdict = {"inconclusive": "is inconclusive against", "agrees": "agrees with", "disagrees": "**disagrees** with"}[word]
    return f"{found}. At this training budget, this {verdict} the paper, which reports PR {claim} the baseline here."


def agreement_cell(summary: dict, mass_improvements: Optional[dict] = None) -> str:
    """The glance table's word on PR against the tuned DDPG beside the paper's side, e.g. "agrees (paper:
    above)"; ``mass_improvements`` as for paper_agreement."""
    agreement = paper_agreement(summary, mass_improvements)
    if agreement is None:
        return ""
    word = agreement[3]
    return ("**disagrees**" if word == "disagrees" else word) + f" (paper: {agreement[2]})"


def twin_lines(improvements: dict) -> list:
    """One line per robust arm against its twin at alpha 0 on the mass and noise grids (``grid_improvements``):
    the twin shares the schedule, nets and exploration, so the two differ in alpha alone."""
    sides = {"above": "above it", "below": "below it", "": "not told apart"}
    lines = []
    for label, name in FAIR_ROBUST:
        found = [(grid, poi[label][FAIR_TWIN[label]]) for grid, poi in improvements.items()
                 if FAIR_TWIN[label] in poi.get(label, {})]
        if found:
            lines.append(f"{name} against its twin at alpha 0 (alpha alone differs): P(improvement) " + ", ".join(
                f"{estimate_cell(e, 2)} on the {grid} grid ({sides[poi_side(e)]})" for grid, e in found) + ".")
    return lines


def stopped_rising(curves) -> tuple:
    """(stopped?, mean of the last fifth of evaluations, mean of the fifth before) over the seed-mean curve
    of the given per-seed curves ([env_steps, critic_updates, wall_time, return] rows)."""
    n = min(len(c) for c in curves) if curves else 0
    if n < 10:
        return None, float("nan"), float("nan")
    mean = np.mean([[row[3] for row in c[:n]] for c in curves], axis=0)
    fifth = n // 5
    last, before = float(mean[-fifth:].mean()), float(mean[-2 * fifth:-fifth].mean())
    return last < before + PLATEAU_GAIN * abs(before), last, before


def budget_rule(ddpg: dict, env: Optional[str]) -> tuple:
    """(outcome, last fifth, fifth before, the domain's ceiling) of the rule on the tuned DDPG's curves: outcome
    is None (too few evaluations), "rising", "stopped", or "at ceiling" where the last fifth is too close to
    the domain's cap on the return to rise 5% more."""
    stopped, last, before = stopped_rising(ddpg.get("curves", []))
    ceiling = RETURN_CEILING.get(env)
    if stopped is None or stopped:
        return ("stopped" if stopped else None), last, before, ceiling
    at_ceiling = ceiling is not None and last * (1 + PLATEAU_GAIN) >= ceiling
    return ("at ceiling" if at_ceiling else "rising"), last, before, ceiling


def budget_verdict(summary: dict) -> str:
    """The budget rule in a few words, for the glance table: "met", "DDPG still rising", "too few
    evaluations", "below 5M env steps" or "no tuned DDPG"."""
    ddpg = summary["arms"].get("DDPG")
    if ddpg is None:
        return "no tuned DDPG"
    if summary.get("total_steps", MIN_STEPS) < MIN_STEPS:
        return f"below {MIN_STEPS / 1e6:g}M env steps"
    outcome = budget_rule(ddpg, summary.get("env"))[0]
    return {None: "too few evaluations", "rising": "DDPG still rising"}.get(outcome, "met")


def budget_note(summary: dict) -> str:
    ddpg = summary["arms"].get("DDPG")
    if ddpg is None:
        return ""
    short = (f" **{summary['total_steps']:,} env steps are below the rule's {MIN_STEPS:,}.**"
             if summary.get("total_steps", MIN_STEPS) < MIN_STEPS else "")
    outcome, last, before, ceiling = budget_rule(ddpg, summary.get("env"))
    if outcome is None:
        return ("Budget rule: too few evaluations (fewer than 10) to tell whether the tuned DDPG had stopped rising; "
                "its arm evaluates every 5 epochs (`experiments.fair`), 10 times in 49 epochs (5M env steps of the "
                "`fast` preset)." + short)
    if outcome == "rising":
        said = "**was still rising**: this budget is too short by the rule."
    elif outcome == "at ceiling":
        said = f"had stopped rising as far as it can: 5% more would pass the domain's ceiling of {ceiling:.0f}."
    else:
        said = "had stopped rising."
    return (f"Budget rule (at least {MIN_STEPS / 1e6:g}M env steps, and until the tuned DDPG's nominal return stops "
            f"rising: the seed mean of its last fifth of evaluations below {1 + PLATEAU_GAIN:g}x the fifth before): "
            f"{last:.0f} against {before:.0f}, so it {said}" + short)


def improvement_table(poi: dict, what: str) -> list:
    """The probability-of-improvement table, a robust arm a row and a baseline a column, under its caption."""
    names = dict(FAIR_BASELINES)
    columns = [b for b, _ in FAIR_BASELINES if any(b in row for row in poi.values())]
    lines = ["", f"Probability of improvement on {what}; 95% stratified bootstrap interval):", "",
             "| | " + " | ".join(names[b] for b in columns) + " |", "|---|" + "---:|" * len(columns)]
    for label, name in FAIR_ROBUST:
        if label in poi:
            lines.append(f"| {name} | " + " | ".join(
                estimate_cell(poi[label][b], 2) if b in poi[label] else "" for b in columns) + " |")
    return lines


def fair_table(summary: dict, folder: str = "", improvements: Optional[dict] = None) -> list:
    """The arms' table and the probability-of-improvement tables (``improvements``: ``grid_improvements``,
    else computed)."""
    improvements = improvements or grid_improvements(summary)
    arms = summary["arms"]
    rounds = arms.get("DDPG", {}).get("changes", {}).get("rounds_per_step")
    exploration = arms.get("DDPG", {}).get("changes", {}).get("exploration", "param")
    lines = ["| arm | critic updates | nominal (m=1) | mass-grid mean | mass-grid IQM | mass-grid worst | "
             "noise-grid mean | relative (mass mean / nominal) |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for label, name in FAIR_BASELINES + FAIR_ROBUST:
        if label not in arms:
            continue
        if label == "DDPG" and rounds:
            name += f" ({rounds} rounds per step" + ("" if exploration == "param" else f", {exploration} noise") + ")"
        st, updates = fair_statistics(arms[label]), arms[label].get("critic_updates") or [None]
        cols = [cell(arms[label].get(k)) for k in ("nominal", "mass_mean")]
        cols.append(estimate_cell(st["mass_iqm"]) if "mass_iqm" in st else "")
        cols += [cell(arms[label].get(k)) for k in ("mass_worst", "noise_mean")]
        cols.append(estimate_cell(st["relative"], 2) if "relative" in st else "")
        lines.append(f"| {name} | {f'{updates[0]:,}' if updates[0] is not None else ''} | " + " | ".join(cols) + " |")
    if improvements["mass"]:
        lines += improvement_table(improvements["mass"], "the mass grid (a run of the row beats a run of the column "
                                                         "at the same mass, averaged over the masses")
    if improvements["noise"]:
        lines += improvement_table(improvements["noise"], "the noise grid (at the same probability of a random "
                                                          "action, averaged over the probabilities")
    heat = fair_improvements(summary, heatmap_grids(folder)) if folder else {}
    if heat:
        lines += improvement_table(heat, "the mass x noise grid of the heatmaps (at the same mass and noise "
                                         "probability, averaged over the grid's points")
    return lines


def fair_overview(summaries: list) -> list:
    """The fair comparison's first table: one row per domain, "not run yet" where there is none."""
    def row(s):
        means = [cell(s["arms"].get(label, {}).get("mass_mean")) or "not run"
                 for label in ("DDPG", "DDPG domain-randomised", "NR a=0.1 N=1", "PR a=0.1 N=10")]
        improvements = fair_improvements(s)
        pr = improvements.get("PR a=0.1 N=10", {})
        pois = [estimate_cell(pr[b], 2) if b in pr else "" for b in ("DDPG", FAIR_TWIN["PR a=0.1 N=10"])]
        return ([f"{s['total_steps']:,} steps x {len(s['seeds'])} seeds", budget_verdict(s), s.get("device", "?")]
                + means + pois + [agreement_cell(s, improvements)])
    return overview_rows(summaries, "fair/", "| domain | budget | budget rule | device | DDPG tuned | DR-DDPG | NR | "
                                             "PR | P(PR > DDPG tuned) | P(PR > its twin) | PR vs DDPG, against the paper |",
                         "|---|---|---|---|---:|---:|---:|---:|---:|---:|---|", row)


def calls_text(commands: list) -> str:
    """The calls that wrote a search summary, in words: the one call, or '`a`, `b` and `c`' and that they
    share the summary."""
    quoted = [f"`{c}`" for c in commands]
    if len(quoted) == 1:
        return quoted[0]
    return f"{', '.join(quoted[:-1])} and {quoted[-1]} (calls that each added their schedules to one summary)"


def schedule_labels(summary: dict) -> list:
    """The searched schedules in the report's order: parameter noise (the paper's baseline) first, then
    each other scheme, each by rounds per step."""
    def order(label):
        changes = summary["arms"][label]["changes"]
        exploration = changes.get("exploration", "param")
        return exploration != "param", exploration, changes["rounds_per_step"]
    return sorted(summary["arms"], key=order)


def schedule_lines(summary: dict) -> list:
    """experiments.ddpg_schedule's search: one row per schedule, and the choice."""
    lines = ["| schedule | critic updates | end return (mean of each seed's last evaluations) |", "|---|---:|---:|"]
    for label in schedule_labels(summary):
        e = summary["arms"][label]
        lines.append(f"| {label} | {e['critic_updates'][0]:,} | {cell(e['end_return'])} |")
    chosen = summary.get("chosen")
    lines += ["", f"Chosen: **{chosen['label']}**, by the rule: {chosen['rule']}." if chosen else
              "The search has not finished: no schedule is chosen yet."]
    return lines


def seed_mean_curves(summary: dict, labels) -> dict:
    """{name: {env_steps, critic_updates, mean, ci_low, ci_high}} of the arms' per-seed learning curves,
    cut to the evaluations every seed has (one config: the same evaluation points), for the figure."""
    from arjax.stats import bootstrap_ci
    out = {}
    for label, name in labels:
        curves = summary["arms"].get(label, {}).get("curves") or []
        n = min((len(c) for c in curves), default=0)
        if n == 0:
            continue
        rows = np.asarray([c[:n] for c in curves], np.float64)  # seeds x evals x 4
        mean, lo, hi = bootstrap_ci(rows[:, :, 3])
        out[name] = {"env_steps": rows[0, :, 0], "critic_updates": rows[0, :, 1], "mean": mean, "ci_low": lo,
                     "ci_high": hi}
    return out


def learning_figure(summary: dict, labels, folder: str, name: str, what: str) -> list:
    """Draws the labelled arms' learning curves (against env steps and against critic updates, mean and 95%
    CI over seeds) into ``folder``/``name``; returns the file names drawn (none where no arm has a curve)."""
    from arjax.plots import plot_learning_curves
    curves = seed_mean_curves(summary, labels)
    if not curves:
        return []
    plot_learning_curves(curves, os.path.join(folder, name),
                         f"{summary['env']}: {what}, mean and 95% CI over {len(summary['seeds'])} seeds, "
                         f"{summary.get('device', 'unknown')}",
                         x_axes=(("env_steps", "env steps"), ("critic_updates", "critic updates")))
    return [name]


def fair_grid_results(results: dict) -> dict:
    """A fair domain's grid results with its arms in the tables' order and under the tables' names (others
    after them, as they are), so that its figure gives an arm the colour the section's learning curves do."""
    names = dict(FAIR_BASELINES + FAIR_ROBUST)
    methods = results["methods"]
    order = [label for label in names if label in methods] + [label for label in methods if label not in names]
    return {**results, "methods": {names.get(label, label): methods[label] for label in order}}


def redraw_fair_grids(summary: dict, folder: str) -> None:
    """Redraws each ``eval_<grid>.png`` of a fair domain from its ``eval_<grid>.json`` (fair_grid_results):
    the evaluation drew them in the order its parts came."""
    from arjax.plots import plot_grid
    for grid in summary.get("grids", []):
        path = os.path.join(folder, f"eval_{grid}.json")
        if os.path.isfile(path):
            with open(path) as f:
                plot_grid(fair_grid_results(json.load(f)), os.path.join(folder, f"eval_{grid}.png"))


def section(path: str, root: str, fair: Optional[dict] = None) -> str:
    """RESULTS.md's section of the summary at ``path``; ``fair`` ({(env, env steps): summary}) holds the fair
    comparison's summaries, the baselines that other experiments' checks compare with."""
    with open(path) as f:
        s = json.load(f)
    folder = os.path.dirname(path)
    rel = os.path.relpath(folder, os.path.dirname(os.path.abspath(root)) or ".")
    source = os.path.relpath(path, os.path.dirname(os.path.abspath(root)) or ".")
    if s["experiment"] == "ddpg_schedule":
        lines = [f"## ddpg_schedule ({s['env']}), {s['total_steps']:,} env steps, {s.get('device', 'unknown')}", "",
                 f"{calls_text(s['commands'])}: DDPG's update schedule for the fair comparison, {len(s['seeds'])} "
                 f"seeds per schedule, {s['total_steps']:,} env steps per run, {s['preset_num_envs']} envs, device "
                 f"{s.get('device', 'unknown')}; no grid, the training's own evaluations. Source: `{source}`.", ""]
        lines += schedule_lines(s)
        lines += figure_lines(learning_figure(s, [(label, label) for label in schedule_labels(s)], folder,
                                              "learning_schedule.png", "DDPG's deterministic nominal return per "
                                              "schedule"), rel)
        return "\n".join(lines) + "\n"
    # The budget and the card are in the heading: one domain can have a CPU section and a GPU one.
    lines = [f"## {s['experiment']} ({s['env']}), {s['total_steps']:,} env steps, {s.get('device', 'unknown')}", "",
             f"`{s['command']}`: {len(s['seeds'])} seeds, {s['total_steps']:,} env steps per run{updates_note(s)}, "
             f"{s.get('preset_num_envs', '?')} envs, device {s.get('device', 'unknown')}; grids "
             f"{', '.join(f'{g} ({n} episodes per point)' for g, n in s['episodes'].items())}. "
             f"Source: `{source}`.", ""]
    if s.get("note"):  # how a summary came about where its command alone does not say (a partial run)
        lines += [s["note"], ""]
    drawn = []
    if s["experiment"].startswith("fair/"):
        improvements = grid_improvements(s)
        lines += fair_table(s, folder, improvements)
        checks = [c for c in [fair_verdict(s, improvements["mass"])] + twin_lines(improvements) + [budget_note(s)]
                  if c]
        drawn = learning_figure(s, FAIR_BASELINES + FAIR_ROBUST, folder, "learning_fair.png",
                                "deterministic nominal return over training")
        redraw_fair_grids(s, folder)
    else:
        present = [(k, name) for k, name in COLUMNS if any(k in a for a in s["arms"].values())]
        lines.append("| arm | final training eval | " + " | ".join(name for _, name in present) + " |")
        lines.append("|---|---:|" + "---:|" * len(present))
        for label, a in s["arms"].items():
            finals = [x for x in a["final_train_eval"] if x == x]
            final = f"{sum(finals) / len(finals):.0f}" if finals else ""
            lines.append(f"| {label} | {final} | " + " | ".join(cell(a.get(k)) for k, _ in present) + " |")
        checks = [c for c in [paper_check(s)] + deeper_checks(s) + ablation_checks(s)
                  + no_noise_checks(s, (fair or {}).get((s["env"], s["total_steps"]))) if c]
    if any("**disagrees**" in c for c in checks):
        checks.append(PHYSICS_NOTE)
    if any("no verdict" not in c for c in checks) and len(s["seeds"]) < CLAIM_SEEDS:
        checks.append(f"These checks rest on {len(s['seeds'])} seeds, fewer than the {CLAIM_SEEDS} that a claim "
                      "takes here (the fair comparison's): they are indicative only.")
    if checks:
        lines += [""] + [f"- {c}" if len(checks) > 1 else c for c in checks]
    lines += figure_lines([f for f in FIGURES if os.path.exists(os.path.join(folder, f))] + drawn, rel)
    return "\n".join(lines) + "\n"


def figure_lines(figures: list, rel: str) -> list:
    """A section's closing lines that show its figures (files in the folder ``rel``): none without any."""
    return [""] + [f"![{f}]({rel}/{f})" for f in figures] if figures else []


def mass_panels(summaries: list, folder: str, root: str) -> list:
    """The seven-domain figure of the fair comparison (every domain's mass curves, one panel each) in
    ``folder``; returns RESULTS.md's lines for it, none where no fair summary has a mass grid."""
    from arjax.plots import plot_mass_panels
    from arjax.stats import bootstrap_ci
    from arjax.config import ENVS
    panels, devices = {}, {}
    # in the paper's order of domains; the longest budget of a domain is the one drawn
    for s in sorted(summaries, key=lambda s: (ENVS.index(s["env"]) if s["env"] in ENVS else len(ENVS), s["total_steps"])):
        for label, name in FAIR_BASELINES + FAIR_ROBUST:
            grid = s["arms"].get(label, {}).get("mass_grid")
            if grid:
                mean, lo, hi = bootstrap_ci(np.asarray(grid["per_seed"], np.float64))
                panels.setdefault(s["env"], {})[name] = (grid["masses"], mean, lo, hi)
                devices[s["env"]] = s.get("device", "unknown")
    if not panels:
        return []
    # each panel names its card on a second line, since two cards' names are wider than a panel
    panels = {f"{env}\n{devices[env]}": arms for env, arms in panels.items()}
    path = os.path.join(folder, "fair_mass_panels.png")
    plot_mass_panels(panels, path, "Return against relative mass, mean and 95% CI over seeds")
    return [f"![fair_mass_panels.png]({os.path.relpath(path, os.path.dirname(os.path.abspath(root)) or '.')})", ""]


def build(results: str, out: str, smoke: bool = False) -> str:
    """RESULTS.md from the summaries under ``results``. Summaries trained on a CPU are smoke tests, not
    evidence: they are left out and counted in one line unless ``smoke``."""
    summaries = {}
    for p in sorted(glob.glob(os.path.join(results, "**", "summary.json"), recursive=True)):
        with open(p) as f:
            summaries[p] = json.load(f)
    # Sweep summaries have another schema; an experiment's summary inside another's folder is one of the
    # parts experiments.assemble merged into it (a call made with --arms), already counted there.
    paths = [p for p, s in summaries.items() if "experiment" in s]
    paths = [p for p in paths if not any(os.path.dirname(p).startswith(os.path.dirname(q) + os.sep) for q in paths)]
    on_cpu = [p for p in paths if summaries[p].get("device", "cpu") == "cpu"]
    if not smoke:
        paths = [p for p in paths if p not in on_cpu]
    head = ["# Results", "",
            "Generated by `python -m experiments.report` from the `summary.json` files under "
            f"`{results}/`; each section names the command that regenerates its numbers. Returns are "
            "deterministic (no adversary, no exploration noise); each cell is the mean over seeds with a 95% "
            "bootstrap interval over seeds, after averaging each seed's episodes. A verdict on the paper's "
            "claims is given only where the DDPG baseline learned (its nominal return above the domain's bar in "
            "`experiments/report.py`).", ""]
    if on_cpu and not smoke:
        head += [f"{len(on_cpu)} summaries trained on a CPU are left out: CPU runs are smoke tests, not evidence.", ""]
    fair = [p for p in paths if summaries[p]["experiment"].startswith("fair/")]
    head += ["## The fair comparison at a glance", "",
             "`experiments.fair`: DDPG and domain-randomised DDPG on DDPG's tuned schedule (`experiments."
             "ddpg_schedule`), NR (alpha 0.1, N 1, OU) and PR (alpha 0.1, N 10, parameter noise) as in the paper, "
             "each beside its twin at alpha 0 on the same schedule; mass-grid means with 95% bootstrap intervals "
             "over seeds, and P(PR > X): the probability that a PR run beats a run of X at the same mass, "
             "averaged over the mass grid, with its stratified bootstrap interval. Budget rule per domain: at "
             "least 5M env steps per member, and until the tuned DDPG's nominal return has stopped rising (the "
             "\"budget rule\" column; each section gives its numbers). The last column is each section's check of "
             "P(PR > DDPG tuned) against the side the paper reports, given only where the tuned DDPG learned.", ""]
    head += fair_overview([summaries[p] for p in fair]) + [""]
    if fair:
        folder = os.path.commonpath([os.path.dirname(os.path.dirname(p)) for p in fair])
        head += mass_panels([summaries[p] for p in fair], folder, out)
    if not paths:
        head.append("No experiment has been run yet.")
    elif any(summaries[p]["experiment"].startswith("domains") for p in paths):
        head += ["## The paper's three arms at a glance (earlier runs)", "",
                 "Mass-grid mean return per arm (DDPG with parameter noise, NR alpha 0.1 N 1 with OU noise, PR "
                 "alpha 0.1 N 10 with parameter noise), from every `experiments.domains` summary below; a short "
                 "budget ranks nothing about trained policies.", ""]
        head += domains_overview([summaries[p] for p in paths]) + [""]
    baselines = {(summaries[p]["env"], summaries[p]["total_steps"]): summaries[p] for p in fair}
    text = "\n".join(head) + "\n" + "\n".join(section(p, out, baselines) for p in paths)
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, out)
    return text


def main(argv=None) -> int:
    p = experiment_parser("python -m experiments.report", __doc__)
    p.add_argument("--results", default="results")
    p.add_argument("--out", default="RESULTS.md")
    p.add_argument("--smoke", action="store_true", help="also report the summaries trained on a CPU")
    args = p.parse_args(argv)
    if not os.path.isdir(args.results):
        print(f"error: results folder {args.results!r} does not exist", file=sys.stderr)
        return 2
    build(args.results, args.out, args.smoke)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
