"""AR-DDPG (the paper's Algorithm 1) as pure functions over a TrainState.

Layers, top-down:  run (host loop: log, evaluate, checkpoint)  ->  epoch (one lax.scan of env steps)
->  env_step (act, step all envs, insert, then ``rounds_per_step`` update rounds)  ->  update round
(N major updates, 1 minor update, then the target networks)  ->  actor / adversary / critic updates.

One update round, as in Algorithm 1: N times {sample a batch; update the actor; update the critic},
then {sample a batch; update the adversary; update the critic}, then Polyak-average the three target
networks. An env step draws all its rounds' batches together before the updates (the buffer does not
change in between): the same batches, fewer kernels in the chain of sequential updates. For the same
reason a round computes the critic targets of all its N + 1 batches in one pass before its updates: the
target networks they use move only at the round's end. ``flipped``
swaps the roles (N adversary updates per actor update: the paper's MaxMin). ``update_order='simultaneous'``
(beyond the paper) replaces the round's chain by one step of each network from the round's starting
parameters, on the mean gradient of its batches: a chain of 1 instead of N + 1.
``method='baseline'`` is DDPG: each round is one actor and one critic update, and the adversary is
never consulted. ``alpha``, the three learning rates and N live in the TrainState, and with
``mass_range_varies`` the domain randomisation's mass range too, so a population of states that differ in
them can be vmapped (arjax.sweep); with ``criterion_varies`` the criterion (PR or NR) too, and with
``exploration_varies`` the exploration (none, OU or parameter noise), each a member's own data picking what
it computes, so one program trains PR and NR members of several explorations. With
``ratio_varies`` the round scans ``config.ratio`` major updates and a state whose N is smaller keeps
its networks, optimiser states and update count through the rest: the same updates as a run of its own
N, at the cost of the largest N's chain for every member.
"""

from __future__ import annotations

if __name__ == "__main__":
    # ``python -m arjax.train`` is arjax.runner's CLI, and runner imports this module as arjax.train:
    # handing over before any definition keeps one copy of the trainer in the process, not two.
    import sys

    from arjax.runner import main

    sys.exit(main())

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from arjax import exploration, normalizer, replay, robust
from arjax.config import EXPLORATIONS, Config
from arjax.envs import VecEnv, make_vec_env, perturb_action
from arjax.grid import make_batch_return
from arjax.networks import networks_of, soft_update


class Transition(NamedTuple):
    obs: jnp.ndarray
    action: jnp.ndarray
    reward: jnp.ndarray
    next_obs: jnp.ndarray
    discount: jnp.ndarray  # 0 where the MDP terminated, 1 otherwise (time-limit truncation bootstraps)


class Probe(NamedTuple):
    """Inline evaluation (``Config.eval_inline``): the eval envs riding in the training batch. They act with a
    snapshot of the deterministic actor and normaliser, at nominal mass, one episode per window of
    ``episode_length`` vectorised steps: the reference episode of ``grid.make_episode_return`` from each
    probe env's initial state. When a window closes its returns are kept and a new snapshot is taken."""
    actor: Any  # the snapshot acting in the current window
    obs_stats: normalizer.RunningStats
    started_at: jnp.ndarray  # training env steps when the snapshot was taken (the window's start)
    alive: jnp.ndarray  # (eval_envs,) the episode has not ended yet
    total: jnp.ndarray  # (eval_envs,) its return so far
    windows: jnp.ndarray  # windows closed so far
    last_returns: jnp.ndarray  # (eval_envs,) returns of the last closed window
    last_started_at: jnp.ndarray  # and the training env steps of its snapshot


class LearningRates(NamedTuple):
    """Adam step sizes, traced (not baked into the optimiser) so that a sweep can vmap over them."""
    actor: jnp.ndarray
    adversary: jnp.ndarray
    critic: jnp.ndarray


# The mass range a member without domain randomisation carries under make_trainer's mass_range_varies: hi = 0,
# which envs.make_vec_env's step reads as "keep every mass", since a valid range has lo > 0.
NO_MASS_RANGE = (0.0, 0.0)


