"""Mission files: the shipped ones load; every mistake gets an error that names it."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest
import yaml

from duss.errors import ConfigError
from gcs.mission_file import (
    GotoStep,
    LandStep,
    SetFormationStep,
    TakeoffStep,
    WaitFormedStep,
    describe,
    load_mission,
    parse_mission,
)

MISSIONS = Path(__file__).resolve().parents[2] / "configs" / "missions"


def test_paper_mission_is_the_papers_flight() -> None:
    spec = load_mission(MISSIONS / "paper.yaml")
    kinds = [type(s) for s in spec.steps]
    assert kinds[0] is TakeoffStep and kinds[-1] is LandStep
    shapes = [s.shape for s in spec.steps if isinstance(s, SetFormationStep)]
    assert shapes[0] == "line"
    changes = sum(1 for a, b in itertools.pairwise(shapes) if {a, b} == {"line", "triangle"})
    assert changes >= 3  # line <-> triangle several times
    assert any(isinstance(s, GotoStep) for s in spec.steps)
    # every formation change is followed by a wait until formed
    for i, s in enumerate(spec.steps):
        if isinstance(s, SetFormationStep):
            assert isinstance(spec.steps[i + 1], WaitFormedStep)


def test_quick_mission_has_the_paper_structure() -> None:
    paper = load_mission(MISSIONS / "paper.yaml")
    quick = load_mission(MISSIONS / "quick.yaml")
    kinds = [type(s).__name__ for s in quick.steps]
    assert kinds[0] == "TakeoffStep" and kinds[-1] == "LandStep" and "GotoStep" in kinds
    shapes = [s.shape for s in quick.steps if isinstance(s, SetFormationStep)]
    assert shapes == ["line", "triangle", "line"]
    assert quick.total_timeout_s < paper.total_timeout_s


def test_step_forms_and_defaults() -> None:
    spec = parse_mission(
        {
            "name": "x",
            "steps": ["land", {"hover": 3}, {"takeoff": None}, {"goto": {"x": 1, "y": 2}}],
        }
    )
    land, hover, takeoff, goto = spec.steps
    assert land == LandStep() and hover.seconds == 3.0  # type: ignore[union-attr]
    assert takeoff == TakeoffStep(altitude=None)
    assert describe(goto) == "goto x=1 y=2 tolerance=1"
    assert spec.on_failure == "land"
    assert spec.on_vehicle_lost == "continue"  # the default: fly on without a lost vehicle
    for policy in ("continue", "hold", "land_all", "abort"):
        assert (
            parse_mission(
                {"name": "x", "on_vehicle_lost": policy, "steps": ["land"]}
            ).on_vehicle_lost
            == policy
        )


@pytest.mark.parametrize(
    ("doc", "message"),
    [
        ({"name": "x", "steps": []}, "steps: expected a non-empty list"),
        ({"name": "x", "steps": ["fly"]}, "steps[0]: unknown step 'fly'"),
        ({"name": "x", "steps": [{"set_formation": {"shap": "line"}}]}, "unknown key(s) shap"),
        (
            {"name": "x", "steps": [{"set_formation": {"shape": "blob"}}]},
            "unknown formation 'blob'",
        ),
        ({"name": "x", "steps": [{"goto": {"x": 1}}]}, "steps[0].goto: missing y"),
        ({"name": "x", "steps": [{"takeoff": {"altitude": -3}}]}, "altitude: must be > 0"),
        ({"name": "x", "steps": [{"hover": {"seconds": "long"}}]}, "expected a number"),
        (
            {"name": "x", "steps": [{"wait_formed": {"hold_s": 70, "timeout_s": 60}}]},
            "hold_s (70) must be shorter than timeout_s",
        ),
        ({"name": "x", "on_failure": "panic", "steps": ["land"]}, "on_failure: must be one of"),
        (
            {"name": "x", "on_vehicle_lost": "ignore", "steps": ["land"]},
            "on_vehicle_lost: must be one of continue, hold, land_all, abort, got 'ignore'",
        ),
        ({"name": "x", "on_vehicle_lost": ["hold"], "steps": ["land"]}, "on_vehicle_lost: must be"),
        ({"name": "x", "stepz": ["land"]}, "unknown key(s) stepz"),
        ({"name": "x", "steps": [{"land": {}, "hover": 2}]}, "a step is one of"),
    ],
)
def test_errors_name_the_problem(doc: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError) as exc:
        parse_mission(doc)
    assert message in str(exc.value) and "\n" not in str(exc.value)


def test_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read mission file"):
        load_mission(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps: [land\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_mission(bad)
    named = tmp_path / "m.yaml"
    named.write_text(yaml.safe_dump({"steps": [{"goto": {"x": 1, "y": "north"}}]}))
    with pytest.raises(ConfigError, match=r"m.yaml: steps\[0\].goto.y: expected a number"):
        load_mission(named)
