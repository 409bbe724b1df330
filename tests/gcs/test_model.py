"""The swarm model and its figures (docs/metrics.md definitions), fed hand-made VehicleStates."""

from __future__ import annotations

import numpy as np
import pytest

from cvpf import formation_offsets
from gcs.geometry import centroid
from gcs.model import SwarmModel
from swarmlink import Ack, AckStatus, VehicleState


class Clock:
    def __init__(self, t: float = 100.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def state(
    vid: int, x: float, y: float, z: float = 10.0, seq: int = 1, **kw: object
) -> VehicleState:
    fields: dict[str, object] = dict(
        agent_state="formation", in_air=True, armed=True, mode="OFFBOARD"
    )
    fields.update(kw)
    return VehicleState(vid, 0.0, (x, y, z), (0.0, 0.0, 0.0), seq=seq, **fields)  # type: ignore[arg-type]


def test_centroid_is_horizontal() -> None:
    p = np.array([[0.0, 0.0, 10.0], [10.0, 0.0, 10.0], [10.0, 0.0, 13.0]])
    assert centroid(p) == pytest.approx((20 / 3, 0.0))


def test_model_figures_from_states() -> None:
    clock = Clock()
    m = SwarmModel([1, 2, 3], clock=clock)
    offs = formation_offsets("line", 3, 8.0)
    for i, vid in enumerate((1, 2, 3)):
        o = offs[i]
        m.update(
            state(
                vid,
                50 + o[0],
                20 + o[1],
                slot=i,
                offset=(float(o[0]), float(o[1])),
                formation="line",
                spacing=8.0,
                target=(50.0, 20.0),
                params_version=4,
            )
        )
    s = m.summary()
    assert s.formation == "line" and s.spacing == 8.0
    assert s.formation_error == pytest.approx(0.0, abs=1e-9)
    assert s.min_separation == pytest.approx(8.0) and s.min_pair in ((1, 2), (2, 3))
    assert s.centroid == pytest.approx((50.0, 20.0)) and s.target == (50.0, 20.0)
    assert dict(s.params_versions) == {1: 4, 2: 4, 3: 4}
    assert s.reporting == 3 and not s.failsafes


def test_only_vehicles_in_formation_count_for_the_error() -> None:
    m = SwarmModel([1, 2, 3], clock=Clock())
    m.update(state(1, 0, 0, slot=0, offset=(-4.0, 0.0)))
    m.update(state(2, 8, 0, slot=1, offset=(4.0, 0.0)))
    m.update(state(3, 99, 99, agent_state="hovering"))
    err, per = m.formation_errors()
    assert set(per) == {1, 2}
    assert err == pytest.approx(0.0, abs=1e-9)  # vehicles are 8 m apart, slots too


def test_stale_then_lost_and_loss_from_sequence_gaps() -> None:
    clock = Clock()
    m = SwarmModel([1, 2], clock=clock)
    for seq in (1, 2, 4, 5, 8, 9, 10, 11, 12, 13):  # 10 of 13 arrived
        m.update(state(1, 0, 0, seq=seq))
    assert m.loss_pct(1) == pytest.approx(100 * 3 / 13)
    v1, v2 = m.views()
    assert v1.reporting and not v1.stale and v2.state is None and v2.lost
    clock.t += 1.5
    v1 = m.views()[0]
    assert v1.stale and not v1.lost and v1.age_s == pytest.approx(1.5)
    clock.t += 5.0
    assert m.views()[0].lost and m.positions() == {}


def test_reordered_old_state_does_not_replace_a_newer_one() -> None:
    m = SwarmModel([1], clock=Clock())
    m.update(state(1, 5, 5, seq=10))
    m.update(state(1, 0, 0, seq=9))
    s = m.state(1)
    assert s is not None and s.position[:2] == (5, 5)


def test_unknown_sender_is_not_shown() -> None:
    m = SwarmModel([1], clock=Clock())
    assert m.update(state(7, 0, 0)) is False
    assert m.unknown_senders == {7} and m.state(1) is None


def test_land_all_status_and_landing() -> None:
    m = SwarmModel([1, 2], clock=Clock())
    m.update(state(1, 0, 0))
    m.update(state(2, 9, 0))
    m.start_land_all()
    m.land_all_ack(1, AckStatus.ACCEPTED)
    assert m.land_all == {1: AckStatus.ACCEPTED, 2: None}
    assert not m.all_landing()
    m.update(state(1, 0, 0, seq=2, mode="LAND", agent_state="emergency_land"))
    m.update(state(2, 9, 0, seq=2, mode="LAND", agent_state="emergency_land"))
    assert m.all_landing()


def test_last_ack_text() -> None:
    m = SwarmModel([3], clock=Clock())
    m.record_ack(Ack(5, 3, AckStatus.REJECTED, "not airborne"), "goto 1,2")
    assert m.views()[0].last_ack == "goto 1,2 rejected: not airborne"
