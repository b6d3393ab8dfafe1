"""For attacks judged without the mission's report: the harness's report task, which fails
when the mission is stopped before it wrote one, is marked as seen (no "Task exception was
never retrieved" when ``python -m deploy.attack`` stops the mission)."""

from __future__ import annotations

import asyncio
from typing import Any

from deploy.attack.target import Target


def _seen(future: asyncio.Future[Any]) -> None:
    if not future.cancelled():
        future.exception()


def unjudged(target: Target) -> None:
    """This attack does not wait for the attacked mission's report."""
    target.attacked.add_done_callback(_seen)
