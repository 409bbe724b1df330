"""Running the `duss` command as a user does, for tests of its error handling."""

from __future__ import annotations

import subprocess
import sys


def duss_refuses(args: list[str], message: str, timeout_s: float = 60.0) -> None:
    """`python -m duss ARGS` must exit 2 with one line on stderr that contains `message` (a
    user's mistake is one clear line, not a traceback)."""
    out = subprocess.run(
        [sys.executable, "-m", "duss", *args], capture_output=True, text=True, timeout=timeout_s
    )
    assert out.returncode == 2, out.stdout + out.stderr
    err = out.stderr.strip().splitlines()
    assert len(err) == 1 and message in err[0], out.stderr
