"""Procedural URDF of a six-wheeled rocker-bogie rover modelled on the JPL Open Source Rover.

The paper's rover (Sec. IV-A) replicates the NASA JPL Open Source Rover (OSR). pybullet_data has
none and the public OSR URDF has missing inertias and inconsistent axes (measured here), so the
rover is written from code here, with every inertia computed from its shape.

Layout (body frame: x forward, y left, z up, origin at the body box centre; at rest the body
centre is 0.30 m above flat ground):

- ``body``: 0.46 x 0.30 x 0.12 m box, 5.5 kg (electronics, batteries).
- Two ``rocker_*`` links on pivots at y = +-0.19 m (axis y). A rocker differential couples them
  (``left = -right``); pybullet cannot express that in URDF, so the simulator adds a
  ``JOINT_GEAR`` constraint (measured: without it both rockers sag).
- Each rocker carries a steered front corner wheel and a ``bogie_*`` (pivot axis y); each bogie
  carries the fixed middle wheel and a steered rear corner wheel. Wheels sit at
  x = +0.30, 0.00, -0.30 m with a 0.56 m track, radius 0.10 m.
- Four steering joints (axis z) for the corner wheels, six wheel joints (axis y; a positive
  wheel rate drives the rover forward).
- A mast at x = 0.16 m with pan (``mast_pan``, axis +z: joint angle = mast yaw) and tilt
  (``mast_tilt``, axis -y: joint angle = mast pitch, positive looks up), matching
  ``common.geometry.camera_rotation``. The camera's optical centre is at the intersection of the
  pan and tilt axes, 0.75 m above the body centre (1.05 m above flat ground: a small-rover mast,
  lower than Perseverance's ~2 m Mastcam-Z but high enough to see rocks ~5 m out, as the paper
  reports), so the camera position depends only on the body pose.

Collision geometry is deliberately simple for speed: the body box and one sphere per wheel
(sphere-vs-heightfield contacts are the cheapest; a sphere rolls like a wheel about its axle).
Suspension, steering and mast links have inertia but no collision shape; self-collision is off.
Total mass 10.6 kg. The centre of mass sits 0.27 m above flat ground (measured in pybullet)
with a 0.56 m track and a 0.60 m wheelbase, so the static tip-over angle is ~46 deg sideways
and ~48 deg fore-aft, far above the 14 deg slope limit of the terrain.

Three URDFs come out of the same parts: :func:`rover_urdf` (the complete rover, one articulated
body with 19 joints), and the split the simulator loads for speed, :func:`chassis_urdf` (no mast
head; its mass lumped into the mast tube) plus :func:`mast_head_urdf` (pan, tilt and camera link
on a fixed base that the simulator keeps on the mast top; see ``sim_bridge.simulation``).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

WHEELS = ("front_left", "middle_left", "rear_left", "front_right", "middle_right", "rear_right")
STEERED = ("front_left", "rear_left", "front_right", "rear_right")


@dataclass(frozen=True)
class RoverSpec:
    """Dimensions [m] and masses [kg] of the rover."""

    body_size: tuple[float, float, float] = (0.46, 0.30, 0.12)
    body_mass: float = 5.5
    wheel_radius: float = 0.10
    wheel_width: float = 0.08
    wheel_mass: float = 0.35
    wheel_x: tuple[float, float, float] = (0.30, 0.0, -0.30)  # front, middle, rear
    wheel_y: float = 0.28
    wheel_z: float = -0.20  # wheel centres below the body centre
    rocker_y: float = 0.19
    rocker_z: float = -0.02
    rocker_mass: float = 0.5
    bogie_x: float = -0.14
    bogie_z: float = -0.11
    bogie_mass: float = 0.35
    steer_z: float = -0.05  # steering pivot height (above the wheel centre)
    steer_mass: float = 0.2
    suspension_limit: float = 0.6  # rocker/bogie travel [rad]
    steer_limit: float = 1.75  # [rad], ~100 deg
    mast_x: float = 0.16
    mast_height: float = 0.64  # tube from the body top to the pan joint
    mast_mass: float = 0.25
    pan_height: float = 0.05  # pan joint to tilt axis / optical centre
    pan_mass: float = 0.1
    head_mass: float = 0.15
    pan_limit: float = 2.40  # [rad], just beyond the +-135 deg of the angle-space map
    tilt_limit: float = 1.60  # [rad], just beyond +-90 deg
    colours: dict[str, tuple[float, float, float, float]] = field(
        default_factory=lambda: {
            "body": (0.85, 0.85, 0.82, 1.0),
            "frame": (0.35, 0.35, 0.38, 1.0),
            "wheel": (0.12, 0.12, 0.12, 1.0),
            "mast": (0.75, 0.75, 0.75, 1.0),
            "head": (0.20, 0.22, 0.25, 1.0),
        }
    )

    @property
    def footprint_radius(self) -> float:
        """Distance from the body centre to the outermost wheel edge in plan view [m]."""
        return math.hypot(
            max(abs(x) for x in self.wheel_x) + self.wheel_radius,
            self.wheel_y + self.wheel_width / 2.0,
        )

    @property
    def camera_offset(self) -> np.ndarray:
        """Optical centre in the body frame [m] (on the pan and tilt axes)."""
        top = self.body_size[2] / 2.0
        return np.array([self.mast_x, 0.0, top + self.mast_height + self.pan_height])

    @property
    def mast_top_offset(self) -> np.ndarray:
        """Pan joint (mast head base) in the body frame [m]."""
        return np.array([self.mast_x, 0.0, self.body_size[2] / 2.0 + self.mast_height])

    @property
    def ride_height(self) -> float:
        """Body centre above flat ground at rest [m]."""
        return self.wheel_radius - self.wheel_z

    def wheel_position(self, wheel: str) -> tuple[float, float]:
        """Nominal (x, y) of a wheel's contact point in the body frame [m]."""
        where, side = wheel.split("_")
        x = self.wheel_x[("front", "middle", "rear").index(where)]
        return x, self.wheel_y if side == "left" else -self.wheel_y


