"""Run configuration: one frozen dataclass, two presets, and validation that runs before any compile.

Every field is a plain Python value so that the config round-trips through JSON (``config.json`` in a
run folder) and hashes stably (checkpoints refuse to load under a different config).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from typing import Optional, Tuple

# The paper's seven domains, which the experiments and RESULTS.md cover.
ENVS = ("hopper", "walker2d", "halfcheetah", "ant", "humanoid", "inverted_pendulum", "swimmer")
# Every env of brax's registry (brax 0.14.2) with a physical system to scale: its test env "fast" has none.
# A test checks this list against the installed brax's registry.
BRAX_ENVS = ENVS + ("humanoidstandup", "inverted_double_pendulum", "pusher", "reacher")
# MuJoCo Playground envs (arjax.playground) are named with this prefix: playground:CartpoleBalance.
PLAYGROUND_PREFIX = "playground:"
BACKENDS = ("mjx", "generalized", "positional", "spring")
# brax's swimmer is written against the generalized pipeline only; the others default to MJX.
DEFAULT_BACKEND = {name: ("generalized" if name == "swimmer" else "mjx") for name in BRAX_ENVS}
METHODS = ("pr", "nr", "baseline")
# The learner under either criterion: the paper's DDPG, or TD3 (Fujimoto et al. 2018), beyond the paper.
BACKBONES = ("ddpg", "td3")
# How a round's updates are ordered: Algorithm 1's chain of N + 1 policy/critic pairs, or one simultaneous
# step of the three networks from the round's starting parameters (beyond the paper: docs/training.md).
UPDATE_ORDERS = ("sequential", "simultaneous")
EXPLORATIONS = ("none", "ou", "param")
# Domain-randomised DDPG, the rival the paper lacks, re-draws each env's relative mass from U(0.5, 2).
DOMAIN_RANDOMISATION = (0.5, 2.0)


MAX_TOTAL_STEPS = 10**12


class ConfigError(ValueError):
    """A bad configuration value. The message names the field and the allowed range."""


@dataclasses.dataclass(frozen=True)
class Config:
    # --- environment
    env: str = "hopper"
    backend: str = ""  # "" picks DEFAULT_BACKEND[env]
    episode_length: int = 1000
    num_envs: int = 1024
    mass_scale: float = 1.0  # relative mass of every body during training
    mass_range: Optional[Tuple[float, float]] = None  # domain randomisation: m ~ U(lo, hi) at each reset
    train_action_noise_prob: float = 0.0  # w.p. p the executed action is replaced by U(-1, 1)
    ls_iterations: Optional[int] = None  # opt-in: override the MJX line-search iterations (changes physics)
    # --- the action-robust criterion (paper, Section 3-4)
    method: str = "pr"  # pr | nr | baseline (DDPG, adversary never built)
    alpha: float = 0.1
    ratio: int = 10  # N: actor updates per adversary update (Algorithm 1)
    flipped: bool = False  # N adversary updates per actor update (the paper's MaxMin experiment)
    off_policy: bool = False  # act with the actor alone, learn the robust criterion (Section 6.3)
    freeze_actor: bool = False  # best-response evaluation: only the adversary and the critic learn
    # --- the learner (arjax.train): "ddpg" is Algorithm 1; "td3" adds twin critics whose minimum bootstraps
    # the criterion's target, smoothed target actions, and policy_delay critic updates per policy update
    backbone: str = "ddpg"
    policy_delay: int = 2  # td3 only
    target_noise: float = 0.2  # td3 only: std of the Gaussian added to the target policies' actions
    target_noise_clip: float = 0.5  # td3 only: that noise is clipped to +-this
    update_order: str = "sequential"  # or "simultaneous": one step per round for each network (ddpg only)
    # A categorical (C51) critic, beyond the paper, as FastTD3's: 0 keeps the scalar critic; else the return
    # distribution on critic_atoms atoms evenly spaced over [critic_v_min, critic_v_max], which must hold
    # the discounted returns (a Hopper step earns about 1-4, so its Q stays within about 0-400 at gamma 0.99).
    critic_atoms: int = 0
    critic_v_min: float = -1000.0
    critic_v_max: float = 1000.0
    # --- exploration
    exploration: str = "param"
    ou_theta: float = 0.15
    ou_sigma: float = 0.2
    ou_dt: float = 1e-2
    param_sigma: float = 0.2  # initial parameter-noise std
    param_desired_sigma: float = 0.2  # target std of the action-space distance
    param_adapt: float = 1.01
    param_interval: int = 50  # vectorised env steps between fresh perturbation draws
    # Critic updates between sigma adaptations: Plappert et al. adapt every 50 training steps. Counting
    # updates, not vectorised steps, keeps that rate with thousands of envs (a `fast` PR step makes 88).
    param_adapt_every: int = 50
    param_groups: int = 1  # independent perturbations, each shared by num_envs / param_groups envs
    noisy_adversary: bool = False  # under param noise, let the perturbed adversary act too
    # --- networks and optimisation
    hidden: Tuple[int, ...] = (64, 64)  # the actor's and the adversary's (and the critic's, unless critic_hidden)
    critic_hidden: Optional[Tuple[int, ...]] = None
    activation: str = "tanh"
    critic_layer_norm: bool = True
    actor_lr: float = 1e-4
    adversary_lr: float = 1e-4
    critic_lr: float = 1e-3
    critic_weight_decay: float = 1e-2
    gamma: float = 0.99
    tau: float = 0.01
    batch_size: int = 64
    replay_capacity: int = 1_000_000
    rounds_per_step: int = 1  # update rounds (N major + 1 minor update) per vectorised env step
    obs_norm: bool = True
    obs_clip: float = 10.0
    # --- schedule of the run
    total_steps: int = 1_000_000  # env steps summed over all envs
    steps_per_epoch: int = 100  # vectorised env steps per compiled epoch
    learning_starts: int = 10_000  # env steps of uniform-random acting before the first update
    eval_every: int = 1  # epochs between evaluations (0: never during training)
    eval_envs: int = 16
    # Evaluate inside training: eval_envs extra envs ride in the training batch, acting with a snapshot of
    # the deterministic actor at nominal mass, one episode per window of episode_length vectorised steps
    # (then a new snapshot). MJX steps a batch of 1024 in about the time of 64, so the probes cost a few
    # percent, where a separate 1000-step evaluation costs ~10 s and its own compile. eval_every is unused
    # then; the separate evaluator still runs once, on the final policy. Opt-in until timed on a GPU.
    eval_inline: bool = False
    checkpoint_every: int = 10  # epochs between checkpoints (0: only at the end)
    seed: int = 0

    # ------------------------------------------------------------------ derived values
    @property
    def resolved_backend(self) -> str:
        return self.backend or DEFAULT_BACKEND.get(self.env, "mjx")

    @property
    def uses_adversary(self) -> bool:
        return self.method != "baseline"

    @property
    def critic_widths(self) -> Tuple[int, ...]:
        return self.critic_hidden or self.hidden

    @property
    def critic_updates_per_policy_update(self) -> int:
        return self.policy_delay if self.backbone == "td3" else 1

    @property
    def epochs(self) -> int:
        per_epoch = self.num_envs * self.steps_per_epoch
        return max(1, -(-max(self.total_steps - self.prefill_steps * self.num_envs, 0) // per_epoch))

    @property
    def critic_updates(self) -> int:
        """Critic updates a run makes (the metrics' ``grad_steps`` at its end): one per update of the actor or
        adversary, so N + 1 per round for AR-DDPG, 1 for DDPG. Printed before training because it, more than
        the env steps, says whether a budget can learn (1M steps of the fast preset are 8,000 DDPG updates).
        The td3 backbone makes ``policy_delay`` critic updates per policy update; a simultaneous round makes one."""
        return self.epochs * self.steps_per_epoch * self.critic_updates_per_step

    @property
    def critic_updates_per_step(self) -> int:
        """Critic updates per vectorised env step once the prefill is over."""
        per_round = (1 if self.method == "baseline" or self.update_order == "simultaneous" else self.ratio + 1
                     ) * self.critic_updates_per_policy_update
        return self.rounds_per_step * per_round

    def critic_updates_at(self, env_steps: int) -> int:
        """Critic updates made by the time the training envs have taken ``env_steps`` env steps: none in the
        prefill, then ``critic_updates_per_step`` per vectorised step. An inline evaluation's row is written
        a window after its snapshot, so its ``grad_steps`` are not its policy's; this count at its
        ``eval/env_steps`` is."""
        return max(0, env_steps // self.num_envs - self.prefill_steps) * self.critic_updates_per_step

    @property
    def prefill_steps(self) -> int:
        """Vectorised steps of random acting that fill the buffer before learning."""
        needed = max(self.learning_starts, self.batch_size)
        return -(-needed // self.num_envs)

    def replace(self, **changes) -> "Config":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "Config":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"config: unknown field(s) {unknown}")
        data = dict(data)
        for name in ("hidden", "critic_hidden", "mass_range"):
            if data.get(name) is not None:
                data[name] = tuple(data[name])
        return cls(**data)

    def digest(self) -> str:
        """Stable hash of the fields that shape the train state (used to refuse foreign checkpoints)."""
        shape_fields = {k: v for k, v in self.to_dict().items()
                        if k not in ("total_steps", "eval_every", "checkpoint_every")
                        and (k not in ("eval_envs", "eval_inline") or self.eval_inline)
                        and not (k in _LEARNER_FIELDS and v == _LEARNER_FIELDS[k])}
        return hashlib.sha256(json.dumps(shape_fields, sort_keys=True).encode()).hexdigest()[:16]


# Fields added with the td3 backbone and later, left out of the digest at these defaults so that the runs and
# checkpoints written before them keep their digests.
_LEARNER_FIELDS = {"backbone": "ddpg", "policy_delay": 2, "target_noise": 0.2, "target_noise_clip": 0.5,
                   "critic_hidden": None, "update_order": "sequential", "critic_atoms": 0, "critic_v_min": -1000.0,
                   "critic_v_max": 1000.0}


def _require(cond: bool, field: str, allowed: str, value) -> None:
    if not cond:
        raise ConfigError(f"{field}={value!r} is out of range: {field} must be {allowed}")


def validate(c: Config) -> Config:
    """Raise ConfigError naming the first bad field. Nothing here compiles or touches a device; only a
    MuJoCo Playground env's name is looked up, in the registry of the installed package."""
    if c.env.startswith(PLAYGROUND_PREFIX):
        from arjax.playground import name_error
        problem = name_error(c.env)
        if problem:
            raise ConfigError(f"env={c.env!r}: {problem}")
        _require(c.backend in ("", "mjx"), "backend", "'mjx' for a Playground env (it runs on MJX only)", c.backend)
    else:
        _require(c.env in BRAX_ENVS, "env", f"one of {', '.join(BRAX_ENVS)}, or {PLAYGROUND_PREFIX}<name> for "
                 "a MuJoCo Playground env", c.env)
    _require(c.backend in ("",) + BACKENDS, "backend", f"one of {', '.join(BACKENDS)}", c.backend)
    if c.env == "swimmer":
        _require(c.resolved_backend == "generalized", "backend",
                 "'generalized' for swimmer (brax's swimmer supports only that pipeline)", c.backend)
    _require(c.backbone in BACKBONES, "backbone", f"one of {', '.join(BACKBONES)}", c.backbone)
    _require(isinstance(c.policy_delay, int) and c.policy_delay >= 1, "policy_delay", "an integer >= 1",
             c.policy_delay)
    _require(c.update_order in UPDATE_ORDERS, "update_order", f"one of {', '.join(UPDATE_ORDERS)}", c.update_order)
    _require(c.update_order == "sequential" or c.backbone == "ddpg", "update_order",
             "'sequential' under backbone='td3' (its delayed updates are an order of their own)", c.update_order)
    _require(isinstance(c.critic_atoms, int) and (c.critic_atoms == 0 or c.critic_atoms >= 2), "critic_atoms",
             "0 (a scalar critic) or an integer >= 2", c.critic_atoms)
    _require(c.critic_v_min < c.critic_v_max, "critic_v_min/critic_v_max", "v_min < v_max",
             (c.critic_v_min, c.critic_v_max))
    _require(c.target_noise >= 0, "target_noise", ">= 0", c.target_noise)
    _require(c.target_noise_clip >= 0, "target_noise_clip", ">= 0", c.target_noise_clip)
    _require(c.method in METHODS, "method", f"one of {', '.join(METHODS)}", c.method)
    _require(c.exploration in EXPLORATIONS, "exploration", f"one of {', '.join(EXPLORATIONS)}", c.exploration)
    _require(isinstance(c.alpha, (int, float)) and 0.0 <= c.alpha <= 1.0, "alpha", "in [0, 1]", c.alpha)
    _require(isinstance(c.ratio, int) and c.ratio >= 1, "ratio", "an integer >= 1", c.ratio)
    _require(c.num_envs >= 1, "num_envs", ">= 1", c.num_envs)
    _require(c.episode_length >= 1, "episode_length", ">= 1", c.episode_length)
    _require(c.mass_scale > 0, "mass_scale", "> 0", c.mass_scale)
    if c.mass_range is not None:
        lo, hi = c.mass_range
        _require(0 < lo <= hi, "mass_range", "a pair 0 < lo <= hi", c.mass_range)
    _require(0.0 <= c.train_action_noise_prob <= 1.0, "train_action_noise_prob", "in [0, 1]",
             c.train_action_noise_prob)
    if c.ls_iterations is not None:
        _require(c.ls_iterations >= 1, "ls_iterations", ">= 1 (or None)", c.ls_iterations)
    _require(c.ou_theta > 0 and c.ou_sigma >= 0 and c.ou_dt > 0, "ou_theta/ou_sigma/ou_dt",
             "theta > 0, sigma >= 0, dt > 0", (c.ou_theta, c.ou_sigma, c.ou_dt))
    _require(c.param_sigma > 0, "param_sigma", "> 0", c.param_sigma)
    _require(c.param_desired_sigma > 0, "param_desired_sigma", "> 0", c.param_desired_sigma)
    _require(c.param_adapt > 1.0, "param_adapt", "> 1", c.param_adapt)
    _require(c.param_interval >= 1, "param_interval", ">= 1", c.param_interval)
    _require(c.param_adapt_every >= 1, "param_adapt_every", ">= 1", c.param_adapt_every)
    _require(c.param_groups >= 1 and c.num_envs % c.param_groups == 0, "param_groups",
             f"a divisor of num_envs={c.num_envs}", c.param_groups)
    _require(len(c.hidden) >= 1 and all(h >= 1 for h in c.hidden), "hidden", "a non-empty tuple of widths >= 1",
             c.hidden)
    if c.critic_hidden is not None:
        _require(len(c.critic_hidden) >= 1 and all(h >= 1 for h in c.critic_hidden), "critic_hidden",
                 "a non-empty tuple of widths >= 1 (or None: the actor's)", c.critic_hidden)
    _require(c.activation in ("tanh", "relu", "elu", "silu"), "activation", "one of tanh, relu, elu, silu",
             c.activation)
    for name in ("actor_lr", "adversary_lr", "critic_lr"):
        _require(getattr(c, name) > 0, name, "> 0", getattr(c, name))
    _require(c.critic_weight_decay >= 0, "critic_weight_decay", ">= 0", c.critic_weight_decay)
    _require(0.0 <= c.gamma < 1.0, "gamma", "in [0, 1)", c.gamma)
    _require(0.0 < c.tau <= 1.0, "tau", "in (0, 1]", c.tau)
    _require(c.batch_size >= 1, "batch_size", ">= 1", c.batch_size)
    _require(c.replay_capacity >= c.num_envs, "replay_capacity", f">= num_envs={c.num_envs}", c.replay_capacity)
    _require(c.batch_size <= c.replay_capacity, "batch_size", f"<= replay_capacity={c.replay_capacity}",
             c.batch_size)
    _require(c.rounds_per_step >= 1, "rounds_per_step", ">= 1", c.rounds_per_step)
    _require(c.obs_clip > 0, "obs_clip", "> 0", c.obs_clip)
    # A trillion env steps is months of training on one GPU; a larger value is a typo, not a plan.
    _require(1 <= c.total_steps <= MAX_TOTAL_STEPS, "total_steps", f"in [1, {MAX_TOTAL_STEPS:.0e}]", c.total_steps)
    _require(c.steps_per_epoch >= 1, "steps_per_epoch", ">= 1", c.steps_per_epoch)
    _require(c.learning_starts >= 0, "learning_starts", ">= 0", c.learning_starts)
    _require(c.eval_every >= 0, "eval_every", ">= 0", c.eval_every)
    _require(c.eval_envs >= 1, "eval_envs", ">= 1", c.eval_envs)
    _require(c.checkpoint_every >= 0, "checkpoint_every", ">= 0", c.checkpoint_every)
    _require(c.seed >= 0, "seed", ">= 0", c.seed)
    return c


# The published code's settings (its DDPG defaults; the paper's Section 6 trains DDPG with them). It ran one
# environment; num_envs stays overridable.
PAPER = Config(num_envs=1, batch_size=64, hidden=(64, 64), activation="tanh", steps_per_epoch=1000,
               learning_starts=1000, rounds_per_step=1, eval_envs=10)

# Tuned for thousands of envs on one GPU. A separate evaluation is a sequential 1000-step scan, several
# epochs' worth of wall time, hence every 10th epoch. With 1024 envs each vectorised step yields 1024
# transitions, so the paper's batch of 64 would see each sample a fraction of a time: a 1024 batch and
# wider ReLU nets with 3e-4 learning rates. Hopper learns per gradient update rather than per env step, so
# 8 update rounds per step. An epoch adds 102,400 transitions, so the replay holds 4M rows: the paper's 1M
# would keep only the last ten epochs. docs/benchmarks-log.md records the runs behind each choice.
FAST = Config(num_envs=1024, batch_size=1024, hidden=(256, 256), activation="relu", actor_lr=3e-4,
              adversary_lr=3e-4, critic_lr=3e-4, critic_weight_decay=0.0, tau=0.005, rounds_per_step=8,
              steps_per_epoch=100, learning_starts=20_000, total_steps=20_000_000, eval_envs=64,
              param_groups=16, eval_every=10, replay_capacity=4_000_000)

# A CPU-sized variant of FAST: MJX Hopper runs ~2k steps/s on 2 cores. Its 200k steps never fill 1M rows.
CPU = FAST.replace(num_envs=32, rounds_per_step=1, batch_size=256, hidden=(64, 64), steps_per_epoch=50, learning_starts=2000,
                   total_steps=200_000, eval_envs=8, param_groups=4, replay_capacity=1_000_000)

PRESETS = {"paper": PAPER, "fast": FAST, "cpu": CPU}
