"""The PX4 test policy of tests/conftest.py: with DUSS_PX4_BIN set, a skipped PX4 test fails;
a PX4 test that failed after PX4's own sensors went silent runs once more, nothing else does."""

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


FAULTS = """
import pytest

STALL = "WARN  [health_and_arming_checks] Preflight Fail: No valid data from Baro 0\\n"

def _px4_said(tmp_path, text):
    out = tmp_path / "run" / "px4" / "vehicle-1" / "out.log"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)

@pytest.mark.px4
def test_px4_stalled_every_time(tmp_path):
    _px4_said(tmp_path, STALL)
    assert False, "timed out waiting for hovering"

@pytest.mark.px4
def test_px4_stalled_once(tmp_path, request):
    first = not (tmp_path.parent / "ran-once").exists()
    (tmp_path.parent / "ran-once").touch()
    if first:
        _px4_said(tmp_path, STALL)
        assert False, "timed out waiting for hovering"

@pytest.mark.px4
def test_px4_fine_the_test_wrong(tmp_path):
    _px4_said(tmp_path, "INFO  [commander] Ready for takeoff!\\n")
    assert False, "a DUSS failure"

def test_sim_with_the_same_words(tmp_path):
    _px4_said(tmp_path, STALL)
    assert False, "not a PX4 test"
"""


def _pytest(tmp_path: Path, sample: str, px4_bin: str) -> str:
    (tmp_path / "test_sample.py").write_text(sample)
    env = dict(os.environ, DUSS_PX4_BIN=px4_bin, PYTHONPATH=str(ROOT))
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-p",
            "tests.conftest",
            "-q",
            "-rfsR",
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
    return out.stdout + out.stderr


def test_only_a_px4_sensor_stall_earns_a_px4_test_one_rerun(tmp_path: Path) -> None:
    text = _pytest(tmp_path, FAULTS, "/some/px4")
    assert "3 failed, 1 passed" in text and "2 rerun" in text, text
    assert "RERUN test_sample.py::test_px4_stalled_every_time" in text, text
    assert "RERUN test_sample.py::test_px4_stalled_once" in text, text
    assert "PASSED test_sample.py::test_px4_stalled_once" in text, text
    assert "Px4InternalFault: PX4 stopped publishing its SIH sensors" in text, text
    assert "no valid data from Baro 0" in text, text
    assert "a DUSS failure" in text and "not a PX4 test" in text, text


@pytest.mark.parametrize(
    ("px4_bin", "failed", "skipped"), [("", 0, 2), ("/some/px4", 1, 1)], ids=["unset", "set"]
)
def test_a_skipped_px4_test_fails_when_px4_is_named(
    tmp_path: Path, px4_bin: str, failed: int, skipped: int
) -> None:
    text = _pytest(tmp_path, SAMPLE, px4_bin)
    assert f"{failed} failed" in text if failed else "failed" not in text, text
    assert f"{skipped} skipped" in text, text
    if failed:
        assert "skipped although DUSS_PX4_BIN=/some/px4" in text, text