def _box_inertia(m: float, sx: float, sy: float, sz: float) -> tuple[float, float, float]:
    return (m * (sy**2 + sz**2) / 12, m * (sx**2 + sz**2) / 12, m * (sx**2 + sy**2) / 12)


def _inertial(m: float, ixx: float, iyy: float, izz: float, xyz=(0.0, 0.0, 0.0)) -> str:
    return (
        f'<inertial><origin xyz="{xyz[0]:.4f} {xyz[1]:.4f} {xyz[2]:.4f}"/><mass value="{m}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>'
        "</inertial>"
    )


def _box_visual(size, xyz, colour) -> str:
    return (
        f'<visual><origin xyz="{xyz[0]:.4f} {xyz[1]:.4f} {xyz[2]:.4f}"/>'
        f'<geometry><box size="{size[0]:.4f} {size[1]:.4f} {size[2]:.4f}"/></geometry>'
        f'<material name="rgba_{"_".join(f"{v:.2f}" for v in colour)}">'
        f'<color rgba="{" ".join(map(str, colour))}"/>'
        "</material></visual>"
    )


def _joint(name, kind, parent, child, xyz, axis=None, limit=None, effort=20.0, vel=10.0) -> str:
    s = f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
    s += f'<origin xyz="{xyz[0]:.4f} {xyz[1]:.4f} {xyz[2]:.4f}"/>'
    if axis is not None:
        s += f'<axis xyz="{axis[0]} {axis[1]} {axis[2]}"/>'
    if limit is not None:
        s += f'<limit lower="{-limit}" upper="{limit}" effort="{effort}" velocity="{vel}"/>'
    return s + "</joint>"


