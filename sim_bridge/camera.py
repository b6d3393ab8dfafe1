"""The mast camera in pybullet: the pinhole model as OpenGL matrices, the TinyRenderer call and
the image and segmentation it gives, with the sky painted in.

Paper Sec. IV-A: a pan/tilt mast camera whose images are classified. The rendered image obeys
`common.geometry`'s pinhole model (`projection_matrix`); pixels that hit nothing get a Mars sky
gradient from horizon to zenith; segmentation ids of pybullet bodies become rock ids (-1 for
terrain, sky and the rover) through a lookup table the scene builds (`sim_bridge.scene`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from common.geometry import PinholeIntrinsics
from sim_bridge.bullet import pb
from sim_bridge.sim_config import SimConfig

SKY_HORIZON_RGB = (206.0, 172.0, 138.0)
SKY_ZENITH_RGB = (150.0, 118.0, 96.0)


def projection_matrix(intr: PinholeIntrinsics, near: float, far: float) -> list[float]:
    """OpenGL projection (column-major, for pybullet) equivalent to the pinhole ``intr``.

    TinyRenderer samples pixel column c at continuous u = c and row r at v = r + 1 (measured),
    whereas our pinhole puts pixel centres at (c + 0.5, r + 0.5); shifting the principal point
    by (-0.5, +0.5) px makes the rendered image obey ``common.geometry.project_points``
    (verified to < 0.05 px with sphere centroids).
    """
    W, H = intr.width, intr.height
    cx, cy = intr.cx - 0.5, intr.cy + 0.5
    P = np.array(
        [
            [2.0 * intr.fx / W, 0.0, 1.0 - 2.0 * cx / W, 0.0],
            [0.0, 2.0 * intr.fy / H, 2.0 * cy / H - 1.0, 0.0],
            [0.0, 0.0, -(far + near) / (far - near), -2.0 * far * near / (far - near)],
            [0.0, 0.0, -1.0, 0.0],
        ]
    )
    return P.T.ravel().tolist()


def view_matrix(R_world_cam: NDArray[np.float64], cam_pos: NDArray[np.float64]) -> list[float]:
    """OpenGL view matrix (column-major) for an OpenCV-frame camera pose."""
    R_gl = R_world_cam @ np.diag([1.0, -1.0, -1.0])  # OpenGL camera: y up, looking along -z
    V = np.eye(4)
    V[:3, :3] = R_gl.T
    V[:3, 3] = -R_gl.T @ cam_pos
    return V.T.ravel().tolist()


def pixel_rays(intr: PinholeIntrinsics) -> NDArray[np.float64]:
    """(H, W, 3) unit ray directions through the pixel centres, in the camera frame."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width] + 0.5
    d = np.stack(
        [
            (u - intr.cx) / intr.fx,
            (v - intr.cy) / intr.fy,
            np.ones_like(u),
        ],
        -1,
    )
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


class Camera:
    """The camera of `SimConfig`: intrinsics, projection, sun direction and pixel rays, fixed
    for a simulation; `image` renders, `arrays` turns the render into image and segmentation."""

    def __init__(self, cfg: SimConfig) -> None:
        self.width, self.height = cfg.camera_width, cfg.camera_height
        self.intrinsics = PinholeIntrinsics.from_fov(
            cfg.camera_width, cfg.camera_height, cfg.vfov_deg
        )
        self.projection = projection_matrix(self.intrinsics, cfg.near_m, cfg.far_m)
        el, az = math.radians(cfg.sun_elevation_deg), math.radians(cfg.sun_azimuth_deg)
        self.sun = [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        self.pix_dirs = pixel_rays(self.intrinsics)  # for painting the sky

    def image(self, cid: int, cam: NDArray[np.float64], R_wc: NDArray[np.float64]) -> Any:
        """pybullet's TinyRenderer image on client ``cid`` from camera position ``cam`` [m] and
        rotation ``R_wc``, as pybullet returns it (width, height, rgba, depth, segmentation)."""
        return pb.getCameraImage(
            self.width,
            self.height,
            viewMatrix=view_matrix(R_wc, cam),
            projectionMatrix=self.projection,
            lightDirection=self.sun,
            lightColor=[1.0, 0.96, 0.9],
            lightDistance=100.0,
            shadow=0,
            lightAmbientCoeff=0.45,
            lightDiffuseCoeff=0.6,
            lightSpecularCoeff=0.02,
            renderer=pb.ER_TINY_RENDERER,
            physicsClientId=cid,
        )

    def arrays(
        self,
        rgba: Any,
        seg_raw: Any,
        R_wc: NDArray[np.float64],
        seg_lut: NDArray[np.int32],
    ) -> tuple[NDArray[np.uint8], NDArray[np.int32]]:
        """(H, W, 3) image with the sky painted where no body was hit, and (H, W) rock ids
        (``seg_lut`` maps pybullet body ids to rock ids; its last entry is the background)."""
        W, H = self.width, self.height
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[..., :3].copy()
        seg_ids = np.asarray(seg_raw, dtype=np.int64).reshape(H, W)
        sky = seg_ids < 0
        if sky.any():
            elev = np.clip((self.pix_dirs @ R_wc.T)[..., 2], 0.0, 1.0)[sky]
            horizon, zenith = np.array(SKY_HORIZON_RGB), np.array(SKY_ZENITH_RGB)
            t = np.sqrt(elev)[:, None]
            rgb[sky] = np.rint(horizon * (1 - t) + zenith * t).astype(np.uint8)
        ids = np.where((seg_ids >= 0) & (seg_ids < len(seg_lut) - 1), seg_ids, -1)
        seg = seg_lut[ids]
        return rgb, seg.astype(np.int32)
