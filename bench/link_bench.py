"""Swarm-link benchmark: codec+HMAC throughput per core and loopback command latency.

    .venv/bin/python bench/link_bench.py [--seconds 2] [--receivers 100] [--rounds 40]
        [--transports udp,exchange,zenoh] [--sizes 10,50] [--port-base 30000]

Throughput runs in this one process (one core). Latency uses real LinkEndpoints on 127.0.0.1
(ephemeral ports), all in one asyncio loop, so it includes handling 100 datagrams in turn:
"delivery" is send -> handler ran on a receiver, "all acked" is send -> every ack back.
Prints markdown tables; nothing here is asserted (machines are noisy).

The transport table runs the same swarm over UDP, over UDP with every endpoint in one
`InProcessExchange` (an agent host's datagrams between its agents) and over Zenoh side by side:
N vehicle endpoints and a GCS, all in this process. Zenoh runs in peer mode on 127.0.0.1 (TCP endpoints
from --port-base, multicast scouting off), every vehicle connected to the GCS's endpoint (a
star: N sessions of a full mesh in one process would measure the mesh, not the link).
"states/s/core" = VehicleStates the GCS accepted (verified, decoded) per CPU second of the whole
process (senders, receivers and Zenoh's threads).
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from swarmlink import (
    AckStatus,
    Command,
    CommandKind,
    CommandReceiver,
    CommandSender,
    Impairment,
    InProcessExchange,
    LinkEndpoint,
    Signer,
    VehicleState,
    ZenohCarrier,
    decode,
    dev_key,
    encode,
    zenoh_available,
)

KEY = dev_key("link-bench")


def sample_state(vid: int, t: float, seq: int) -> VehicleState:
    return VehicleState(
        vehicle_id=vid,
        timestamp=t,
        position=(12.5, -3.25, 10.0),
        velocity=(1.0, 0.5, 0.0),
        seq=seq,
        mode="OFFBOARD",
        armed=True,
        in_air=True,
        battery=0.8,
        agent_state="FORMATION",
        formation="wedge",
        slot=2,
        offset=(-8.0, 4.0),
        formation_version=3,
        spacing=8.0,
        target=(100.0, 50.0),
        params_version=2,
        mission_phase="transit",
        last_cmd_id=123456,
        neighbours=(1, 3, 4, 5),
        link_sent=1234,
        link_received=1200,
        link_loss_pct=2.5,
        nbr_age_p50=0.3,
        nbr_age_p99=0.6,
        loop_p50_ms=50.0,
        loop_p99_ms=55.0,
    )


def _rate(fn, items: list, seconds: float) -> float:  # type: ignore[no-untyped-def,type-arg]
    """Messages per CPU second of this process (per core, even when other work shares it)."""
    n = 0
    t0 = time.process_time()
    while True:
        for it in items:
            fn(it)
        n += len(items)
        dt = time.process_time() - t0
        if dt >= seconds:
            return n / dt


def throughput(seconds: float) -> list[tuple[str, float, str]]:
    now = time.time()
    states = [sample_state(7, now + i * 1e-3, i) for i in range(5000)]
    signer = Signer(KEY, 7)
    rx = Signer(KEY, 200)
    frames = [signer.seal(s) for s in states]
    bodies = [encode(s) for s in states]
    size = len(frames[0])
    # the endpoint's whole receive path (verify, replay window, decode, newest-state, stats)
    ep = LinkEndpoint(200, KEY)
    fresh = Signer(KEY, 9)
    n_rx = 60_000
    rx_frames = [fresh.seal(sample_state(9, now + i * 1e-5, i)) for i in range(n_rx)]
    t0 = time.process_time()
    for f in rx_frames:
        ep._receive(f, ("127.0.0.1", 1))
    rx_rate = n_rx / (time.process_time() - t0)
    assert ep.stats.received == n_rx, ep.stats.as_dict()
    return [
        ("encode (msgpack body)", _rate(encode, states, seconds), f"{len(bodies[0])} B body"),
        ("decode (msgpack body)", _rate(decode, bodies, seconds), ""),
        ("encode + sign (Signer.seal)", _rate(signer.seal, states, seconds), f"{size} B datagram"),
        ("verify + decode (Signer.open)", _rate(rx.open, frames, seconds), ""),
        ("endpoint receive path", rx_rate, "verify+replay+decode+stats"),
    ]


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, round(q * (len(xs) - 1)))]


async def open_nodes(
    n: int, transport: str, port_base: int, impairment: Impairment | None = None
) -> tuple[LinkEndpoint, list[LinkEndpoint]]:
    """A GCS (id 250) and n vehicle endpoints over `transport` (udp: ephemeral ports;
    exchange: the same, sharing one InProcessExchange, as an agent host's agents do)."""
    if transport in ("udp", "exchange"):
        ex = InProcessExchange() if transport == "exchange" else None
        eps = [
            await LinkEndpoint.open(i + 1, ("127.0.0.1", 0), KEY, impairment, exchange=ex)
            for i in range(n)
        ]
        return await LinkEndpoint.open(250, ("127.0.0.1", 0), KEY, impairment, exchange=ex), eps
    nodes = {i + 1: ("127.0.0.1", port_base + i) for i in range(n)}
    nodes[250] = ("127.0.0.1", port_base + n)
    gcs_ep = f"tcp/127.0.0.1:{port_base + n}"
    gcs = await LinkEndpoint.open(
        250, nodes[250], KEY, impairment, zenoh=ZenohCarrier("bench", 250, nodes, connect=[])
    )
    eps = [
        await LinkEndpoint.open(
            i,
            nodes[i],
            KEY,
            impairment,
            zenoh=ZenohCarrier("bench", i, nodes, listen=[], connect=[gcs_ep]),
        )
        for i in range(1, n + 1)
    ]
    return gcs, eps


async def states_per_core(gcs: LinkEndpoint, eps: list[LinkEndpoint], seconds: float) -> float:
    """VehicleStates the GCS accepted per CPU second, every vehicle sending as fast as it can."""
    got = [0]
    unsub = gcs.subscribe(VehicleState, lambda m, s, a: got.__setitem__(0, got[0] + 1))
    seq = 0
    c0, w0 = time.process_time(), time.perf_counter()
    while time.perf_counter() - w0 < seconds:
        seq += 1
        now = time.time()
        for ep in eps:
            ep.send_many(sample_state(ep.sender_id, now, seq), [gcs.address])
        await asyncio.sleep(0)
    await asyncio.sleep(0.3)  # what is in flight arrives
    unsub()
    return got[0] / max(1e-9, time.process_time() - c0)


async def transport_row(
    transport: str, n: int, rounds: int, seconds: float, port_base: int
) -> tuple[float, dict[str, list[float]]]:
    gcs, eps = await open_nodes(n, transport, port_base)
    try:
        for ep in eps:
            CommandReceiver(ep, lambda c, s: AckStatus.ACCEPTED)
        sender = CommandSender(gcs, {ep.sender_id: ep.address for ep in eps})
        # warm-up: every session connected and every path used once
        await sender.send(Command.simple(CommandKind.HOLD, sender.new_cmd_id()), deadline_s=30.0)
        rate = await states_per_core(gcs, eps, seconds)
        await asyncio.sleep(0.5)
        rtt: list[float] = []
        land: list[float] = []
        for r in range(rounds):
            t0 = time.perf_counter()
            acks = await sender.send(
                Command.goto(sender.new_cmd_id(), float(r), 0.0, speed=2.0), deadline_s=30.0
            )
            if len(acks) == n:
                rtt.append(time.perf_counter() - t0)
            await asyncio.sleep(0.01)
        for _ in range(max(5, rounds // 2)):
            t0 = time.perf_counter()
            progress = sender.land_all()
            await progress.wait(30.0)
            if progress.complete:
                land.append(time.perf_counter() - t0)
            await asyncio.sleep(0.05)
        sender.close()
    finally:
        gcs.close()
        for ep in eps:
            ep.close()
    return rate, {"rtt": rtt, "land": land}


async def latency(n: int, rounds: int, impairment: Impairment | None) -> dict[str, list[float]]:
    sent_at: dict[int, float] = {}
    delivery: dict[CommandKind, list[float]] = {CommandKind.GOTO: [], CommandKind.LAND_ALL: []}

    def handler(cmd: Command, sender: int) -> AckStatus:
        t = sent_at.get(cmd.cmd_id)
        if t is not None:
            delivery[cmd.kind].append(time.perf_counter() - t)
        return AckStatus.ACCEPTED

    eps = [await LinkEndpoint.open(i + 1, ("127.0.0.1", 0), KEY, impairment) for i in range(n)]
    for ep in eps:
        CommandReceiver(ep, handler)
    gcs = await LinkEndpoint.open(250, ("127.0.0.1", 0), KEY, impairment)
    sender = CommandSender(gcs, {ep.sender_id: ep.address for ep in eps})
    all_acked: list[float] = []
    land_all: list[float] = []
    try:
        for r in range(rounds):
            cmd = Command.goto(sender.new_cmd_id(), float(r), 0.0, speed=2.0)
            sent_at[cmd.cmd_id] = t0 = time.perf_counter()
            acks = await sender.send(cmd, deadline_s=30.0)
            if len(acks) == n:
                all_acked.append(time.perf_counter() - t0)
            await asyncio.sleep(0.01)
        for _ in range(max(3, rounds // 4)):
            t0 = time.perf_counter()
            progress = sender.land_all()
            sent_at[progress.cmd_id] = t0
            await progress.wait(30.0)
            if progress.complete:
                land_all.append(time.perf_counter() - t0)
            await asyncio.sleep(0.05)
    finally:
        sender.close()
        gcs.close()
        for ep in eps:
            ep.close()
    return {
        "GOTO delivery (each receiver)": delivery[CommandKind.GOTO],
        "GOTO send() until all acked": all_acked,
        "LAND_ALL delivery (each receiver)": delivery[CommandKind.LAND_ALL],
        "LAND_ALL until all acked": land_all,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="per throughput row")
    ap.add_argument("--receivers", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=40)
    ap.add_argument(
        "--transports", default="udp,exchange,zenoh", help="transport table: udp,exchange,zenoh"
    )
    ap.add_argument("--sizes", default="10,50", help="transport table: swarm sizes")
    ap.add_argument(
        "--port-base",
        type=int,
        default=30000,
        help="Zenoh TCP endpoints on 127.0.0.1 from here (N+1 ports)",
    )
    ap.add_argument("--only-transports", action="store_true", help="print only that table")
    ns = ap.parse_args(argv)

    transports = [t for t in ns.transports.split(",") if t]
    if "zenoh" in transports and not zenoh_available():
        print("(zenoh: eclipse-zenoh not installed, pip install 'duss[zenoh]': UDP only)\n")
        transports.remove("zenoh")
    print("## Transports side by side (one process, clean loopback)\n")
    print(
        "| transport | N | states/s/core | command round trip p50 ms | p99 ms | "
        "land-all p50 ms | land-all p99 ms |\n|---|---:|---:|---:|---:|---:|---:|"
    )
    for n in (int(x) for x in ns.sizes.split(",")):
        for t in transports:
            rate, res = asyncio.run(transport_row(t, n, ns.rounds, ns.seconds, ns.port_base))
            rtt, land = res["rtt"], res["land"]
            fmt = lambda xs, q: f"{1e3 * _pct(xs, q):.1f}" if xs else "-"  # noqa: E731
            print(
                f"| {t} | {n} | {rate:,.0f} | {fmt(rtt, 0.5)} | {fmt(rtt, 0.99)} | "
                f"{fmt(land, 0.5)} | {fmt(land, 0.99)} |",
                flush=True,
            )
    if ns.only_transports:
        return 0

    print("## Throughput per core (messages per CPU second; VehicleState, 31 fields)\n")
    print("| operation | messages/s | note |\n|---|---:|---|")
    for name, rate, note in throughput(ns.seconds):
        print(f"| {name} | {rate:,.0f} | {note} |")

    for label, imp in [
        ("clean loopback", None),
        (
            "30% loss, 200-600 ms delay (impairment shim, both ways)",
            Impairment.parse(loss="30%", delay="200-600ms", seed=1),
        ),
    ]:
        rounds = ns.rounds if imp is None else max(10, ns.rounds // 4)
        res = asyncio.run(latency(ns.receivers, rounds, imp))
        print(f"\n## Command latency to {ns.receivers} receivers, {label}, {rounds} commands\n")
        print("| measure | samples | p50 ms | p99 ms | max ms |\n|---|---:|---:|---:|---:|")
        for name, xs in res.items():
            if xs:
                print(
                    f"| {name} | {len(xs)} | {1e3 * statistics.median(xs):.1f} | "
                    f"{1e3 * _pct(xs, 0.99):.1f} | {1e3 * max(xs):.1f} |"
                )
            else:
                print(f"| {name} | 0 | - | - | - |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
