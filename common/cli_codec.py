"""msgpack codec plugin for zenoh-cli (entry points ``zenoh_cli.codecs.decoders/encoders``).

``zenoh --mode client --connect tcp/127.0.0.1:7447 --cfg scouting/multicast/enabled:false
subscribe -k 'rover/**' --decoder msgpack`` prints every message as JSON with arrays summarised;
``--encoder msgpack`` turns a JSON value into a payload: ``{"schema": ..., "body": {...}}``
becomes a proper envelope (version filled in from our contracts), anything else is packed as is.
"""

from __future__ import annotations

import json

from common.codec import DecodeError, pack, to_jsonable, unpack
from common.messages import REGISTRY, describe


def decode_msgpack(key: str, payload: bytes) -> str:
    try:
        return json.dumps(describe(payload))
    except DecodeError:
        try:
            return json.dumps(to_jsonable(unpack(payload)))
        except DecodeError as exc:
            return json.dumps({"undecodable": str(exc), "bytes": len(payload)})


def encode_msgpack(key: str, text: str) -> bytes:
    value = json.loads(text)
    if isinstance(value, dict) and "schema" in value and "body" in value:
        cls = REGISTRY.get(value["schema"])
        version = value.get("v", cls.VERSION if cls else 1)
        return pack({"schema": value["schema"], "v": version, "body": value["body"]})
    return pack(value)
