"""``arjax train | sweep | evaluate | bench ...``: one console script over the modules' own command lines
(``python -m arjax.train`` and the rest take the same flags)."""

from __future__ import annotations

import sys
from typing import Optional, Sequence

COMMANDS = {"train": "arjax.runner", "sweep": "arjax.sweep", "evaluate": "arjax.evaluate", "bench": "arjax.bench"}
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
