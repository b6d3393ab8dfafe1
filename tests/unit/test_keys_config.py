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
    cfg = load_config(ServiceConfig, "svc", path, ['bus.connect=["tcp/10.1.1.1:7447"]'])
    assert cfg.rover_id == "r7" and cfg.log_level == "DEBUG"
    assert cfg.bus.lease_ms == 500 and cfg.bus.connect == ["tcp/10.1.1.1:7447"]


def test_bad_override_is_rejected() -> None:
    with pytest.raises(ValueError):
        load_config(ServiceConfig, "svc", None, ["no_equals_sign"])
