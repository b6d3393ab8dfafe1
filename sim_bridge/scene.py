"""The simulated scene built on a pybullet client: Mars physics, the terrain, the rocks and the
rover (chassis and mast head), from a generated `sim_bridge.world.World` and its asset files.

Paper Sec. IV-A: a simulated Martian environment in PyBullet with a six-wheeled rover modelled
on the JPL Open Source Rover. The chassis (body, rocker-bogie, wheels, fixed mast tube with the
head's mass lumped in) is one articulated body; the mast head (pan, tilt, camera link) a second,
fixed-base one that `sim_bridge.simulation.Simulation` re-mounts on the mast top every control
tick (the split saves ~15-20 % of the physics time: 14 instead of 16 links).

The calls here run once per simulation, in this order: `configure_physics`, `load_terrain`,
`load_rocks`, `load_rover` (the body ids, and so the segmentation, depend on it), then
`segmentation_lut`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sim_bridge.bullet import pb
from sim_bridge.rover_urdf import (
    STEERED,
    WHEELS,
    RoverSpec,
    chassis_urdf,
    mast_head_urdf,
    write_urdf,
)
from sim_bridge.sim_config import SimConfig
from sim_bridge.world import World, WorldAssets

MARS_GRAVITY = 3.71  # [m/s^2]


def configure_physics(cid: int, cfg: SimConfig, substeps: int) -> None:
    """Mars gravity, one control period per `stepSimulation` in ``substeps`` physics steps,
    the solver iterations, and deterministic contact pairs (a drive repeats bit for bit)."""
    pb.resetSimulation(physicsClientId=cid)
    pb.setGravity(0.0, 0.0, -MARS_GRAVITY, physicsClientId=cid)
    pb.setPhysicsEngineParameter(
        fixedTimeStep=substeps / cfg.physics_hz,
        numSubSteps=substeps,
        numSolverIterations=cfg.solver_iterations,
        deterministicOverlappingPairs=1,
        physicsClientId=cid,
    )


def load_terrain(cid: int, w: World, mesh: Path, texture: Path) -> int:
    """The terrain body: heightfield for collision; for rendering a textured OBJ of the same
    surface (the heightfield's own visual ignores heightfieldTextureScaling in the TinyRenderer
    and stretches the texture over the whole square)."""
    n = w.config.terrain_samples
    cell = w.resolution_m
    h = w.heights
    # pybullet: data[i + j * rows] is the sample at x index i, y index j (rows along x),
    # i.e. Fortran order of heights[i, j]; the field is centred on the body origin, also
    # in z (at (min + max) / 2). Verified against rayTest in the tests.
    shape = pb.createCollisionShape(
        pb.GEOM_HEIGHTFIELD,
        meshScale=[cell, cell, 1.0],
        heightfieldData=h.ravel(order="F").tolist(),
        numHeightfieldRows=n,
        numHeightfieldColumns=n,
        physicsClientId=cid,
    )
    visual = pb.createVisualShape(pb.GEOM_MESH, fileName=str(mesh), physicsClientId=cid)
    body: int = pb.createMultiBody(
        0,
        shape,
        visual,
        basePosition=[w.size_m / 2, w.size_m / 2, (float(h.min()) + float(h.max())) / 2],
        physicsClientId=cid,
    )
    tex = pb.loadTexture(str(texture), physicsClientId=cid)
    pb.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
    pb.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=cid)
    return body


def load_rocks(cid: int, world: World, assets: WorldAssets) -> list[int]:
    """One static textured mesh body per rock of ``world``, in the world's rock order."""
    bodies = []
    for rock in world.rocks:
        mesh = str(assets.rock_meshes[rock.id])
        col = pb.createCollisionShape(pb.GEOM_MESH, fileName=mesh, physicsClientId=cid)
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=mesh, physicsClientId=cid)
        body = pb.createMultiBody(
            0, col, vis, basePosition=[rock.x, rock.y, rock.z], physicsClientId=cid
        )
        tex = pb.loadTexture(str(assets.rock_textures[rock.id]), physicsClientId=cid)
        pb.changeVisualShape(
            body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=cid
        )
        pb.changeDynamics(body, -1, lateralFriction=0.8, physicsClientId=cid)
        bodies.append(body)
    return bodies


