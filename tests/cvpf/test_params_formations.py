"""Parameters (validation, round trip, overrides) and formation geometry / slot assignment."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
import yaml

from cvpf import (
    FORMATIONS,
    CvpfParamError,
    CvpfParams,
    FormationError,
    assign_slots,
    formation_offsets,
)

ROOT = Path(__file__).resolve().parents[2]


def test_defaults_are_table_2() -> None:
    p = CvpfParams()
    assert (p.alpha, p.beta, p.delta, p.v_limit, p.a_max, p.zoom) == (10, 0.1, 150, 3, 5, 0.6)
    assert (p.k_formation, p.k_velocity, p.r_coll) == (0.1, 1.2, 3.0)
    assert p.potential == "s1_repulsive" and p.normalise and p.delay_aware


def test_round_trip_and_overrides() -> None:
    p = CvpfParams()
    assert CvpfParams.from_mapping(p.to_mapping()) == p
    q = p.with_overrides(v_limit=2.5, a_max=6)
    assert (q.v_limit, q.a_max, q.alpha) == (2.5, 6.0, 10.0)
    assert p.v_limit == 3.0  # frozen original untouched


@pytest.mark.parametrize(
    ("mapping", "words"),
    [
        ({"alfa": 1.0}, "unknown cvpf parameter(s): alfa"),
        ({"k_velocity": -1.0}, "k_velocity must not be negative"),
        ({"v_limit": 4.0}, "zoom (0.6) is inconsistent"),
        ({"a_max": 2.0}, "zoom (0.6) is inconsistent"),
        ({"potential": "magic"}, "potential must be one of"),
        ({"normalise": "yes"}, "normalise must be true or false"),
        ({"alpha": "ten"}, "alpha must be a number"),
        ({"comm_range": 0.0}, "comm_range must be positive"),
        ({"d_rep": 60.0}, "d_rep (60.0) must be below"),
        ({"beta": float("nan")}, "beta must be finite"),
    ],
)
def test_bad_parameters_are_named(mapping: dict[str, object], words: str) -> None:
    with pytest.raises(CvpfParamError) as err:
        CvpfParams.from_mapping(mapping)
    assert words in str(err.value)
    assert isinstance(err.value, ValueError)


def test_override_is_validated() -> None:
    with pytest.raises(CvpfParamError, match="inconsistent"):
        CvpfParams().with_overrides(v_limit=3.5)
    with pytest.raises(CvpfParamError, match="unknown"):
        CvpfParams().with_overrides(speed=1.0)


def test_config_file_loads() -> None:
    data = yaml.safe_load((ROOT / "configs" / "cvpf.yaml").read_text())
    assert CvpfParams.from_mapping(data) == CvpfParams.from_mapping(CvpfParams().to_mapping())


def _min_dist(o: np.ndarray) -> float:
    d = np.sqrt(((o[:, None] - o[None]) ** 2).sum(-1)) + np.eye(len(o)) * 1e9
    return float(d.min())


@pytest.mark.parametrize(("shape", "n"), itertools.product(FORMATIONS[:-1], [1, 2, 3, 5, 10, 50]))
def test_shapes_centred_and_spaced(shape: str, n: int) -> None:
    o = formation_offsets(shape, n, 8.0, heading_deg=33.0)
    assert o.shape == (n, 2)
    np.testing.assert_allclose(o.mean(axis=0), 0.0, atol=1e-9)
    if n > 1:
        assert _min_dist(o) == pytest.approx(8.0, rel=1e-9)


def test_shapes_by_hand() -> None:
    np.testing.assert_allclose(formation_offsets("line", 3, 8.0), [[-8, 0], [0, 0], [8, 0]])
    h = 8.0 * np.sqrt(3) / 2
    np.testing.assert_allclose(
        formation_offsets("triangle", 3, 8.0),
        [[0, 2 * h / 3], [-4, -h / 3], [4, -h / 3]],
        atol=1e-12,
    )
    # heading 90 (east): a line abreast lies north-south, the column points east
    np.testing.assert_allclose(
        formation_offsets("line", 2, 8.0, 90.0), [[0, 4], [0, -4]], atol=1e-12
    )
    np.testing.assert_allclose(
        formation_offsets("column", 2, 8.0, 90.0), [[4, 0], [-4, 0]], atol=1e-12
    )
    # triangle of 6: rows of 1, 2, 3
    ys = np.round(formation_offsets("triangle", 6, 8.0)[:, 1], 6)
    assert [int((ys == y).sum()) for y in sorted(set(ys), reverse=True)] == [1, 2, 3]


def test_custom_from_yaml() -> None:
    data = yaml.safe_load((ROOT / "configs" / "formations.yaml").read_text())
    for name, spec in data["formations"].items():
        body = np.asarray(spec["offsets"], dtype=float)
        o = formation_offsets("custom", len(body), 0.0, spec.get("heading_deg", 0.0), custom=body)
        np.testing.assert_allclose(o.mean(axis=0), 0.0, atol=1e-9), name
        assert _min_dist(o) == pytest.approx(_min_dist(body))


@pytest.mark.parametrize(
    ("kw", "words"),
    [
        ({"shape": "star", "n": 3, "spacing": 8.0}, "unknown formation"),
        ({"shape": "line", "n": 0, "spacing": 8.0}, "count"),
        ({"shape": "line", "n": 3, "spacing": -1.0}, "spacing"),
        ({"shape": "custom", "n": 3, "spacing": 1.0}, "needs an (n, 2)"),
        ({"shape": "custom", "n": 2, "spacing": 1.0, "custom": np.zeros((2, 2))}, "same slot"),
        ({"shape": "custom", "n": 3, "spacing": 1.0, "custom": np.zeros((2, 2))}, "shape (3, 2)"),
    ],
)
def test_bad_formations(kw: dict, words: str) -> None:
    with pytest.raises(FormationError, match=words.replace("(", r"\(").replace(")", r"\)")):
        formation_offsets(**kw)


def test_assignment_minimises_squared_travel() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        pos = rng.uniform(-20, 20, (5, 2))
        off = formation_offsets("wedge", 5, 8.0)
        slot = assign_slots(pos, off)
        assert sorted(slot) == list(range(5))
        goal = off - off.mean(0) + pos.mean(0)
        cost = ((pos - goal[slot]) ** 2).sum()
        best = min(
            ((pos - goal[list(perm)]) ** 2).sum() for perm in itertools.permutations(range(5))
        )
        assert cost == pytest.approx(best)


def test_line_to_triangle_paths_do_not_cross() -> None:
    line = formation_offsets("line", 3, 8.0)
    tri = formation_offsets("triangle", 3, 8.0)
    slot = assign_slots(line, tri)
    # the middle vehicle takes the apex, the wings the base corners on their own side
    assert slot.tolist() == [1, 0, 2]
    with pytest.raises(FormationError):
        assign_slots(line, tri[:2])
