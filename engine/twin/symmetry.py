"""Rotational symmetry of a rigid object, and rotation errors modulo it.

An object whose mesh looks the same after a body-frame rotation Q cannot be told from its
rotated copy in a video, and in physics it is the same object: a pose estimate R·Q is as
right as R. Every rotation error that judges an object pose (the solver's objective, the
truth-scored replay, the twin's quality measure) is therefore the least angle over the
object's symmetry group. Labels (body frame of the mesh):

=========  ==========================================================================
``none``   no symmetry: the geodesic angle
``z``      a body of revolution about z (bottles): only the z axes are compared (its spin
           is unobservable)
``z4``     quarter turns about z (square boxes)
``x2``     a half turn about x (the hammer: handle along x, head a vertical cylinder)
``y2``     a half turn about y
``z2``     a half turn about z
``d2``     half turns about all three axes (a box of three different edges)
=========  ==========================================================================

:func:`detect_symmetry` finds the label of a mesh; :func:`group_matrices` /
:func:`group_quats` give the finite groups' elements (the identity first), from which the
matrix form (:func:`rotation_angle_sym`) and the objective's quaternion form compute the
error.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

LABELS = ("none", "z", "z4", "x2", "y2", "z2", "d2")

#: finite groups: (axis, angle in quarter turns) of each non-identity element
_ELEMENTS: dict[str, tuple[tuple[str, int], ...]] = {
    "none": (), "z4": (("z", 1), ("z", 2), ("z", 3)), "x2": (("x", 2),),
    "y2": (("y", 2),), "z2": (("z", 2),), "d2": (("x", 2), ("y", 2), ("z", 2)),
}


def _check(label: str) -> None:
    if label not in LABELS:
        raise ValueError(f"unknown symmetry {label!r}; expected one of {', '.join(LABELS)}")


def group_matrices(label: str) -> list[np.ndarray]:
    """The rotation matrices [3,3] of a finite symmetry group, the identity first (``z``,
    continuous, has none: compare z axes instead)."""
    _check(label)
    if label == "z":
        raise ValueError("symmetry 'z' is continuous: compare the z axes")
    return [np.eye(3)] + [Rotation.from_euler(ax, k * np.pi / 2).as_matrix()
                          for ax, k in _ELEMENTS[label]]


def group_quats(label: str) -> list[np.ndarray]:
    """The same elements as unit quaternions (w, x, y, z), the identity first."""
    _check(label)
    if label == "z":
        raise ValueError("symmetry 'z' is continuous: compare the z axes")
    out = [np.array([1.0, 0.0, 0.0, 0.0])]
    for ax, k in _ELEMENTS[label]:
        h = k * np.pi / 4  # half of the k quarter turns
        q = np.zeros(4)
        q[0], q["xyz".index(ax) + 1] = np.cos(h), np.sin(h)
        out.append(q)
    return out


def rotation_angle_sym(R_a: np.ndarray, R_b: np.ndarray, label: str = "none") -> np.ndarray:
    """Angle (rad) between rotation matrices [...,3,3] modulo the symmetry ``label`` of
    the object: ``z`` the angle between the z axes, else the least geodesic angle
    arccos((tr((R_a·Q)ᵀ R_b) − 1)/2) over the group's elements Q."""
    _check(label)
    if label == "z":
        c = np.sum(R_a[..., :, 2] * R_b[..., :, 2], axis=-1)
        return np.arccos(np.clip(c, -1.0, 1.0))

    def geodesic(A: np.ndarray) -> np.ndarray:
        tr = np.einsum("...ji,...ji->...", A, R_b)  # tr(Aᵀ R_b)
        return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
    out = geodesic(R_a)
    for Q in group_matrices(label)[1:]:
        out = np.minimum(out, geodesic(R_a @ Q))
    return out


def detect_symmetry(mesh: trimesh.Trimesh, tol_frac: float = 0.01) -> str:
    """The symmetry label of ``mesh`` (its own frame): invariant when the mean distance of
    2,000 surface samples, rotated, to the nearest unrotated sample is below ``tol_frac``
    of the mesh's diagonal. ``z`` when invariant under 30°/45°/100° about z; ``z4`` under
    quarter turns about z; else the half turns it is invariant under (``x2`` / ``y2`` /
    ``z2``; two or three of them: ``d2``); else ``none``."""
    pts, _ = trimesh.sample.sample_surface(mesh, 2000, seed=1)
    tree = cKDTree(pts)
    tol = tol_frac * float(np.linalg.norm(mesh.extents))

    def inv(axis: str, deg: float) -> bool:
        R = Rotation.from_euler(axis, deg, degrees=True).as_matrix()
        return float(np.mean(tree.query(pts @ R.T)[0])) < tol

    if all(inv("z", a) for a in (30, 45, 100)):
        return "z"
    if inv("z", 90) and inv("z", 180):
        return "z4"
    halves = [ax for ax in "xyz" if inv(ax, 180)]
    if len(halves) >= 2:
        return "d2"
    return f"{halves[0]}2" if halves else "none"