def _chassis_parts(r: RoverSpec, lump_head: bool) -> list[str]:
    """Links and joints of body, suspension, wheels and the fixed mast tube.

    With ``lump_head`` the mast head's mass is added to the tube's inertial, for the
    simulator's split model where the head is a separate kinematically mounted body.
    """
    c = r.colours
    parts: list[str] = []

    bx, by, bz = r.body_size
    parts.append(
        '<link name="body">'
        + _inertial(r.body_mass, *_box_inertia(r.body_mass, bx, by, bz))
        + _box_visual(r.body_size, (0, 0, 0), c["body"])
        + f'<collision><geometry><box size="{bx} {by} {bz}"/></geometry></collision>'
        + "</link>"
    )

    wr, ww, wm = r.wheel_radius, r.wheel_width, r.wheel_mass
    w_ixx = wm * (3 * wr**2 + ww**2) / 12
    wheel_inertial = _inertial(wm, w_ixx, wm * wr**2 / 2, w_ixx)

    def wheel_link(name: str) -> str:
        return (
            f'<link name="{name}">'
            + wheel_inertial
            + '<visual><origin rpy="1.5707963 0 0"/>'
            + f'<geometry><cylinder radius="{wr}" length="{ww}"/></geometry>'
            + f'<material name="wheel"><color rgba="{" ".join(map(str, c["wheel"]))}"/>'
            + "</material></visual>"
            + f'<collision><geometry><sphere radius="{wr}"/></geometry></collision>'
            + "</link>"
        )

    def frame_link(name: str, m: float, size, xyz) -> str:
        return (
            f'<link name="{name}">'
            + _inertial(m, *_box_inertia(m, *size), xyz=xyz)
            + _box_visual(size, xyz, c["frame"])
            + "</link>"
        )

    wx_f, wx_m, wx_r = r.wheel_x
    for side, s in (("left", 1.0), ("right", -1.0)):
        rocker = f"rocker_{side}"
        bogie = f"bogie_{side}"
        # Rocker: pivot on the body; arm to the front steering pivot and to the bogie pivot.
        rock_len = wx_f - r.bogie_x
        parts.append(
            frame_link(
                rocker, r.rocker_mass, (rock_len, 0.03, 0.04), ((wx_f + r.bogie_x) / 2, 0, -0.04)
            )
        )
        parts.append(
            _joint(
                rocker,
                "revolute",
                "body",
                rocker,
                (0, s * r.rocker_y, r.rocker_z),
                (0, 1, 0),
                r.suspension_limit,
                effort=100.0,
            )
        )
        dy = s * (r.wheel_y - r.rocker_y)
        # Front corner: steering bracket + wheel.
        steer = f"steer_front_{side}"
        parts.append(frame_link(steer, r.steer_mass, (0.04, 0.04, 0.12), (0, 0, -0.06)))
        parts.append(
            _joint(
                steer,
                "revolute",
                rocker,
                steer,
                (wx_f, dy, r.steer_z - r.rocker_z),
                (0, 0, 1),
                r.steer_limit,
            )
        )
        parts.append(wheel_link(f"wheel_front_{side}"))
        parts.append(
            _joint(
                f"wheel_front_{side}",
                "continuous",
                steer,
                f"wheel_front_{side}",
                (0, 0, r.wheel_z - r.steer_z),
                (0, 1, 0),
            )
        )
        # Bogie: pivot on the rocker; middle wheel and rear corner.
        bz_rel = r.bogie_z - r.rocker_z
        parts.append(
            frame_link(
                bogie,
                r.bogie_mass,
                (wx_m - wx_r, 0.03, 0.04),
                ((wx_m + wx_r) / 2 - r.bogie_x, dy, 0),
            )
        )
        parts.append(
            _joint(
                bogie,
                "revolute",
                rocker,
                bogie,
                (r.bogie_x, 0, bz_rel),
                (0, 1, 0),
                r.suspension_limit,
                effort=100.0,
            )
        )
        parts.append(wheel_link(f"wheel_middle_{side}"))
        parts.append(
            _joint(
                f"wheel_middle_{side}",
                "continuous",
                bogie,
                f"wheel_middle_{side}",
                (wx_m - r.bogie_x, dy, r.wheel_z - r.bogie_z),
                (0, 1, 0),
            )
        )
        steer = f"steer_rear_{side}"
        parts.append(frame_link(steer, r.steer_mass, (0.04, 0.04, 0.12), (0, 0, -0.06)))
        parts.append(
            _joint(
                steer,
                "revolute",
                bogie,
                steer,
                (wx_r - r.bogie_x, dy, r.steer_z - r.bogie_z),
                (0, 0, 1),
                r.steer_limit,
            )
        )
        parts.append(wheel_link(f"wheel_rear_{side}"))
        parts.append(
            _joint(
                f"wheel_rear_{side}",
                "continuous",
                steer,
                f"wheel_rear_{side}",
                (0, 0, r.wheel_z - r.steer_z),
                (0, 1, 0),
            )
        )

    # Mast tube, fixed to the body top.
    top = bz / 2
    mh, mm = r.mast_height, r.mast_mass
    if lump_head:
        mm += r.pan_mass + r.head_mass
    m_ixx = mm * (3 * 0.015**2 + mh**2) / 12
    parts.append(
        '<link name="mast">'
        + _inertial(mm, m_ixx, m_ixx, mm * 0.015**2 / 2, xyz=(0, 0, mh / 2))
        + f'<visual><origin xyz="0 0 {mh / 2:.4f}"/>'
        + f'<geometry><cylinder radius="0.015" length="{mh}"/></geometry>'
        + f'<material name="mast"><color rgba="{" ".join(map(str, c["mast"]))}"/></material>'
        + "</visual></link>"
    )
    parts.append(_joint("mast_mount", "fixed", "body", "mast", (r.mast_x, 0, top)))
    return parts


