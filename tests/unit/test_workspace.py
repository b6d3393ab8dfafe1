"""One workspace (`common.workspace`): every service of a deployment sees the same size, grid,
mission length, identification range and light time, resolved as the launcher resolves them;
a service table that disagrees with ``[common.workspace]`` is refused, and so is a DEM of
another size than the map's grid."""

from __future__ import annotations

import argparse
import importlib
import tomllib
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from common.service import Service, build_arg_parser, config_from_args, read_config_file
from common.workspace import WORKSPACE, Workspace, WorkspaceMismatch, settle
from deploy.launcher import Deployment
from deploy.up import expand, mission_length, resolve_config, substitutions

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def _service_class(module: str, name: str) -> type[Service]:
    """The `Service` that ``python -m <module>`` runs under ``name``."""
    for candidate in (f"{module}.service", module):
        try:
            mod = importlib.import_module(candidate)
        except ModuleNotFoundError:
            continue
        for obj in vars(mod).values():
            if isinstance(obj, type) and issubclass(obj, Service) and obj.name == name:
                return obj
    raise LookupError(f"no service {name!r} in {module}")


def _resolved(config: str, minutes: float, tmp_path: Path) -> dict[str, Any]:
    """Every service's config as its process builds it under deploy/up.py: the resolved file
    (``extends``, the launcher's settings) plus the deployment's arguments."""
    deployment = Deployment.load(DEPLOY / "deployment.toml")
    names = {s.name for s in deployment.services}
    resolved = resolve_config(DEPLOY / config, [], names, tmp_path, [mission_length(minutes)])
    args = argparse.Namespace(rover_id="r1", seed=0, method="fixed", minutes=minutes)
    subs = substitutions(args, tmp_path, "tls/127.0.0.1:7447", resolved)
    out = {}
    for spec in deployment.services:
        cls = _service_class(spec.module, spec.name)
        parsed = build_arg_parser(spec.module, "").parse_args(expand(spec, subs))
        out[spec.name] = config_from_args(cls, parsed)
    return out


def _views(cfg: dict[str, Any]) -> dict[str, set[Any]]:
    """Each workspace fact as every service that uses it sees it."""
    sim, maps = cfg["sim_bridge"], cfg["map_server"].maps
    planner = cfg["coarse_planner"].planner
    executive, evaluator = cfg["executive"], cfg["evaluator"]
    return {
        "size_m": {
            sim.world.size_m,
            maps.size_m,
            *planner.workspace_m,
            executive.workspace_m,
            *(c.workspace.size_m for c in cfg.values()),
        },
        "cells": {maps.n_cells, *planner.map_shape, *(c.workspace.cells for c in cfg.values())},
        "minutes": {
            executive.minutes,
            evaluator.minutes,
            *(c.workspace.minutes for c in cfg.values()),
        },
        "range_m": {
            maps.miss_range_m,
            evaluator.identification_range_m,
            *(c.workspace.identification_range_m for c in cfg.values()),
        },
        "light_time_s": {
            cfg["link"].light_time_s,
            -cfg["ground"].prior_sent_at_s,
            *(c.workspace.light_time_s for c in cfg.values()),
        },
    }


@pytest.mark.parametrize("config", ["mission.toml", "paper.toml"])
def test_every_service_sees_the_same_workspace(config: str, tmp_path: Path) -> None:
    views = _views(_resolved(config, 10.0, tmp_path))
    assert views == {
        "size_m": {100.0},
        "cells": {100},
        "minutes": {10.0},  # up.py --minutes, through [common.workspace]
        "range_m": {5.0},
        "light_time_s": {720.0},
    }


def test_a_changed_workspace_reaches_every_service(tmp_path: Path) -> None:
    (tmp_path / "small.toml").write_text(
        f'extends = "{DEPLOY / "mission.toml"}"\n'
        "[common.workspace]\nsize_m = 60.0\ncells = 60\nidentification_range_m = 4.0\n"
        "light_time_s = 300.0\n"
    )
    views = _views(_resolved(str(tmp_path / "small.toml"), 30.0, tmp_path))
    assert views == {
        "size_m": {60.0},
        "cells": {60},
        "minutes": {30.0},
        "range_m": {4.0},
        "light_time_s": {300.0},
    }


def test_code_defaults_are_the_missions_and_paper_departs_in_nothing() -> None:
    mission = read_config_file(DEPLOY / "mission.toml")
    assert Workspace.model_validate(mission["common"]["workspace"]) == WORKSPACE == Workspace()
    with open(DEPLOY / "paper.toml", "rb") as fh:  # the file itself, not what it extends
        assert "workspace" not in tomllib.load(fh).get("common", {})


@pytest.mark.parametrize(
    ("module", "name", "table"),
    [
        ("sim_bridge", "sim_bridge", {"world": {"size_m": 80.0}}),
        ("services.map_server", "map_server", {"maps": {"n_cells": 50}}),
        ("services.map_server", "map_server", {"maps": {"miss_range_m": 3.0}}),
        ("services.coarse_planner", "coarse_planner", {"planner": {"workspace_m": [90, 90]}}),
        ("services.executive", "executive", {"minutes": 30.0}),
        ("services.evaluator", "evaluator", {"identification_range_m": 3.0}),
        ("services.link", "link", {"light_time_s": 600.0}),
    ],
)
def test_a_second_source_that_disagrees_is_refused(
    module: str, name: str, table: dict[str, Any]
) -> None:
    cls = _service_class(module, name)
    with pytest.raises(ValidationError, match=r"disagrees with \[common\.workspace\]"):
        cls.config_type.model_validate(table)


def test_a_second_source_that_agrees_is_accepted_and_the_workspace_fills_the_rest() -> None:
    from services.map_server.service import MapServerConfig

    cfg = MapServerConfig.model_validate(
        {"workspace": {"size_m": 50.0, "cells": 25}, "maps": {"size_m": 50.0}}
    )
    assert (cfg.maps.size_m, cfg.maps.n_cells, cfg.maps.cell_m) == (50.0, 25, 2.0)


def test_the_ground_sends_the_prior_one_light_time_early_unless_told() -> None:
    from services.ground.service import GroundConfig

    assert GroundConfig().prior_sent_at_s == -WORKSPACE.light_time_s
    later = GroundConfig.model_validate({"workspace": {"light_time_s": 60.0}})
    assert later.prior_sent_at_s == -60.0
    assert GroundConfig.model_validate({"prior_sent_at_s": -5.0}).prior_sent_at_s == -5.0


def test_settle_validates_the_sub_config_again() -> None:
    from sim_bridge.world import WorldConfig

    # the default start (50, 50) is outside a 40 m square: WorldConfig's own checks run
    with pytest.raises(ValidationError, match="start position must lie inside the square"):
        settle(WorldConfig(), {"size_m": 40.0}, "[sim_bridge.world]")


def test_the_map_refuses_a_dem_of_another_size() -> None:
    from services.map_server.maps import MapConfig, check_dem_size

    check_dem_size(100.0, MapConfig())
    with pytest.raises(WorkspaceMismatch, match=r"DEM covers 80 m but Phi_c's 100x100 grid"):
        check_dem_size(80.0, MapConfig())


def test_up_takes_the_mission_length_from_the_configuration_unless_told() -> None:
    from deploy.up import configured_minutes, parse_args

    assert parse_args([]).minutes is None and parse_args(["--minutes", "12"]).minutes == 12.0
    assert configured_minutes(DEPLOY / "mission.toml", []) == WORKSPACE.minutes
    assert configured_minutes(DEPLOY / "paper.toml", ["common.workspace.minutes=30"]) == 30.0
