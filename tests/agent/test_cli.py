"""`duss agent` refuses a wrong start with one line naming the problem and exit code 2."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from duss.launch import ProcessGroup, duss_command
from duss.stack import swarm_ports
from swarmconfig import dump_swarm, sitl_swarm


def _config(tmp_path: Path, ports: Any, edit: Any = None) -> Path:
    cfg = sitl_swarm(
        2,
        **swarm_ports(ports),
    )
    path = dump_swarm(cfg, tmp_path / "swarm.yaml")
    doc = yaml.safe_load(path.read_text())
    if edit is not None:
        edit(doc)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _run(procs: ProcessGroup, cfg: Path, *args: str) -> tuple[int, list[str]]:
    child = procs.start("agent", duss_command("agent", "--config", str(cfg), *args))
    try:
        rc = child.popen.wait(timeout=60)
    except subprocess.TimeoutExpired:
        procs.stop(child)
        raise AssertionError(f"agent did not exit:\n{child.log_text()}") from None
    procs.stop(child)  # closes the log file
    lines = [ln for ln in child.log_text().splitlines() if ln.strip()]
    return rc, lines


def _field(doc: dict[str, Any], key_file: str | None) -> None:
    doc["kind"] = "field"
    doc["key_file"] = key_file


CASES = {
    "unknown-key": (lambda d: d["agent"].update(bogus_knob=1), ("bogus_knob",)),
    "missing-key-file": (lambda d: _field(d, "/nonexistent/duss.key"), ("/nonexistent/duss.key",)),
    "field-without-key": (lambda d: _field(d, None), ("key",)),
    "bad-url": (
        lambda d: d["vehicles"][0].update(autopilot="udpin://not a host:x"),
        ("udpin://not a host:x",),
    ),
    "unknown-vehicle": (None, ("vehicle id 9",)),
    "unreachable-autopilot": (None, ("no autopilot answered",)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_wrong_start_fails_with_one_line(
    procs: ProcessGroup, ports: Any, tmp_path: Path, case: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("DUSS_SWARM_KEY", raising=False)
    edit, needles = CASES[case]
    cfg = _config(tmp_path, ports, edit)
    vid = "9" if case == "unknown-vehicle" else "1"
    rc, lines = _run(
        procs, cfg, "--id", vid, "--connect-timeout", "1.5", "--run-dir", str(tmp_path / "run")
    )
    errors = [ln for ln in lines if "error" in ln.lower()]
    assert rc == 2, lines
    assert len(errors) == 1, lines
    assert not any("Traceback" in ln for ln in lines), lines
    for needle in needles:
        assert needle in errors[0], errors[0]
    assert not (tmp_path / "run" / "vehicle-1.csv").exists()  # nothing started


def test_shipped_field_config_refuses_to_start_without_its_key(
    procs: ProcessGroup, tmp_path: Path
) -> None:
    cfg = Path(__file__).resolve().parents[2] / "configs" / "field-3.yaml"
    rc, lines = _run(procs, cfg, "--id", "1", "--run-dir", str(tmp_path / "run"))
    errors = [ln for ln in lines if "error" in ln.lower()]
    assert rc == 2 and len(errors) == 1, lines
    assert "/etc/duss/swarm.key" in errors[0] and "duss keygen" in errors[0], errors[0]