class TrainState(NamedTuple):
    actor: Any
    adversary: Any
    critic: Any
    actor_target: Any
    adversary_target: Any
    critic_target: Any
    actor_opt: Any
    adversary_opt: Any
    critic_opt: Any
    obs_stats: normalizer.RunningStats
    buffer: replay.ReplayBuffer
    env: Any  # envs.EnvState
    ou: jnp.ndarray  # (num_envs, action_size) OU processes (zeros unless exploration='ou')
    actor_noise: exploration.ParamNoise
    adversary_noise: exploration.ParamNoise
    alpha: jnp.ndarray  # scalar, traced so that sweeps can vmap over it
    key: jnp.ndarray
    env_steps: jnp.ndarray  # env steps so far, summed over envs
    grad_steps: jnp.ndarray  # critic updates so far
    probe: Any = None  # Probe with eval_inline, else None
    learning_rates: Any = None  # LearningRates; init always sets them
    ratio: Any = None  # int32 scalar N; traced so that one program can train members of several N
    # (2,) float32 (lo, hi) of the member's domain randomisation under make_trainer's mass_range_varies
    # (NO_MASS_RANGE: none), so that one program can train randomised and nominal members; else None
    mass_range: Any = None
    pr: Any = None  # bool scalar under make_trainer's criterion_varies: PR, else NR; else None
    exploration: Any = None  # int32 scalar, an index of EXPLORATIONS, under exploration_varies; else None


def deterministic_policy(policy_apply, config: Config):
    """policy((actor, obs_stats), obs, key) -> the actor's un-noised action on the normalised observation:
    what every evaluation runs."""
    def policy(params, obs, key):
        actor, stats = params
        return policy_apply(actor, normalizer.normalize(stats, obs, config.obs_clip, config.obs_norm))
    return policy


def descend(tx, params, grads, opt, lr):
    """One optimiser step: the transform's direction (Adam's, without its step size), scaled by the
    traced learning rate ``lr``."""
    direction, opt = tx.update(grads, opt, params)
    return optax.apply_updates(params, jax.tree.map(lambda d: -lr * d, direction)), opt


def pick(flag, on, off):
    """``on()`` where ``flag`` holds, else ``off()``: a Python bool (a config's choice) computes one branch,
    a traced bool (a member's own) both, selected leaf by leaf."""
    if isinstance(flag, bool):
        return on() if flag else off()
    return jax.tree.map(lambda x, y: jnp.where(flag, x, y), on(), off())


def count_nonfinite(tree) -> jax.Array:
    return sum(jnp.sum(~jnp.isfinite(x)) for x in jax.tree.leaves(tree))


class Trainer(NamedTuple):
    """The compiled-to-be pieces of one configuration. All are pure functions of a TrainState."""
    config: Config
    env: VecEnv
    init: Any  # (key, alpha) -> TrainState
    prefill: Any  # TrainState -> TrainState   (uniform-random acting, no learning)
    epoch: Any  # TrainState -> (TrainState, metrics)
    evaluate: Any  # (TrainState, key) -> (eval_envs,) deterministic returns at nominal mass
    evaluate_members: Any  # (stacked TrainStates, keys (K, 2)) -> (K, eval_envs): the same for a population
    critic_targets: Any  # (TrainState, Transition with any leading axes) -> the critic's targets y
    update_round: Any  # (TrainState, (a round's stacked batches, smoothing key)) -> (TrainState, losses)
    train: Any  # (PRNGKey(seed), alpha) -> (TrainState, per-epoch metrics): the whole run as one function


# The TrainState fields an actor, adversary or critic update writes: what a skipped update must keep.
UPDATED_BY_AN_UPDATE = ("actor", "adversary", "critic", "actor_opt", "adversary_opt", "critic_opt", "grad_steps")


