"""Assembly of the synthetic egocentric world with MjSpec.

World frame: z up, metres; the person stands behind the table edge at y < 0 looking
toward +y. The head carries the egocentric camera (left of a rectified stereo pair)
as a mocap body; MuJoCo cameras look along their −z axis with y up, so the head body
orientation is ``R_world_cam(OpenCV) @ diag(1, -1, -1)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from engine.synth import textures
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
class RoomStyle:
    """The textured room (``synth.room: textured``): walls and ceiling around the table
    (world metres) and the seed of its procedural textures (engine/synth/textures.py).
    Drawn from its own generator, so the plain and the textured room of one (task,
    seed) share the layout, the hand and the motion."""

    texture_seed: int
    front_wall_y_m: float = 2.6  # wall ahead of the person (+y)
    back_wall_y_m: float = -2.0
    side_wall_x_m: float = 2.0  # walls at x = ±this
    ceiling_z_m: float = 2.6
    wall_rgb: tuple = (0.85, 0.83, 0.78)
    ceiling_rgb: tuple = (0.92, 0.92, 0.9)
    floor_rgb: tuple = (0.45, 0.4, 0.35)
    floor_kind: str = "planks"  # planks | speckle
    wood_rgb: tuple = (0.55, 0.38, 0.24)
    wood_floor_rgb: tuple = (0.5, 0.36, 0.24)


def sample_room(rng: np.random.Generator) -> RoomStyle:
    """A random textured room: walls 1.6–2.6 m beyond the table centre ahead, 1.6–2.4 m
    to the sides and behind, ceiling 2.4–2.8 m; wood, paint and floor tones."""
    wall = rng.uniform([0.6, 0.58, 0.52], [0.95, 0.93, 0.9])
    return RoomStyle(
        texture_seed=int(rng.integers(0, 2**31 - 1)),
        front_wall_y_m=0.35 + float(rng.uniform(1.6, 2.6)),
        back_wall_y_m=-float(rng.uniform(1.6, 2.4)),
        side_wall_x_m=float(rng.uniform(1.6, 2.4)),
        ceiling_z_m=float(rng.uniform(2.4, 2.8)),
        wall_rgb=tuple(float(x) for x in wall),
        ceiling_rgb=tuple(float(x) for x in np.clip(wall * 1.05, 0, 1)),
        floor_rgb=tuple(float(x) for x in rng.uniform(0.25, 0.55, 3)),
        floor_kind=str(rng.choice(["planks", "speckle"])),
        wood_rgb=tuple(float(x) for x in rng.uniform([0.45, 0.3, 0.18], [0.75, 0.55, 0.38])),
        wood_floor_rgb=tuple(float(x) for x in rng.uniform([0.35, 0.24, 0.15],
                                                          [0.65, 0.48, 0.32])))


def _texture(spec: mujoco.MjSpec, name: str, img: np.ndarray, cube: bool = False) -> None:
    """Add an RGB texture from an image [H, W, 3] uint8 (``cube``: six stacked faces)."""
    t = spec.add_texture()
    t.name = name
    t.type = mujoco.mjtTexture.mjTEXTURE_CUBE if cube else mujoco.mjtTexture.mjTEXTURE_2D
    t.width, t.height, t.nchannel = int(img.shape[1]), int(img.shape[0]), 3
    t.data = np.ascontiguousarray(img, np.uint8).tobytes()


def _material(spec: mujoco.MjSpec, name: str, texture: str, per_m: float,
              specular: float = 0.1) -> None:
    """A material with ``texture`` repeated ``per_m`` times per metre (texuniform)."""
    m = spec.add_material()
    m.name = name
    m.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = texture
    m.texuniform = True
    m.texrepeat = [per_m, per_m]
    m.specular = specular
    m.reflectance = 0.0


def _add_room(spec: mujoco.MjSpec, room: RoomStyle) -> None:
    """Textured table/floor/wall/ceiling materials and the walls + ceiling (visual only,
    no collisions: the person never reaches them)."""
    rng = np.random.default_rng(room.texture_seed)
    _texture(spec, "room_wood", textures.wood(rng, 512, room.wood_rgb))
    _material(spec, "room_table_mat", "room_wood", 1.0 / 0.6, specular=0.15)
    floor_img = (textures.wood(rng, 512, room.wood_floor_rgb, planks=4)
                 if room.floor_kind == "planks"
                 else textures.speckle(rng, 512, room.floor_rgb, rng.uniform(0.08, 0.15)))
    _texture(spec, "room_floor", floor_img)
    _material(spec, "room_floor_mat", "room_floor", 1.0 / 0.8 if room.floor_kind == "planks"
              else 1.0 / 1.2)
    _texture(spec, "room_wall", textures.paint(rng, 256, room.wall_rgb))
    _material(spec, "room_wall_mat", "room_wall", 1.0 / 1.5, specular=0.05)
    _texture(spec, "room_ceiling", textures.paint(rng, 256, room.ceiling_rgb))
    _material(spec, "room_ceiling_mat", "room_ceiling", 1.0 / 1.5, specular=0.0)
    _texture(spec, "room_fabric", textures.cube_faces(textures.fabric(rng, 128)), cube=True)
    _material(spec, "room_fabric_mat", "room_fabric", 1.0 / 0.05, specular=0.05)
    _texture(spec, "room_skin", textures.cube_faces(textures.skin(rng, 128)), cube=True)
    _material(spec, "room_skin_mat", "room_skin", 1.0 / 0.08, specular=0.2)
    x, yf, yb, zc = room.side_wall_x_m, room.front_wall_y_m, room.back_wall_y_m, room.ceiling_z_m
    cy, hy = (yf + yb) / 2, (yf - yb) / 2
    walls = (("wall_front", [0, yf + 0.05, zc / 2], [x + 0.1, 0.05, zc / 2]),
             ("wall_back", [0, yb - 0.05, zc / 2], [x + 0.1, 0.05, zc / 2]),
             ("wall_left", [-x - 0.05, cy, zc / 2], [0.05, hy + 0.1, zc / 2]),
             ("wall_right", [x + 0.05, cy, zc / 2], [0.05, hy + 0.1, zc / 2]),
             ("ceiling", [0, cy, zc + 0.05], [x + 0.1, hy + 0.1, 0.05]))
    for name, pos, size in walls:
        g = spec.worldbody.add_geom()
        g.name = name
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.pos, g.size = pos, size
        g.material = "room_ceiling_mat" if name == "ceiling" else "room_wall_mat"
        g.contype = g.conaffinity = 0
        g.density = 0.0


def _dress_human(spec: mujoco.MjSpec, prefix: str, hand: HandParams) -> None:
    """Skin and fabric materials on the human's geoms (colour = geom rgba × texture:
    the rgba is brightened by 1/MOD_MEAN so the mean colour stays)."""
    skin = np.array(list(hand.skin_rgb) + [1.0])
    for g in spec.geoms:
        if not g.name.startswith(prefix) or g.rgba[3] == 0:
            continue
        is_skin = np.allclose(np.asarray(g.rgba), skin)
        g.material = "room_skin_mat" if is_skin else "room_fabric_mat"
        rgb = np.clip(np.asarray(g.rgba[:3]) / textures.MOD_MEAN, 0, 1)
        g.rgba = list(rgb) + [1.0]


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


def build_world(objects: list[SynthObject], hand: HandParams | None, style: SceneStyle, *,
                table_top_z: float, fps: float, substeps: int, width: int, height: int,
                fovy_deg: float, stereo_baseline_m: float,
                hand_init_pos=(0.3, -0.15, 0.95), room: RoomStyle | None = None,
                add_agent: Callable[[mujoco.MjSpec], object] | None = None) -> WorldInfo:
    """Compile the world: table, objects, human hand/arm, head camera pair, lights;
    ``room`` (None = the plain world: no walls, checker/flat table, flat floor) adds the
    textured room: walls, ceiling, wood table, textured floor, skin and fabric.
    ``hand`` None leaves the human out (``WorldInfo.hand`` is then empty);
    ``add_agent(spec)`` adds something else before compiling (the robot hand of
    ``engine.synth.robot_world``)."""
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

    if room is not None:
        _add_room(spec, room)
    floor = spec.worldbody.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [4, 4, 0.1]
    if room is not None:
        floor.material = "room_floor_mat"
    else:
        floor.rgba = list(style.floor_rgb) + [1]
    table = spec.worldbody.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = [0.7, 0.45, 0.02]
    table.pos = [0.0, 0.35, table_top_z - 0.02]
    table.material = "room_table_mat" if room is not None else "table_mat"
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
    hand_info: dict = {}
    if hand is not None:
        hand_info = add_human_hand(spec, hand, init_pos=hand_init_pos)
        if room is not None:
            _dress_human(spec, hand_info["prefix"], hand)
    if add_agent is not None:
        add_agent(spec)
    # the human arm never collides with the head body (no geoms there anyway)
    model = spec.compile()

    info = WorldInfo(model=model, objects=objects, hand=hand_info, table_top_z=table_top_z,
                     substeps=substeps)
    for obj in objects:
        bid = model.body(obj.name).id
        info.object_body_ids[obj.name] = bid
        info.object_geom_ids[obj.name] = [g for g in range(model.ngeom) if model.geom_bodyid[g] == bid]
    if hand is None:
        return info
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
