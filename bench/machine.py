"""How fast this machine runs Python right now: one number printed beside every scale result.

The same tree has cost this machine ~50 % more CPU on some days than on others (docs/scale.md,
2026-12-24), with nothing else running. A fixed workload timed just before a run tells a reader
whether two runs' numbers can be compared at all.
"""

from __future__ import annotations

import hashlib
import math
import time

import msgpack
import numpy as np


def _workload() -> float:
    """Like an agent's work: dict and float code, small numpy calls, msgpack and HMAC-sized hashing."""
    table: dict[int, float] = {}
    x = 0.0
    for i in range(20_000):
        table[i & 255] = x
        x = x * 0.999 + math.sqrt(i)
    a = np.arange(24.0).reshape(12, 2)
    for _ in range(2_000):
        d = a - a[0]
        x += float(np.hypot(d[:, 0], d[:, 1]).sum())
    body = [1, 2.5, "formation", (1.0, 2.0, 3.0), [4, 5, 6]] * 6
    for _ in range(2_000):
        x += len(hashlib.sha256(msgpack.packb(body)).digest())
    return x


def reference_ms(repeats: int = 9) -> tuple[float, float]:
    """(best, median) of `repeats` runs of the fixed workload, in ms (lower: a faster machine)."""
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _workload()
        runs.append((time.perf_counter() - t0) * 1e3)
    runs.sort()
    return runs[0], runs[len(runs) // 2]


def machine_line(when: str) -> str:
    """The line the scale benches print before and after their runs.

    Measured here on an idle machine, unpinned and pinned alike: best 36-38 ms in some
    seconds, 50-60 ms in others, and 130 ms for stretches of several seconds."""
    best, median = reference_ms()
    return (
        f"machine {when}: reference workload best {best:.1f} ms, median {median:.1f} ms "
        "(bench/machine.py; 36-38 ms on a quiet machine here)"
    )


if __name__ == "__main__":
    print(machine_line("now"))
