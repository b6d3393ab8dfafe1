"""deploy/deployment.toml against the wiring table (issue 31, item 3: a second table that
nothing tied to NODES): every role of NODES runs as a process, every process is a role or a
declared tool role, each process's module runs the Service of its name, and the start order
only names processes of the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.wiring import NODES, RECORDER, ROS_BRIDGE
from deploy.launcher import Deployment
from tests.support.service_classes import service_classes

DEPLOYMENT = Path(__file__).resolve().parents[2] / "deploy" / "deployment.toml"
#: Processes that are not rows of NODES: tools with their own tokens (common/wiring.py).
TOOL_ROLES = {RECORDER, ROS_BRIDGE}


@pytest.fixture(scope="module")
def deployment() -> Deployment:
    return Deployment.load(DEPLOYMENT)


def test_every_role_runs_and_every_process_is_a_role(deployment: Deployment) -> None:
    names = [s.name for s in deployment.services]
    assert len(names) == len(set(names)), "a process is listed twice"
    assert set(NODES) <= set(names), f"roles without a process: {set(NODES) - set(names)}"
    assert set(names) <= set(NODES) | TOOL_ROLES, f"not roles: {set(names) - set(NODES)}"


def test_each_process_runs_the_service_of_its_name(deployment: Deployment) -> None:
    by_name = {cls.name: cls for cls in service_classes()}
    for spec in deployment.services:
        cls = by_name.get(spec.name)
        assert cls is not None, f"{spec.name}: no Service of that name"
        package = cls.__module__.removesuffix(".service")
        assert spec.module in (package, cls.__module__), (
            f"{spec.name}: deployment runs {spec.module}, the Service is in {cls.__module__}"
        )


def test_the_start_order_names_only_processes_of_the_file(deployment: Deployment) -> None:
    names = [s.name for s in deployment.services]
    for k, spec in enumerate(deployment.services):
        for other in spec.start_after:
            assert other in names[:k], f"{spec.name} starts after {other}, not listed before it"
