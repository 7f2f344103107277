"""``arjax train | sweep | evaluate | render | bench ...``: one console script over the modules' own command lines
(``python -m arjax.train`` and the rest take the same flags), the parser class they all use, and the one
mapping from errors to exit statuses (``run_command``). It imports nothing heavy, so a command line can
refuse bad input before JAX loads: that is why the package imports JAX, orbax and brax inside functions
rather than at the top of its modules."""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import typing
from typing import Optional, Sequence

from arjax.config import BACKENDS, BRAX_ENVS, ENVS, EXPLORATIONS, METHODS, Config


class OneLineErrors(argparse.ArgumentParser):
    """The parser of every arjax command line: a bad flag prints one line and a pointer to --help instead of
    the whole usage."""

    def error(self, message):
        print(f"error: {message} (`{self.prog} --help` lists the flags)", file=sys.stderr)
        raise SystemExit(2)

CONFIG_HELP = {
    "env": f"one of the paper's {', '.join(ENVS)}, or brax's {', '.join(BRAX_ENVS[len(ENVS):])}, or "
           "playground:<name> for a MuJoCo Playground env (pip install 'arjax[playground]')",
    "backend": f"physics pipeline, one of {', '.join(BACKENDS)} (default mjx; swimmer supports only "
               "'generalized' in brax and picks it automatically)",
    "method": f"one of {', '.join(METHODS)}: PR-MDP, NR-MDP, or DDPG (baseline, adversary never used)",
    "alpha": "the uncertainty alpha in [0, 1]",
    "ratio": "N: actor updates per adversary update (Algorithm 1)",
    "flipped": "N adversary updates per actor update instead (the paper's MaxMin)",
    "off_policy": "act with the actor alone, learn the robust criterion",
    "exploration": f"one of {', '.join(EXPLORATIONS)}",
    "num_envs": "parallel environments",
    "total_steps": "env steps summed over all envs (accepts 5e6)",
    "mass_range": "domain randomisation: 'lo,hi' re-draws each env's relative mass at reset",
    "hidden": "hidden widths of the actor and adversary (and critic), comma separated, e.g. 256,256",
    "critic_hidden": "the critic's hidden widths, if not --hidden's",
    "backbone": "ddpg (Algorithm 1) or td3: twin critics, smoothed targets, delayed policy updates",
    "policy_delay": "td3: critic updates per policy update",
    "update_order": "sequential (Algorithm 1: N + 1 chained policy/critic pairs per round) or simultaneous: one "
                    "step per round for each network, from the round's starting parameters, on the mean "
                    "gradient of its batches (beyond the paper; docs/training.md)",
    "critic_atoms": "0: a scalar critic; else a categorical (C51) critic of that many atoms on [v_min, v_max] "
                    "(beyond the paper; docs/training.md)",
    "ls_iterations": "opt-in: override MJX line-search iterations (changes the physics)",
    "rounds_per_step": "update rounds (N major + 1 minor update) per vectorised env step",
    "eval_inline": "evaluate inside training: eval_envs probe envs ride in the training batch with a snapshot "
                   "of the deterministic actor, one episode per episode_length steps (eval_every unused)",
}


def field_parser(field: dataclasses.Field):
    hint = typing.get_type_hints(Config)[field.name]
    if field.name in ("hidden", "critic_hidden"):
        return lambda s: tuple(int(x) for x in s.split(",") if x)
    if field.name == "mass_range":
        return lambda s: tuple(float(x) for x in s.split(","))
    if hint in (int, Optional[int]):
        def as_int(s):
            v = float(s)
            if not math.isfinite(v):
                raise argparse.ArgumentTypeError(f"{s!r} is not a finite number")
            if v != int(v):
                raise argparse.ArgumentTypeError(f"{s!r} is not an integer")
            return int(v)
        return as_int
    if hint is float:
        return float
    return str


def config_flag(field_name: str) -> str:
    """The train CLI's flag for a Config field: ``--steps`` for total_steps (it accepts 5e6), else the
    field's name with dashes."""
    return "--steps" if field_name == "total_steps" else "--" + field_name.replace("_", "-")


