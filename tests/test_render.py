"""arjax.render: the rendered episode is the evaluation's episode (its return equals the reference
``make_episode_return`` of the same key), and each output format holds what it should."""

import json
import os

import jax
import numpy as np
import pytest

from arjax import export, render
from arjax.config import CPU, validate
from arjax.grid import make_adversarial_policy, make_episode_return, make_policy
from arjax.train import make_trainer

# spring: the check does not depend on the physics, and it compiles fast (conftest.py)
SMALL = validate(CPU.replace(env="inverted_pendulum", backend="spring", num_envs=4, hidden=(8, 8), param_groups=2,
                             episode_length=40, method="pr", alpha=0.3))


@pytest.fixture(scope="module")
def policy_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("run")
    trainer = make_trainer(SMALL)
    ts = jax.device_get(jax.jit(trainer.init)(jax.random.PRNGKey(1)))
    # Params that do something: an untrained actor of small weights would keep the pole up either way.
    scale = lambda tree: jax.tree.map(lambda x: 8.0 * x, tree)
    export.export_policy(str(folder / export.LATEST), scale(ts.actor), ts.obs_stats, SMALL, 3,
                         adversary=scale(ts.adversary))
    return str(folder), trainer


@pytest.mark.parametrize("adversary", [False, True])
def test_the_rendered_episode_is_the_evaluations(policy_folder, adversary):
    folder, trainer = policy_folder
    p = export.load_exported(os.path.join(folder, export.LATEST))
    ep = render.rollout(p, mass=1.5, noise_prob=0.3, adversary=adversary, seed=4)
    if adversary:
        policy, params = make_adversarial_policy(trainer.env, SMALL), (p.actor, p.adversary, p.obs_stats, SMALL.alpha)
    else:
        policy, params = make_policy(trainer.env, SMALL), (p.actor, p.obs_stats)
    reference = make_episode_return(trainer.env, policy)(params, jax.random.PRNGKey(4), 1.5, 0.3)
    assert ep.episode_return == pytest.approx(float(reference), rel=1e-5)
    assert 2 <= len(ep.frames) <= SMALL.episode_length + 1  # the reset state, then every step to the first done
    assert all(np.all(np.isfinite(f.q)) for f in ep.frames)


def test_html_holds_every_frame(policy_folder, tmp_path):
    folder, _ = policy_folder
    out = str(tmp_path / "e.html")
    (ep,) = render.render(folder, out, [1.0], progress=lambda s: None)
    text = open(out).read()
    assert "<html" in text.lower()
    # the page embeds the system and every frame's body poses, compressed
    import base64
    import re
    import zlib
    (blob,) = re.findall(r"[A-Za-z0-9+/=]{200,}", text)
    shown = json.loads(zlib.decompress(base64.b64decode(blob)))
    assert len(shown["states"]["x"]) == len(ep.frames)
    np.testing.assert_allclose(shown["states"]["x"][-1]["pos"], np.asarray(ep.frames[-1].x.pos), rtol=1e-5)


class FakeRenderer:
    """Stands in for MuJoCo's renderer (the suite runs with MUJOCO_GL=disable): each image's red encodes the
    frame's first coordinate, so a test can tell which frames were drawn, and its green the count of images
    drawn, so no two are alike (a GIF merges repeated frames)."""

    def __init__(self, height, width):
        self.height, self.width, self.q, self.drawn = height, width, None, 0

    def update_scene(self, data, camera):
        self.q = float(data.qpos[0])

    def render(self):
        self.drawn += 1
        image = np.zeros((self.height, self.width, 3), np.uint8)
        image[..., 0], image[..., 1] = int(np.clip(128 + 100 * self.q, 0, 255)), 7 * self.drawn % 256
        return image

    def close(self):
        pass


