"""The zenoh-cli msgpack plugin is registered and round-trips our messages."""

from __future__ import annotations

import json
from importlib.metadata import entry_points

import numpy as np

from common.cli_codec import decode_msgpack, encode_msgpack
from common.messages import ClockTick, PhiCReply, decode, encode


def test_plugin_entry_points_registered() -> None:
    decoders = {e.name: e for e in entry_points(group="zenoh_cli.codecs.decoders")}
    encoders = {e.name: e for e in entry_points(group="zenoh_cli.codecs.encoders")}
    assert decoders["msgpack"].load() is decode_msgpack
    assert encoders["msgpack"].load() is encode_msgpack


def test_decoder_shows_messages_readably() -> None:
    text = decode_msgpack("k", encode(PhiCReply(version=2, phi=np.full((100, 100), 0.5))))
    obj = json.loads(text)
    assert obj["schema"] == "PhiCReply" and obj["body"]["phi"]["ndarray"]["shape"] == [100, 100]
    assert "undecodable" in json.loads(decode_msgpack("k", b"\xc1"))


def test_encoder_builds_envelopes() -> None:
    payload = encode_msgpack("k", '{"schema": "ClockTick", "body": {"mission_time_s": 4}}')
    assert decode(payload, ClockTick).mission_time_s == 4.0


def test_messages_doc_is_current() -> None:
    from deploy.docs import OUT, render

    assert OUT.read_text() == render(), "docs/messages.md is stale: run python -m deploy.docs"


def test_architecture_key_table_is_current() -> None:
    from deploy.docs import ARCHITECTURE, render_architecture

    text = ARCHITECTURE.read_text()
    assert text == render_architecture(text), "docs/architecture.md is stale: python -m deploy.docs"


def test_security_rule_table_is_current() -> None:
    from deploy.docs import SECURITY, render_security

    text = SECURITY.read_text()
    assert text == render_security(text), "docs/security.md is stale: python -m deploy.docs"
