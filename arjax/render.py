"""Videos and stills of a trained policy: ``python -m arjax.render RUN --out x.html|x.gif|x.mp4|x.png``.

    python -m arjax.render runs/hopper-pr --mass 2.0 --out hopper_m2.gif
    python -m arjax.render runs/hopper-pr --mass 1,2 --out hopper.png          # a filmstrip, one row per mass
    python -m arjax.render runs/hopper-pr --adversary --noise-prob 0.1 --out joint.html

RUN is a run folder or any folder with an exported policy (arjax.export); only that file is read. The
episode is the evaluation's: the deterministic actor from a reset at relative mass ``--mass``, the action
replaced by U(-1, 1) w.p. ``--noise-prob`` per step; with ``--adversary`` the run's own joint policy acts
instead (PR: the adversary w.p. alpha, NR: the mixed action). It stops at the first done.

- ``.html``: brax's viewer (``brax.io.html``); works on any machine, the page loads its viewer script
  from a CDN.
- ``.gif``, ``.png`` and ``.mp4`` are drawn by MuJoCo's renderer, which needs an OpenGL backend:
  ``MUJOCO_GL=egl`` (the default where libEGL exists: a GPU driver's or Mesa's software one) or ``osmesa``. ``.mp4``
  also needs ``imageio`` with its ffmpeg plugin. A missing backend is a one-line error.

A MuJoCo Playground env (arjax.playground) has no brax System for the HTML viewer: its episodes are drawn
as ``.gif``, ``.png`` or ``.mp4`` only.
"""

from __future__ import annotations

import os
import sys
from typing import List, NamedTuple, Optional, Sequence

import numpy as np

from arjax.cli import OneLineErrors, run_command
from arjax.config import ConfigError
from arjax.playground import is_playground

FORMATS = (".html", ".gif", ".png", ".mp4")
FILMSTRIP_FRAMES = 6  # frames per row of a .png still
VIDEO_FPS = 30


class RenderError(RuntimeError):
    """What stops an episode from being rendered once the flags are valid, in one line."""


class Frame(NamedTuple):
    """What the viewers read of a physics state: generalized coordinates and the bodies' world poses."""
    q: np.ndarray
    qd: np.ndarray
    x: object  # brax.base.Transform (pos, rot) of every body; None for a Playground env (no HTML viewer)


class Episode(NamedTuple):
    frames: List[Frame]
    episode_return: float
    dt: float  # seconds of simulated time per frame
    mj_model: object  # the unscaled MuJoCo model: the renderer needs geometry only
    brax_sys: object  # the brax System, for brax's HTML viewer; None for a Playground env


class Rollout(NamedTuple):
    play: object  # (mass, seed) -> Episode
    mj_model: object  # what the renderer draws


def default_gl_backend() -> str:
    """egl where libEGL is installed (a GPU driver's, or Mesa's software one), else osmesa where that is, else
    glfw (which needs a display): mujoco imports the chosen backend's bindings up front."""
    import ctypes.util
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library):
            return backend
    return "glfw"