def make_trainer(config: Config, env: VecEnv | None = None, ratio_varies: bool = False,
                 mass_range_varies: bool = False, criterion_varies: bool = False,
                 exploration_varies: bool = False) -> Trainer:
    """``ratio_varies``: states may carry any N <= ``config.ratio`` (see the module docstring).
    ``mass_range_varies``: each state carries its own domain randomisation, which replaces the config's.
    ``criterion_varies`` (PR or NR, not DDPG) and ``exploration_varies``: each state carries its own, which
    replaces the config's method or exploration."""
    c = config
    if criterion_varies and not c.uses_adversary:
        raise ValueError("criterion_varies picks PR or NR per member; DDPG has no adversary")
    kind = c.method  # the criterion of robust.py: pr | nr | baseline
    env = env or make_vec_env(c.env, c.resolved_backend, c.episode_length, c.ls_iterations, c.mass_range)
    nets = networks_of(c, env.obs_size, env.action_size)
    pi = nets.policy_apply
    td3 = c.backbone == "td3"
    delay = c.critic_updates_per_policy_update
    # Adam without its step size, which `descend` applies from the TrainState: optax.adam(lr) is exactly
    # scale_by_adam followed by a scale of -lr.
    actor_tx = adversary_tx = optax.scale_by_adam()
    # torch's Adam(weight_decay) adds an L2 term to the gradient before the moments: decayed weights
    # first, then adam, reproduces it.
    critic_tx = optax.chain(optax.add_decayed_weights(c.critic_weight_decay), optax.scale_by_adam())
    n_envs, groups = c.num_envs, c.param_groups
    n_probe = c.eval_envs if c.eval_inline else 0  # probe envs follow the n_envs training envs in one batch
    acts_with_adversary = c.uses_adversary and not c.off_policy

    def norm(ts, obs):
        return normalizer.normalize(ts.obs_stats, obs, c.obs_clip, c.obs_norm)

    def criterion(ts):
        """robust.py's kind: the config's, or the state's own under ``criterion_varies``."""
        return robust.Either(ts.pr) if criterion_varies else kind

    def explores(ts, name):
        """Whether the state explores by ``name``: a Python bool from the config, or a traced one."""
        return ts.exploration == EXPLORATIONS.index(name) if exploration_varies else c.exploration == name

    categorical = c.critic_atoms > 0
    support = jnp.linspace(c.critic_v_min, c.critic_v_max, c.critic_atoms) if categorical else None

    def critic_output(params):
        """The critic network itself: Q(s, a), or a categorical critic's logits over its atoms."""
        return lambda obs, act: nets.critic_apply(params, obs, act)

    def distribution_of(params):
        return lambda obs, act: jax.nn.softmax(critic_output(params)(obs, act), axis=-1)

    def q_of(params):
        """Q(s, a): a categorical critic's is its distribution's mean."""
        if categorical:
            return lambda obs, act: distribution_of(params)(obs, act) @ support
        return critic_output(params)

    def policy_q(params):
        """The critic a policy objective reads: the first twin under td3."""
        return robust.first_twin(q_of(params)) if td3 else q_of(params)

    # ------------------------------------------------------------------ init
    def init(key, alpha=c.alpha, learning_rates=None, ratio=c.ratio, mass_range=None, pr=c.method == "pr",
             exploration_index=None) -> TrainState:
        """``learning_rates`` (actor, adversary, critic) default to the config's; ``mass_range`` (lo, hi),
        read under ``mass_range_varies`` only, to the config's (NO_MASS_RANGE where it has none); ``pr`` and
        ``exploration_index`` (of EXPLORATIONS), read under ``criterion_varies`` and ``exploration_varies``
        only, to the config's method and exploration."""
        k_actor, k_adv, k_critic, k_env, k_na, k_nb, key = jax.random.split(key, 7)
        actor, adversary, critic = nets.policy_init(k_actor), nets.policy_init(k_adv), nets.critic_init(k_critic)
        env_state = env.reset(k_env, jnp.full((n_envs,), c.mass_scale, jnp.float32))
        probe = None
        if n_probe:  # their own reset key, so the training envs start as they would without probes
            probe_env = env.reset(jax.random.fold_in(k_env, 1), jnp.ones((n_probe,), jnp.float32))
            env_state = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), env_state, probe_env)
            zero = jnp.asarray(0, jnp.int32)
            probe = Probe(actor=actor, obs_stats=normalizer.init(env.obs_size), started_at=zero,
                          alive=jnp.ones((n_probe,), bool), total=jnp.zeros((n_probe,)), windows=zero,
                          last_returns=jnp.zeros((n_probe,)), last_started_at=zero)
        row = Transition(obs=jnp.zeros(env.obs_size), action=jnp.zeros(env.action_size), reward=jnp.zeros(()),
                         next_obs=jnp.zeros(env.obs_size), discount=jnp.zeros(()))
        if exploration_index is None:
            exploration_index = EXPLORATIONS.index(c.exploration)
        lrs = (c.actor_lr, c.adversary_lr, c.critic_lr) if learning_rates is None else learning_rates
        return TrainState(
            actor=actor, adversary=adversary, critic=critic,
            actor_target=actor, adversary_target=adversary, critic_target=critic,
            actor_opt=actor_tx.init(actor), adversary_opt=adversary_tx.init(adversary),
            critic_opt=critic_tx.init(critic),
            obs_stats=normalizer.init(env.obs_size), buffer=replay.init(row, c.replay_capacity), env=env_state,
            ou=exploration.ou_init(n_envs, env.action_size),
            # every exploration draws the perturbations, unused but by param, so that a member of any
            # exploration has the same state in a program of several as alone
            actor_noise=exploration.param_noise_init(k_na, actor, c.param_sigma, groups),
            adversary_noise=exploration.param_noise_init(k_nb, adversary, c.param_sigma, groups),
            alpha=jnp.asarray(alpha, jnp.float32), key=key,
            env_steps=jnp.asarray(0, jnp.int32), grad_steps=jnp.asarray(0, jnp.int32), probe=probe,
            learning_rates=LearningRates(*(jnp.asarray(lr, jnp.float32) for lr in lrs)),
            ratio=jnp.asarray(ratio, jnp.int32),
            mass_range=jnp.asarray(mass_range if mass_range is not None else c.mass_range or NO_MASS_RANGE,
                                   jnp.float32) if mass_range_varies else None,
            pr=jnp.asarray(pr, bool) if criterion_varies else None,
            exploration=jnp.asarray(exploration_index, jnp.int32) if exploration_varies else None)

    # ------------------------------------------------------------------ updates
    def critic_targets(ts: TrainState, batch: Transition, key=None):
        """The critic's regression targets y for a batch with any leading axes. Only the target networks,
        the normaliser and alpha enter, and none changes inside an update round, so a round computes the
        targets of all its batches in one pass ahead of its chain of sequential updates. Under td3 ``key``
        draws the target policies' smoothing noise."""
        next_obs = norm(ts, batch.next_obs)
        next_a = pi(ts.actor_target, next_obs)
        next_abar = pi(ts.adversary_target, next_obs) if c.uses_adversary else None
        if td3:
            k_a, k_abar = jax.random.split(key)
            next_a = robust.smoothed(k_a, next_a, c.target_noise, c.target_noise_clip)
            if c.uses_adversary:
                next_abar = robust.smoothed(k_abar, next_abar, c.target_noise, c.target_noise_clip)
        if categorical:
            return robust.distributional_critic_target(criterion(ts), ts.alpha, c.gamma, batch.reward, batch.discount,
                                                       distribution_of(ts.critic_target), support, next_obs,
                                                       next_a, next_abar, twin=td3)
        return robust.critic_target(criterion(ts), ts.alpha, c.gamma, batch.reward, batch.discount,
                                    q_of(ts.critic_target), next_obs, next_a, next_abar, twin=td3)

    def critic_loss_fn(params, ts: TrainState, batch: Transition, y):
        if categorical:
            return robust.distributional_critic_loss(critic_output(params), norm(ts, batch.obs), batch.action, y)
        return robust.critic_loss(q_of(params), norm(ts, batch.obs), batch.action, y)

    # NR's objectives (and Either's, which computes NR's) read the other player's action at the same states
    reads_other_player = kind == "nr" or criterion_varies

    def actor_loss_fn(params, ts: TrainState, batch: Transition):
        obs = norm(ts, batch.obs)
        abar = pi(ts.adversary, obs) if reads_other_player else None
        return -robust.actor_objective(criterion(ts), ts.alpha, policy_q(ts.critic), obs, pi(params, obs), abar)

    def adversary_loss_fn(params, ts: TrainState, batch: Transition):
        obs = norm(ts, batch.obs)
        a = pi(ts.actor, obs) if reads_other_player else None
        return robust.adversary_objective(criterion(ts), ts.alpha, policy_q(ts.critic), obs, pi(params, obs), a)

    def critic_update(ts: TrainState, batch: Transition, y):
        loss, grads = jax.value_and_grad(critic_loss_fn)(ts.critic, ts, batch, y)
        critic, opt = descend(critic_tx, ts.critic, grads, ts.critic_opt, ts.learning_rates.critic)
        return ts._replace(critic=critic, critic_opt=opt, grad_steps=ts.grad_steps + 1), loss

    def actor_update(ts: TrainState, batch: Transition):
        loss, grads = jax.value_and_grad(actor_loss_fn)(ts.actor, ts, batch)
        actor, opt = descend(actor_tx, ts.actor, grads, ts.actor_opt, ts.learning_rates.actor)
        return ts._replace(actor=actor, actor_opt=opt), loss

    def adversary_update(ts: TrainState, batch: Transition):
        loss, grads = jax.value_and_grad(adversary_loss_fn)(ts.adversary, ts, batch)
        adversary, opt = descend(adversary_tx, ts.adversary, grads, ts.adversary_opt, ts.learning_rates.adversary)
        return ts._replace(adversary=adversary, adversary_opt=opt), loss

    def policy_step(update_fn):
        """Algorithm 1's pair: the policy update, then the critic update; both read the critic as it was
        before the pair."""
        def step(ts, batch_and_targets):
            batch, y = batch_and_targets
            ts, policy_loss = update_fn(ts, batch)
            ts, q_loss = critic_update(ts, batch, y)
            return ts, (policy_loss, q_loss)
        return step

    def delayed_policy_step(update_fn):
        """TD3's order: ``policy_delay`` critic updates on their own batches (a leading axis of that size),
        then the policy update on the last of them, reading the updated critic."""
        def step(ts, batches_and_targets):
            ts, q_losses = jax.lax.scan(lambda t, by: critic_update(t, *by), ts, batches_and_targets)
            ts, policy_loss = update_fn(ts, jax.tree.map(lambda x: x[-1], batches_and_targets[0]))
            return ts, (policy_loss, jnp.mean(q_losses))
        return step

    pair = delayed_policy_step if td3 else policy_step
    # A frozen actor (best-response evaluation) keeps its critic updates but never moves the actor.
    frozen_actor = lambda ts, batch: (ts, jnp.zeros(()))
    actor_step = pair(frozen_actor if c.freeze_actor else actor_update)
    adversary_step = pair(adversary_update)

    def step_batches(buffer, key):
        """The batch of one policy step, or under td3 its ``policy_delay`` critic batches stacked."""
        if not td3:
            return replay.sample(buffer, key, c.batch_size)
        return jax.vmap(lambda k: replay.sample(buffer, k, c.batch_size))(jax.random.split(key, delay))

    def round_batches(buffer, key):
        """Every batch of one update round, sampled with the keys its updates used to draw one at a time:
        the baseline's one step, else the N major steps' and the minor one's stacked as (N + 1, ...)."""
        if kind == "baseline":
            return step_batches(buffer, key)
        k_major, k_minor = jax.random.split(key)
        keys = jnp.concatenate([jax.random.split(k_major, c.ratio), k_minor[None]])
        return jax.vmap(lambda k: step_batches(buffer, k))(keys)

    def skipped_beyond_ratio(step):
        """The i-th major update, kept only where i < the state's N; a skipped one's losses read 0."""
        def masked(ts, i_batch_and_targets):
            i, batch_and_targets = i_batch_and_targets
            new, losses = step(ts, batch_and_targets)
            keep = i < ts.ratio
            return (ts._replace(**{f: jax.tree.map(lambda n, o: jnp.where(keep, n, o), getattr(new, f), getattr(ts, f))
                                   for f in UPDATED_BY_AN_UPDATE}),
                    jax.tree.map(lambda l: jnp.where(keep, l, 0.0), losses))
        return masked

    def mean_value_and_grad(loss_fn, params, ts, rows, weights):
        """The weighted mean over stacked batches of ``loss_fn`` and its gradient, all at ``params``."""
        total = lambda p: jnp.sum(weights * jax.vmap(lambda *row: loss_fn(p, ts, *row))(*rows))
        return jax.value_and_grad(total)(params)

    def simultaneous_round(ts: TrainState, batches: Transition, y):
        """One step for each network, all from the round's starting parameters (beyond Algorithm 1, see
        docs/training.md): the major player on the mean gradient of the N major batches, the minor one on the
        last batch, the critic on all N + 1. Under ``ratio_varies`` a state of smaller N weighs only its
        first N major batches."""
        n = ts.ratio if ratio_varies else c.ratio
        kept = (jnp.arange(c.ratio) < n).astype(jnp.float32)
        q_loss, q_grads = mean_value_and_grad(critic_loss_fn, ts.critic, ts, (batches, y),
                                              jnp.append(kept, 1.0) / (n + 1))
        # Each player's rows of the round and their weights: the major's N batches, the minor's last one.
        major_rows = (jax.tree.map(lambda x: x[:c.ratio], batches), kept / n)
        minor_rows = (jax.tree.map(lambda x: x[c.ratio:], batches), jnp.ones(1))
        major, minor = ("adversary", "actor") if c.flipped else ("actor", "adversary")
        rows = {major: major_rows, minor: minor_rows}
        players = {"actor": (actor_loss_fn, actor_tx), "adversary": (adversary_loss_fn, adversary_tx)}
        losses, new = {"actor": jnp.zeros(())}, {}  # a frozen actor reports 0, as in the sequential order
        for name, (loss_fn, tx) in players.items():
            if name == "actor" and c.freeze_actor:
                continue
            batch_rows, weights = rows[name]
            losses[name], grads = mean_value_and_grad(loss_fn, getattr(ts, name), ts, (batch_rows,), weights)
            new[name], new[name + "_opt"] = descend(tx, getattr(ts, name), grads, getattr(ts, name + "_opt"),
                                                    getattr(ts.learning_rates, name))
        new["critic"], new["critic_opt"] = descend(critic_tx, ts.critic, q_grads, ts.critic_opt,
                                                   ts.learning_rates.critic)
        ts = ts._replace(grad_steps=ts.grad_steps + 1, **new)
        return ts, {"actor_loss": losses["actor"], "adversary_loss": losses["adversary"], "critic_loss": q_loss}

    def update_round(ts: TrainState, batches_and_key):
        """``batches_and_key``: the round's batches and (td3 only) the key of its target smoothing."""
        batches, k_smooth = batches_and_key
        if kind == "baseline":  # one pair per round, already simultaneous under either order
            ts, (actor_loss, q_loss) = actor_step(ts, (batches, critic_targets(ts, batches, k_smooth)))
            metrics = {"actor_loss": actor_loss, "adversary_loss": jnp.zeros(()), "critic_loss": q_loss}
        elif c.update_order == "simultaneous":
            ts, metrics = simultaneous_round(ts, batches, critic_targets(ts, batches, k_smooth))
        else:
            major, minor = (adversary_step, actor_step) if c.flipped else (actor_step, adversary_step)
            y = critic_targets(ts, batches, k_smooth)  # every batch of the round in one pass, ahead of the chain
            majors = jax.tree.map(lambda x: x[:c.ratio], (batches, y))
            if ratio_varies:
                n = ts.ratio
                ts, (major_loss, major_q) = jax.lax.scan(skipped_beyond_ratio(major), ts,
                                                         (jnp.arange(c.ratio), majors))
                major_mean = jnp.sum(major_loss) / n
            else:
                n = c.ratio
                ts, (major_loss, major_q) = jax.lax.scan(major, ts, majors)
                major_mean = jnp.mean(major_loss)
            # The minor batch is the last row whatever the state's N: a run of N alone draws it with the same key.
            ts, (minor_loss, minor_q) = minor(ts, jax.tree.map(lambda x: x[c.ratio], (batches, y)))
            actor_loss, adversary_loss = (minor_loss, major_mean) if c.flipped else (major_mean, minor_loss)
            q_loss = (jnp.sum(major_q) + minor_q) / (n + 1)
            metrics = {"actor_loss": actor_loss, "adversary_loss": adversary_loss, "critic_loss": q_loss}
        ts = ts._replace(actor_target=soft_update(ts.actor_target, ts.actor, c.tau),
                         adversary_target=soft_update(ts.adversary_target, ts.adversary, c.tau),
                         critic_target=soft_update(ts.critic_target, ts.critic, c.tau))
        return ts, metrics

    # ------------------------------------------------------------------ acting
    def act(ts: TrainState, obs_n, key):
        """The executed action of Algorithm 1 under the configured exploration."""
        k_coin, k_pert = jax.random.split(key)
        param, ou = explores(ts, "param"), explores(ts, "ou")
        a = pick(param, lambda: exploration.grouped_apply(
            pi, exploration.perturbed_params(ts.actor_noise, ts.actor), obs_n, groups), lambda: pi(ts.actor, obs_n))
        a = pick(ou, lambda: a + ts.ou, lambda: a)
        if acts_with_adversary:
            abar = pick(param if c.noisy_adversary else False, lambda: exploration.grouped_apply(
                pi, exploration.perturbed_params(ts.adversary_noise, ts.adversary), obs_n, groups),
                lambda: pi(ts.adversary, obs_n))
            a = robust.executed_action(criterion(ts), ts.alpha, a, abar, k_coin, (n_envs,))
        else:
            a = jnp.clip(a, -1.0, 1.0)
        if c.train_action_noise_prob > 0:
            a = perturb_action(k_pert, a, c.train_action_noise_prob)
        return a

    def adapt_param_noise(ts: TrainState, key, periods):
        obs = norm(ts, replay.sample(ts.buffer, key, min(c.batch_size, 1024)).obs)
        adapt = lambda noise, params: exploration.param_noise_adapt(
            noise, pi, params, obs, c.param_desired_sigma, c.param_adapt, periods)
        return ts._replace(actor_noise=adapt(ts.actor_noise, ts.actor),
                           adversary_noise=adapt(ts.adversary_noise, ts.adversary))

    def redraw_param_noise(ts: TrainState, key):
        k_a, k_b = jax.random.split(key)
        return ts._replace(actor_noise=exploration.param_noise_redraw(ts.actor_noise, k_a, ts.actor, groups),
                           adversary_noise=exploration.param_noise_redraw(ts.adversary_noise, k_b, ts.adversary,
                                                                          groups))

    evaluation_policy = deterministic_policy(pi, c)

    def probe_rewards(probe: Probe, res) -> Probe:
        reward, done = res.reward[n_envs:], res.done[n_envs:]
        return probe._replace(total=probe.total + jnp.where(probe.alive, reward, 0.0),
                              alive=jnp.logical_and(probe.alive, jnp.logical_not(done)))

    def probe_window(ts: TrainState) -> TrainState:
        """At a window's end: keep its returns, snapshot the current actor, restart the probe episodes."""
        p = ts.probe
        closed = ts.env_steps - p.started_at >= c.episode_length * n_envs  # episode_length vectorised steps
        keep = lambda new, old: jnp.where(closed, new, old)
        probe = Probe(actor=jax.tree.map(keep, ts.actor, p.actor),
                      obs_stats=jax.tree.map(keep, ts.obs_stats, p.obs_stats),
                      started_at=keep(ts.env_steps, p.started_at),
                      alive=jnp.logical_or(closed, p.alive), total=keep(0.0, p.total),
                      windows=p.windows + closed.astype(jnp.int32), last_returns=keep(p.total, p.last_returns),
                      last_started_at=keep(p.started_at, p.last_started_at))
        # An alive probe was truncated (and restarted) by the time limit at this very step; an ended one is
        # mid-way through a later episode and restarts here, so every window starts from the same states.
        restart = lambda first, x: x.at[n_envs:].set(keep(first[n_envs:], x[n_envs:]))
        e = ts.env
        env_state = e._replace(brax_state=jax.tree.map(restart, e.first_state, e.brax_state),
                               steps=e.steps.at[n_envs:].set(keep(0, e.steps[n_envs:])),
                               episode_return=e.episode_return.at[n_envs:].set(
                                   keep(0.0, e.episode_return[n_envs:])))
        return ts._replace(probe=probe, env=env_state)

    def env_step(ts: TrainState, learn: bool):
        key, k_act, k_env, k_ou, k_upd, k_noise = jax.random.split(ts.key, 6)
        obs = ts.env.brax_state.obs[:n_envs]
        obs_n = norm(ts, obs)
        if learn:
            action = act(ts, obs_n, k_act)
        else:
            action = jax.random.uniform(k_act, (n_envs, env.action_size), minval=-1.0, maxval=1.0)
        env_action = action
        if n_probe:
            probe_obs = ts.env.brax_state.obs[n_envs:]
            env_action = jnp.concatenate([action, evaluation_policy((ts.probe.actor, ts.probe.obs_stats),
                                                                    probe_obs, None)])
        env_state, res = env.step(ts.env, env_action, k_env, ts.mass_range)
        if n_probe:
            ts = ts._replace(probe=probe_rewards(ts.probe, res))
            res = jax.tree.map(lambda x: x[:n_envs], res)
            if c.mass_range is not None or mass_range_varies:  # probes stay at nominal mass under domain randomisation
                env_state = env_state._replace(mass=env_state.mass.at[n_envs:].set(1.0))
        transition = Transition(obs=res.obs, action=action, reward=res.reward, next_obs=res.next_obs,
                                discount=1.0 - res.terminal.astype(jnp.float32))
        ou = pick(explores(ts, "ou"), lambda: exploration.ou_reset_done(
            exploration.ou_step(ts.ou, k_ou, c.ou_theta, c.ou_sigma, c.ou_dt), res.done), lambda: ts.ou)
        ts = ts._replace(env=env_state, ou=ou, key=key, buffer=replay.insert(ts.buffer, transition),
                         obs_stats=normalizer.update(ts.obs_stats, res.obs), env_steps=ts.env_steps + n_envs)
        metrics = {"episodes": jnp.sum(res.done), "return_sum": jnp.sum(jnp.where(res.done, res.episode_return, 0.0)),
                   "nonfinite_obs": jnp.sum(~jnp.isfinite(res.next_obs))}
        if learn:
            updates_before = ts.grad_steps
            round_keys = jax.random.split(k_upd, c.rounds_per_step)
            batches = jax.vmap(lambda k: round_batches(ts.buffer, k))(round_keys)
            smooth_keys = jax.vmap(lambda k: jax.random.fold_in(k, 1))(round_keys)
            ts, upd = jax.lax.scan(update_round, ts, (batches, smooth_keys))
            metrics.update({k: jnp.mean(v) for k, v in upd.items()})
            if c.exploration == "param" or exploration_varies:
                k_adapt, k_draw = jax.random.split(k_noise)
                periods = ts.grad_steps // c.param_adapt_every - updates_before // c.param_adapt_every
                noisy = jax.lax.cond(periods > 0, adapt_param_noise, lambda t, k, p: t, ts, k_adapt, periods)
                due = (ts.env_steps // n_envs) % c.param_interval == 0
                noisy = jax.lax.cond(due, redraw_param_noise, lambda t, k: t, noisy, k_draw)
                actor_noise, adversary_noise = pick(explores(ts, "param"),
                                                    lambda: (noisy.actor_noise, noisy.adversary_noise),
                                                    lambda: (ts.actor_noise, ts.adversary_noise))
                ts = ts._replace(actor_noise=actor_noise, adversary_noise=adversary_noise)
        if n_probe:
            ts = probe_window(ts)
        return ts, metrics

    def prefill(ts: TrainState) -> TrainState:
        ts, _ = jax.lax.scan(lambda t, _: env_step(t, False), ts, None, c.prefill_steps)
        return ts

    def epoch(ts: TrainState):
        ts, m = jax.lax.scan(lambda t, _: env_step(t, True), ts, None, c.steps_per_epoch)
        episodes = jnp.sum(m["episodes"])
        metrics = {
            "training/episodes": episodes,
            "training/return": jnp.where(episodes > 0, jnp.sum(m["return_sum"]) / jnp.maximum(episodes, 1), jnp.nan),
            "training/critic_loss": jnp.mean(m["critic_loss"]),
            "training/actor_loss": jnp.mean(m["actor_loss"]),
            "training/adversary_loss": jnp.mean(m["adversary_loss"]),
            "training/param_sigma": ts.actor_noise.sigma,
            "training/param_distance": ts.actor_noise.distance,
            # Counted here, inside the program, so the host's guard costs no extra transfer of the params.
            "health/nonfinite_obs": jnp.sum(m["nonfinite_obs"]),
            "health/nonfinite_actor_params": count_nonfinite(ts.actor),
            "health/nonfinite_adversary_params": count_nonfinite(ts.adversary),
            "health/nonfinite_critic_params": count_nonfinite(ts.critic),
        }
        if n_probe:
            metrics.update({"probe/windows": ts.probe.windows, "probe/returns": ts.probe.last_returns,
                            "probe/env_steps": ts.probe.last_started_at})
        return ts, metrics

    batch_return = make_batch_return(env, evaluation_policy)

    def evaluate_members(ts: TrainState, keys):
        """Nominal returns (members, eval_envs) of a population's stacked states, one flat batch of envs;
        member i's equal ``evaluate`` of it alone with keys[i]."""
        episode_keys = jax.vmap(lambda k: jax.random.split(k, c.eval_envs))(keys)
        ones = jnp.ones(episode_keys.shape[:2])
        return batch_return((ts.actor, ts.obs_stats), episode_keys, ones, 0.0 * ones)

    def evaluate(ts: TrainState, key):
        return evaluate_members(jax.tree.map(lambda x: x[None], ts), key[None])[0]

    def train(key, alpha=c.alpha):
        """The whole run as one pure function, in PureJaxRL's shape. ``key`` is the run's PRNGKey(seed), split
        as the host loop splits it, so ``jax.jit(train)(PRNGKey(seed))`` ends in the state that ``python -m
        arjax.train --seed seed`` checkpoints last; ``jax.vmap`` over keys (and alphas) trains seeds as one
        program. Returns the final state and every epoch's metrics stacked; it neither evaluates nor
        checkpoints."""
        k_init, _ = jax.random.split(key)
        ts = prefill(init(k_init, alpha))
        return jax.lax.scan(lambda t, _: epoch(t), ts, None, c.epochs)

    return Trainer(config=c, env=env, init=init, prefill=prefill, epoch=epoch, evaluate=evaluate,
                   evaluate_members=evaluate_members, critic_targets=critic_targets, update_round=update_round,
                   train=train)


# ``arjax.train(...)`` is the Python API's train (arjax/api.py); the module stays a module.
from arjax.api import make_module_callable  # noqa: E402

make_module_callable(__name__, "train")

