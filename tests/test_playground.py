"""MuJoCo Playground envs through arjax.playground: names checked before anything compiles, the mass-scaled
physics against MuJoCo's own C simulator on a scaled model, the "state" entry of a dict observation, and a
few steps of PR training end to end."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from arjax.config import CPU, ConfigError, validate

pytest.importorskip("mujoco_playground", reason="the playground extra is not installed (.ci/playground runs these)")

NAME = "playground:CartpoleBalance"  # its XML ships with the package; robot envs fetch mujoco_menagerie


@pytest.mark.parametrize("changes,message", [
    (dict(env="playground:CartpoleBalanz"), "not in Playground's registry"),
    (dict(env=NAME, backend="spring"), "'mjx' for a Playground env"),
    (dict(env="playgroundCartpoleBalance"), "playground:<name> for a MuJoCo Playground env"),
])
def test_bad_names_and_backends_are_refused_before_compiling(changes, message):
    with pytest.raises(ConfigError, match=message):
        validate(CPU.replace(**changes))


def test_the_cli_refuses_an_unknown_playground_env_in_one_line(capsys):
    from arjax.runner import main
    assert main(["--env", "playground:Nope", "--preset", "cpu", "--out", "/nonexistent/never-written"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "playground:Nope" in err, err


def c_rollout(mj_model, mass, qpos, qvel, actions):
    """qpos after each action under MuJoCo's C simulator (float64), every body's mass and inertia
    multiplied by ``mass`` and the constants that depend on them recomputed by mj_setConst."""
    m = mj_model.__copy__()
    m.body_mass[:] = mj_model.body_mass * mass
    m.body_inertia[:] = mj_model.body_inertia * mass
    d = mujoco.MjData(m)
    mujoco.mj_setConst(m, d)
    d.qpos[:], d.qvel[:] = qpos, qvel
    out = []
    for a in actions:
        d.ctrl[:] = a
        mujoco.mj_step(m, d)
        out.append(d.qpos.copy())
    return np.array(out), m


def test_mass_scaled_physics_equals_mujocos_on_a_scaled_model():
    from arjax.envs import make_brax_env, make_vec_env, scale_mass
    env = make_vec_env(NAME, "", 1000)
    raw = make_brax_env(NAME)
    actions = np.random.default_rng(0).uniform(-1, 1, (40, env.action_size)).astype(np.float32)

    def rollout(mass):
        def body(state, a):
            nxt = env.step_single(state, a, mass)
            return nxt, nxt.data.qpos
        first = env.reset_single(jax.random.PRNGKey(3), mass)
        return first, jax.lax.scan(body, first, jnp.asarray(actions))[1]

    trajectories = {}
    for mass in (1.0, 1.7):
        first, qpos = jax.jit(rollout)(jnp.float32(mass))
        ref, scaled_c = c_rollout(raw.mj_model, mass, np.asarray(first.data.qpos, np.float64),
                                  np.asarray(first.data.qvel, np.float64), actions)
        np.testing.assert_allclose(np.asarray(qpos), ref, rtol=1e-4, atol=2e-5, err_msg=f"mass {mass}")
        trajectories[mass] = ref
        # the scaled fields themselves, against the C model's (mj_setConst's inverse weights included)
        sys = scale_mass(raw.sys, mass)
        for field in ("body_mass", "body_inertia", "body_invweight0", "dof_invweight0"):
            np.testing.assert_allclose(np.asarray(getattr(sys, field)), getattr(scaled_c, field),
                                       rtol=1e-5, atol=1e-7, err_msg=field)
        assert np.asarray(first.obs).shape == (env.obs_size,) and first.obs.dtype == jnp.float32
    assert np.abs(trajectories[1.0] - trajectories[1.7]).max() > 1e-2  # mass moves the cart


def test_a_dict_observation_is_seen_through_its_state_entry():
    from mujoco_playground import State

    from arjax.playground import PlaygroundEnv

    class DictObsEnv:
        mj_model, action_size, dt, _mjx_model = None, 1, 0.01, None

        def __init__(self, obs):
            self.obs = obs

        def reset(self, key):
            return State(data=None, obs=self.obs, reward=jnp.float32(0), done=jnp.float32(0), metrics={}, info={})

        step = lambda self, state, action: self.reset(None)

    state = {"state": jnp.arange(3.0), "privileged_state": jnp.arange(5.0)}
    env = PlaygroundEnv(DictObsEnv(state))
    np.testing.assert_array_equal(env.reset(None).obs, state["state"])
    np.testing.assert_array_equal(env.step(None, None).obs, state["state"])
    with pytest.raises(ValueError, match="without a 'state' entry"):
        PlaygroundEnv(DictObsEnv({"pixels": jnp.zeros(2)})).reset(None)


def test_a_playground_env_trains_a_few_steps_and_exports_a_policy_that_loads(tmp_path):
    import arjax
    from arjax.run_io import read_metrics
    from arjax.runner import run
    c = validate(CPU.replace(env=NAME, num_envs=4, batch_size=16, hidden=(8, 8), steps_per_epoch=5,
                             learning_starts=16, total_steps=56, episode_length=20, eval_envs=2,
                             param_groups=2, replay_capacity=256, ratio=1, checkpoint_every=0, eval_every=0))
    folder = str(tmp_path / "r")
    run(c, folder, progress=lambda s: None)
    rows = read_metrics(f"{folder}/metrics.jsonl")
    assert [r["epoch"] for r in rows] == list(range(1, c.epochs + 1)) and rows[-1]["grad_steps"] > 0
    assert all(math.isfinite(r["training/critic_loss"]) for r in rows)
    policy = arjax.load_policy(folder)
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(3, 5)), jnp.float32)
    assert policy.act(obs).shape == (3, 1) and np.all(np.abs(np.asarray(policy.act(obs))) <= 1)


def test_a_playground_policys_rendered_episode_is_the_evaluations(tmp_path, monkeypatch):
    """arjax.render on a Playground env: the episode's return is the evaluation's for the same key, its
    frames are the MJX state's coordinates drawn through the env's MuJoCo model, and .html is refused."""
    from arjax import export, render
    from arjax.grid import make_episode_return, make_policy
    from arjax.train import make_trainer
    from test_render import FakeRenderer
    c = validate(CPU.replace(env=NAME, num_envs=2, hidden=(8, 8), param_groups=2, episode_length=30))
    trainer = make_trainer(c)
    ts = jax.device_get(jax.jit(trainer.init)(jax.random.PRNGKey(1)))
    actor = jax.tree.map(lambda x: 8.0 * x, ts.actor)  # an actor that moves the cart
    export.export_policy(str(tmp_path / export.LATEST), actor, ts.obs_stats, c, 1)
    p = export.load_exported(str(tmp_path / export.LATEST))
    ep = render.rollout(p, mass=1.5, noise_prob=0.3, seed=4)
    episode_return = jax.jit(make_episode_return(trainer.env, make_policy(trainer.env, c)))
    reference = episode_return((p.actor, p.obs_stats), jax.random.PRNGKey(4), 1.5, 0.3)
    assert ep.episode_return == pytest.approx(float(reference), rel=1e-5)
    assert len(ep.frames) == c.episode_length + 1 and ep.frames[0].x is None
    assert len({float(f.q[0]) for f in ep.frames}) > 10  # the cart's position moves frame by frame
    first = trainer.env.reset_single(jax.random.split(jax.random.PRNGKey(4))[0], jnp.float32(1.5))
    np.testing.assert_array_equal(ep.frames[0].q, first.data.qpos)  # the episode's reset, as MuJoCo reads it
    np.testing.assert_array_equal(ep.frames[0].qd, first.data.qvel)
    monkeypatch.setattr(render, "open_renderer", lambda model, h, w: FakeRenderer(h, w))
    render.render(str(tmp_path), str(tmp_path / "e.png"), [1.0], height=4, width=6, progress=lambda s: None)
    assert (tmp_path / "e.png").stat().st_size > 0
    with pytest.raises(render.RenderError, match="brax's viewer draws brax envs only"):
        render.render(str(tmp_path), str(tmp_path / "e.html"), [1.0], progress=lambda s: None)