# The Config fields under --help's headings, in the order config.py declares them.
CONFIG_GROUPS = {
    "environment": ("env", "backend", "episode_length", "num_envs", "mass_scale", "mass_range",
                    "train_action_noise_prob", "ls_iterations"),
    "the action-robust criterion (paper, Section 3-4)": ("method", "alpha", "ratio", "flipped", "off_policy",
                                                          "freeze_actor"),
    "the learner": ("backbone", "policy_delay", "target_noise", "target_noise_clip", "update_order", "critic_atoms",
                    "critic_v_min", "critic_v_max"),
    "exploration": ("exploration", "ou_theta", "ou_sigma", "ou_dt", "param_sigma", "param_desired_sigma",
                    "param_adapt", "param_interval", "param_adapt_every", "param_groups", "noisy_adversary"),
    "networks and optimisation": ("hidden", "critic_hidden", "activation", "critic_layer_norm", "actor_lr",
                                  "adversary_lr", "critic_lr", "critic_weight_decay", "gamma", "tau", "batch_size",
                                  "replay_capacity", "rounds_per_step", "obs_norm", "obs_clip"),
    "schedule, evaluation and checkpoints": ("total_steps", "steps_per_epoch", "learning_starts", "eval_every",
                                             "eval_envs", "eval_inline", "checkpoint_every", "seed"),
}


def _defaults(name: str) -> str:
    """The presets' values of a field, for --help: one value where fast and cpu agree."""
    from arjax.config import PRESETS
    fast, cpu = getattr(PRESETS["fast"], name), getattr(PRESETS["cpu"], name)
    show = lambda v: ",".join(map(str, v)) if isinstance(v, tuple) else "unset" if v in (None, "") else str(v)
    return f"default {show(fast)}" if fast == cpu else f"default: fast {show(fast)}, cpu {show(cpu)}"


def add_config_flags(parser, skip: Sequence[str] = ()) -> None:
    """One flag per Config field (``config_flag``) under CONFIG_GROUPS' headings, each defaulting to None
    (the preset's value, shown in --help): the train and sweep command lines get their config flags from
    here, and ``config_overrides`` reads them back."""
    fields = {f.name: f for f in dataclasses.fields(Config)}
    for title, names in CONFIG_GROUPS.items():
        group = parser.add_argument_group(title)
        for name in names:
            if name in skip:
                continue
            f = fields[name]
            text = "; ".join(t for t in (CONFIG_HELP.get(name), _defaults(name)) if t)
            if f.type in ("bool", bool):
                group.add_argument(config_flag(name), dest=name, action=argparse.BooleanOptionalAction, default=None,
                                   help=text)
            else:
                group.add_argument(config_flag(name), dest=name, type=field_parser(f), default=None,
                                   help=text.replace("%", "%%"))


