"""The intake fuzzer's pure parts: specs from the contracts, cases, verdicts, targets, tally."""

from __future__ import annotations

import collections
import math
from pathlib import Path

import msgpack
import numpy as np
import pytest

from common.codec import pack
from common.messages import (
    REGISTRY,
    CoarsePlanRequest,
    Detection,
    DriveRequest,
    Empty,
    Image,
    Intrinsics,
    PriorUpdate,
    RoverState,
    decode,
)
from common.requests import RequestMeta
from common.wiring import NODES
from deploy.fuzz.deployment import Connection
from deploy.fuzz.payloads import ArrayRecipe, Attachment, Case, envelope, verdict
from deploy.fuzz.probes import Snapshot
from deploy.fuzz.report import PortStats, Result, markdown, totals
from deploy.fuzz.runner import FuzzConfig, Fuzzer
from deploy.fuzz.schema import spec_of_model
from deploy.fuzz.strategies import anchors, draw_cases
from deploy.fuzz.tame import DRIVE_BUDGET_S, DRIVE_NEAR_M, image_id, tame
from deploy.fuzz.targets import SERVICES, targets

# --- specs read from the models --------------------------------------------------------------


def test_bounds_of_a_field_are_the_intersection_of_its_constraints() -> None:
    """``width: Count = Field(ge=1, le=1024)``: Count says 0..1e9, the field 1..1024."""
    spec = spec_of_model(Intrinsics)
    width = spec.fields["width"].spec
    assert (width.kind, width.lo, width.hi) == ("integer", 1.0, 1024.0)
    fx = spec.fields["fx"].spec
    assert (fx.kind, fx.lo, fx.lo_open, fx.hi, fx.allow_inf_nan) == ("number", 1.0, False,
                                                                    1.0e5, False)
    timeout = spec_of_model(DriveRequest).fields["timeout_s"]
    assert (timeout.spec.lo, timeout.spec.lo_open, timeout.required) == (0.0, True, False)


def test_nested_tuples_optionals_literals_and_arrays_are_read() -> None:
    det = spec_of_model(Detection).fields
    assert det["pixel"].spec.kind == "tuple" and len(det["pixel"].spec.items) == 2
    assert det["pixel"].spec.items[0].hi == 1.0e5
    assert det["position"].spec.kind == "optional"
    assert det["position"].spec.items[0].kind == "tuple"
    assert det["label"].spec.choices == ("igneous", "sedimentary")
    assert det["image_id"].spec.pattern == r"^[A-Za-z0-9_.:+-]+$"
    assert det["pose"].spec.kind == "model"
    phi = spec_of_model(CoarsePlanRequest).fields["phi"].spec
    assert phi.array["shape"] == [None, None] and phi.array["nonnegative"] is True
    assert phi.array["max_size"] == 512**2
    rotation = spec_of_model(RoverState).fields["R_world_body"].spec
    assert rotation.array["rotation"] is True and rotation.array["shape"] == [3, 3]


# --- cases and what the contract says about them ---------------------------------------------


def _cases(types: tuple, n: int = 300, serve: bool = True, limit: int = 64 * 1024) -> list[Case]:
    return draw_cases(types, limit, n, seed=3, serve=serve)


@pytest.mark.parametrize("model", [DriveRequest, PriorUpdate, CoarsePlanRequest, Empty])
def test_valid_cases_pass_the_contract_and_field_cases_do_not(model: type) -> None:
    kinds: collections.Counter = collections.Counter()
    for case in _cases((model,), n=150):
        v = verdict(case.payload(), None, (model,), 4 * 1024 * 1024)
        kinds[(case.category, v.contract_valid)] += 1
        if case.category == "valid":
            assert v.contract_valid, case.detail
        if case.category == "field":
            assert not v.contract_valid, case.detail
    assert kinds[("valid", True)] > 0 and kinds[("field", False)] > 0


def test_most_valid_images_pass_the_cross_field_rule() -> None:
    """An image's size must match its intrinsics (a model validator the schema cannot state):
    the strategy repairs it, so only images of zero extent fail."""
    valid = [c for c in _cases((Image,), limit=4 * 1024 * 1024) if c.category == "valid"]
    ok = [verdict(c.payload(), None, (Image,), 4 * 1024 * 1024) for c in valid]
    # the share of zero-extent draws varies with the process's history (hypothesis' draws were
    # 64-80 % valid in one full-suite run and alone): the rule below is the test, this a floor
    assert sum(v.contract_valid for v in ok) >= 0.5 * len(ok)
    for case, v in zip(valid, ok, strict=True):
        if not v.contract_valid:
            assert 0 in case.wire["body"]["rgb"].shape


