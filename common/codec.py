"""msgpack wire format for every message on the bus.

A payload is a msgpack map ``{"schema": str, "v": int, "body": map}``. numpy arrays travel as a
msgpack extension (type 1) holding ``[dtype, shape, raw bytes]``, never as lists of floats, so a
100x100 float64 map costs 80 kB and decodes without a copy loop.

This module knows nothing of pydantic models; `common.messages` builds on it.
"""

from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

NDARRAY_EXT = 1


class DecodeError(ValueError):
    """A payload that cannot be turned into the expected message; the text says why."""


def safe_text(text: str, limit: int = 300) -> str:
    """``text`` fit for a log line or an error reply: control characters escaped (no forged
    log lines or terminal escapes), at most ``limit`` characters with a cut marker."""
    out = text.encode("unicode_escape", errors="backslashreplace").decode("ascii")
    out = out.replace("\\\\", "\\")  # keep plain backslashes readable
    if len(out) > limit:
        out = out[: limit - 20] + f"...[{len(out) - limit + 20} cut]"
    return out


def _default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        arr = obj if obj.flags.c_contiguous else obj.copy(order="C")
        if arr.dtype.hasobject:
            raise TypeError("object arrays cannot be encoded")
        header = msgpack.packb([arr.dtype.str, list(arr.shape)])
        return msgpack.ExtType(NDARRAY_EXT, header + arr.tobytes())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, tuple):
        return list(obj)
    raise TypeError(f"cannot encode object of type {type(obj).__name__}")


def _ext_hook(code: int, data: bytes) -> Any:
    if code != NDARRAY_EXT:
        return msgpack.ExtType(code, data)
    unpacker = msgpack.Unpacker(raw=False)
    unpacker.feed(data)
    dtype_str, shape = unpacker.unpack()
    offset = unpacker.tell()
    dtype = np.dtype(dtype_str)
    if dtype.hasobject:
        raise DecodeError("object arrays are not accepted")
    count = int(np.prod(shape)) if shape else 1
    if len(data) - offset != count * dtype.itemsize:
        raise DecodeError(f"array of shape {shape} and dtype {dtype_str}: wrong byte count")
    return np.frombuffer(data, dtype=dtype, offset=offset, count=count).reshape(shape).copy()


def pack(obj: Any) -> bytes:
    """msgpack-encode plain data that may contain numpy arrays."""
    return msgpack.packb(obj, default=_default, use_bin_type=True)


def unpack(data: bytes) -> Any:
    """Inverse of `pack`; raises `DecodeError` for anything that is not valid msgpack."""
    try:
        return msgpack.unpackb(data, ext_hook=_ext_hook, raw=False, strict_map_key=False)
    except DecodeError:
        raise
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(f"not a msgpack payload: {exc}") from exc


def pack_envelope(schema: str, version: int, body: dict[str, Any]) -> bytes:
    return pack({"schema": schema, "v": version, "body": body})


def unpack_envelope(data: bytes) -> tuple[str, int, dict[str, Any]]:
    """Split a payload into (schema, version, body) or raise `DecodeError`."""
    obj = unpack(data)
    if not isinstance(obj, dict) or not {"schema", "v", "body"} <= obj.keys():
        raise DecodeError("payload is not a message envelope {schema, v, body}")
    schema, version, body = obj["schema"], obj["v"], obj["body"]
    if not isinstance(schema, str) or not isinstance(version, int) or not isinstance(body, dict):
        raise DecodeError("malformed envelope fields")
    return schema, version, body


def to_jsonable(obj: Any) -> Any:
    """Decoded data -> JSON-friendly data (arrays summarised when large), for taps and CLIs."""
    if isinstance(obj, np.ndarray):
        if obj.size <= 16:
            return obj.tolist()
        return {
            "ndarray": {
                "dtype": obj.dtype.str,
                "shape": list(obj.shape),
                "min": float(obj.min()),
                "max": float(obj.max()),
                "mean": float(obj.mean()),
            }
        }
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, bytes):
        return {"bytes": len(obj)}
    if isinstance(obj, msgpack.ExtType):
        return {"ext": obj.code, "bytes": len(obj.data)}
    if isinstance(obj, float | int | str | bool) or obj is None:
        return obj
    return repr(obj)
