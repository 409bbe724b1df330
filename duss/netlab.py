"""Several network hosts on one machine: a Linux network namespace per node, one bridge.

The GCS, the simulator and every agent each get a namespace of their own with one address on a
private /24; a veth pair joins each namespace to a bridge that lives in a namespace of its own
too, so nothing of the lab touches the root namespace's interfaces or routes. A node reaches
the others only across the bridge, exactly as a companion computer reaches the GCS over the
mesh: any hidden loopback or same-host assumption in the code fails here.

Names carry a per-run tag (`dn<pid><random>`), so parallel runs never collide, and `down()`
removes every namespace of the lab (their veths go with them), also after a failure. The kernel
here has no netem qdisc; link impairment stays in the swarm link's own shim.
"""

from __future__ import annotations

import argparse
import atexit
import os
import secrets
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import TracebackType

from duss.errors import DussError
from duss.launch import unwind_on_termination

DEFAULT_SUBNET = "10.213.7"  # /24, only ever inside the lab's own namespaces
GCS_HOST, SIM_HOST, AGENT_HOST_BASE = 1, 2, 10


class NetlabError(DussError):
    """The lab cannot be built (no privilege, no `ip`, bad arguments)."""


@dataclass(frozen=True)
class Host:
    """One network host of the lab: its namespace and address."""

    role: str
    netns: str
    address: str
    veth: str  # the bridge-side end of its veth pair (in the bridge namespace)

    def argv(self, argv: Sequence[str]) -> list[str]:
        """`argv` run inside this host's namespace."""
        return ["ip", "netns", "exec", self.netns, *argv]


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    try:
        res = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    except FileNotFoundError:
        raise NetlabError("the `ip` command (iproute2) is not installed") from None
    if check and res.returncode != 0:
        raise NetlabError(f"ip {' '.join(args)}: {res.stderr.strip() or res.returncode}")
    return res


def new_tag() -> str:
    """A lab name unique to this run (short: interface names are limited to 15 bytes)."""
    return f"dn{os.getpid() % 1000:03d}{secrets.token_hex(2)}"


def unavailable_reason() -> str | None:
    """Why network namespaces cannot be made here (None: they can), found by trying."""
    probe = f"{new_tag()}-probe"
    try:
        res = _ip("netns", "add", probe, check=False)
    except NetlabError as exc:
        return str(exc)
    if res.returncode != 0:
        return (
            f"cannot create a network namespace ({res.stderr.strip()}); needs root or CAP_SYS_ADMIN"
        )
    try:
        veth = _ip(
            "-n", probe, "link", "add", "p0", "type", "veth", "peer", "name", "p1", check=False
        )
        if veth.returncode != 0:
            return f"cannot create a veth pair ({veth.stderr.strip()})"
        bridge = _ip("-n", probe, "link", "add", "b0", "type", "bridge", check=False)
        if bridge.returncode != 0:
            return f"cannot create a bridge ({bridge.stderr.strip()})"
    finally:
        _ip("netns", "del", probe, check=False)
    return None