def test_every_kind_of_case_is_drawn_and_each_request_kind_is_judged_as_the_bus_would() -> None:
    cases = _cases((DriveRequest,), n=600)
    seen = {c.category for c in cases}
    assert seen == {"valid", "field", "envelope", "bytes", "oversized", "attachment",
                    "expired", "replay", "boundary"}
    for case in cases:
        payload = case.payload()
        att = case.attachment.build("rid-1", 10.0)
        v = verdict(payload, att, (DriveRequest,), 64 * 1024)
        if len(payload) > 64 * 1024:
            assert v.codes == {"too_large"}
        elif case.category == "attachment":
            assert v.codes == {"decode"}, case.detail
        elif case.category == "expired":
            assert v.codes == {"expired"}
        elif case.category in ("bytes", "field", "boundary"):
            assert v.codes <= {"decode", "ok", "invalid", "unavailable"}


def test_oversized_cases_are_exactly_their_size() -> None:
    limit = 64 * 1024
    sizes = collections.Counter()
    for case in _cases((DriveRequest,), n=1200):
        if case.category == "oversized":
            payload = case.payload()
            assert len(payload) == case.pad_to
            sizes[len(payload) - limit] += 1
            v = verdict(payload, None, (DriveRequest,), limit)
            assert v.codes == ({"too_large"} if len(payload) > limit else {"decode"})
    assert sizes[1] and sizes[0] and sizes[3 * limit]


def test_attachments_the_bus_refuses_are_judged_decode() -> None:
    body = envelope("Empty", 1, {})
    assert verdict(pack(body), RequestMeta("a", 1e18).pack(), (Empty,), 100).codes == {
        "ok", "invalid", "unavailable"}
    for att in (Attachment("raw", raw=b"\xc1"), Attachment("meta", meta={"id": 7}),
                Attachment("meta", meta={"deadline": math.nan}),
                Attachment("raw", raw=b"\x00" * 300)):
        assert verdict(pack(body), att.build("x", 1.0), (Empty,), 100).codes == {"decode"}
    late = Attachment("late", late_s=5.0).build("x", 1.0)
    assert verdict(pack(body), late, (Empty,), 100).codes == {"expired"}
    assert Attachment("none").build("x", 1.0) is None


def test_array_recipes_build_what_they_say() -> None:
    r = ArrayRecipe("float64", (3, 3), "rotation", seed=4).build()
    assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    nan = ArrayRecipe("float32", (4, 5), "special", value=math.nan, seed=1).build()
    assert nan.dtype == np.float32 and np.isnan(nan).sum() == 1
    img = ArrayRecipe("uint8", (2, 3, 3), "uniform", 0, 255, seed=2).build()
    assert img.shape == (2, 3, 3) and img.dtype == np.uint8
    cols = ArrayRecipe("float64", (50, 2), "columns", seed=3,
                       columns=((0.0, 1.0), (10.0, 11.0))).build()
    assert cols[:, 0].max() <= 1.0 and cols[:, 1].min() >= 10.0


# --- taming ----------------------------------------------------------------------------------


def _drive(**body: object) -> Case:
    return Case("valid", "DriveRequest", envelope("DriveRequest", 1, body))


def test_tame_bounds_valid_drives_and_leaves_bad_values_alone() -> None:
    far = tame("drive", _drive(x=1.0e4, y=-1.0e4, timeout_s=600.0), 1, (50.0, 50.0))
    body = decode(far.payload(), DriveRequest)
    assert body.timeout_s == DRIVE_BUDGET_S
    near = [decode(tame("drive", _drive(x=1e4, y=1e4), i, (50.0, 50.0)).payload(), DriveRequest)
            for i in range(50)]
    close = [abs(d.x - 50.0) <= DRIVE_NEAR_M and abs(d.y - 50.0) <= DRIVE_NEAR_M for d in near]
    assert 0 < sum(close) < len(close)  # most moved near the rover, some keep their target
    bad = tame("drive", _drive(x=math.nan, y=1.0, timeout_s=math.inf), 2, (50.0, 50.0))
    assert math.isnan(bad.wire["body"]["x"]) and math.isinf(bad.wire["body"]["timeout_s"])


def test_tame_gives_each_valid_image_its_own_id_only() -> None:
    case = Case("valid", "Image", envelope("Image", 1, {"image_id": "a"}))
    assert tame("classify", case, 7, (0.0, 0.0)).wire["body"]["image_id"] == image_id(7)
    bad = Case("field", "Image", envelope("Image", 1, {"image_id": "a/b"}))
    assert tame("classify", bad, 7, (0.0, 0.0)).wire["body"]["image_id"] == "a/b"


# --- targets from the wiring table -----------------------------------------------------------


def test_targets_cover_every_serve_and_sub_port_as_its_rightful_peer() -> None:
    ts = targets("r9")
    serves = {(p.key, s) for s in SERVICES for p in NODES[s] if p.kind == "serve"}
    assert {(t.key_name, t.service) for t in ts if t.kind == "serve"} == serves
    subs = {(p.key, s) for s in SERVICES for p in NODES[s] if p.kind == "sub"}
    covered = {(sub.port.key, sub.service) for t in ts if t.kind == "sub" for sub in t.subscribers}
    assert covered == subs
    for t in ts:
        assert t.key.startswith(("rover/r9/", "ground/r9/")) and "*" not in t.key
        kind = "call" if t.kind == "serve" else "pub"
        assert any(p.kind == kind for p in NODES[t.role]), t.name
    clock = next(t for t in ts if t.key_name == "clock")
    assert clock.role == "sim_bridge" and set(clock.services) == {
        "map_server", "evaluator", "link", "ground"}


