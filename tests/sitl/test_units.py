"""Encoding tables, parameters, configuration errors and the CLI's answers to bad flags."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from duss.cli import main as duss_main
from duss.stack import world_ports
from sitl import PARAM_DEFS, NavState, ParamStore, ParamType, World, WorldConfig, base_mode
from sitl import custom_mode as cm
from sitl.mavwire import Decoder, encoder, x25crc
from sitl.modes import nav_state_from_set_mode
from sitl.params import decode_value, encode_value


def test_custom_mode_table_of_the_contract() -> None:
    assert cm(NavState.AUTO_LOITER) == 50593792
    assert cm(NavState.AUTO_TAKEOFF) == 33816576
    assert cm(NavState.AUTO_RTL) == 84148224
    assert cm(NavState.AUTO_LAND) == 100925440
    assert cm(NavState.OFFBOARD) == 393216
    assert cm(NavState.POSCTL) == 196608
    assert cm(NavState.TERMINATION) == 65536
    assert base_mode(NavState.AUTO_LOITER, False) == 29
    assert base_mode(NavState.AUTO_LOITER, True) == 157
    assert base_mode(NavState.OFFBOARD, True) == 145
    assert base_mode(NavState.OFFBOARD, False) == 0x11
    assert base_mode(NavState.POSCTL, True) == 209
    assert base_mode(NavState.POSCTL, False) == 81
    assert nav_state_from_set_mode(1, 4, 3) == NavState.AUTO_LOITER
    assert nav_state_from_set_mode(129, 6, 0) == NavState.OFFBOARD
    assert nav_state_from_set_mode(1, 4, 0) == NavState.AUTO_MISSION
    assert nav_state_from_set_mode(1, 4, 7) is None
    assert nav_state_from_set_mode(4, 0, 0) == NavState.AUTO_MISSION


def test_encoder_matches_pymavlink_and_crc() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    for seq in (0, 1, 255):
        mav.seq = seq
        ref = mavlink2.MAVLink_heartbeat_message(2, 12, 157, 50593792, 4, 3).pack(mav)
        assert encoder("HEARTBEAT").frame(seq, 7, 1, 50593792, 2, 12, 157, 4, 3) == ref
    assert x25crc(b"123456789") == 0x6F91  # CRC-16/MCRF4XX check value
    d = Decoder()
    frame = encoder("STATUSTEXT").frame(3, 9, 1, 6, b"hello", 0, 0)
    (m,) = d.feed(frame)
    assert (m.get_type(), m.text, m.get_srcSystem()) == ("STATUSTEXT", "hello", 9)


def test_params_bytewise_and_types() -> None:
    assert len({d.name for d in PARAM_DEFS}) == len(PARAM_DEFS)
    assert all(len(d.name) <= 16 for d in PARAM_DEFS)
    by = {d.name: d for d in PARAM_DEFS}
    assert by["MIS_TAKEOFF_ALT"].type == ParamType.REAL32 and by["MIS_TAKEOFF_ALT"].default == 2.5
    assert by["RTL_RETURN_ALT"].type == ParamType.REAL32
    for name in ("COM_OBL_RC_ACT", "NAV_DLL_ACT", "MAV_SYS_ID", "RTL_CONE_ANG"):
        assert by[name].type == ParamType.INT32
    for v in (0, 1, 7, -1, 10040, 2**31 - 1):
        wire = encode_value(v, ParamType.INT32)
        assert struct.pack("<f", wire) == struct.pack("<i", v)
        assert decode_value(wire, ParamType.INT32) == v
    ps = ParamStore({"COM_OF_LOSS_T": 2.0})
    assert ps["COM_OF_LOSS_T"] == 2.0
    assert ps.set_wire("MIS_TAKEOFF_ALT", 3.0, 9) is None and ps["MIS_TAKEOFF_ALT"] == 3.0
    assert ps.set_wire("MIS_TAKEOFF_ALT", 3.0, 6) is not None
    assert ps.set_wire("MIS_TAKEOFF_ALT", math.nan, 9) is not None
    assert ps.set_wire("NOPE", 1.0, 9) is not None
    assert ps["MIS_TAKEOFF_ALT"] == 3.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"count": 41},  # 14540+40 reaches 14580
        {"count": 0},
        {"count": 2, "gcs_port": 14581},
        {"count": 1, "layout": "ring"},
        {"count": 1, "params": {"NOT_A_PARAM": 1.0}},
        {"count": 2, "no_gps": (5,)},
        {"count": 2, "api_remote_base": 65535, "api_local_base": 1000},
    ],
)
def test_config_errors(kwargs: dict[str, Any]) -> None:
    from duss.errors import ConfigError

    with pytest.raises(ConfigError):
        WorldConfig(**kwargs).validate()


def test_cli_bad_flags_give_one_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert duss_main(["sitl", "--count", "41", "--duration", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "overlap" in err and "--api-remote-base" in err
    assert duss_main(["sitl", "--wind", "3,abc"]) == 2
    assert "--wind" in capsys.readouterr().err
    assert duss_main(["sitl", "--param", "FOO"]) == 2
    assert duss_main(["sitl", "--home", "1,2"]) == 2


def test_port_in_use_is_a_link_error(ports: Any) -> None:
    from duss.errors import LinkError

    cfg = WorldConfig(
        count=1,
        **world_ports(ports),
    )
    w = World(cfg)
    try:
        with pytest.raises(LinkError, match="cannot bind"):
            World(cfg)
    finally:
        w.close()


def test_vectorised_payloads_decode_to_the_state(ports: Any) -> None:
    w = World(
        WorldConfig(
            count=3,
            api_remote_base=ports.api_remote,
            api_local_base=ports.api_local,
            gcs_link=False,
            ideal=True,
        )
    )
    try:
        for _ in range(350):  # the estimate is valid after 3.0 s, as on PX4 SITL (measured)
            w.tick()
        w.phys.vel[1] = w.phys.est_vel[1] = (1.25, -2.5, 0.5)
        w.phys.roll[2], w.phys.yaw[2] = 0.1, -1.0
        w.streams.new_tick()
        d = Decoder()
        for name in (
            "ATTITUDE",
            "ATTITUDE_QUATERNION",
            "GLOBAL_POSITION_INT",
            "LOCAL_POSITION_NED",
        ):
            for i in range(3):
                payload = w.streams.payload(name, i)
                assert payload is not None
                (m,) = d.feed(encoder(name).frame_payload(0, i + 1, 1, payload))
                assert m.get_type() == name
                if name == "GLOBAL_POSITION_INT" and i == 1:
                    assert (m.vx, m.vy, m.vz) == (125, -250, 50)
                    assert m.lat == round(w.origins[1, 0] * 1e7)
                if name == "ATTITUDE" and i == 2:
                    assert (m.roll, m.yaw) == pytest.approx((0.1, -1.0), abs=1e-6)
                if name == "ATTITUDE_QUATERNION" and i == 2:
                    assert np.linalg.norm([m.q1, m.q2, m.q3, m.q4]) == pytest.approx(1.0)
    finally:
        w.close()


def test_local_frames_match_pymap3d() -> None:
    import pymap3d

    from sitl.geo import LocalFrames

    rng = np.random.default_rng(3)
    origins = np.stack(
        [rng.uniform(-80, 80, 50), rng.uniform(-179, 179, 50), rng.uniform(-100, 3000, 50)], axis=1
    )
    ned = rng.normal(size=(50, 3)) * np.array([2000.0, 2000.0, 100.0])
    got = LocalFrames(origins).ned_to_geodetic(ned)
    ref = np.stack(
        pymap3d.ned2geodetic(
            ned[:, 0], ned[:, 1], ned[:, 2], origins[:, 0], origins[:, 1], origins[:, 2]
        ),
        axis=1,
    )
    assert np.abs(got[:, :2] - ref[:, :2]).max() < 1e-9  # degrees: under 0.1 mm
    assert np.abs(got[:, 2] - ref[:, 2]).max() < 1e-4


def test_fast_decoder_agrees_with_pymavlink() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)
    msgs = [
        mavlink2.MAVLink_set_position_target_local_ned_message(
            123, 3, 1, 1, 0x09C7, 0, 0, 0, 1.5, -2.0, 0.25, 0, 0, 0, 0.5, 0
        ),
        mavlink2.MAVLink_set_position_target_local_ned_message(  # truncated: trailing zeros
            0, 0, 0, 0, 0, 1.0, 2.0, 3.0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        mavlink2.MAVLink_set_position_target_global_int_message(
            9, 2, 1, 6, 0x09F8, 473977420, 85455940, 12.5, 0, 0, 0, 0, 0, 0, 1.0, 0
        ),
        mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
    ]
    for msg in msgs:
        frame = bytes(msg.pack(mav))
        d = Decoder()
        (fast,) = d._fast(frame) or [None]
        assert fast is not None and fast.get_type() == msg.get_type()
        assert (fast.get_srcSystem(), fast.get_srcComponent()) == (245, 190)
        ref = mavlink2.MAVLink(None)
        (slow,) = ref.parse_buffer(frame)
        for name in msg.get_fieldnames():
            assert getattr(fast, name) == pytest.approx(getattr(slow, name)), name
        bad = frame[:-1] + bytes([frame[-1] ^ 1])
        assert d.feed(bad) == [] and d.bad_frames == 1
        assert [m.get_type() for m in d.feed(frame + frame)] == [msg.get_type()] * 2  # slow path


def test_vector_framer_makes_the_encoders_frames() -> None:
    """The numpy framing of the high-rate streams is byte for byte Encoder.frame_payload."""
    from sitl.mavwire import vector_framer

    rng = np.random.default_rng(5)
    for name in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        framer = vector_framer(name, 1)
        m = 300
        seq = rng.integers(0, 256, m)
        sysid = rng.integers(1, 251, m)
        payloads = rng.integers(0, 256, (m, framer.length), dtype=np.uint8)
        buf = framer.frames(seq, sysid, payloads, framer.payload_crc(payloads))
        size = framer.size
        for k in range(m):
            want = encoder(name).frame_payload(int(seq[k]), int(sysid[k]), 1, payloads[k].tobytes())
            assert buf[k * size : (k + 1) * size] == want


def test_a_vertical_speed_is_flown_on_the_height_derivative() -> None:
    """mc_pos_control: with the height uncontrolled, a demanded vertical speed is tracked on
    the derivative of the height estimate (EKF2's z_deriv), blended in over 0..MPC_LAND_SPEED;
    with the height controlled, or no vertical speed demanded, on EKF2's vz."""
    from sitl.position_control import TKO_FLIGHT, PositionControl, Takeoff

    n = 4
    pc, tko = PositionControl(n), Takeoff(n)
    tko.state[:] = TKO_FLIGHT
    nan = math.nan
    # 0: climb 2 m/s, height free; 1: the same with the height controlled; 2: hold vz = 0;
    # 3: descend at half MPC_LAND_SPEED (0.35 of 0.7 m/s): half z_deriv, half vz
    sp_pos = np.array([[nan, nan, nan], [nan, nan, -5.0], [nan, nan, nan], [nan, nan, nan]])
    sp_vel = np.array([[0, 0, -2.0], [0, 0, -2.0], [0, 0, 0.0], [0, 0, 0.35]])
    est_pos = np.array([[0, 0, -5.0]] * n)
    est_vel = np.array([[0, 0, -2.3], [0, 0, -2.3], [0, 0, -0.3], [0, 0, 0.55]])
    z_deriv = np.array([-2.0, -2.0, 0.0, 0.15])
    air = np.ones(n, dtype=bool)
    pc.update(
        0.01,
        sp_pos,
        sp_vel,
        np.full((n, 3), nan),
        est_pos,
        est_vel,
        z_deriv,
        tko,
        air,
        ~air,
        air,
    )
    # the vertical velocity error each vehicle's PID saw, from its acceleration demand
    err = pc.acc_sp[:, 2] / pc.kv[:, 2]
    assert err[0] == pytest.approx(0.0, abs=1e-9)  # z_deriv = setpoint
    assert err[1] == pytest.approx(-2.0 + 0.0 - -2.3, abs=1e-9)  # on vz (no P term: at sp)
    assert err[2] == pytest.approx(0.3, abs=1e-9)  # no speed demanded: on vz
    assert err[3] == pytest.approx(0.35 - (0.5 * 0.15 + 0.5 * 0.55), abs=1e-9)


def test_a_new_hover_thrust_estimate_does_not_step_the_thrust() -> None:
    """PositionControl::updateHoverThrust: the vertical integrator takes up a change of the
    hover thrust estimate, so the thrust stays where it was; only how later demands are scaled
    changes. (A steady climb pulls the estimate toward its thrust, drag being unmodelled: that
    must not turn into extra thrust, PX4's stays flat.)"""
    from sitl.position_control import TKO_FLIGHT, PositionControl, Takeoff

    n = 2
    pc, tko = PositionControl(n), Takeoff(n)
    tko.state[:] = TKO_FLIGHT
    nan = math.nan
    sp_pos = np.full((n, 3), nan)
    sp_vel = np.array([[0, 0, -3.0], [0, 0, -3.0]])
    est = np.array([[0, 0, -2.7], [0, 0, -2.7]])  # 0.3 m/s short of the setpoint: P demand
    air = np.ones(n, dtype=bool)

    def thrust() -> np.ndarray:
        return pc.update(
            0.01,
            sp_pos,
            sp_vel,
            np.full((n, 3), nan),
            np.zeros((n, 3)),
            est,
            est[:, 2],
            tko,
            air,
            ~air,
            air,
        )[:, 2].copy()

    pc.ki[:] = 0.0  # the integrator moves by the compensation alone
    before = thrust()
    # vehicle 0 airborne: its estimate moves toward its (drag-loaded) thrust; 1 on the ground
    pc.learn_hover(1.0, np.array([True, False]), np.zeros(n))
    assert pc.hover[0] > 0.5 and pc.hover[1] == 0.5
    assert thrust() == pytest.approx(before, abs=1e-12)


def test_an_estimator_model_with_some_fields_changed() -> None:
    from sitl.estimator import PX4_SIH_ESTIMATOR as base

    still = base.replace(drive_sigma=(0.0, 0.0, 0.0), vel_noise_tau=0.2)
    assert np.array_equal(still.drive_sigma, np.zeros(3))
    assert still.vel_noise_tau == 0.2
    assert np.array_equal(still.k2, base.k2) and still.drift_tau[0] == base.drift_tau[0]
    assert np.array_equal(base.drive_sigma, [0.09, 0.19, 0.085])  # the original untouched
    with pytest.raises(TypeError, match="no field drive"):
        base.replace(drive=(1.0, 1.0, 1.0))


def test_the_estimate_errs_least_along_the_nose() -> None:
    """SIH draws its IMU noise per body axis (accelerometer forward 0.5, right 1.7, down
    1.4 m/s^2): EKF2's velocity error wanders and jitters least along the vehicle's heading,
    whichever way that points. PX4 v1.16 SIH hovering at heading 0 (3 runs, EKF2's estimate
    against SIH's ground truth): the north velocity error changes by 0.057-0.065 m/s over 1 s,
    the east one by 0.154-0.160; over 0.1 s north 0.011-0.012, east 0.036, down 0.027-0.029."""
    from sitl.estimator import PX4_SIH_ESTIMATOR, Estimator

    n, dt = 400, 0.01
    yaw = np.where(np.arange(n) < n // 2, 0.0, math.pi / 2)  # half face north, half east
    est = Estimator(n, np.random.default_rng(5), PX4_SIH_ESTIMATOR)
    still = np.zeros((n, 3))
    vel = []
    for k in range(round(40 / dt)):
        est.update(still, still, dt, yaw=yaw)
        if k >= round(10 / dt) and k % 10 == 0:
            vel.append(est.est_vel.copy())
    v = np.array(vel)  # (T, n, 3) at 10 Hz: the error itself (the truth is at rest)

    def change(lag: int, group: slice) -> np.ndarray:
        d = v[lag:, group] - v[:-lag, group]
        return np.sqrt((d**2).mean(axis=(0, 1)))  # north, east, down

    north_facing, east_facing = slice(0, n // 2), slice(n // 2, n)
    slow, fast = change(10, north_facing), change(1, north_facing)
    assert 0.045 <= slow[0] <= 0.08 and 0.12 <= slow[1] <= 0.19, slow
    assert 0.008 <= fast[0] <= 0.016 and 0.028 <= fast[1] <= 0.045, fast
    assert 0.02 <= fast[2] <= 0.035, fast
    turned = change(10, east_facing)  # the same error, turned with the vehicle
    assert turned[1] == pytest.approx(slow[0], rel=0.15)
    assert turned[0] == pytest.approx(slow[1], rel=0.15)


def test_the_simulator_turns_the_estimate_error_with_the_heading() -> None:
    """Physics hands the estimator each vehicle's heading: facing east, the smaller (nose)
    velocity jitter is east's."""
    from sitl.physics import Physics

    ph = Physics(200, np.random.default_rng(2))
    ph.yaw[:] = math.pi / 2
    vel = []
    for k in range(1000):
        ph.step(0.01)
        if k % 10 == 0:
            vel.append(ph.est_vel.copy())
    d = np.diff(np.array(vel), axis=0)
    north, east, _ = np.sqrt((d**2).mean(axis=(0, 1)))
    assert east < 0.5 * north, (north, east)


def _detector_after(seconds: float, **kw: Any) -> Any:
    """A LandDetector of one armed vehicle that has just touched down (all stages off), fed
    the same inputs at 100 Hz for `seconds`: minimum thrust, a commanded descent, still."""
    from sitl.land_detector import LandDetector
    from sitl.position_control import THR_MIN

    ld = LandDetector(1)
    ld.landed[:] = ld.maybe_landed[:] = ld.ground_contact[:] = False
    inputs: dict[str, Any] = {
        "armed": np.array([True]),
        "thrust": np.array([THR_MIN]),
        "hover": np.array([0.5]),
        "sp_vz": np.array([0.7]),
        "height": np.array([0.0]),
        "range_valid": np.array([True]),
        "est_vel": np.zeros((1, 3)),
        "z_deriv": np.array([0.0]),
        "rot_rate": np.array([0.0]),
    }
    inputs.update(
        {k: np.array(v, dtype=bool if k == "range_valid" else float) for k, v in kw.items()}
    )
    for k in range(round(seconds * 100) + 1):
        ld.update(k * 0.01, **inputs)
    return ld


def test_land_detector_stages_take_three_times_as_long_without_a_valid_range() -> None:
    """MulticopterLandDetector::_set_hysteresis_factor(3) while a range sensor exists but its
    distance is invalid: LNDMC_TRIG_TIME (1 s) per stage instead of a third of it."""
    # one stage after the other, each starting the cycle after the one before it holds
    assert not _detector_after(0.95).landed[0]
    assert _detector_after(1.05).landed[0]  # 3 x 1/3 s
    assert not _detector_after(2.95, range_valid=[False]).landed[0]
    assert _detector_after(3.05, range_valid=[False]).landed[0]
    assert _detector_after(1.0, range_valid=[False]).ground_contact[0]
    assert not _detector_after(0.95, range_valid=[False]).ground_contact[0]


def test_land_detector_takes_the_height_derivative_when_vz_is_biased() -> None:
    """PX4: not moving vertically if either EKF2's vz or its z_deriv is below LNDMC_Z_VEL_MAX
    ("the Z derivative ... is less affected by biased velocity measurements")."""
    moving = [[0.0, 0.0, 0.4]]
    assert not _detector_after(1.0, est_vel=moving, z_deriv=[0.4]).ground_contact[0]
    assert _detector_after(1.05, est_vel=moving, z_deriv=[0.05]).landed[0]
    # ground contact needs a commanded descent of at least 1.1 x LNDMC_Z_VEL_MAX
    assert not _detector_after(1.0, sp_vz=[0.25]).ground_contact[0]
