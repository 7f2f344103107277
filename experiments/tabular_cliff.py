"""Robust policies on a cliff gridworld under PR and NR, for alpha in {0, 0.05, 0.1, 0.2, 0.3}.

    python experiments/tabular_cliff.py [--out results/tabular_cliff]

Writes cliff.png (value heatmaps with the greedy agent's arrows and its path from the start, one
column per alpha, PR on top and NR below) and cliff.json (values, policies, path rows, and the path's
mean distance from the cliff row, which grows with alpha as the robust agent keeps its distance).

NR needs a continuous action: each of the four moves is a unit vector u, the executed action is
(1 - alpha) u_agent + alpha u_adversary, and a mixed vector moves along +-x or +-y with probability
proportional to its components' magnitudes (the zero vector stays put).
"""

from __future__ import annotations

import json
import os

import jax.numpy as jnp
import numpy as np

from arjax import tabular
from experiments.common import experiment_parser

ALPHAS = (0.0, 0.05, 0.1, 0.2, 0.3)
HEIGHT, WIDTH, GAMMA = 4, 8, 0.95
ARROWS = {0: (0, 0.35), 1: (0, -0.35), 2: (-0.35, 0), 3: (0.35, 0)}  # up, down, left, right (plot dx, dy)
MOVE_VECTORS = np.array([[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]])  # (x, y) of up, down, left, right


def nr_model(P, r):
    """r_fn(s, u), P_fn(s, u) for a continuous 2-D action u, built from the four-move tables."""
    P, r = jnp.asarray(P), jnp.asarray(r)
    n_states = P.shape[0]

    def weights(u):
        ux, uy = u[0], u[1]
        total = jnp.abs(ux) + jnp.abs(uy)
        safe = jnp.where(total > 0, total, 1.0)
        w = jnp.stack([jnp.maximum(uy, 0), jnp.maximum(-uy, 0), jnp.maximum(-ux, 0), jnp.maximum(ux, 0)]) / safe
        return w, total > 0

    def P_fn(s, u):
        w, moves = weights(u)
        return jnp.where(moves, w @ P[s], jnp.eye(n_states)[s])

    def r_fn(s, u):
        w, moves = weights(u)
        return jnp.where(moves, w @ r[s], r[s, 0] * 0 - 0.1)

    return r_fn, P_fn


def greedy_path(P, agent, start, goal, steps=40):
    """Most likely path of the agent alone from the start (argmax action, argmax next state)."""
    s, path = start, [start]
    for _ in range(steps):
        if s == goal:
            break
        a = int(np.argmax(agent[s]))
        s = int(np.argmax(P[s, a]))
        path.append(s)
    return path


def main(argv=None):
    p = experiment_parser("python -m experiments.tabular_cliff", __doc__)
    p.add_argument("--out", default="results/tabular_cliff")
    p.add_argument("--slip", type=float, default=0.0)
    args = p.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    P, r, start, cells = tabular.cliff_gridworld(HEIGHT, WIDTH, slip=args.slip)
    goal = HEIGHT * WIDTH - 1
    r_fn, P_fn = nr_model(P, r)
    results = {"gamma": GAMMA, "height": HEIGHT, "width": WIDTH, "slip": args.slip, "pr": {}, "nr": {}}
    for alpha in ALPHAS:
        pr = tabular.pr_policy_iteration(P, r, GAMMA, alpha, eta=1.0, iters=60)
        v_star = tabular.pr_value_iteration(P, r, GAMMA, alpha)
        assert np.allclose(pr.value, v_star, atol=1e-6), "PR-PI did not reach the PR fixed point"
        nr = tabular.nr_policy_iteration(r_fn, P_fn, HEIGHT * WIDTH, MOVE_VECTORS, GAMMA, alpha, iters=40)
        for name, res in (("pr", pr), ("nr", nr)):
            path = greedy_path(P, res.agent, start, goal)
            rows = [cells[s][0] for s in path]
            results[name][str(alpha)] = {
                "value": res.value.tolist(), "start_value": float(res.value[start]),
                "agent": res.agent.tolist(), "path": path,
                "path_mean_distance_from_cliff": float(np.mean([HEIGHT - 1 - row for row in rows])),
            }
        print(f"alpha {alpha:4.2f}: start value PR {pr.value[start]:7.3f}  NR {nr.value[start]:7.3f}  "
              f"path distance from cliff PR {results['pr'][str(alpha)]['path_mean_distance_from_cliff']:.2f}  "
              f"NR {results['nr'][str(alpha)]['path_mean_distance_from_cliff']:.2f}")
    with open(os.path.join(args.out, "cliff.json.tmp"), "w") as f:
        json.dump(results, f)
    os.replace(os.path.join(args.out, "cliff.json.tmp"), os.path.join(args.out, "cliff.json"))
    plot(results, os.path.join(args.out, "cliff.png"))
    print(f"wrote {args.out}/cliff.json and cliff.png")


def plot(results, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(2, len(ALPHAS), figsize=(3.2 * len(ALPHAS), 4.6))
    for row, name in enumerate(("pr", "nr")):
        for col, alpha in enumerate(ALPHAS):
            ax = axes[row, col]
            res = results[name][str(alpha)]
            v = np.array(res["value"]).reshape(HEIGHT, WIDTH)
            ax.imshow(v, cmap="viridis")
            agent = np.array(res["agent"])
            for s in range(HEIGHT * WIDTH):
                y, x = divmod(s, WIDTH)
                if y == HEIGHT - 1 and 0 < x < WIDTH - 1:
                    ax.add_patch(plt.Rectangle((x - 0.5, y - 0.5), 1, 1, color="black"))
                    continue
                dx, dy = ARROWS[int(np.argmax(agent[s]))]
                ax.arrow(x - dx / 2, y + dy / 2, dx, -dy, head_width=0.15, color="white", lw=0.8)
            ys, xs = zip(*[divmod(s, WIDTH) for s in res["path"]])
            ax.plot(xs, ys, color="red", lw=2)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name.upper()} alpha={alpha}  v(start)={res['start_value']:.2f}", fontsize=8)
    fig.suptitle("Cliff gridworld: robust value and greedy agent (red: its path; black: the cliff)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
