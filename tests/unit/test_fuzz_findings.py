"""Regression tests for what the intake fuzzer found (`python -m deploy.fuzz`, docs/fuzz)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.geometry import DEM, PinholeIntrinsics, camera_rotation, pixel_rays, rotation_z
from common.messages import Intrinsics, LinkFrame
from deploy.fuzz.schema import spec_of_model
from services.map_server.maps import MapConfig, imaged_cells


def _smallest(model: type, field: str) -> float:
    spec = spec_of_model(model).fields[field].spec
    return math.nextafter(spec.lo, math.inf) if spec.lo_open else spec.lo


def test_rays_through_any_camera_the_contract_accepts_are_finite() -> None:
    """Finding 1: an `Image` whose focal length was a denormal (5e-324 px, accepted by
    ``fx > 0``) made every ray through the frame overflow to NaN; perception then failed to
    build its own `Detection` and answered with pydantic's errors about that reply."""
    fx, fy = _smallest(Intrinsics, "fx"), _smallest(Intrinsics, "fy")
    intr = Intrinsics(width=1024, height=1024, fx=fx, fy=fy, cx=1.0e5, cy=-1.0e5)
    pin = PinholeIntrinsics.from_dict(intr.model_dump())
    corners = np.array([[0.0, 0.0], [1024.0, 1024.0], [0.0, 1024.0], [1024.0, 0.0]])
    rays = pixel_rays(pin, np.eye(3), corners)
    assert np.all(np.isfinite(rays))
    assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)


def test_a_link_frame_carries_bytes_not_text() -> None:
    """Finding 2 (contract): ``LinkFrame.payload`` took a string for bytes (pydantic's lax
    mode); the contracts refuse wrong types everywhere else."""
    with pytest.raises(ValueError, match="bytes"):
        LinkFrame(sent_s=0.0, payload="not bytes")
    assert LinkFrame(sent_s=0.0, payload=b"\x81").payload == b"\x81"


@pytest.mark.parametrize("size", [(1, 1), (3, 200), (200, 3)])
def test_an_image_narrower_than_the_ray_stride_still_images_its_ground(size) -> None:
    """Finding 3: a `GroundImaged` whose image was narrower than ``miss_stride_px`` (8 px)
    cast no ray at all and the terrain intersection failed on the empty bundle (numpy's
    "cannot broadcast origins (1, 3) with dirs (0, 3)", answered as if the request were
    invalid). Such an image is sampled at its middle."""
    width, height = size
    dem = DEM(np.zeros((129, 129)), 100.0)
    config = MapConfig(miss_stride_px=8)
    R = camera_rotation(rotation_z(0.0), 0.0, -0.5)
    narrow = PinholeIntrinsics(width, height, 100.0, 100.0, width / 2, height / 2)
    cells = imaged_cells(dem, np.array([50.0, 50.0, 1.05]), R, narrow, config)
    assert cells  # the ground 1.9 m ahead of the camera, within the 5 m range
    assert all(49 <= i <= 53 and 47 <= j <= 53 for i, j in cells)