def _mast_head_parts(r: RoverSpec) -> list[str]:
    """Pan link, tilt head and camera link, hanging off a link named ``mast_top``."""
    c = r.colours
    parts = [
        '<link name="mast_pan_link">'
        + _inertial(r.pan_mass, *_box_inertia(r.pan_mass, 0.05, 0.05, 0.05), xyz=(0, 0, 0.025))
        + _box_visual((0.04, 0.04, 0.05), (0, 0, 0.025), c["mast"])
        + "</link>",
        _joint(
            "mast_pan",
            "revolute",
            "mast_top",
            "mast_pan_link",
            (0, 0, 0),
            (0, 0, 1),
            r.pan_limit,
            effort=10.0,
            vel=6.0,
        ),
    ]
    # The head box sits behind the optical centre so the camera does not look out of it.
    head = (0.06, 0.14, 0.06)
    parts.append(
        '<link name="mast_tilt_link">'
        + _inertial(r.head_mass, *_box_inertia(r.head_mass, *head), xyz=(-0.04, 0, 0))
        + _box_visual(head, (-0.04, 0, 0), c["head"])
        + "</link>"
    )
    parts.append(
        _joint(
            "mast_tilt",
            "revolute",
            "mast_pan_link",
            "mast_tilt_link",
            (0, 0, r.pan_height),
            (0, -1, 0),
            r.tilt_limit,
            effort=10.0,
            vel=6.0,
        )
    )
    parts.append(
        '<link name="camera_link"><inertial><mass value="0.01"/>'
        '<inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>'
    )
    parts.append(_joint("camera_mount", "fixed", "mast_tilt_link", "camera_link", (0, 0, 0)))
    return parts


_MAST_TOP_LINK = (
    '<link name="mast_top"><inertial><mass value="0.01"/>'
    '<inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>'
)


def rover_urdf(spec: RoverSpec | None = None) -> str:
    """URDF text of the complete rover, mast head included (see the module docstring)."""
    r = spec if spec is not None else RoverSpec()
    parts = ['<?xml version="1.0"?>', '<robot name="bl_eto_osr">']
    parts += _chassis_parts(r, lump_head=False)
    parts.append(_MAST_TOP_LINK)
    parts.append(_joint("mast_head_mount", "fixed", "mast", "mast_top", (0, 0, r.mast_height)))
    parts += _mast_head_parts(r)
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def chassis_urdf(spec: RoverSpec | None = None) -> str:
    """URDF of the rover without the mast head (whose mass is lumped into the mast tube)."""
    r = spec if spec is not None else RoverSpec()
    parts = ['<?xml version="1.0"?>', '<robot name="bl_eto_osr_chassis">']
    parts += _chassis_parts(r, lump_head=True)
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def mast_head_urdf(spec: RoverSpec | None = None) -> str:
    """URDF of the mast head alone: base ``mast_top`` (load it with a fixed base), pan, tilt
    and camera link. Its base frame is the mast top: body frame translated by
    :attr:`RoverSpec.mast_top_offset`."""
    r = spec if spec is not None else RoverSpec()
    parts = ['<?xml version="1.0"?>', '<robot name="bl_eto_osr_mast_head">', _MAST_TOP_LINK]
    parts += _mast_head_parts(r)
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


def write_urdf(directory: str | os.PathLike[str], name: str, text: str) -> Path:
    """Write URDF ``text`` as ``<directory>/<name>-<content hash>.urdf`` (atomically, once)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    path = directory / f"{name}-{digest}.urdf"
    if path.exists():
        return path
    fd, tmp = tempfile.mkstemp(dir=directory, suffix=".urdf.tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)
    return path