def parse_args(argv):
    p = OneLineErrors(prog="python -m arjax.render", description="Render a trained policy's episode.")
    p.add_argument("run", help="run folder (or a folder holding policy.npz)")
    p.add_argument("--out", required=True, help="output file: .html, .gif, .png (filmstrip) or .mp4")
    p.add_argument("--policy", default="latest", choices=["latest", "best"],
                   help="policy.npz (latest checkpoint) or policy_best.npz (best evaluation)")
    p.add_argument("--mass", default="1.0", help="relative mass; for .png a comma list, one row per mass")
    p.add_argument("--noise-prob", type=float, default=0.0, help="w.p. p per step the action is U(-1, 1)")
    p.add_argument("--adversary", action="store_true", help="act with the run's joint policy (its criterion)")
    p.add_argument("--seed", type=int, default=0, help="the episode's reset and noise")
    p.add_argument("--steps", type=int, default=None, help="at most this many steps (default: the run's episode)")
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--camera", default=None, help="MuJoCo camera name (default: the model's tracking camera)")
    return p.parse_args(argv)


def check_args(args) -> List[float]:
    """The masses; ConfigError in one line for what cannot work, before JAX loads."""
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in FORMATS:
        raise ConfigError(f"--out {args.out!r} must end in one of {', '.join(FORMATS)}")
    try:
        masses = [float(m) for m in args.mass.split(",")]
    except ValueError:
        raise ConfigError(f"--mass {args.mass!r} must be a number or a comma list of numbers") from None
    if not masses or any(not np.isfinite(m) or m <= 0 for m in masses):
        raise ConfigError(f"--mass {args.mass!r}: every mass must be finite and > 0")
    if len(masses) > 1 and ext != ".png":
        raise ConfigError("several --mass values need a .png filmstrip (one row per mass)")
    if not 0.0 <= args.noise_prob <= 1.0:
        raise ConfigError(f"--noise-prob {args.noise_prob} must be in [0, 1]")
    if args.steps is not None and args.steps < 1:
        raise ConfigError(f"--steps {args.steps} must be >= 1")
    if min(args.height, args.width) < 16:
        raise ConfigError("--height and --width must be >= 16 pixels")
    return masses


def make_rollout(policy_file, noise_prob: float = 0.0, adversary: bool = False, steps: Optional[int] = None):
    """``Rollout(play, mj_model)``: ``play(mass, seed) -> Episode`` plays an episode of the exported policy
    (``arjax.export.ExportedPolicy``) as the evaluation plays it. The env is built and the episode compiled
    once, for every mass and seed."""
    import jax
    import jax.numpy as jnp

    from arjax import normalizer, robust
    from arjax.envs import make_brax_env, make_vec_env, mujoco_model, perturb_action
    from arjax.networks import networks_of
    c = policy_file.config
    if adversary and policy_file.adversary is None:
        raise RenderError("--adversary: this policy file holds no adversary (a DDPG run, or one exported "
                          "before adversaries were)")
    length = min(steps or c.episode_length, c.episode_length)
    env = make_vec_env(c.env, c.resolved_backend, length, c.ls_iterations)
    brax_env = make_brax_env(c.env, c.resolved_backend, c.ls_iterations)
    playground = is_playground(c.env)
    # What the viewers read: a Playground env's state holds MJX data, and has no brax transforms.
    coordinates = ((lambda s: (s.data.qpos, s.data.qvel, None)) if playground else
                   (lambda s: (s.pipeline_state.q, s.pipeline_state.qd, s.pipeline_state.x)))
    mj_model, brax_sys = mujoco_model(brax_env), (None if playground else brax_env.sys)
    pi = networks_of(c, env.obs_size, env.action_size).policy_apply

    def act(obs, key):
        x = normalizer.normalize(policy_file.obs_stats, obs, c.obs_clip, c.obs_norm)
        a = pi(policy_file.actor, x)
        if adversary:  # the run's joint policy, as evaluate --adversary plays it
            return robust.executed_action(c.method, c.alpha, a, pi(policy_file.adversary, x), key)
        return a

    @jax.jit
    def episode(key, mass):
        k_reset, k_run = jax.random.split(key)
        state = env.reset_single(k_reset, mass)

        def body(state, k):
            k_act, k_noise = jax.random.split(k)
            action = perturb_action(k_noise, act(state.obs, k_act), noise_prob)
            nxt = env.step_single(state, action, mass)
            return nxt, coordinates(nxt) + (nxt.reward, nxt.done)

        _, (q, qd, x, reward, done) = jax.lax.scan(body, state, jax.random.split(k_run, length))
        return coordinates(state), (q, qd, x, reward, done)

    def play(mass: float, seed: int = 0) -> Episode:
        (q0, qd0, x0), (q, qd, x, reward, done) = jax.device_get(
            episode(jax.random.PRNGKey(seed), jnp.float32(mass)))
        ended = np.flatnonzero(np.asarray(done) > 0.5)
        n = int(ended[0]) + 1 if ended.size else length  # the steps up to and including the first done
        frames = [Frame(q0, qd0, x0)] + [Frame(q[i], qd[i], jax.tree.map(lambda v: v[i], x)) for i in range(n)]
        return Episode(frames=frames, episode_return=float(np.sum(reward[:n])), dt=float(brax_env.dt),
                       mj_model=mj_model, brax_sys=brax_sys)

    return Rollout(play, mj_model)


def rollout(policy_file, mass: float, noise_prob: float = 0.0, adversary: bool = False, seed: int = 0,
            steps: Optional[int] = None) -> Episode:
    """One episode of the exported policy at relative mass ``mass`` (``make_rollout``)."""
    return make_rollout(policy_file, noise_prob, adversary, steps).play(mass, seed)


def write_html(path: str, ep: Episode) -> None:
    from brax.io import html
    # The viewer plays one frame per opt.timestep: the env's control step, not the physics substep.
    with open(path, "w") as f:
        f.write(html.render(ep.brax_sys.tree_replace({"opt.timestep": ep.dt}), ep.frames))


def _camera(model, name: Optional[str]):
    import mujoco
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
    if name is not None:
        if name not in names:
            raise RenderError(f"--camera {name!r} is not in this model; it has {names or 'no cameras'}")
        return name
    tracking = [n for n in names if n and "track" in n]
    return tracking[0] if tracking else (names[0] if names else -1)


def open_renderer(mj_model, height: int, width: int):
    """MuJoCo's offscreen renderer; RenderError in one line where no OpenGL backend works."""
    import mujoco
    try:
        return mujoco.Renderer(mj_model, height=height, width=width)
    except Exception as exc:  # no usable GL backend: mujoco raises one of several types
        raise RenderError(f"MuJoCo's renderer found no OpenGL backend (MUJOCO_GL="
                           f"{os.environ.get('MUJOCO_GL', 'unset')}: {type(exc).__name__}: "
                           f"{str(exc).splitlines()[0] if str(exc) else ''}); try MUJOCO_GL=egl or osmesa, or "
                           "--out x.html, which needs none") from None


def draw(renderer, ep: Episode, camera: Optional[str], frames: Sequence[int]) -> List[np.ndarray]:
    """The episode's frames at the indices ``frames`` as (height, width, 3) uint8 images."""
    import mujoco
    model = ep.mj_model
    cam = _camera(model, camera)
    data = mujoco.MjData(model)
    images = []
    for i in frames:
        data.qpos[:], data.qvel[:] = np.asarray(ep.frames[i].q), np.asarray(ep.frames[i].qd)
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera=cam)
        images.append(renderer.render().copy())
    return images


