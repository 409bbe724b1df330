"""The PX4 test policy of tests/conftest.py: with DUSS_PX4_BIN set, a skipped PX4 test fails."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = """
import pytest

@pytest.mark.px4
def test_needs_px4():
    pytest.skip("no PX4 here")

def test_plain_skip():
    pytest.skip("not about PX4")
"""


@pytest.mark.parametrize(
    ("px4_bin", "failed", "skipped"), [("", 0, 2), ("/some/px4", 1, 1)], ids=["unset", "set"]
)
def test_a_skipped_px4_test_fails_when_px4_is_named(
    tmp_path: Path, px4_bin: str, failed: int, skipped: int
) -> None:
    (tmp_path / "test_sample.py").write_text(SAMPLE)
    env = dict(os.environ, DUSS_PX4_BIN=px4_bin, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "tests.conftest",
            "-q",
            "-rfs",
            "-p",
            "no:cacheprovider",
            "-p",
            "no:xdist",
            "--rootdir",
            str(tmp_path),
            "-c",
            "/dev/null",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    text = out.stdout + out.stderr
    assert f"{failed} failed" in text if failed else "failed" not in text, text
    assert f"{skipped} skipped" in text, text
    if failed:
        assert "skipped although DUSS_PX4_BIN=/some/px4" in text, text