@dataclass(frozen=True)
class RoverBodies:
    """The rover's two pybullet bodies and the joint indices the simulation drives.

    Attributes:
        rover, head: body ids of the chassis and of the mast head.
        wheel_j: wheel joints in `WHEELS` order; steer_j: steering joints in `STEERED` order.
        passive_j: rocker and bogie joints (no motor); all_j: every chassis joint.
        pan_j, tilt_j: the mast head's joints; cam_link: its camera link.
    """

    rover: int
    head: int
    wheel_j: list[int]
    steer_j: list[int]
    passive_j: list[int]
    all_j: list[int]
    pan_j: int
    tilt_j: int
    cam_link: int


def load_rover(cid: int, spec: RoverSpec, cfg: SimConfig, directory: Path) -> RoverBodies:
    """The rover's URDFs written to ``directory`` and loaded at the origin: the rocker
    differential as a gear constraint, the suspension passive and lightly damped, the wheels'
    friction (`SimConfig.wheel_friction`)."""
    chassis = write_urdf(directory, "bl_eto_osr_chassis", chassis_urdf(spec))
    head_urdf = write_urdf(directory, "bl_eto_osr_mast_head", mast_head_urdf(spec))
    rover = pb.loadURDF(
        str(chassis), [0, 0, 0], flags=pb.URDF_MERGE_FIXED_LINKS, physicsClientId=cid
    )
    head = pb.loadURDF(str(head_urdf), [0, 0, 0], useFixedBase=True, physicsClientId=cid)
    joints = {
        pb.getJointInfo(rover, j, physicsClientId=cid)[1].decode(): j
        for j in range(pb.getNumJoints(rover, physicsClientId=cid))
    }
    head_joints = {
        pb.getJointInfo(head, j, physicsClientId=cid)[1].decode(): j
        for j in range(pb.getNumJoints(head, physicsClientId=cid))
    }
    bodies = RoverBodies(
        rover=rover,
        head=head,
        wheel_j=[joints[f"wheel_{w}"] for w in WHEELS],
        steer_j=[joints[f"steer_{w}"] for w in STEERED],
        passive_j=[joints[n] for n in ("rocker_left", "rocker_right")]
        + [joints[n] for n in ("bogie_left", "bogie_right")],
        all_j=list(joints.values()),
        pan_j=head_joints["mast_pan"],
        tilt_j=head_joints["mast_tilt"],
        cam_link=head_joints["camera_mount"],
    )

    # Rocker differential: left rocker angle = -right rocker angle (else both rockers sag).
    gear = pb.createConstraint(
        rover,
        joints["rocker_left"],
        rover,
        joints["rocker_right"],
        pb.JOINT_GEAR,
        [0, 1, 0],
        [0, 0, 0],
        [0, 0, 0],
        physicsClientId=cid,
    )
    pb.changeConstraint(gear, gearRatio=1.0, maxForce=500.0, physicsClientId=cid)
    # Passive suspension: no motor, light damping.
    pb.setJointMotorControlArray(
        rover,
        bodies.passive_j,
        pb.VELOCITY_CONTROL,
        targetVelocities=[0.0] * 4,
        forces=[0.0] * 4,
        physicsClientId=cid,
    )
    for j in bodies.passive_j:
        pb.changeDynamics(rover, j, jointDamping=0.5, physicsClientId=cid)
    for j in bodies.wheel_j:
        pb.changeDynamics(
            rover,
            j,
            lateralFriction=cfg.wheel_friction,
            rollingFriction=0.0,
            spinningFriction=0.0,
            physicsClientId=cid,
        )
    return bodies


def segmentation_lut(
    other_bodies: list[int], rock_bodies: list[int], rock_ids: list[int]
) -> NDArray[np.int32]:
    """pybullet body id -> rock id (-1 for every other body); the extra last entry is what a
    background pixel (pybullet id -1) maps to, also -1."""
    lut_size = max([*other_bodies, *rock_bodies]) + 1
    lut = np.full(lut_size + 1, -1, dtype=np.int32)  # index -1 -> background
    for rid, body in zip(rock_ids, rock_bodies, strict=True):
        lut[body] = rid
    return lut
