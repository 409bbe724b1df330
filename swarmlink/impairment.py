"""A seeded loss / delay / duplicate / reorder shim on an endpoint's send path.

It models the paper's radio mesh for tests and the demo (docs/cvpf.md, section Delay): Bernoulli
or bursty Gilbert-Elliott loss, a uniform delay range (the field saw 200-600 ms), duplication and
reordering. `Impairment` is the frozen description (what a scored run states as its link
conditions); `Impairment.start(salt)` makes the stateful shim one endpoint uses, with its own
RNG seeded from (seed, salt) so every endpoint of a test run is reproducible and different.
Gilbert-Elliott state is kept per destination: a burst hits one radio link, not all of them.
"""

from __future__ import annotations

import argparse
import random
import re
from dataclasses import dataclass, field
from typing import Protocol

from duss.errors import ConfigError

Addr = tuple[str, int]


@dataclass(frozen=True)
class Bernoulli:
    """Each datagram is lost independently with probability p."""

    p: float

    def __post_init__(self) -> None:
        _check_prob("loss", self.p)

    @property
    def mean_loss(self) -> float:
        return self.p

    def describe(self) -> str:
        return f"bernoulli {100 * self.p:g}%"


@dataclass(frozen=True)
class GilbertElliott:
    """Two-state bursty loss: Good -> Bad with p_gb per datagram, Bad -> Good with p_bg.

    In Bad a datagram is lost with loss_bad, in Good with loss_good. Mean burst length in
    datagrams is 1/p_bg. The default ("--loss ge") loses ~11% in bursts of ~3.
    """

    p_gb: float = 0.05
    p_bg: float = 0.30
    loss_bad: float = 0.8
    loss_good: float = 0.0

    def __post_init__(self) -> None:
        for name in ("p_gb", "p_bg", "loss_bad", "loss_good"):
            _check_prob(name, getattr(self, name))
        if self.p_gb + self.p_bg == 0:
            raise ConfigError("Gilbert-Elliott needs p_gb + p_bg > 0")

    @property
    def mean_loss(self) -> float:
        pi_bad = self.p_gb / (self.p_gb + self.p_bg)
        return pi_bad * self.loss_bad + (1 - pi_bad) * self.loss_good

    def describe(self) -> str:
        return (
            f"gilbert-elliott p_gb={self.p_gb:g} p_bg={self.p_bg:g} "
            f"loss_bad={self.loss_bad:g} loss_good={self.loss_good:g} "
            f"(mean {100 * self.mean_loss:.1f}%)"
        )


LossModel = Bernoulli | GilbertElliott


