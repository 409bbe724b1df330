"""The swarm link: one signed, replay-proof, loss-tolerant protocol for GCS <-> agents <-> agents.

Modules: schema (messages), codec (msgpack bodies), keys (key files, dev keys), signing
(header + HMAC), replay (sequence/boot/time window), stats (counters), transport (asyncio UDP
LinkEndpoint), delivery (acks, retries, land-all), impairment (test loss/delay shim).
"""

from swarmlink.codec import DecodeError, DropReason, StateDigest, decode, encode
from swarmlink.delivery import (
    Backoff,
    CommandReceiver,
    CommandSender,
    LandAllProgress,
)
from swarmlink.impairment import (
    Bernoulli,
    GilbertElliott,
    Impairment,
    add_impairment_args,
    configured_impairment,
    impairment_from_args,
    parse_delay,
    parse_loss,
)
from swarmlink.keys import SwarmKey, dev_key, load_key, write_key_file
from swarmlink.replay import ReplayGuard
from swarmlink.schema import (
    KILL_CONFIRM,
    MAX_DATAGRAM,
    MAX_TEXT,
    TEXT_SEVERITIES,
    Ack,
    AckStatus,
    AutopilotText,
    Command,
    CommandKind,
    GcsHeartbeat,
    Message,
    MessageError,
    VehicleState,
)
from swarmlink.signing import Frame, Signer
from swarmlink.stats import LinkStats, PeerStats
from swarmlink.transport import Addr, InProcessExchange, LinkEndpoint
from swarmlink.zenoh_link import ZenohCarrier, carrier_for, zenoh_available

__all__ = [
    "KILL_CONFIRM",
    "MAX_DATAGRAM",
    "MAX_TEXT",
    "TEXT_SEVERITIES",
    "Ack",
    "AckStatus",
    "Addr",
    "AutopilotText",
    "Backoff",
    "Bernoulli",
    "Command",
    "CommandKind",
    "CommandReceiver",
    "CommandSender",
    "DecodeError",
    "DropReason",
    "Frame",
    "GcsHeartbeat",
    "GilbertElliott",
    "Impairment",
    "InProcessExchange",
    "LandAllProgress",
    "LinkEndpoint",
    "LinkStats",
    "Message",
    "MessageError",
    "PeerStats",
    "ReplayGuard",
    "Signer",
    "StateDigest",
    "SwarmKey",
    "VehicleState",
    "ZenohCarrier",
    "add_impairment_args",
    "carrier_for",
    "configured_impairment",
    "decode",
    "dev_key",
    "encode",
    "impairment_from_args",
    "load_key",
    "parse_delay",
    "parse_loss",
    "write_key_file",
    "zenoh_available",
]
