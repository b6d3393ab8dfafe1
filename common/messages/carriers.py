"""Messages that carry other encoded messages: the Earth-Mars link's frame, and the pages
of what a service has published, read again (common/durable.py)."""

from __future__ import annotations

from typing import Annotated, ClassVar

from pydantic import BeforeValidator, Field

from common.messages.base import Message
from common.messages.fields import (
    Count,
    Finite,
    MissionTime,
    Name,
    _bytes,
)


class LinkFrame(Message):
    """A message handed to the Earth-Mars link together with its send time.

    The link delivers the inner message (``payload``, an encoded message) one light time after
    ``sent_s``; a plain message on a link key counts as sent when the link receives it. A send
    time before the mission start (negative) models e.g. the science prior uplinked one light
    time before the mission; a send time in the future is clamped to the link's present.
    """

    MAX_BYTES: ClassVar[int] = 256 * 1024

    sent_s: Finite = Field(
        ge=-1.0e6,
        le=1.0e10,
        description="mission time the ground/rover sent it [s]; may be < 0 (before the start)",
    )
    payload: Annotated[bytes, BeforeValidator(_bytes)] = Field(
        max_length=200 * 1024, description="encode(<message>)"
    )


# ---------------------------------------------------------------------------------------------
# Durable history: what a service has published, read again (common/durable.py)


#: Most entries one `HistoryReply` carries [count].
MAX_HISTORY_PAGE = 1000


class HistoryRequest(Message):
    """A page of what a service has published on one of its keys since the mission began.

    ``topic`` is the key's name in the wiring table (e.g. ``odometry``); entries are numbered
    from 0 in publication order and the page starts at ``start``.
    """

    topic: Name
    start: Count = 0
    limit: Count = Field(MAX_HISTORY_PAGE, ge=1, le=MAX_HISTORY_PAGE)


class HistoryEntry(Message):
    """One publication: when (the publisher's mission time), where, and the message itself."""

    t_s: MissionTime
    key: str = Field(min_length=1, max_length=256, description="the key it was published on")
    payload: Annotated[bytes, BeforeValidator(_bytes)] = Field(
        max_length=256 * 1024, description="encode(<message>)"
    )


class HistoryReply(Message):
    MAX_BYTES: ClassVar[int] = 4 * 1024 * 1024  # a page is cut at ~2 MB of payloads

    topic: Name
    start: Count = Field(description="number of the first entry of this page")
    entries: list[HistoryEntry] = Field(default_factory=list, max_length=MAX_HISTORY_PAGE)
    total: Count = Field(description="entries logged on this topic so far")
