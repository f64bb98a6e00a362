"""Assembly of the synthetic egocentric world with MjSpec.

World frame: z up, metres; the person stands behind the table edge at y < 0 looking
toward +y. The head carries the egocentric camera (left of a rectified stereo pair)
as a mocap body; MuJoCo cameras look along their −z axis with y up, so the head body
orientation is ``R_world_cam(OpenCV) @ diag(1, -1, -1)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from engine.synth.hand import OBJECT_CONAFFINITY, OBJECT_CONTYPE, HandParams, add_human_hand
from engine.synth.objects import SynthObject

CV_TO_MJ_CAM = np.diag([1.0, -1.0, -1.0])
OBJECT_GEOM_GROUP = 0  # visual meshes (rendered, segmented)
COLLISION_GEOM_GROUP = 3  # primitives (not rendered)


@dataclass
class SceneStyle:
    """Randomised appearance."""

    table_rgb1: tuple = (0.55, 0.42, 0.30)
    table_rgb2: tuple = (0.50, 0.38, 0.27)
    table_texture: str = "checker"
    floor_rgb: tuple = (0.35, 0.35, 0.38)
    light_dir: tuple = (0.3, 0.4, -1.0)
    light_diffuse: float = 0.7
    ambient: float = 0.35


@dataclass
class WorldInfo:
    """Names and handles of a compiled world."""

    model: mujoco.MjModel
    objects: list[SynthObject]
    hand: dict
    table_top_z: float
    object_body_ids: dict[str, int] = field(default_factory=dict)
    object_geom_ids: dict[str, list[int]] = field(default_factory=dict)
    human_geom_ids: list[int] = field(default_factory=list)
    fingertip_geom_ids: dict[str, list[int]] = field(default_factory=dict)
    substeps: int = 16


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _add_object(spec: mujoco.MjSpec, obj: SynthObject) -> None:
    mesh = obj.mesh()
    m = spec.add_mesh()
    m.name = obj.name + "_mesh"
    m.uservert = np.asarray(mesh.vertices, dtype=np.float32).ravel()
    m.userface = np.asarray(mesh.faces, dtype=np.int32).ravel()
    b = spec.worldbody.add_body()
    b.name = obj.name
    b.pos = obj.T_world_obj[:3, 3]
    b.quat = quat_wxyz(obj.T_world_obj[:3, :3])
    if obj.joint == "free":
        j = b.add_freejoint()
        j.name = obj.name + "_free"
    elif obj.joint == "slide":
        j = b.add_joint()
        j.name = obj.name + "_slide"
        j.type = mujoco.mjtJoint.mjJNT_SLIDE
        j.axis = obj.slide_axis
        j.range = obj.slide_range_m
        j.damping = [obj.slide_damping, 0.0, 0.0]
        j.frictionloss = obj.slide_frictionloss
    vis = b.add_geom()
    vis.name = obj.name + "_visual"
    vis.type = mujoco.mjtGeom.mjGEOM_MESH
    vis.meshname = m.name
    vis.rgba = obj.rgba
    vis.contype = 0
    vis.conaffinity = 0
    vis.group = OBJECT_GEOM_GROUP
    vis.density = 0.0
    vol = max(obj.collision_volume(), 1e-9)
    for k, part in enumerate(p for p in obj.parts if p.collide):
        g = b.add_geom()
        g.name = f"{obj.name}_col{k}"
        g.type = {"box": mujoco.mjtGeom.mjGEOM_BOX, "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
                  "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
                  "sphere": mujoco.mjtGeom.mjGEOM_SPHERE}[part.kind]
        size = list(part.size) + [0.0] * (3 - len(part.size))
        g.size = size
        g.pos = part.pos
        g.quat = part.quat_wxyz()
        g.group = COLLISION_GEOM_GROUP
        g.rgba = [0.5, 0.5, 0.5, 0.0]
        g.friction = [obj.friction, 0.01, 0.0005]
        g.condim = 4
        g.contype, g.conaffinity = OBJECT_CONTYPE, OBJECT_CONAFFINITY
        g.density = obj.mass_kg / vol


def build_world(objects: list[SynthObject], hand: HandParams, style: SceneStyle, *,
                table_top_z: float, fps: float, substeps: int, width: int, height: int,
                fovy_deg: float, stereo_baseline_m: float,
                hand_init_pos=(0.3, -0.15, 0.95)) -> WorldInfo:
    """Compile the world: table, objects, human hand/arm, head camera pair, lights."""
    spec = mujoco.MjSpec()
    spec.modelname = "egoengine_synth"
    spec.compiler.degree = False  # radians everywhere (camera fovy stays in degrees)
    spec.option.timestep = 1.0 / (fps * substeps)
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 5.0
    spec.option.iterations = 60
    spec.option.noslip_iterations = 3
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    spec.visual.map.znear = 0.01
    spec.visual.map.zfar = 50.0
    spec.visual.headlight.ambient = [style.ambient] * 3
    spec.visual.headlight.diffuse = [0.25] * 3
    spec.visual.headlight.specular = [0.0] * 3
    spec.stat.extent = 1.0
    spec.stat.center = [0.0, 0.3, 0.8]

    tex = spec.add_texture()
    tex.name = "table_tex"
    tex.type = mujoco.mjtTexture.mjTEXTURE_2D
    tex.builtin = {"checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                   "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                   "flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT}[style.table_texture]
    tex.rgb1 = style.table_rgb1
    tex.rgb2 = style.table_rgb2
    tex.width = 256
    tex.height = 256
    tex.random = 0.02
    tex.mark = mujoco.mjtMark.mjMARK_RANDOM
    tex.markrgb = [min(1.0, c * 1.15) for c in style.table_rgb1]
    mat = spec.add_material()
    mat.name = "table_mat"
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "table_tex"
    mat.texrepeat = [4, 3]
    mat.specular = 0.1
    mat.reflectance = 0.0

    floor = spec.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [4, 4, 0.1]
    floor.rgba = list(style.floor_rgb) + [1]
    table = spec.worldbody.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = [0.7, 0.45, 0.02]
    table.pos = [0.0, 0.35, table_top_z - 0.02]
    table.material = "table_mat"
    table.friction = [0.8, 0.01, 0.0005]
    table.contype, table.conaffinity = 1, 3
    for k, x in enumerate((-0.65, 0.65)):
        for y in (-0.05, 0.75):
            leg = spec.worldbody.add_geom()
            leg.name = f"table_leg{k}{int(y > 0)}"
            leg.type = mujoco.mjtGeom.mjGEOM_BOX
            leg.size = [0.025, 0.025, (table_top_z - 0.04) / 2]
            leg.pos = [x, y, (table_top_z - 0.04) / 2]
            leg.rgba = [0.3, 0.25, 0.2, 1]

    light = spec.worldbody.add_light()
    light.name = "sun"
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.dir = style.light_dir
    light.pos = [0, 0, 3]
    light.diffuse = [style.light_diffuse] * 3
    light.specular = [0.1] * 3
    light.castshadow = False
    light2 = spec.worldbody.add_light()
    light2.name = "fill"
    light2.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light2.dir = [-style.light_dir[0], -style.light_dir[1], -1.0]
    light2.diffuse = [0.25] * 3
    light2.castshadow = False

    head = spec.worldbody.add_body()
    head.name = "head"
    head.mocap = True
    head.pos = [0, -0.35, 1.25]
    for name, x in (("cam_left", 0.0), ("cam_right", stereo_baseline_m)):
        cam = head.add_camera()
        cam.name = name
        cam.pos = [x, 0.0, 0.0]
        cam.fovy = fovy_deg

    for obj in objects:
        _add_object(spec, obj)
    for obj in objects:
        for other in obj.exclude:
            ex = spec.add_exclude()
            ex.bodyname1 = obj.name
            ex.bodyname2 = other
    hand_info = add_human_hand(spec, hand, init_pos=hand_init_pos)
    # the human arm never collides with the head body (no geoms there anyway)
    model = spec.compile()

    info = WorldInfo(model=model, objects=objects, hand=hand_info, table_top_z=table_top_z,
                     substeps=substeps)
    for obj in objects:
        bid = model.body(obj.name).id
        info.object_body_ids[obj.name] = bid
        info.object_geom_ids[obj.name] = [g for g in range(model.ngeom) if model.geom_bodyid[g] == bid]
    prefix = hand_info["prefix"]
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.startswith(prefix):
            info.human_geom_ids.append(g)
    for f in ("thumb", "index", "middle", "ring", "pinky"):
        info.fingertip_geom_ids[f] = [g for g in info.human_geom_ids
                                      if model.geom(g).name.startswith(prefix + f + "_geom")]
    info.fingertip_geom_ids["palm"] = [model.geom(prefix + n).id for n in ("palm", "knuckles", "heel", "thenar", "wrist")]
    return info
