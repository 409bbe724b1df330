"""cvpf.geometry: the one e_F / separation / settling-band implementation the GCS, the report
and the point-mass checks share, at one instant, on a time grid and with vehicles absent."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cvpf import (
    CvpfInputError,
    formation_diameter,
    formation_error,
    formation_offsets,
    formation_residuals,
    min_separation,
    pair_distances,
    settling_threshold,
)


def test_formation_error_is_translation_aligned() -> None:
    offs = formation_offsets("triangle", 3, 8.0)
    pos = offs + np.array([100.0, -50.0])  # perfect formation, anywhere
    assert formation_error(pos, offs) == pytest.approx(0.0, abs=1e-12)
    pos2 = pos.copy()
    pos2[0] += (3.0, 0.0)  # one vehicle 3 m off: residuals (2, -1, -1) m along x
    assert formation_error(pos2, offs) == pytest.approx(math.sqrt((4 + 1 + 1) / 3))
    per = np.linalg.norm(formation_residuals(pos2, offs)[0], axis=-1)
    assert per == pytest.approx([2.0, 1.0, 1.0])
    # absolute slot positions give the same value as offsets; z is ignored
    assert formation_error(pos2, offs + 7.0) == pytest.approx(formation_error(pos2, offs))
    pos3 = np.column_stack([pos2, [1.0, 5.0, 9.0]])
    assert formation_error(pos3, offs) == pytest.approx(formation_error(pos2, offs))


def test_formation_error_over_time_with_absent_vehicles() -> None:
    offs = formation_offsets("line", 3, 8.0)
    pos = np.stack([offs, offs, offs])  # (T=3, N=3, 2)
    pos[0, 0] += (3.0, 0.0)
    pos[1, 2] = np.nan  # absent at t=1: the two others are perfect
    mask = np.array([[True, True, True], [True, True, True], [True, False, False]])
    e = formation_error(pos, np.broadcast_to(offs, pos.shape), mask)
    assert e[0] == pytest.approx(math.sqrt(6 / 3)) and e[1] == pytest.approx(0.0)
    assert math.isnan(e[2])  # one vehicle: no formation error


def test_rotation_aligned_error_ignores_a_turned_formation() -> None:
    offs = formation_offsets("wedge", 5, 6.0)
    th = math.radians(25.0)
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    pos = offs @ rot.T + (3.0, 4.0)
    assert formation_error(pos, offs) > 1.0
    assert formation_error(pos, offs, rotation=True) == pytest.approx(0.0, abs=1e-9)


def test_mismatched_shapes_are_an_input_error() -> None:
    with pytest.raises(CvpfInputError, match="differ in shape"):
        formation_error(np.zeros((3, 2)), np.zeros((4, 2)))


def test_min_separation_is_3d_names_the_pair_and_honours_masks() -> None:
    p = np.array([[0.0, 0.0, 10.0], [10.0, 0.0, 10.0], [10.0, 0.0, 13.0]])
    d, i, j = min_separation(p)
    assert d == pytest.approx(3.0) and (int(i), int(j)) == (1, 2)
    d, i, j = min_separation(p[:, :2])  # horizontal: vehicles 1 and 2 coincide
    assert d == pytest.approx(0.0) and (int(i), int(j)) == (1, 2)
    d, i, _ = min_separation(p[:1])
    assert d == math.inf and i == -1
    d, i, j = min_separation(p, mask=[True, True, False])
    assert d == pytest.approx(10.0) and (int(i), int(j)) == (0, 1)
    d, i, j = min_separation(p, pair_mask=[True, True, False])  # pairs (0,1), (0,2), (1,2)
    assert d == pytest.approx(10.0) and (int(i), int(j)) == (0, 1)
    d, i, _ = min_separation(p, pair_mask=[False, False, False])
    assert d == math.inf and i == -1


def test_pair_distances_over_time() -> None:
    p = np.array([[[0.0, 0.0], [3.0, 4.0]], [[0.0, 0.0], [np.nan, 1.0]]])
    i, j, d = pair_distances(p)
    assert (i.tolist(), j.tolist()) == ([0], [1])
    assert d[0, 0] == pytest.approx(5.0) and math.isnan(d[1, 0])


def test_settling_band_is_five_percent_of_the_diameter_with_a_floor() -> None:
    line = formation_offsets("line", 3, 8.0)
    assert formation_diameter(line) == pytest.approx(16.0)
    assert settling_threshold(float(formation_diameter(line))) == pytest.approx(0.8)
    assert settling_threshold(4.0) == pytest.approx(0.5)
    assert math.isnan(formation_diameter(line[:1]))
