"""``arjax train | sweep | evaluate | render | bench ...``: one console script over the modules' own command lines
(``python -m arjax.train`` and the rest take the same flags), and the parser class they all use. It
imports nothing heavy, so a command line can refuse bad input before JAX loads."""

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
    "env": f"one of the paper's {', '.join(ENVS)}, or brax's {', '.join(BRAX_ENVS[len(ENVS):])}",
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


def add_config_flags(parser, skip: Sequence[str] = ()) -> None:
    """One flag per Config field (``config_flag``), each defaulting to None (the preset's value): the train
    and sweep command lines get their config flags from here, and ``config_overrides`` reads them back."""
    # --steps first, where --help has always listed it
    for f in sorted(dataclasses.fields(Config), key=lambda f: f.name != "total_steps"):
        if f.name in skip:
            continue
        flag = config_flag(f.name)
        if f.type in ("bool", bool):
            parser.add_argument(flag, dest=f.name, action=argparse.BooleanOptionalAction, default=None,
                                help=CONFIG_HELP.get(f.name))
        else:
            parser.add_argument(flag, dest=f.name, type=field_parser(f), default=None, help=CONFIG_HELP.get(f.name))


def config_overrides(args: argparse.Namespace) -> dict:
    """The Config fields that the command line set."""
    return {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)
            if getattr(args, f.name, None) is not None}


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
