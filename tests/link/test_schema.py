"""Schema: every message type round-trips; invalid commands cannot be built; sizes fit."""

from __future__ import annotations

import math

import pytest

from swarmlink import (
    KILL_CONFIRM,
    MAX_DATAGRAM,
    MAX_TEXT,
    Ack,
    AckStatus,
    AutopilotText,
    Command,
    CommandKind,
    GcsHeartbeat,
    MessageError,
    Signer,
    VehicleState,
    decode,
    dev_key,
    encode,
)


def full_state(vid: int = 7) -> VehicleState:
    return VehicleState(
        vehicle_id=vid,
        timestamp=1_765_000_000.25,
        position=(1.5, -2.0, 10.0),
        velocity=(0.1, 0.2, -0.3),
        seq=42,
        mode="OFFBOARD",
        armed=True,
        in_air=True,
        battery=0.76,
        health_ok=False,
        health=("gps", "mag"),
        agent_state="FORMATION",
        formation="wedge",
        slot=3,
        offset=(-8.0, 4.0),
        formation_version=5,
        spacing=8.0,
        target=(100.0, 50.0),
        params_version=2,
        mission_phase="transit",
        last_cmd_id=99,
        failsafe="gcs_loss_hold",
        neighbours=(1, 2, 3, 4),
        link_sent=1000,
        link_received=950,
        link_loss_pct=5.0,
        nbr_age_p50=0.31,
        nbr_age_p99=0.62,
        loop_p50_ms=50.0,
        loop_p99_ms=61.5,
        missed_deadlines=2,
    )


EVERY_MESSAGE = [
    full_state(),
    AutopilotText(3, 1, "critical", "Geofence: exceeding maximum distance to Home", 1.7e9),
    VehicleState(1, 1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),  # all defaults
    Command.takeoff(1, 10.0, targets=(1, 2)),
    Command.simple(CommandKind.LAND, 2),
    Command.simple(CommandKind.HOLD, 3, targets=(3,)),
    Command.simple(CommandKind.RETURN, 4),
    Command.goto(5, 100.0, -20.0, speed=3.0, issued_at=1.7e9),
    Command.goto(6, 1.0, 2.0),
    Command.set_formation(
        7, "line", 8.0, 90.0, slots={1: 0, 2: 2, 3: 1}, target=(5.0, 5.0), version=4
    ),
    Command.set_formation(8, "circle", 6.0),
    Command.set_params(9, 3, {"k_p": 0.8, "n_max": 6, "normalise": True, "form": "exp"}),
    Command(CommandKind.START_MISSION, 10, mission="survey-a"),
    Command(CommandKind.STOP_MISSION, 11),
    Command.simple(CommandKind.LAND_ALL, 12),
    Command.kill(13, KILL_CONFIRM, targets=(2,)),
    Ack(5, 7, AckStatus.ACCEPTED),
    Ack(5, 7, AckStatus.REJECTED, "not armed"),
    Ack(5, 7, AckStatus.DONE, "reached"),
    GcsHeartbeat(200, 17, 1_765_000_000.5),
]


@pytest.mark.parametrize("msg", EVERY_MESSAGE, ids=lambda m: type(m).__name__)
def test_round_trip_body_and_signed_frame(msg: object) -> None:
    assert decode(encode(msg)) == msg  # type: ignore[arg-type]
    signer = Signer(dev_key("schema"), 9)
    frame = signer.open(signer.seal(msg))  # type: ignore[arg-type]
    assert frame.msg == msg
    assert type(frame.msg) is type(msg)
    assert frame.sender_id == 9


def test_every_command_kind_is_covered() -> None:
    kinds = {m.kind for m in EVERY_MESSAGE if isinstance(m, Command)}
    assert kinds == set(CommandKind)


