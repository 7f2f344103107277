"""``arjax train | sweep | evaluate | render | bench ...``: one console script over the modules' own command lines
(``python -m arjax.train`` and the rest take the same flags), and the parser class they all use. It
imports nothing heavy, so a command line can refuse bad input before JAX loads."""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence


class OneLineErrors(argparse.ArgumentParser):
    """The parser of every arjax command line: a bad flag prints one line and a pointer to --help instead of
    the whole usage."""

    def error(self, message):
        print(f"error: {message} (`{self.prog} --help` lists the flags)", file=sys.stderr)
        raise SystemExit(2)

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
