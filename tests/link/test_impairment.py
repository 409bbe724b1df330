"""The impairment shim: CLI parsing, seeded loss/delay/duplicate/reorder statistics."""

from __future__ import annotations

import argparse

import pytest

from duss.errors import ConfigError
from swarmlink import (
    Bernoulli,
    GilbertElliott,
    Impairment,
    add_impairment_args,
    impairment_from_args,
    parse_delay,
    parse_loss,
)

ADDR = ("127.0.0.1", 1)


def test_parse_cli_strings() -> None:
    assert parse_delay("200-600ms") == pytest.approx((0.2, 0.6))
    assert parse_delay("300ms") == pytest.approx((0.3, 0.3))
    assert parse_delay("0.2-0.6s") == pytest.approx((0.2, 0.6))
    assert parse_delay("1-2") == (1.0, 2.0)
    assert parse_loss("10%") == Bernoulli(0.1)
    assert parse_loss("0.3") == Bernoulli(0.3)
    assert parse_loss("none") is None
    assert parse_loss("ge") == GilbertElliott()
    assert parse_loss("ge:0.1,0.5,1") == GilbertElliott(0.1, 0.5, 1.0)
    imp = Impairment.parse(loss="30%", delay="200-600ms", duplicate="2%", reorder="5%", seed=4)
    assert imp == Impairment(Bernoulli(0.3), (0.2, 0.6), 0.02, 0.05, seed=4)
    assert "bernoulli 30%" in imp.describe() and "200-600 ms" in imp.describe()


@pytest.mark.parametrize(
    ("fn", "arg"),
    [
        (parse_delay, "600-200ms"),
        (parse_delay, "fast"),
        (parse_delay, "-5ms"),
        (parse_loss, "150%"),
        (parse_loss, "lots"),
        (parse_loss, "ge:0.1"),
        (parse_loss, "ge:a,b"),
    ],
)
def test_bad_cli_strings_are_config_errors(fn: object, arg: str) -> None:
    with pytest.raises(ConfigError):
        fn(arg)  # type: ignore[operator]


def test_argparse_helpers() -> None:
    ap = argparse.ArgumentParser()
    add_impairment_args(ap)
    assert impairment_from_args(ap.parse_args([])) is None
    ns = ap.parse_args(["--loss", "ge", "--delay", "200-600ms", "--impair-seed", "3"])
    imp = impairment_from_args(ns)
    assert imp == Impairment(GilbertElliott(), (0.2, 0.6), seed=3)


def _plans(imp: Impairment, n: int, salt: int = 0) -> list[list[float]]:
    shim = imp.start(salt)
    return [shim.plan(ADDR) for _ in range(n)]


def test_bernoulli_loss_rate_and_delay_range_seeded() -> None:
    imp = Impairment.parse(loss="30%", delay="200-600ms", seed=1)
    plans = _plans(imp, 20_000)
    lost = sum(1 for p in plans if not p) / len(plans)
    assert 0.28 < lost < 0.32
    delays = [d for p in plans for d in p]
    assert min(delays) >= 0.2 and max(delays) <= 0.6
    assert 0.38 < sum(delays) / len(delays) < 0.42
    assert _plans(imp, 200) == plans[:200]  # same seed and salt: same draws
    assert _plans(imp, 200, salt=1) != plans[:200]  # other endpoint: other draws


def test_gilbert_elliott_is_bursty_with_the_stated_mean() -> None:
    ge = GilbertElliott(p_gb=0.05, p_bg=0.25, loss_bad=1.0)
    plans = _plans(Impairment(loss=ge, seed=2), 50_000)
    lost = [not p for p in plans]
    rate = sum(lost) / len(lost)
    assert rate == pytest.approx(ge.mean_loss, abs=0.02)
    bursts, run = [], 0
    for x in lost:
        if x:
            run += 1
        elif run:
            bursts.append(run)
            run = 0
    mean_burst = sum(bursts) / len(bursts)
    assert mean_burst == pytest.approx(1 / ge.p_bg, rel=0.15)  # Bernoulli would give ~1.2
    p = rate
    assert mean_burst > 2 * (1 / (1 - p))


def test_duplicate_and_reorder() -> None:
    imp = Impairment(delay=(0.1, 0.1), duplicate=0.2, reorder=0.1, reorder_hold_s=0.5, seed=3)
    plans = _plans(imp, 10_000)
    copies = [len(p) for p in plans]
    assert 0.18 < copies.count(2) / len(copies) < 0.22
    held = [d for p in plans for d in p if d > 0.3]
    assert 0.08 < len(held) / sum(copies) < 0.12
    assert Impairment().is_null and not imp.is_null


def test_invalid_impairment() -> None:
    with pytest.raises(ConfigError):
        Impairment(delay=(0.5, 0.1))
    with pytest.raises(ConfigError):
        Impairment(duplicate=2.0)
    with pytest.raises(ConfigError):
        GilbertElliott(0.0, 0.0)