def video_frames(n: int, dt: float, fps: int = VIDEO_FPS) -> range:
    """The indices of ``n`` frames that play in real time at about ``fps``."""
    return range(0, n, max(1, int(round(1.0 / (fps * dt)))))


def filmstrip_frames(n: int, frames: int = FILMSTRIP_FRAMES) -> List[int]:
    """``frames`` evenly spaced indices of ``n`` frames, first and last included; only these are drawn,
    since a software renderer takes most of a second per image."""
    return [int(i) for i in np.linspace(0, n - 1, frames).round()]


def filmstrip(rows: Sequence[List[np.ndarray]]) -> np.ndarray:
    """Each row's images side by side, the rows (one per episode) stacked top to bottom."""
    return np.concatenate([np.concatenate(images, axis=1) for images in rows], axis=0)


def write_images(path: str, images: List[np.ndarray], fps: float) -> None:
    ext = os.path.splitext(path)[1].lower()
    tmp = path + ".tmp" + ext
    if ext == ".png":
        from PIL import Image
        Image.fromarray(images[0]).save(tmp)
    elif ext == ".gif":
        from PIL import Image
        frames = [Image.fromarray(im) for im in images]
        frames[0].save(tmp, save_all=True, append_images=frames[1:], duration=int(round(1000 / fps)), loop=0)
    else:
        try:
            import imageio.v3 as iio
            iio.imwrite(tmp, np.stack(images), fps=fps, codec="libx264")
        except ImportError:
            raise RenderError("--out .mp4 needs imageio with its ffmpeg plugin (pip install imageio "
                               "imageio-ffmpeg); .gif needs nothing more") from None
    os.replace(tmp, path)


def render(folder: str, out: str, masses: Sequence[float] = (1.0,), which: str = "latest", noise_prob: float = 0.0,
           adversary: bool = False, seed: int = 0, steps: Optional[int] = None, height: int = 240, width: int = 320,
           camera: Optional[str] = None, progress=print) -> List[Episode]:
    """Render the episodes (one per mass) into ``out``; returns them."""
    from arjax import export
    name = {"latest": export.LATEST, "best": export.BEST}[which]
    policy_file = export.load_exported(os.path.join(folder, name))
    ext = os.path.splitext(out)[1].lower()
    if ext == ".html" and is_playground(policy_file.config.env):
        raise RenderError("--out .html: brax's viewer draws brax envs only; for a Playground env write "
                          ".png, .gif or .mp4")
    rollouts = make_rollout(policy_file, noise_prob, adversary, steps)  # one env build, one compile for all masses
    renderer = None
    if ext != ".html":  # a missing GL backend fails here, before the episodes compile
        renderer = open_renderer(rollouts.mj_model, height, width)
    try:
        episodes = [rollouts.play(m, seed) for m in masses]
        for m, ep in zip(masses, episodes):
            progress(f"mass {m:g}: return {ep.episode_return:.1f} over {len(ep.frames) - 1} steps")
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        if ext == ".html":
            write_html(out, episodes[0])
        elif ext == ".png":
            rows = [draw(renderer, ep, camera, filmstrip_frames(len(ep.frames))) for ep in episodes]
            write_images(out, [filmstrip(rows)], VIDEO_FPS)
        else:
            ep = episodes[0]
            shown = video_frames(len(ep.frames), ep.dt)
            write_images(out, draw(renderer, ep, camera, shown), 1.0 / (shown.step * ep.dt))
    finally:
        if renderer is not None:
            renderer.close()
    progress(f"wrote {out}")
    return episodes


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = parse_args(argv)
    return run_command(lambda: _main(args))


def _main(args) -> int:
    masses = check_args(args)
    if "MUJOCO_GL" not in os.environ:  # read when mujoco is first imported, below
        os.environ["MUJOCO_GL"] = default_gl_backend()
    render(args.run, args.out, masses, args.policy, args.noise_prob, args.adversary, args.seed, args.steps,
           args.height, args.width, args.camera)
    return 0


if __name__ == "__main__":
    sys.exit(main())