def config_overrides(args: argparse.Namespace) -> dict:
    """The Config fields that the command line set."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)
            if getattr(args, f.name, None) is not None}


def jax_backend() -> str:
    """``jax.default_backend()``, or a ``ConfigError`` in one line where the platform that JAX_PLATFORMS names
    cannot start (JAX itself ends in a bare AssertionError after a long traceback)."""
    import os

    from arjax.config import ConfigError
    try:
        import jax
        return jax.default_backend()
    except (RuntimeError, AssertionError) as exc:
        wanted = os.environ.get("JAX_PLATFORMS", "")
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"JAX could not start the {wanted or 'default'} backend ({detail}); "
                          + ("unset JAX_PLATFORMS to run on what is here, or install the jaxlib that matches it"
                             if wanted else "check the jaxlib install")) from None


def add_distributed_flags(parser) -> None:
    g = parser.add_argument_group("several processes (JAX's multi-controller runtime)")
    g.add_argument("--distributed", action="store_true",
                   help="start jax.distributed first: auto-detected under SLURM and Open MPI, else from the three "
                        "flags below; a run is then sharded over every process's devices, a sweep's "
                        "members are spread over the processes")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT", help="process 0's coordinator address")
    g.add_argument("--num-processes", type=int, default=None)
    g.add_argument("--process-id", type=int, default=None)


def start_distributed(args) -> tuple:
    """(this process's index, the process count), (0, 1) without --distributed. It must run before anything
    asks JAX for a backend; ConfigError in one line where the runtime cannot start."""
    from arjax.config import ConfigError
    given = {k: v for k, v in (("coordinator_address", args.coordinator), ("num_processes", args.num_processes),
                               ("process_id", args.process_id)) if v is not None}
    if not args.distributed:
        if given:
            raise ConfigError("--coordinator, --num-processes and --process-id need --distributed")
        return 0, 1
    import jax
    try:
        jax.distributed.initialize(**given)
    except (RuntimeError, ValueError) as exc:
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"--distributed: JAX's distributed runtime did not start ({detail}); under SLURM or "
                          "Open MPI it needs no flags, elsewhere pass --coordinator, --num-processes and "
                          "--process-id") from None
    return jax.process_index(), jax.process_count()


# The processes of a sweep train slices that can differ by hours; a barrier of days waits for them all.
BARRIER_TIMEOUT_S = 30 * 24 * 3600


def wait_for_every_process(name: str) -> None:
    """Block until every process of the distributed runtime has reached the barrier ``name``; at once with
    one process. It waits through the coordination service, not through a collective: a collective's
    context gives up after 30 s, and a process whose members train longer would be taken for lost."""
    from jax._src import distributed  # the client JAX and orbax wait on; jax.distributed does not export it
    client = distributed.global_state.client
    if client is not None:
        client.wait_at_barrier(name, BARRIER_TIMEOUT_S * 1000)


# The errors every command reports as one `error:` line, and their exit status: 2 for bad input, 1 for a
# run that failed (a damaged file, a full or read-only disk, a diverged loss). A class is looked up only
# once its module is loaded, since an error of a module never imported cannot have been raised, and
# importing orbax or JAX here would undo the early validation.
EXIT_STATUS = (("arjax.config", "ConfigError", 2), ("arjax.grid", "EvaluationError", 2),
               ("arjax.checkpoint", "CheckpointError", 1), ("arjax.export", "ExportError", 1),
               ("arjax.render", "RenderError", 1), ("builtins", "FloatingPointError", 1), ("builtins", "OSError", 1))


def exit_status(exc: BaseException) -> Optional[int]:
    """The exit status of an error in EXIT_STATUS, or None for any other (a bug, which keeps its traceback)."""
    for module, name, status in EXIT_STATUS:
        cls = getattr(sys.modules.get(module), name, None)
        if cls is not None and isinstance(exc, cls):
            return status
    return None


def run_command(body: typing.Callable[[], int], stop_hint: str = "") -> int:
    """``body()``'s exit status. An error of EXIT_STATUS ends as one line on stderr and its status; a SIGTERM
    stop (arjax.stopping.Stopped) as its line, ``stop_hint`` where it can be resumed, and 143; a SIGTERM before
    the training loop takes it over (arjax.stopping.sigterm_stops_setup) is such a stop too."""
    from arjax.stopping import STOPPED_EXIT_CODE, Stopped, sigterm_stops_setup
    try:
        with sigterm_stops_setup():
            return body()
    except Stopped as exc:
        print(f"{exc}{stop_hint if exc.resumable else ''}", file=sys.stderr)
        return STOPPED_EXIT_CODE
    except Exception as exc:
        status = exit_status(exc)
        if status is None:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return status


COMMANDS = {"train": "arjax.runner", "sweep": "arjax.sweep", "evaluate": "arjax.evaluate", "render": "arjax.render",
            "bench": "arjax.bench"}
USAGE = f"usage: arjax {{{','.join(COMMANDS)}}} [flags]   (arjax COMMAND --help lists a command's flags)"


def main(argv: Optional[Sequence[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    if argv[0] not in COMMANDS:
        print(f"error: unknown command {argv[0]!r}; {USAGE}", file=sys.stderr)
        return 2
    import importlib
    return importlib.import_module(COMMANDS[argv[0]]).main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
