"""The conditions block: read from the run directory, completed from the logs, else unknown."""

from __future__ import annotations

from pathlib import Path

import pytest

from duss.errors import ConfigError
from report import CONDITION_KEYS, score_run
from tests.report.synth import LINE3, formation_row, write_flight


def _run(tmp_path: Path) -> Path:
    return write_flight(
        tmp_path, (1, 2, 3), 2.0, lambda vid, t: formation_row(*LINE3[vid], LINE3[vid], spacing=8.0)
    )


def test_yaml_conditions_nested_block(tmp_path: Path) -> None:
    run = _run(tmp_path)
    (run / "conditions.yaml").write_text(
        "conditions:\n  wind: 3 m/s gusts\n  link_loss: 10% bernoulli\n  simulator: duss sitl\n"
    )
    c = score_run(run).conditions
    assert c["wind"] == "3 m/s gusts" and c["link_loss"] == "10% bernoulli"
    assert c["vehicle_count"] == "3 (from logs)" and c["formation_spacing_m"] == "8 (from logs)"
    assert c["potential_form"] == "unknown"
    assert set(CONDITION_KEYS) <= set(c)


def test_without_conditions_everything_is_stated(tmp_path: Path) -> None:
    c = score_run(_run(tmp_path)).conditions
    assert all(c[k] != "" for k in CONDITION_KEYS) and c["wind"] == "unknown"


def test_broken_conditions_file(tmp_path: Path) -> None:
    run = _run(tmp_path)
    (run / "conditions.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"conditions\.json"):
        score_run(run)


def test_aliases_count_as_stated(tmp_path: Path) -> None:
    run = _run(tmp_path)
    (run / "conditions.json").write_text(
        '{"vehicles": 3, "position_noise_m": 0.0, "cvpf": {"alpha": 10}, "link_delay": "none"}'
    )
    c = score_run(run).conditions
    assert "vehicle_count" not in c and "position_noise" not in c and "cvpf_params" not in c
    assert c["vehicles"] == 3 and c["wind"] == "unknown"