def _check_prob(name: str, p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise ConfigError(f"{name} must be a probability in 0..1, got {p!r}")


@dataclass(frozen=True)
class Impairment:
    """Link impairment applied to every datagram an endpoint sends.

    delay: uniform (lo, hi) seconds per copy; duplicate: probability of one extra copy;
    reorder: probability a copy is held back an extra `reorder_hold_s` so later ones overtake it.
    """

    loss: LossModel | None = None
    delay: tuple[float, float] = (0.0, 0.0)
    duplicate: float = 0.0
    reorder: float = 0.0
    reorder_hold_s: float = 0.1
    seed: int = 0

    def __post_init__(self) -> None:
        lo, hi = self.delay
        if not 0.0 <= lo <= hi:
            raise ConfigError(f"delay range must satisfy 0 <= lo <= hi, got {self.delay}")
        _check_prob("duplicate", self.duplicate)
        _check_prob("reorder", self.reorder)
        if self.reorder_hold_s < 0:
            raise ConfigError("reorder_hold_s must be >= 0")

    def start(self, salt: int = 0) -> ImpairmentShim:
        return ImpairmentShim(self, salt)

    def describe(self) -> str:
        """The link conditions in words, for run reports."""
        parts = [self.loss.describe() if self.loss else "no loss"]
        lo, hi = self.delay
        parts.append(f"delay {lo * 1000:g}-{hi * 1000:g} ms uniform" if hi else "no delay")
        if self.duplicate:
            parts.append(f"duplicate {100 * self.duplicate:g}%")
        if self.reorder:
            parts.append(f"reorder {100 * self.reorder:g}%")
        parts.append(f"seed {self.seed}")
        return ", ".join(parts)

    @classmethod
    def parse(
        cls,
        *,
        loss: str | None = None,
        delay: str | None = None,
        duplicate: str | None = None,
        reorder: str | None = None,
        seed: int = 0,
    ) -> Impairment:
        """From CLI / YAML strings, keyword-only: loss "10%" | "0.1" | "ge" |
        "ge:P_GB,P_BG[,LOSS_BAD[,LOSS_GOOD]]", delay "200-600ms" | "300ms" | "0.2-0.6s",
        duplicate/reorder "1%" | "0.01"; None or "" = none of it. Raises ConfigError."""
        return cls(
            loss=parse_loss(loss) if loss else None,
            delay=parse_delay(delay) if delay else (0.0, 0.0),
            duplicate=parse_prob(duplicate, "duplicate") if duplicate else 0.0,
            reorder=parse_prob(reorder, "reorder") if reorder else 0.0,
            seed=seed,
        )

    @property
    def is_null(self) -> bool:
        return (
            (self.loss is None or self.loss.mean_loss == 0)
            and self.delay[1] == 0
            and self.duplicate == 0
            and self.reorder == 0
        )


@dataclass
class ImpairmentShim:
    """The running shim: `plan(addr)` returns the delay of each copy to send (empty = lost)."""

    spec: Impairment
    salt: int = 0
    rng: random.Random = field(init=False)
    _bad: dict[Addr, bool] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        self.rng = random.Random(f"duss-impairment/{self.spec.seed}/{self.salt}")

    def _lost(self, addr: Addr) -> bool:
        loss, r = self.spec.loss, self.rng
        if loss is None:
            return False
        if isinstance(loss, Bernoulli):
            return r.random() < loss.p
        bad = self._bad.get(addr, False)
        bad = r.random() >= loss.p_bg if bad else r.random() < loss.p_gb
        self._bad[addr] = bad
        return r.random() < (loss.loss_bad if bad else loss.loss_good)

    def plan(self, addr: Addr) -> list[float]:
        if self._lost(addr):
            return []
        spec, r = self.spec, self.rng
        copies = 2 if spec.duplicate and r.random() < spec.duplicate else 1
        lo, hi = spec.delay
        out = []
        for _ in range(copies):
            d = r.uniform(lo, hi) if hi > 0 else 0.0
            if spec.reorder and r.random() < spec.reorder:
                d += spec.reorder_hold_s
            out.append(d)
        return out


_PCT = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*(%?)\s*$")
_DELAY = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*(?:-\s*([0-9]*\.?[0-9]+))?\s*(ms|s)?\s*$")


def parse_prob(text: str, what: str = "probability") -> float:
    """ "10%" or "0.1" -> 0.1."""
    m = _PCT.match(text)
    if not m:
        raise ConfigError(
            f"{what}: expected a percentage like 10% or a fraction like 0.1, got {text!r}"
        )
    v = float(m.group(1)) / (100.0 if m.group(2) else 1.0)
    if not 0.0 <= v <= 1.0:
        raise ConfigError(f"{what}: {text!r} is not in 0..100%")
    return v


def parse_loss(text: str) -> LossModel | None:
    """ "10%" | "0.1" -> Bernoulli; "ge" | "ge:P_GB,P_BG[,LOSS_BAD[,LOSS_GOOD]]" -> Gilbert-Elliott."""
    t = text.strip().lower()
    if t in ("none", "0", "0%", "off"):
        return None
    if t == "ge" or t.startswith("ge:"):
        if t == "ge":
            return GilbertElliott()
        try:
            vals = [parse_prob(v, "loss ge parameter") for v in t[3:].split(",")]
        except ConfigError:
            raise ConfigError(f"--loss {text!r}: ge:P_GB,P_BG[,LOSS_BAD[,LOSS_GOOD]]") from None
        if not 2 <= len(vals) <= 4:
            raise ConfigError(f"--loss {text!r}: ge:P_GB,P_BG[,LOSS_BAD[,LOSS_GOOD]]")
        return GilbertElliott(*vals)
    return Bernoulli(parse_prob(text, "--loss"))


def parse_delay(text: str) -> tuple[float, float]:
    """ "200-600ms" -> (0.2, 0.6); "300ms" -> (0.3, 0.3); "0.2-0.6s" or "0.2-0.6" (seconds)."""
    m = _DELAY.match(text)
    if not m:
        raise ConfigError(f"--delay: expected LO-HIms like 200-600ms, got {text!r}")
    scale = 1e-3 if m.group(3) == "ms" else 1.0
    lo = float(m.group(1)) * scale
    hi = float(m.group(2)) * scale if m.group(2) else lo
    if hi < lo:
        raise ConfigError(f"--delay {text!r}: the upper bound is below the lower one")
    return lo, hi


def add_impairment_args(parser: argparse.ArgumentParser) -> None:
    """--loss, --delay, --duplicate, --reorder, --impair-seed (for agent, gcs and demo CLIs)."""
    g = parser.add_argument_group("link impairment (testing only)")
    g.add_argument("--loss", help="drop datagrams: 10%%, 0.1, ge or ge:P_GB,P_BG[,LB[,LG]]")
    g.add_argument("--delay", help="uniform delay per datagram, e.g. 200-600ms")
    g.add_argument("--duplicate", help="probability of a duplicate copy, e.g. 1%%")
    g.add_argument("--reorder", help="probability a datagram is held back, e.g. 5%%")
    g.add_argument("--impair-seed", type=int, default=0, help="RNG seed of the shim")


def impairment_from_args(ns: argparse.Namespace) -> Impairment | None:
    """The Impairment the flags ask for, or None when no flag is set."""
    if not any(getattr(ns, k, None) for k in ("loss", "delay", "duplicate", "reorder")):
        return None
    return Impairment.parse(
        loss=ns.loss,
        delay=ns.delay,
        duplicate=ns.duplicate,
        reorder=ns.reorder,
        seed=ns.impair_seed,
    )


class ImpairmentSettings(Protocol):
    """The swarm YAML's `link:` block as far as impairment goes (swarmconfig.LinkConfig)."""

    @property
    def loss(self) -> str | None: ...

    @property
    def delay(self) -> str | None: ...

    @property
    def seed(self) -> int | None: ...


def configured_impairment(link: ImpairmentSettings) -> Impairment | None:
    """The impairment a swarm config's link block asks for (link.loss / delay / seed), None for
    a clean link: neither set, or set to nothing (e.g. "0%"). Agents and the GCS both use it."""
    if not link.loss and not link.delay:
        return None
    imp = Impairment.parse(loss=link.loss, delay=link.delay, seed=link.seed or 0)
    return None if imp.is_null else imp