def test_gif_mp4_and_filmstrip_hold_the_drawn_frames(policy_folder, tmp_path, monkeypatch):
    from PIL import Image
    renderers = []
    monkeypatch.setattr(render, "open_renderer",
                        lambda model, h, w: renderers.append(FakeRenderer(h, w)) or renderers[-1])
    folder, _ = policy_folder
    quiet = lambda s: None
    eps = render.render(folder, str(tmp_path / "e.png"), [1.0, 2.0], height=4, width=6, progress=quiet)
    strip = np.asarray(Image.open(tmp_path / "e.png"))
    assert strip.shape == (2 * 4, render.FILMSTRIP_FRAMES * 6, 3)
    assert renderers[-1].drawn == 2 * render.FILMSTRIP_FRAMES  # only the still's frames are drawn
    for row, ep in enumerate(eps):  # first and last frame of each episode, left and right
        for col, frame in ((0, ep.frames[0]), (-1, ep.frames[-1])):
            expect = int(np.clip(128 + 100 * float(frame.q[0]), 0, 255))
            assert strip[4 * row, col, 0] == expect
    (ep,) = render.render(folder, str(tmp_path / "e.gif"), [1.0], height=4, width=6, progress=quiet)
    shown = len(render.video_frames(len(ep.frames), ep.dt))
    assert Image.open(tmp_path / "e.gif").n_frames == shown
    try:
        import imageio.v3 as iio
    except ImportError:
        return
    render.render(folder, str(tmp_path / "e.mp4"), [1.0], height=16, width=16, progress=quiet)
    assert iio.imread(tmp_path / "e.mp4").shape == (shown, 16, 16, 3)


@pytest.mark.skipif(render.default_gl_backend() == "glfw", reason="no EGL or OSMesa library on this machine")
def test_the_command_draws_a_filmstrip_with_mujocos_renderer(policy_folder, tmp_path):
    """MuJoCo's real offscreen renderer, in a process of its own (the suite's disables GL)."""
    import subprocess
    import sys
    from PIL import Image
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = tmp_path / "strip.png"
    done = subprocess.run([sys.executable, "-m", "arjax.render", policy_folder[0], "--out", str(out), "--mass",
                           "1,2", "--height", "24", "--width", "32"], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    image = np.asarray(Image.open(out))
    assert image.shape == (48, render.FILMSTRIP_FRAMES * 32, 3) and image.std() > 5  # a scene, not a blank


def test_no_gl_is_one_line(policy_folder, tmp_path, monkeypatch):
    import mujoco

    def no_gl(*a, **k):
        raise mujoco.FatalError("an OpenGL platform library has not been loaded into this process\nmore")
    monkeypatch.setattr(mujoco, "Renderer", no_gl)
    with pytest.raises(RuntimeError, match=r"no OpenGL backend .*x\.html") as err:
        render.render(policy_folder[0], str(tmp_path / "e.gif"), [1.0], progress=lambda s: None)
    assert "\n" not in str(err.value)


def test_filmstrip_and_video_frames():
    assert render.filmstrip_frames(10, frames=4) == [0, 3, 6, 9] and render.filmstrip_frames(3, frames=4) == [0, 1, 1, 2]
    rows = [[np.full((2, 3, 3), i, np.uint8) for i in range(4)], [np.full((2, 3, 3), 7, np.uint8)] * 4]
    strip = render.filmstrip(rows)
    assert strip.shape == (4, 12, 3)
    assert [strip[0, 3 * j, 0] for j in range(4)] == [0, 1, 2, 3] and np.all(strip[2:] == 7)
    assert list(render.video_frames(9, 0.008)) == [0, 4, 8] and list(render.video_frames(3, 0.05)) == [0, 1, 2]


@pytest.mark.parametrize("argv, says", [
    (["r", "--out", "x.avi"], "must end in one of"),
    (["r", "--out", "x.gif", "--mass", "1,2"], "several --mass"),
    (["r", "--out", "x.png", "--mass", "0"], "every mass must be finite and > 0"),
    (["r", "--out", "x.png", "--mass", "heavy"], "must be a number"),
    (["r", "--out", "x.gif", "--noise-prob", "2"], "--noise-prob"),
])
def test_bad_input_is_one_line(argv, says, capsys):
    assert render.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and says in err and "\n" not in err


def test_missing_policy_and_missing_adversary_are_one_line(policy_folder, tmp_path, capsys):
    assert render.main([str(tmp_path), "--out", str(tmp_path / "x.html")]) == 1
    assert "no exported policy" in capsys.readouterr().err
    folder, _ = policy_folder
    p = export.load_exported(os.path.join(folder, export.LATEST))
    export.export_policy(str(tmp_path / export.LATEST), p.actor, p.obs_stats, p.config, 1)  # no adversary
    assert render.main([str(tmp_path), "--out", str(tmp_path / "x.html"), "--adversary"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "holds no adversary" in err[0]
