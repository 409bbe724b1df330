"""The swarm config: what loads, what round-trips, and the one-line errors for what does not."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from cvpf import CvpfParams
from duss.errors import ConfigError
from swarmconfig import dump_swarm, load_cvpf, load_swarm, parse_swarm, sitl_swarm

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _minimal() -> dict:
    return {
        "name": "t",
        "kind": "sitl",
        "vehicles": [
            {"id": 1, "autopilot": "udpin://127.0.0.1:14540", "link": {"port": 15560}},
            {"id": 2, "autopilot": "udpin://127.0.0.1:14541", "link": {"port": 15561}},
        ],
    }


def test_committed_sitl_config_loads() -> None:
    cfg = load_swarm(CONFIGS / "sitl-3.yaml")
    assert cfg.vehicle_ids == (1, 2, 3)
    assert cfg.kind == "sitl"
    assert cfg.roster()[2] == ("127.0.0.1", 15561)
    assert cfg.formation.shape == "line"


def test_generated_config_round_trips(tmp_path: Path) -> None:
    cfg = sitl_swarm(5, api_remote_base=30000, link_gcs_port=30301, link_vehicle_base=30302)
    path = dump_swarm(cfg, tmp_path / "swarm.yaml")
    again = load_swarm(path)
    assert again.vehicles == cfg.vehicles
    assert again.cvpf == cfg.cvpf
    assert again.agent == cfg.agent
    assert again.vehicle(5).autopilot == "udpin://127.0.0.1:30004"


def test_gcs_id_defaults_to_255_and_round_trips(tmp_path: Path) -> None:
    assert parse_swarm(_minimal()).gcs_id == 255
    raw = _minimal()
    raw["gcs"] = {"port": 15550, "id": 200}
    cfg = parse_swarm(raw)
    assert cfg.gcs_id == 200 and cfg.gcs_ids == frozenset({200})
    assert load_swarm(dump_swarm(cfg, tmp_path / "swarm.yaml")).gcs_id == 200
    assert sitl_swarm(2, gcs_id=254).gcs_id == 254
    with pytest.raises(ConfigError, match=r"gcs\.id: 1 is also a vehicle id"):
        sitl_swarm(2, gcs_id=1)


def test_per_vehicle_overrides_reach_cvpf() -> None:
    raw = _minimal()
    raw["vehicles"][1]["v_limit"] = 1.5
    cfg = parse_swarm(raw)
    assert cfg.cvpf_for(2).v_limit == 1.5
    assert cfg.cvpf_for(1).v_limit == cfg.cvpf.v_limit


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda r: r.update(colour="red"), "unknown key(s) colour"),
        (
            lambda r: r.update(agent={"gcs_loss_hold_s": 3, "gcs_los_land_s": 1}),
            "agent: unknown key(s) gcs_los_land_s",
        ),
        (lambda r: r.update(agent={"gcs_loss_hold_s": -1}), "agent.gcs_loss_hold_s: must be > 0"),
        (lambda r: r.update(agent={"gcs_loss_hold_s": 10, "gcs_loss_land_s": 5}), "must be longer"),
        (lambda r: r.update(agent={"velocity_bias_bw": -2.0}), "agent.velocity_bias_bw: must be"),
        (
            lambda r: r.update(agent={"velocity_bias_max": float("inf")}),
            "agent.velocity_bias_max: must be",
        ),
        (lambda r: r.update(kind="lab"), "kind: must be one of"),
        (lambda r: r["vehicles"].append(dict(r["vehicles"][0])), "duplicate vehicle ids"),
        (lambda r: r["vehicles"][0].update(autopilot="14540"), "is not a MAVSDK URL"),
        (lambda r: r["vehicles"][0].update(id="one"), "vehicles[0].id: expected an integer"),
        (lambda r: r.pop("vehicles"), "vehicles: missing"),
        (lambda r: r.update(altitude=float("nan")), "altitude: must be finite"),
        (lambda r: r.update(cvpf={"no_such_gain": 1.0}), "cvpf:"),
        (lambda r: r.update(gcs={"host": "127.0.0.1", "port": 15560}), "also a vehicle's address"),
        (lambda r: r.update(gcs={"id": 2}), "gcs.id: 2 is also a vehicle id"),
        (lambda r: r.update(gcs={"id": 0}), "gcs.id: must be a node id in 1..65535, got 0"),
        (lambda r: r.update(gcs={"id": 70000}), "gcs.id: must be a node id in 1..65535"),
        (lambda r: r.update(gcs={"id": "255"}), "gcs.id: expected an integer"),
        (lambda r: r.update(gcs={"ids": [255]}), "gcs: expected {host: ..., port: ..., id: ...}"),
    ],
)
def test_bad_configs_name_the_problem(mutate, message: str) -> None:
    raw = _minimal()
    mutate(raw)
    with pytest.raises(ConfigError, match=None) as info:
        parse_swarm(raw)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read swarm config"):
        load_swarm(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_swarm(bad)


def test_relative_cvpf_file_is_resolved_next_to_the_config(tmp_path: Path) -> None:
    raw = _minimal()
    raw["cvpf"] = "params.yaml"
    (tmp_path / "params.yaml").write_text(yaml.safe_dump({"v_limit": 2.0}))
    (tmp_path / "swarm.yaml").write_text(yaml.safe_dump(raw))
    assert load_swarm(tmp_path / "swarm.yaml").cvpf.v_limit == 2.0


def test_tuned_cvpf_file_is_table_2_but_the_consensus_gains() -> None:
    tuned = load_cvpf(CONFIGS / "cvpf-tuned.yaml")
    table2 = load_cvpf(CONFIGS / "cvpf.yaml")
    assert table2 == CvpfParams()
    assert (tuned.k_velocity, tuned.k_formation) == (0.6, 1.5)
    assert tuned.with_overrides(k_velocity=1.2, k_formation=0.1) == table2
    assert load_swarm(CONFIGS / "sitl-3.yaml").cvpf == tuned
