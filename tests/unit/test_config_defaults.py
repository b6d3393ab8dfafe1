"""Code defaults are what runs (issue 31): every service's configuration model built from
nothing is what deploy/mission.toml resolves to, so a `MapConfig()` is the default mission's
map, and deploy/paper.toml states every value in which the paper departs from them.

Configurations are loaded as a service loads its own (`common.service.load_config`:
``[common]`` + the service's table, ``extends`` followed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from pydantic import BaseModel

from common.service import Service, load_config
from services.map_server.maps import MapConfig, PitchBand
from services.map_server.service import MapServerConfig
from tests.support.service_classes import service_classes

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
MISSION, PAPER = DEPLOY / "mission.toml", DEPLOY / "paper.toml"

#: Defaults that still differ from mission.toml's values, in services/executive/schedule.py
#: (`MissionConfig`, another session's file; issue 31 reports them). Settling one makes
#: `test_a_default_config_is_the_default_missions` fail until its entry goes.
KNOWN_DEPARTURES: dict[str, set[str]] = {}


SERVICES = sorted(service_classes(), key=lambda cls: cls.name)


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """A dumped model as dotted field -> value (lists and tuples kept whole)."""
    if not isinstance(value, dict):
        return {prefix: value}
    out: dict[str, Any] = {}
    for key, item in value.items():
        out.update(_flat(item, f"{prefix}.{key}" if prefix else key))
    return out


def _fields(model: BaseModel) -> dict[str, Any]:
    return _flat(model.model_dump(mode="json"))


def _differing(a: BaseModel, b: BaseModel) -> dict[str, tuple[Any, Any]]:
    fa, fb = _fields(a), _fields(b)
    return {k: (fa.get(k), fb.get(k)) for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k)}


def test_every_service_is_checked() -> None:
    names = {cls.name for cls in SERVICES}
    assert {"sim_bridge", "map_server", "coarse_planner", "executive", "link", "ground"} <= names


@pytest.mark.parametrize("cls", SERVICES, ids=lambda cls: cls.name)
def test_a_default_config_is_the_default_missions(cls: type[Service]) -> None:
    mission = load_config(cls.config_type, cls.name, MISSION)
    departures = _differing(cls.config_type(), mission)
    assert set(departures) == KNOWN_DEPARTURES.get(cls.name, set()), departures


def test_a_default_map_config_is_the_default_missions_map() -> None:
    assert load_config(MapServerConfig, "map_server", MISSION).maps == MapConfig()


def test_the_papers_map_is_configured_in_paper_toml() -> None:
    """The paper's Phi_c and Phi_f (Sec. IV-B, IV-C) as deploy/paper.toml configures them."""
    paper = load_config(MapServerConfig, "map_server", PAPER).maps
    assert paper == MapConfig(
        fine_projection="point",
        fine_max_range_m=30.0,
        fine_clip_known_rocks=False,
        miss_factor=1.0,
        pitch_bands=(
            PitchBand(lo_deg=-30.0, hi_deg=0.0, factor=500.0),
            PitchBand(lo_deg=-50.0, hi_deg=-30.0, factor=2000.0),
        ),
    )


@pytest.mark.parametrize("cls", SERVICES, ids=lambda cls: cls.name)
def test_paper_toml_states_what_it_needs_over_the_code_defaults(
    cls: type[Service], tmp_path: Path
) -> None:
    """paper.toml read alone (not over mission.toml) gives the paper configuration: it relies
    on mission.toml only where a code default still departs from mission.toml."""
    alone = tmp_path / "paper-alone.toml"
    lines = PAPER.read_text().splitlines(keepends=True)
    alone.write_text("".join(line for line in lines if not line.startswith("extends")))
    relied_on = _differing(
        load_config(cls.config_type, cls.name, alone), load_config(cls.config_type, cls.name, PAPER)
    )
    assert set(relied_on) <= KNOWN_DEPARTURES.get(cls.name, set()), relied_on