@dataclass
class Netlab:
    """GCS, simulator and `count` agent hosts on one bridge. Use as a context manager."""

    count: int
    tag: str = field(default_factory=new_tag)
    subnet: str = DEFAULT_SUBNET
    sims: int = 1  # simulator hosts: sim (.2), sim2 (.3), ... (one swarm across simulators)
    hosts: dict[str, Host] = field(init=False, default_factory=dict)
    _made: list[str] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        if not 1 <= self.count <= 240:
            raise NetlabError(f"count must be 1..240 agents, not {self.count}")
        if len(self.tag) > 9 or not self.tag.replace("-", "").isalnum():
            raise NetlabError(f"lab name {self.tag!r}: at most 9 letters/digits")
        parts = self.subnet.split(".")
        if len(parts) != 3 or not all(p.isdigit() and int(p) < 256 for p in parts):
            raise NetlabError(f"subnet {self.subnet!r}: give the first three octets, e.g. 10.213.7")
        if not 1 <= self.sims <= AGENT_HOST_BASE - SIM_HOST:
            raise NetlabError(f"sims must be 1..{AGENT_HOST_BASE - SIM_HOST}, not {self.sims}")
        roles = [("gcs", GCS_HOST), ("sim", SIM_HOST)]
        roles += [(f"sim{k}", SIM_HOST + k - 1) for k in range(2, self.sims + 1)]
        roles += [(f"a{v}", AGENT_HOST_BASE + v - 1) for v in range(1, self.count + 1)]
        for role, k in roles:
            self.hosts[role] = Host(
                role, f"{self.tag}-{role}", f"{self.subnet}.{k}", veth=f"v{role}"
            )

    @property
    def bridge_ns(self) -> str:
        return f"{self.tag}-br"

    @property
    def gcs(self) -> Host:
        return self.hosts["gcs"]

    @property
    def sim(self) -> Host:
        return self.hosts["sim"]

    def agent(self, vid: int) -> Host:
        return self.hosts[f"a{vid}"]

    @property
    def namespaces(self) -> list[str]:
        return [self.bridge_ns, *(h.netns for h in self.hosts.values())]

    def up(self) -> Netlab:
        """Create every namespace, veth and the bridge; on any failure remove what was made."""
        atexit.register(self.down)
        unwind_on_termination()  # atexit runs on a SIGTERM / SIGHUP too, not only on a return
        try:
            self._add_ns(self.bridge_ns)
            br = self.bridge_ns
            _ip("-n", br, "link", "add", "br0", "type", "bridge")
            _ip("-n", br, "link", "set", "br0", "up")
            _ip("-n", br, "link", "set", "lo", "up")
            for h in self.hosts.values():
                self._add_ns(h.netns)
                _ip(
                    "-n",
                    br,
                    "link",
                    "add",
                    h.veth,
                    "type",
                    "veth",
                    "peer",
                    "name",
                    "eth0",
                    "netns",
                    h.netns,
                )
                _ip("-n", br, "link", "set", h.veth, "master", "br0", "up")
                _ip("-n", h.netns, "addr", "add", f"{h.address}/24", "dev", "eth0")
                _ip("-n", h.netns, "link", "set", "eth0", "up")
                _ip("-n", h.netns, "link", "set", "lo", "up")
        except BaseException:
            self.down()
            raise
        return self

    def _add_ns(self, name: str) -> None:
        _ip("netns", "add", name)
        self._made.append(name)

    def down(self) -> None:
        """Remove the lab's namespaces (their veths and the bridge go with them)."""
        for name in reversed(self._made):
            _ip("netns", "del", name, check=False)
        self._made.clear()
        atexit.unregister(self.down)

    def traffic(self, host: Host) -> tuple[int, int]:
        """(packets the host sent, packets it received) on its veth, read at the bridge."""
        out = _ip("-n", self.bridge_ns, "-s", "link", "show", host.veth).stdout.split("\n")
        rx_line = next(i for i, line in enumerate(out) if line.strip().startswith("RX:"))
        tx_line = next(i for i, line in enumerate(out) if line.strip().startswith("TX:"))
        # the bridge side receives what the host sends
        return int(out[rx_line + 1].split()[1]), int(out[tx_line + 1].split()[1])

    def __enter__(self) -> Netlab:
        return self.up()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.down()

    def describe(self) -> str:
        lines = [f"netlab {self.tag}: bridge br0 in namespace {self.bridge_ns}, {self.subnet}.0/24"]
        lines += [
            f"  {h.role:<4} {h.address:<14} ip netns exec {h.netns} ..."
            for h in self.hosts.values()
        ]
        return "\n".join(lines)


def lab_namespaces(tag: str) -> list[str]:
    """The namespaces of the lab named `tag` that exist now."""
    out = _ip("netns", "list").stdout
    names = [line.split()[0] for line in out.splitlines() if line.strip()]
    return [n for n in names if n.startswith(f"{tag}-")]


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(
        prog="duss netlab",
        description=(
            "Network namespaces for multi-host runs on one machine: the GCS, the simulator and "
            "every agent on a host of its own, joined by veth pairs to a bridge."
        ),
    )
    sub = ap.add_subparsers(dest="cmd", required=True)
    up = sub.add_parser("up", help="create a lab and leave it up (prints its hosts)")
    up.add_argument("--count", type=int, required=True, help="number of agent hosts")
    up.add_argument("--name", default=None, help="lab name (default: a new unique one)")
    up.add_argument("--subnet", default=DEFAULT_SUBNET, help="first three octets of the /24")
    down = sub.add_parser("down", help="remove a lab's namespaces")
    down.add_argument("--name", required=True, help="the lab name `up` printed")
    down.add_argument("--count", type=int, default=None, help="ignored (symmetry with up)")
    sub.add_parser("check", help="say whether namespaces can be created here")
    a = ap.parse_args(argv)
    if a.cmd == "check":
        why = unavailable_reason()
        print("netlab: network namespaces available" if why is None else f"netlab: {why}")
        return 0 if why is None else 1
    if a.cmd == "up":
        lab = Netlab(a.count, **({"tag": a.name} if a.name else {}), subnet=a.subnet).up()
        atexit.unregister(lab.down)  # `up` leaves it for `down`
        print(lab.describe())
        print(f"remove with: duss netlab down --name {lab.tag}")
        return 0
    names = lab_namespaces(a.name)
    for n in names:
        _ip("netns", "del", n, check=False)
    left = lab_namespaces(a.name)
    print(
        f"netlab {a.name}: removed {len(names) - len(left)} namespace(s)"
        + (f", {len(left)} left: {' '.join(left)}" if left else "")
    )
    return 1 if left else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
