"""Key expressions and service configuration loading."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.keys import RoverKeys
from common.service import ServiceConfig, load_config


def test_keys_are_namespaced_per_rover() -> None:
    a, b = RoverKeys("r1"), RoverKeys("r2")
    assert a.drive.startswith("rover/r1/") and b.drive.startswith("rover/r2/")
    assert a.alive("map_server") == "rover/r1/alive/map_server"
    assert a.ground_uplink("prior").startswith("ground/r1/")


@pytest.mark.parametrize("bad", ["", "a/b", "r*", "@x", "a b"])
def test_rover_id_must_be_one_chunk(bad: str) -> None:
    with pytest.raises(ValueError):
        RoverKeys(bad)


def test_config_file_common_section_and_overrides(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text(
        '[common]\nrover_id = "r7"\n[common.bus]\nlease_ms = 500\n[svc]\nlog_level = "DEBUG"\n'
    )
    cfg = load_config(ServiceConfig, "svc", path, ['bus.connect=["tls/10.1.1.1:7447"]'])
    assert cfg.rover_id == "r7" and cfg.log_level == "DEBUG"
    assert cfg.bus.lease_ms == 500 and cfg.bus.connect == ["tls/10.1.1.1:7447"]


def test_bad_override_is_rejected() -> None:
    with pytest.raises(ValueError):
        load_config(ServiceConfig, "svc", None, ["no_equals_sign"])


def test_config_extends_a_base_file(tmp_path: Path) -> None:
    (tmp_path / "base.toml").write_text(
        '[common]\nrover_id = "r1"\nstate_dir = "s"\n[common.bus]\nlease_ms = 500\n'
        'connect = ["tls/a:1", "tls/b:2"]\n'
    )
    (tmp_path / "exp.toml").write_text(
        'extends = "base.toml"\n[common]\nrover_id = "r2"\n[common.bus]\nconnect = ["tls/c:3"]\n'
    )
    cfg = load_config(ServiceConfig, "svc", tmp_path / "exp.toml")
    assert (cfg.rover_id, cfg.state_dir, cfg.bus.lease_ms) == ("r2", "s", 500)
    assert cfg.bus.connect == ["tls/c:3"]  # lists replace, tables merge
    (tmp_path / "loop.toml").write_text('extends = "loop.toml"\n')
    with pytest.raises(ValueError, match="extends itself"):
        load_config(ServiceConfig, "svc", tmp_path / "loop.toml")


def test_paper_config_restores_the_papers_settings() -> None:
    from common.service import read_config_file

    deploy = Path(__file__).resolve().parents[2] / "deploy"
    mission, paper = (
        read_config_file(deploy / "mission.toml"),
        read_config_file(deploy / "paper.toml"),
    )
    assert mission["map_server"]["maps"]["fine_projection"] == "area"
    assert paper["map_server"]["maps"]["fine_projection"] == "point"
    assert paper["map_server"]["maps"]["pitch_bands"][1] == {
        "lo_deg": -50.0,
        "hi_deg": -30.0,
        "factor": 2000.0,
    }
    assert paper["coarse_planner"]["planner"]["memory_steps"] == 0
    assert paper["coarse_planner"]["planner"]["min_step_m"] == 0.0
    assert paper["sim_bridge"]["world"]["roi_share"] == 0.0
    # everything else is the mission's
    assert paper["coarse_planner"]["planner"]["max_step_m"] == 5.5
    assert paper["executive"]["images_per_sweep"] == mission["executive"]["images_per_sweep"]


def test_mutual_tls_refuses_a_plain_tcp_endpoint() -> None:
    """No silent downgrade: a tcp/ endpoint under mtls is a configuration error."""
    with pytest.raises(ValueError, match="mutual TLS needs tls/ endpoints"):
        load_config(ServiceConfig, "svc", None, ['bus.connect=["tcp/127.0.0.1:7447"]'])


def test_insecure_is_explicit_and_dials_the_same_port_over_tcp() -> None:
    cfg = load_config(ServiceConfig, "svc", None, ['bus.security.mode="insecure"'])
    assert cfg.bus.connect == ["tcp/127.0.0.1:7447"]
    assert ServiceConfig().bus.security.mode == "mtls"  # the default is secured
