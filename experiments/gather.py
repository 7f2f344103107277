"""Fold each sweep folder's finished member folders into one ``members.json``, before the folder goes
into results/.

    python -m experiments.gather results/<figure>/<env>/training/pr [SWEEP ...]

A sweep writes one folder per member (config.json, metrics.jsonl, curve.png); results/ keeps one file
per sweep instead (``arjax.run_io.gather_members`` says what it holds). ``experiments.assemble`` reads
the members from either layout. Folders with checkpoints or exported policies are left as they are.
"""

from __future__ import annotations

import os
import sys

from arjax.config import ConfigError
from experiments.common import experiment_parser, main_guard


def main(argv=None) -> int:
    p = experiment_parser("python -m experiments.gather", __doc__)
    p.add_argument("sweeps", nargs="+", help="sweep folders whose member folders are gathered")
    args = p.parse_args(argv)

    def run():
        missing = [d for d in args.sweeps if not os.path.isdir(d)]
        if missing:
            raise ConfigError(f"folders {missing} do not exist")
        from arjax.run_io import gather_members
        for sweep in args.sweeps:
            names = gather_members(sweep)
            print(f"{sweep}: {len(names)} member folder{'s' * (len(names) != 1)} gathered into members.json"
                  + (f" ({', '.join(names)})" if names else ""))
        return 0
    return main_guard(run)


if __name__ == "__main__":
    sys.exit(main())
