"""The test command: pytest on 2 xdist workers, and once more for any test whose worker *crashed*.

    python tests/suite.py [pytest args...]

jaxlib's CPU executable serialization, which the persistent compilation cache calls after each compile,
can kill a long-lived xdist worker (`Fatal Python error: Aborted` or `Segmentation fault` inside
`compilation_cache.put_executable_and_time`), and a fresh process then passes the same tests. A crash is
not a test result, so the tests that were running in a crashed worker run again, in a fresh process, and
their second result counts. A test that *fails* is never rerun: any failure that is not a crash keeps the
suite red.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET

CRASH = "crashed while running"


def _failures(junit_path: str):
    """(crashed test ids, other failing test ids) from a junit XML report."""
    crashed, failed = [], []
    for case in ET.parse(junit_path).getroot().iter("testcase"):
        problems = case.findall("failure") + case.findall("error")
        if not problems:
            continue
        path = case.get("file") or case.get("classname", "").replace(".", "/") + ".py"
        test_id = f"{path}::{case.get('name')}"
        text = " ".join((p.get("message") or "") + (p.text or "") for p in problems)
        (crashed if CRASH in text else failed).append(test_id)
    return crashed, failed


def main(args) -> int:
    base = [sys.executable, "-m", "pytest", "-n", "2", "--dist", "loadgroup"]
    with tempfile.TemporaryDirectory() as tmp:
        junit = os.path.join(tmp, "first.xml")
        code = subprocess.call(base + ["--junitxml", junit] + args)
        if code == 0 or not os.path.exists(junit):
            return code
        crashed, failed = _failures(junit)
        if failed or not crashed:
            return code
        print(f"\n{len(crashed)} test(s) ran in a crashed worker and run again: {', '.join(crashed)}", flush=True)
        return subprocess.call(base + crashed)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
