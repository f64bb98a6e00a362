"""Task objects of the synthetic world, generated with trimesh.

Each object is a set of primitive parts in the object frame (metres). The same parts
give (a) the watertight triangle mesh written to ``objects/<name>.obj`` and used as the
object's visual geometry in MuJoCo, and (b) primitive collision geoms (MuJoCo's
box/cylinder/capsule/sphere, robust and cheap). Object frames: origin at the bottom
centre for upright objects, z up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation


@dataclass
class Part:
    """One primitive. ``size``: box half-extents (3); cylinder/capsule (radius, half-length)
    along the part's z; sphere (radius,). ``collide``: also a collision geom.
    ``mesh``: a custom watertight visual mesh (in the part frame) replacing the primitive
    visual; the primitive then only serves collision."""

    kind: str
    size: tuple
    pos: tuple = (0.0, 0.0, 0.0)
    euler_xyz: tuple = (0.0, 0.0, 0.0)
    collide: bool = True
    visual: bool = True
    mesh: trimesh.Trimesh | None = None

    def quat_wxyz(self) -> np.ndarray:
        x, y, z, w = Rotation.from_euler("xyz", self.euler_xyz).as_quat()
        return np.array([w, x, y, z])

    def transform(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", self.euler_xyz).as_matrix()
        T[:3, 3] = self.pos
        return T

    def volume(self) -> float:
        if self.kind == "box":
            return 8.0 * float(np.prod(self.size))
        if self.kind == "cylinder":
            return np.pi * self.size[0] ** 2 * 2 * self.size[1]
        if self.kind == "capsule":
            r, h = self.size
            return np.pi * r**2 * 2 * h + 4 / 3 * np.pi * r**3
        if self.kind == "sphere":
            return 4 / 3 * np.pi * self.size[0] ** 3
        raise ValueError(f"unknown part kind {self.kind!r}")

    def trimesh(self) -> trimesh.Trimesh:
        if self.mesh is not None:
            m = self.mesh.copy()
        elif self.kind == "box":
            m = trimesh.creation.box(extents=2 * np.asarray(self.size))
        elif self.kind == "cylinder":
            m = trimesh.creation.cylinder(radius=self.size[0], height=2 * self.size[1], sections=40)
        elif self.kind == "capsule":
            m = trimesh.creation.capsule(height=2 * self.size[1], radius=self.size[0], count=[24, 24])
        elif self.kind == "sphere":
            m = trimesh.creation.icosphere(subdivisions=3, radius=self.size[0])
        else:
            raise ValueError(f"unknown part kind {self.kind!r}")
        m.apply_transform(self.transform())
        return m


@dataclass
class SynthObject:
    """A rigid object of the scene. ``joint``: 'free' (moves by contact), 'fixed' (static),
    or 'slide' (1-DoF along ``slide_axis`` in the object frame, e.g. a drawer or a nail)."""

    name: str
    parts: list[Part]
    rgba: tuple
    mass_kg: float = 0.2
    friction: float = 0.9
    joint: str = "free"
    slide_axis: tuple = (0.0, 0.0, 1.0)
    slide_range_m: tuple = (0.0, 0.0)
    slide_damping: float = 0.0
    slide_frictionloss: float = 0.0
    T_world_obj: np.ndarray = field(default_factory=lambda: np.eye(4))
    exclude: tuple[str, ...] = ()  # objects this one never collides with (guided parts)

    def mesh(self) -> trimesh.Trimesh:
        meshes = [p.trimesh() for p in self.parts if p.visual]
        m = trimesh.util.concatenate(meshes)
        m.merge_vertices()
        return m

    def collision_volume(self) -> float:
        return sum(p.volume() for p in self.parts if p.collide)


def _revolve(profile_rz: list[tuple[float, float]], sections: int = 48) -> trimesh.Trimesh:
    """Watertight solid of revolution about z from a closed (r, z) profile."""
    m = trimesh.creation.revolve(np.asarray(profile_rz, dtype=float), sections=sections)
    if not m.is_watertight:
        m.fill_holes()
    return m


# --------------------------------------------------------------------------- objects
def mustard_bottle(rng: np.random.Generator) -> SynthObject:
    r = 0.030 * rng.uniform(0.95, 1.05)
    h = 0.155 * rng.uniform(0.97, 1.03)
    parts = [
        Part("cylinder", (r, h / 2), (0, 0, h / 2)),
        Part("cylinder", (0.6 * r, 0.012), (0, 0, h + 0.012)),
        Part("cylinder", (0.010, 0.014), (0.004, 0, h + 0.036), euler_xyz=(0, 0.2, 0)),
    ]
    return SynthObject("mustard", parts, rgba=(0.95, 0.78, 0.08, 1.0), mass_kg=0.30, friction=0.9)


def plate() -> SynthObject:
    profile = [(0.0, 0.0), (0.085, 0.0), (0.105, 0.014), (0.112, 0.018), (0.108, 0.020),
               (0.090, 0.008), (0.0, 0.008)]
    parts = [Part("cylinder", (0.105, 0.004), (0, 0, 0.004), visual=False),
             Part("cylinder", (0.105, 0.004), (0, 0, 0.004), collide=False, mesh=_revolve(profile))]
    parts[1].pos = (0, 0, 0)
    return SynthObject("plate", parts, rgba=(0.93, 0.93, 0.90, 1.0), mass_kg=0.4, joint="fixed")


def cabinet(width=0.30, depth=0.30, height=0.16, wall=0.012) -> SynthObject:
    """Box shell open at its front (−y in the object frame)."""
    w, d, h, t = width / 2, depth / 2, height, wall
    parts = [
        Part("box", (w, d, t / 2), (0, 0, t / 2)),  # bottom
        Part("box", (w, d, t / 2), (0, 0, h - t / 2)),  # top
        Part("box", (t / 2, d, h / 2), (-w + t / 2, 0, h / 2)),  # left
        Part("box", (t / 2, d, h / 2), (w - t / 2, 0, h / 2)),  # right
        Part("box", (w, t / 2, h / 2), (0, d - t / 2, h / 2)),  # back
    ]
    return SynthObject("cabinet", parts, rgba=(0.55, 0.38, 0.24, 1.0), mass_kg=5.0, joint="fixed")


def drawer(width=0.30, depth=0.30, height=0.16, wall=0.012) -> SynthObject:
    """Tray that slides out of the cabinet along −y, with a bar handle on its front."""
    iw = width / 2 - wall - 0.003  # inner half width of the cabinet minus clearance
    dd = depth / 2 - wall - 0.004
    hh = height - 2 * wall - 0.006
    t = 0.008
    z0 = wall + 0.002
    parts = [
        Part("box", (iw, dd, t / 2), (0, 0, z0 + t / 2)),  # tray bottom
        Part("box", (iw + 0.006, t, hh / 2 + 0.004), (0, -dd - t, z0 + hh / 2)),  # front panel
        Part("box", (iw, t / 2, 0.035), (0, dd - t / 2, z0 + 0.035)),  # back wall
        Part("box", (t / 2, dd, 0.035), (-iw + t / 2, 0, z0 + 0.035)),  # side walls
        Part("box", (t / 2, dd, 0.035), (iw - t / 2, 0, z0 + 0.035)),
        # handle: bar along x standing off the front panel, two posts
        Part("capsule", (0.0075, 0.055), (0, -dd - 2 * t - 0.040, z0 + hh / 2 + 0.01), euler_xyz=(0, np.pi / 2, 0)),
        Part("box", (0.006, 0.021, 0.006), (-0.055, -dd - 2 * t - 0.020, z0 + hh / 2 + 0.01)),
        Part("box", (0.006, 0.021, 0.006), (0.055, -dd - 2 * t - 0.020, z0 + hh / 2 + 0.01)),
    ]
    return SynthObject("drawer", parts, rgba=(0.80, 0.64, 0.44, 1.0), mass_kg=0.6, friction=0.5,
                       joint="slide", slide_axis=(0.0, -1.0, 0.0), slide_range_m=(0.0, 0.22),
                       slide_damping=6.0, slide_frictionloss=1.5, exclude=("cabinet",))


def cube(edge=0.05) -> SynthObject:
    return SynthObject("cube", [Part("box", (edge / 2,) * 3, (0, 0, edge / 2))],
                       rgba=(0.85, 0.15, 0.15, 1.0), mass_kg=0.08, friction=0.9)


def hammer(rng: np.random.Generator) -> SynthObject:
    """Handle along +x from the butt (origin at the handle axis at the butt end), head at +x."""
    L = 0.26 * rng.uniform(0.96, 1.04)
    parts = [
        Part("box", (L / 2, 0.0115, 0.0155), (L / 2, 0, 0)),  # oval-ish handle: no rolling
        Part("cylinder", (0.017, 0.050), (L + 0.012, 0, 0.0)),  # head, vertical: strikes downward
    ]
    return SynthObject("hammer", parts, rgba=(0.25, 0.25, 0.28, 1.0), mass_kg=0.35, friction=0.9)


def hammer_holder(length: float) -> SynthObject:
    """Two cradles that hold the handle 6 cm above the table; origin at the table surface."""
    parts = []
    for x in (0.04, length - 0.05):
        parts += [Part("box", (0.014, 0.035, 0.024), (x, 0, 0.024)),
                  Part("box", (0.014, 0.008, 0.016), (x, -0.027, 0.064)),
                  Part("box", (0.014, 0.008, 0.016), (x, 0.027, 0.064))]
    parts.append(Part("box", ((length - 0.04) / 2, 0.035, 0.006), ((length - 0.04) / 2, 0, 0.006)))
    return SynthObject("holder", parts, rgba=(0.35, 0.50, 0.30, 1.0), mass_kg=1.0, joint="fixed")


def nail_board() -> SynthObject:
    return SynthObject("board", [Part("box", (0.06, 0.05, 0.02), (0, 0, 0.02))],
                       rgba=(0.72, 0.58, 0.38, 1.0), mass_kg=0.5, joint="fixed")


def nail() -> SynthObject:
    """Nail standing in the board; slides down when struck (frictionloss holds it)."""
    parts = [Part("cylinder", (0.003, 0.030), (0, 0, 0.0)),
             Part("cylinder", (0.009, 0.002), (0, 0, 0.031))]
    return SynthObject("nail", parts, rgba=(0.75, 0.75, 0.78, 1.0), mass_kg=0.01,
                       joint="slide", slide_axis=(0, 0, -1.0), slide_range_m=(0.0, 0.025),
                       slide_damping=2.0, slide_frictionloss=0.8, exclude=("board",))


def water_bottle(rng: np.random.Generator) -> SynthObject:
    r = 0.032 * rng.uniform(0.95, 1.05)
    h = 0.16 * rng.uniform(0.95, 1.05)
    parts = [
        Part("cylinder", (r, h / 2), (0, 0, h / 2)),
        Part("cylinder", (0.55 * r, 0.015), (0, 0, h + 0.015)),
        Part("cylinder", (0.6 * r, 0.008), (0, 0, h + 0.036), collide=False),
    ]
    return SynthObject("bottle", parts, rgba=(0.25, 0.55, 0.90, 1.0), mass_kg=0.30, friction=0.9)


def flower_pot() -> SynthObject:
    profile = [(0.0, 0.0), (0.045, 0.0), (0.060, 0.10), (0.066, 0.10), (0.066, 0.112),
               (0.0, 0.112)]
    parts = [
        Part("cylinder", (0.055, 0.056), (0, 0, 0.056), visual=False),
        Part("cylinder", (0.06, 0.056), collide=False, mesh=_revolve(profile)),
        Part("cylinder", (0.004, 0.07), (0.015, 0.0, 0.18), euler_xyz=(0, 0.25, 0), collide=False),
        Part("sphere", (0.025,), (0.035, 0.0, 0.255), collide=False),
        Part("box", (0.03, 0.012, 0.003), (-0.005, 0.02, 0.15), euler_xyz=(0.3, 0.4, 0.5), collide=False),
    ]
    return SynthObject("pot", parts, rgba=(0.70, 0.35, 0.22, 1.0), mass_kg=1.0, joint="fixed")
