"""Zenoh as a carrier of the swarm link's sealed bytes (optional: pip install 'duss[zenoh]').

Zenoh moves bytes and is not trusted: every payload is the same signed, replay-protected frame
UDP carries, verified by LinkEndpoint on arrival exactly as a datagram is. Only the routing
differs. Key expressions name swarm, vehicle and kind:

    duss/<swarm>/<vehicle id>/state      a vehicle's VehicleState (published once, to everyone)
    duss/<swarm>/<vehicle id>/command    a command for that vehicle (one put per target)
    duss/<swarm>/<vehicle id>/ack        that vehicle's acks
    duss/<swarm>/<gcs id>/heartbeat      a GCS's heartbeats

Peer mode by default (no router): each node listens on tcp/<its swarm-link address> and
connects to every other node's, multicast scouting off, so nothing leaves the configured
endpoints. Router mode: `mode: client` and `connect: tcp/<router>:7447` (docs/swarmlink.md).
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol

from duss.errors import ConfigError, LinkError
from swarmlink.schema import Ack, AutopilotText, Command, GcsHeartbeat, Message, VehicleState

Addr = tuple[str, int]
KINDS: dict[type, str] = {
    VehicleState: "state",
    Command: "command",
    Ack: "ack",
    GcsHeartbeat: "heartbeat",
    AutopilotText: "text",
}
MODES = ("peer", "client", "router")
_KEY_CHUNK = re.compile(r"[A-Za-z0-9_.\-]+")


def zenoh_available() -> bool:
    try:
        import zenoh  # noqa: F401
    except ImportError:
        return False
    return True


def key_prefix(swarm: str) -> str:
    """`duss/<swarm>`: the swarm name must be one key chunk (no `/ * $ # ?`)."""
    if not _KEY_CHUNK.fullmatch(swarm):
        raise ConfigError(
            f"swarm name {swarm!r} cannot be a Zenoh key chunk: use letters, digits, '_', '-', '.'"
        )
    return f"duss/{swarm}"


class ZenohCarrier:
    """One Zenoh session of a node: publishes sealed frames by key, hands received ones back.

    `nodes` maps every node id of the swarm (vehicles and GCS) to its swarm-link address; it
    gives the default endpoints and lets a command sent to a roster address find its key.
    """

    def __init__(
        self,
        swarm: str,
        node_id: int,
        nodes: Mapping[int, Addr],
        *,
        mode: str = "peer",
        listen: Sequence[str] | None = None,
        connect: Sequence[str] | None = None,
    ) -> None:
        if mode not in MODES:
            raise ConfigError(f"link.zenoh_mode: {mode!r} is not one of {', '.join(MODES)}")
        self.prefix = key_prefix(swarm)
        self.node_id = node_id
        self.mode = mode
        self._id_of: dict[Addr, int] = {tuple(a): i for i, a in nodes.items()}  # type: ignore[misc]
        own = nodes.get(node_id)
        if listen is None:
            listen = [f"tcp/{own[0]}:{own[1]}"] if own is not None and mode != "client" else []
        if connect is None:
            connect = (
                []
                if mode != "peer"
                else [f"tcp/{a[0]}:{a[1]}" for i, a in sorted(nodes.items()) if i != node_id]
            )
        self.listen, self.connect = list(listen), list(connect)
        self._session: Any = None
        self._subs: list[Any] = []
        self._pubs: dict[str, Any] = {}
        self._lock = threading.Lock()

    def key(self, vehicle: int, kind: str) -> str:
        return f"{self.prefix}/{vehicle}/{kind}"

    def open(self, deliver: Callable[[bytes, Addr], None]) -> None:
        """Open the session and subscribe; `deliver(frame, addr)` runs on Zenoh's threads."""
        try:
            import zenoh
        except ImportError:
            raise LinkError(
                "link.transport zenoh needs the eclipse-zenoh package: pip install 'duss[zenoh]'"
            ) from None
        conf = zenoh.Config()
        settings: dict[str, object] = {
            "mode": self.mode,
            "listen/endpoints": self.listen,
            "connect/endpoints": self.connect,
            "scouting/multicast/enabled": False,
        }
        for path, value in settings.items():
            conf.insert_json5(path, json.dumps(value))
        try:
            self._session = zenoh.open(conf)
        except Exception as exc:  # zenoh.ZError: a busy or bad endpoint
            raise LinkError(
                f"cannot open the Zenoh session (listen {self.listen}): {exc}"
            ) from None

        def on_sample(sample: Any) -> None:
            key = str(sample.key_expr)
            try:
                vid = int(key.split("/")[-2])
            except ValueError:
                return
            deliver(sample.payload.to_bytes(), ("zenoh", vid))

        remote = zenoh.Locality.REMOTE
        for expr in (
            f"{self.prefix}/*/state",
            f"{self.prefix}/*/ack",
            f"{self.prefix}/*/heartbeat",
            f"{self.prefix}/*/text",
            self.key(self.node_id, "command"),
        ):
            self._subs.append(
                self._session.declare_subscriber(expr, on_sample, allowed_origin=remote)
            )

    def keys_for(self, msg: Message, addrs: Iterable[Addr]) -> list[str]:
        """The keys one sealed message goes to: its sender's for state/ack/heartbeat, each
        target's for a command (addresses are roster addresses or ("zenoh", id))."""
        kind = KINDS.get(type(msg))
        if kind is None:
            raise LinkError(f"no Zenoh key for {type(msg).__name__}")
        if kind != "command":
            return [self.key(self.node_id, kind)]
        keys = []
        for a in addrs:
            vid = a[1] if a[0] == "zenoh" else self._id_of.get((a[0], a[1]))
            if vid is None:
                raise LinkError(f"command to {a[0]}:{a[1]}, which is no node of the swarm")
            keys.append(self.key(vid, kind))
        return keys

    def put(self, key: str, data: bytes) -> None:
        if self._session is None:
            return
        pub = self._pubs.get(key)
        if pub is None:
            import zenoh

            with self._lock:
                pub = self._pubs[key] = self._session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.DROP, express=True
                )
        pub.put(data)

    def close(self) -> None:
        session, self._session = self._session, None
        if session is None:
            return
        for s in self._subs:
            s.undeclare()
        for p in self._pubs.values():
            p.undeclare()
        self._subs.clear()
        self._pubs.clear()
        session.close()


class LinkSettings(Protocol):
    """The swarm YAML's `link:` block as far as the carrier goes (swarmconfig.LinkConfig)."""

    @property
    def transport(self) -> str: ...

    @property
    def zenoh_mode(self) -> str: ...

    def zenoh_endpoints(self, which: str) -> list[str] | None: ...


def carrier_for(
    swarm: str, node_id: int, nodes: Mapping[int, Addr], link: LinkSettings
) -> ZenohCarrier | None:
    """This node's Zenoh carrier when the link block says `transport: zenoh`, else None (UDP)."""
    if link.transport != "zenoh":
        return None
    return ZenohCarrier(
        swarm,
        node_id,
        nodes,
        mode=link.zenoh_mode,
        listen=link.zenoh_endpoints("listen"),
        connect=link.zenoh_endpoints("connect"),
    )