def test_decoded_enums_and_mappings_are_typed_and_read_only() -> None:
    cmd = decode(encode(Command.set_formation(1, "line", 5.0, slots={4: 0, 5: 1})))
    assert isinstance(cmd, Command)
    assert cmd.kind is CommandKind.SET_FORMATION
    assert dict(cmd.slots) == {4: 0, 5: 1}
    with pytest.raises(TypeError):
        cmd.slots[4] = 9  # type: ignore[index]
    ack = decode(encode(Ack(1, 2, AckStatus.DONE)))
    assert isinstance(ack, Ack) and ack.status is AckStatus.DONE


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: Command(CommandKind.TAKEOFF, 1), "needs altitude"),
        (lambda: Command.takeoff(1, -5.0), "> 0"),
        (lambda: Command.takeoff(1, math.nan), "finite"),
        (lambda: Command(CommandKind.GOTO, 1, x=1.0), "needs x and y"),
        (lambda: Command(CommandKind.GOTO, 1, x=1.0, y=2.0, shape="line"), "does not take"),
        (lambda: Command(CommandKind.LAND, 1, altitude=3.0), "does not take"),
        (lambda: Command(CommandKind.SET_FORMATION, 1, spacing=3.0), "shape"),
        (lambda: Command(CommandKind.SET_FORMATION, 1, shape="line"), "spacing"),
        (lambda: Command.set_formation(1, "line", 5.0, slots={1: 0, 2: 0}), "share a slot"),
        (lambda: Command.set_formation(1, "line", 5.0, slots={0: 0}), "id"),
        (lambda: Command.set_params(1, 1, {}), "non-empty"),
        (lambda: Command(CommandKind.SET_PARAMS, 1, params={"a": 1.0}), "needs version"),
        (lambda: Command.set_params(1, 1, {"a": [1, 2]}), "number, bool or string"),  # type: ignore[dict-item]
        (lambda: Command(CommandKind.KILL, 1), "confirm"),
        (lambda: Command.kill(1, "yes"), "confirm"),
        (lambda: Command(CommandKind.START_MISSION, 1), "mission name"),
        (lambda: Command.simple(CommandKind.LAND, 0), "cmd_id"),
        (lambda: Command.simple(CommandKind.LAND, 1, targets=(1, 1)), "duplicates"),
        (lambda: Command.simple(CommandKind.LAND, 1, targets=(70000,)), "id"),
        (lambda: Command("fly", 1), "unknown command kind"),  # type: ignore[arg-type]
        (lambda: VehicleState(0, 1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), "vehicle_id"),
        (lambda: VehicleState(1, 1.0, (0.0, 0.0), (0.0,) * 3), "position"),  # type: ignore[arg-type]
        (lambda: VehicleState(1, 1.0, (0.0, math.inf, 0.0), (0.0, 0.0, 0.0)), "finite"),
        (lambda: VehicleState(1, 1.0, (0.0,) * 3, (0.0,) * 3, battery=1.5), "battery"),
        (lambda: VehicleState(1, 1.0, (0.0,) * 3, (0.0,) * 3, neighbours=("a",)), "int"),  # type: ignore[arg-type]
        (lambda: Ack(1, 2, "maybe"), "unknown ack status"),  # type: ignore[arg-type]
        (lambda: GcsHeartbeat(1, 1, math.nan), "finite"),
        (lambda: AutopilotText(1, 1, "panic", "x", 1.0), "severity"),
        (lambda: AutopilotText(1, 0, "info", "x", 1.0), "seq"),
        (lambda: AutopilotText(1, 1, "info", "x" * (MAX_TEXT + 1), 1.0), "at most"),
        (lambda: AutopilotText(0, 1, "info", "x", 1.0), "vehicle_id"),
    ],
)
def test_invalid_messages_cannot_be_built(build: object, match: str) -> None:
    with pytest.raises(MessageError, match=match):
        build()  # type: ignore[operator]


def test_messages_are_frozen_and_sequences_normalised() -> None:
    st = VehicleState(1, 1.0, [1, 2, 3], [0, 0, 0], neighbours=[2, 3])  # type: ignore[arg-type]
    assert st.position == (1.0, 2.0, 3.0) and st.neighbours == (2, 3)
    with pytest.raises(AttributeError):
        st.vehicle_id = 2  # type: ignore[misc]
    cmd = Command.simple(CommandKind.LAND, 1, targets=[3, 4])  # type: ignore[arg-type]
    assert cmd.targets == (3, 4)
    assert cmd.addressed_to(3) and not cmd.addressed_to(5)
    assert Command.simple(CommandKind.LAND, 2).addressed_to(5)
    assert hash(cmd) == hash(Command.simple(CommandKind.LAND, 1, targets=(3, 4)))


def test_set_formation_for_100_vehicles_fits_one_datagram() -> None:
    cmd = Command.set_formation(
        2**62,
        "custom-wedge-with-a-long-name",
        12.345678,
        123.456789,
        slots={vid: 99 - i for i, vid in enumerate(range(60000, 60100))},
        target=(-12345.678901, 98765.4321),
        version=2**31,
        targets=tuple(range(60000, 60100)),
        issued_at=1_765_000_000.123456,
    )
    datagram = Signer(dev_key("size"), 65535).seal(cmd)
    assert len(datagram) <= MAX_DATAGRAM, len(datagram)


def test_largest_realistic_state_fits() -> None:
    st = VehicleState(
        65535,
        1.7e9,
        (1e4, 1e4, 1e3),
        (9.9, 9.9, 9.9),
        seq=2**40,
        mode="POSITION_CONTROL",
        health=(
            "gyrometer",
            "accelerometer",
            "magnetometer",
            "local_position",
            "global_position",
            "home_position",
            "armable",
        ),
        agent_state="RETURNING_LOW_BATTERY",
        formation="custom-formation-name",
        failsafe="battery_low_return",
        neighbours=tuple(range(1, 101)),
        mission_phase="survey-leg",
    )
    assert len(Signer(dev_key("size"), 65535).seal(st)) <= MAX_DATAGRAM


def test_oversized_message_is_refused_on_send() -> None:
    cmd = Command.set_params(1, 1, {f"p{i:04d}": "x" * 40 for i in range(40)})
    with pytest.raises(ValueError, match="at most"):
        Signer(dev_key("size"), 1).seal(cmd)