# --- the tally -------------------------------------------------------------------------------


def _result(code: str, reply: bytes, category: str = "valid", valid: bool = True) -> Result:
    v = verdict(pack(envelope("Empty", 1, {})) if valid else b"\xc1", None, (Empty,), 100)
    return Result(Case(category, "x"), 10, v, code, reply=reply)


def test_a_repeated_id_must_get_the_first_answer() -> None:
    stats = PortStats("p", "serve", "k", "executive", 100, ("s",), "")
    first = _result("ok", b"A")
    first.second = _result("ok", b"A")
    stats.record(first)
    other = _result("decode", b"E1", valid=False)
    other.second = _result("ok", b"B")
    stats.record(other)
    assert stats.replay["same answer"] == 1 and len(stats.replay_mismatch) == 1
    assert stats.findings == 1


def test_answers_the_contract_does_not_allow_are_findings() -> None:
    stats = PortStats("p", "serve", "k", "executive", 100, ("s",), "")
    stats.record(_result("ok", b"A", category="field", valid=False))  # ok for garbage
    stats.record(_result("internal", b"E"))
    stats.record(_result("timeout", b""))
    stats.record(_result("invalid", b"E"))  # a refusal of a valid message is allowed
    assert (stats.unexpected_count, stats.unanswered_count) == (2, 1)
    report = {"command": "python -m deploy.fuzz", "date": "d", "wall_s": 1.0, "seed": 0,
              "git": "g", "ports": [stats.to_json()], "notes": []}
    report["totals"] = totals(report["ports"], [])
    text = markdown(report)
    assert "python -m deploy.fuzz" in text and "1 unanswered" in text


def test_every_registered_message_can_be_drawn() -> None:
    for model in REGISTRY.values():
        cases = draw_cases((model,), model.MAX_BYTES, 12, seed=1, serve=False)
        assert len(cases) == 12
        for case in cases:
            case.payload()  # packs
    assert msgpack.unpackb(pack(envelope("Empty", 1, {})))["schema"] == "Empty"


def test_a_state_change_is_a_finding_unless_the_request_was_answered_ok() -> None:
    fuzzer = Fuzzer(Connection("", Path()), FuzzConfig(), [])
    stats = PortStats("p", "serve", "k", "executive", 100, ("s",), "moves things")
    a, b, c = (Snapshot((("phi_c", digest),)) for digest in ("1", "2", "3"))
    fuzzer._judge(stats, _result("ok", b"A"), a, None, b)
    assert (stats.state_changes_valid, stats.state_changes_invalid_count) == (1, 0)
    fuzzer._judge(stats, _result("invalid", b"E"), a, None, b)
    fuzzer._judge(stats, _result("invalid", b"E"), a, None, a)  # refused, nothing changed
    assert stats.state_changes_invalid_count == 1
    replay = _result("ok", b"A")
    replay.second = _result("ok", b"A")  # the remembered answer: it must not act again
    fuzzer._judge(stats, replay, a, b, c)
    assert stats.state_changes_invalid_count == 2
    assert stats.state_changes_invalid[-1]["changed"] == ["phi_c", "(the repeated request id)"]
    assert a.differs(b) == ["phi_c"] and a.differs(a) == []


def test_anchors_try_every_bound_of_every_field_just_inside_and_just_outside() -> None:
    body = {"x": 1.0, "y": 2.0, "timeout_s": 10.0}
    fixed = anchors((DriveRequest,), 64 * 1024, True, {"DriveRequest": body})
    details = {c.detail for c in fixed}
    for name in ("x", "y"):
        for label in ("bound inside -10000.0", "bound inside 10000.0",
                      f"bound outside {math.nextafter(-1.0e4, -math.inf)!r}", "NaN", "inf",
                      "-0.0"):
            assert f"DriveRequest.{name}: {label}" in details
    inside = [c for c in fixed if c.category == "boundary" and "inside" in c.detail]
    outside = [c for c in fixed if "outside" in c.detail or c.detail.endswith(("NaN", "inf"))]
    for case in inside:
        assert verdict(case.payload(), None, (DriveRequest,), 64 * 1024).contract_valid
    for case in outside:
        assert not verdict(case.payload(), None, (DriveRequest,), 64 * 1024).contract_valid
    assert "DriveRequest.timeout_s: bound inside 5e-324" in details  # timeout_s > 0
    kinds = {c.category for c in fixed}
    assert kinds == {"valid", "oversized", "bytes", "envelope", "expired", "attachment",
                     "replay", "boundary"}
