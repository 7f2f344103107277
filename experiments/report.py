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

import argparse
import glob
import json
import os
import sys

from experiments.common import description

COLUMNS = (("nominal", "nominal (m=1)"), ("mass_mean", "mass-grid mean"), ("mass_worst", "mass-grid worst"),
           ("noise_mean", "noise-grid mean"), ("noise_worst", "noise-grid worst"))
FIGURES = ("alpha_ablation.png", "eval_mass.png", "eval_noise.png", "eval_mass_noise.png")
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
    above = pr["mass_mean"]["mean"] > ddpg["mass_mean"]["mean"]
    separated = _apart(pr["mass_mean"], ddpg["mass_mean"])
    claim = PAPER_PR_ABOVE_BASELINE.get(summary["env"], True)
    if not baseline_learned(summary):
        verdict = NOT_LEARNED
    elif not separated:  # overlapping intervals neither confirm nor contradict a direction
        verdict = "is inconclusive against"
    else:
        verdict = "agrees with" if above == claim else "**disagrees** with"
    return above, separated, claim, verdict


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


def domains_overview(summaries: list) -> list:
    """Lines of RESULTS.md's first table: one row per domain of the paper's Fig. 2, with each
    ``domains`` summary run for it (budget, device, the arms' mass-grid means, the paper check), and
    "not run yet" for a domain with none, so that what is missing is as plain as what is there."""
    from arjax.config import ENVS
    rows = ["| domain | budget | device | DDPG | NR | PR | PR against DDPG (mass-grid mean) |",
            "|---|---|---|---:|---:|---:|---|"]
    for env in ENVS:
        runs = [s for s in summaries if s.get("experiment", "").startswith("domains") and s["env"] == env]
        if not runs:
            rows.append(f"| {env} | not run yet | | | | | |")
        for s in sorted(runs, key=lambda s: s["total_steps"]):
            means = {label.split(" ", 1)[0]: a.get("mass_mean") for label, a in s["arms"].items()}
            found = pr_against_baseline(s)
            missing = [m for m in ("DDPG", "PR") if m not in means]
            check = f"no {' or '.join(missing)} arm at this budget" if missing else ""
            if found is not None:
                above, separated, claim, verdict = found
                check = (f"{'above' if above else 'below'} (intervals {'apart' if separated else 'overlap'}): "
                         + (NOT_LEARNED if verdict == NOT_LEARNED else
                            f"{verdict.removeprefix('is ')} the paper's {'above' if claim else 'below'}"))
            rows.append(f"| {env} | {s['total_steps']:,} steps x {len(s['seeds'])} seeds{updates_note(s)} | "
                        f"{s.get('device', '?')} | "
                        + " | ".join(cell(means[m]) if m in means else "not run" for m in ("DDPG", "NR", "PR"))
                        + f" | {check} |")
    return rows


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
    mass-grid mean (nominal where there is no grid), and whether it sits where the paper's optimum does."""
    if summary.get("experiment") != "hopper_ablation":
        return []
    groups = {}
    for label, a in summary["arms"].items():
        if label.startswith("PR") and " a=" in label:
            groups.setdefault(label.rsplit(" a=", 1)[0], []).append(a)
    lines = []
    lo, hi = PAPER_PR_BEST_ALPHAS
    inside = lambda a: lo - 1e-9 <= a["alpha"] <= hi + 1e-9
    for group, arms in groups.items():
        key = "mass_mean" if all("mass_mean" in a for a in arms) else "nominal"
        best = max(arms, key=lambda a: a[key]["mean"])
        rivals = [a for a in arms if inside(a) != inside(best)]  # the alphas on the other side of the range
        beaten = [a for a in rivals if _apart(best[key], a[key])]
        if inside(best):
            verdict = "agrees with" if beaten else "is inconclusive against"
        else:
            verdict = "**disagrees** with" if rivals and len(beaten) == len(rivals) else "is inconclusive against"
        others = ", ".join(f"{a['alpha']:g}" for a in beaten) or "none"
        where = "outside" if inside(best) else "inside"
        lines.append(f"{group}: the best {dict(COLUMNS)[key]} is at alpha {best['alpha']:g} ({cell(best[key])}); "
                     f"its interval is apart from those of alpha {others} {where} [{lo:g}, {hi:g}]. At this "
                     f"training budget, this {verdict} the paper, which finds PR's optimum in [{lo:g}, {hi:g}] "
                     f"on Hopper.")
    return lines


def section(path: str, root: str) -> str:
    with open(path) as f:
        s = json.load(f)
    folder = os.path.dirname(path)
    rel = os.path.relpath(folder, os.path.dirname(os.path.abspath(root)) or ".")
    # The budget and the card are in the heading: one domain can have a CPU section and a GPU one.
    lines = [f"## {s['experiment']} ({s['env']}), {s['total_steps']:,} env steps, {s.get('device', 'unknown')}", "",
             f"`{s['command']}`: {len(s['seeds'])} seeds, {s['total_steps']:,} env steps per run{updates_note(s)}, "
             f"{s.get('preset_num_envs', '?')} envs, device {s.get('device', 'unknown')}; grids "
             f"{', '.join(f'{g} ({n} episodes per point)' for g, n in s['episodes'].items())}. "
             f"Source: `{os.path.relpath(path, os.path.dirname(os.path.abspath(root)) or '.')}`.", ""]
    if s.get("note"):  # how a summary came about where its command alone does not say (a partial run)
        lines += [s["note"], ""]
    present = [(k, name) for k, name in COLUMNS if any(k in a for a in s["arms"].values())]
    lines.append("| arm | final training eval | " + " | ".join(name for _, name in present) + " |")
    lines.append("|---|---:|" + "---:|" * len(present))
    for label, a in s["arms"].items():
        finals = [x for x in a["final_train_eval"] if x == x]
        final = f"{sum(finals) / len(finals):.0f}" if finals else ""
        lines.append(f"| {label} | {final} | " + " | ".join(cell(a.get(k)) for k, _ in present) + " |")
    checks = [c for c in [paper_check(s)] + deeper_checks(s) + ablation_checks(s) if c]
    if checks:
        lines += [""] + [f"- {c}" if len(checks) > 1 else c for c in checks]
    figures = [f for f in FIGURES if os.path.exists(os.path.join(folder, f))]
    if figures:
        lines.append("")
        lines += [f"![{f}]({rel}/{f})" for f in figures]
    return "\n".join(lines) + "\n"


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
    if not paths:
        head.append("No experiment has been run yet.")
    else:
        head += ["## The seven domains at a glance", "",
                 "Mass-grid mean return per arm (DDPG with parameter noise, NR alpha 0.1 N 1 with OU noise, PR "
                 "alpha 0.1 N 10 with parameter noise), from every `experiments.domains` summary below; a short "
                 "budget ranks nothing about trained policies.", ""]
        head += domains_overview([summaries[p] for p in paths]) + [""]
    text = "\n".join(head) + "\n" + "\n".join(section(p, out) for p in paths)
    tmp = out + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, out)
    return text


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.report", description=description(__doc__))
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
