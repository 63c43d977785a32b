"""Synthetic scene geometry: a two-way double-faced pallet, its load and a support plane.

Everything that moves with the pallet is given in the **pallet frame** (origin at the centre
of the top surface, x along the tines away from the truck, y left, z up), as axis-aligned
boxes ``[lo, hi]`` and spheres. Planes (the ground, the surface a pallet rests on) are given
in frame ``o``. Metres and radians.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..kinematics import se3

__all__ = [
    "LOADS",
    "Plane",
    "SceneModel",
    "pallet_model",
    "ground_plane",
    "support_plane",
    "displaced_pallet_pose",
]

LOADS = ("none", "carton", "irregular")


@dataclass(frozen=True)
class Plane:
    """An infinite plane ``normal . (p - point) = 0`` in frame ``o``."""

    point_o: np.ndarray
    normal_o: np.ndarray

    def __post_init__(self) -> None:
        p = np.asarray(self.point_o, dtype=np.float64).reshape(3)
        n = np.asarray(self.normal_o, dtype=np.float64).reshape(3)
        norm = np.linalg.norm(n)
        if not np.all(np.isfinite(p)) or not np.isfinite(norm) or norm < 1e-9:
            raise ValueError("Plane: point and normal must be finite, normal non-zero")
        object.__setattr__(self, "point_o", p)
        object.__setattr__(self, "normal_o", n / norm)


@dataclass(frozen=True)
class SceneModel:
    """Primitives rigidly attached to the pallet, in the pallet frame.

    ``box_lo``/``box_hi``: (K, 3) corners of axis-aligned boxes; ``sphere_centres`` (S, 3)
    and ``sphere_radii`` (S,). ``names`` labels the boxes (for debugging and tests).
    """

    box_lo: np.ndarray
    box_hi: np.ndarray
    sphere_centres: np.ndarray
    sphere_radii: np.ndarray
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        lo = np.asarray(self.box_lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(self.box_hi, dtype=np.float64).reshape(-1, 3)
        c = np.asarray(self.sphere_centres, dtype=np.float64).reshape(-1, 3)
        r = np.asarray(self.sphere_radii, dtype=np.float64).reshape(-1)
        if lo.shape != hi.shape or np.any(hi <= lo):
            raise ValueError("SceneModel: every box needs hi > lo on all axes")
        if c.shape[0] != r.shape[0] or np.any(r <= 0):
            raise ValueError("SceneModel: one positive radius per sphere centre")
        if len(self.names) != lo.shape[0]:
            raise ValueError("SceneModel: one name per box")
        for name, value in (("box_lo", lo), ("box_hi", hi), ("sphere_centres", c), ("sphere_radii", r)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of all primitives in the pallet frame."""
        los = [self.box_lo]
        his = [self.box_hi]
        if len(self.sphere_radii):
            los.append(self.sphere_centres - self.sphere_radii[:, None])
            his.append(self.sphere_centres + self.sphere_radii[:, None])
        return np.min(np.vstack(los), axis=0), np.max(np.vstack(his), axis=0)


def _board_layout(total: float, widths: list[float]) -> list[tuple[float, float]]:
    """Boards of the given widths spread over ``[-total/2, total/2]`` with equal gaps."""
    gap = (total - sum(widths)) / (len(widths) - 1)
    if gap < 0:
        raise ValueError("boards wider than the pallet")
    out = []
    x = -total / 2.0
    for w in widths:
        out.append((x, x + w))
        x += w + gap
    return out


def pallet_model(
    length: float,
    width: float,
    height: float,
    deck_thickness: float,
    load: str = "carton",
    supports: str = "stringers",
) -> SceneModel:
    """A double-faced pallet (deck boards across the tines, along y) and a load.

    Parameters
    ----------
    length, width, height, deck_thickness : float
        Pallet size (m); ``length`` runs along the tines (x).
    load : {"none", "carton", "irregular"}
        ``"carton"``: a two-carton stack; ``"irregular"``: cartons of several sizes and
        spheres (sacks, drums), so the load has curved and oblique surfaces.
    supports : {"stringers", "blocks"}
        Between the decks: three stringers along x (two-way, like JIS T11), or nine blocks
        in a 3x3 grid (four-way, like EPAL).
    """
    if load not in LOADS:
        raise ValueError(f"load must be one of {LOADS}, got {load!r}")
    if supports not in ("stringers", "blocks"):
        raise ValueError(f"supports must be 'stringers' or 'blocks', got {supports!r}")
    t = deck_thickness
    lo: list[list[float]] = []
    hi: list[list[float]] = []
    names: list[str] = []

    def add(name, x0, x1, y0, y1, z0, z1):
        lo.append([x0, y0, z0])
        hi.append([x1, y1, z1])
        names.append(name)

    # Top deck: 7 boards across the tines (edge boards wider), top surface at z = 0.
    top_widths = [0.14, 0.10, 0.10, 0.10, 0.10, 0.10, 0.14]
    scale = length / 1.10
    for i, (x0, x1) in enumerate(_board_layout(length, [w * scale for w in top_widths])):
        add(f"top_board_{i}", x0, x1, -width / 2, width / 2, -t, 0.0)
    # Between the decks (the fork openings lie between the supports).
    s_w = 0.10 * width / 1.10
    ys = (-(width - s_w) / 2, 0.0, (width - s_w) / 2)
    if supports == "stringers":
        for i, yc in enumerate(ys):
            add(f"stringer_{i}", -length / 2, length / 2, yc - s_w / 2, yc + s_w / 2, -(height - t), -t)
    else:
        b_l = 0.14 * length / 1.10
        for i, yc in enumerate(ys):
            for j, xc in enumerate((-(length - b_l) / 2, 0.0, (length - b_l) / 2)):
                add(f"block_{i}{j}", xc - b_l / 2, xc + b_l / 2, yc - s_w / 2, yc + s_w / 2, -(height - t), -t)
    # Bottom deck: three boards across the tines.
    for i, (x0, x1) in enumerate(_board_layout(length, [0.14 * scale] * 3)):
        add(f"bottom_board_{i}", x0, x1, -width / 2, width / 2, -height, -(height - t))

    centres: list[list[float]] = []
    radii: list[float] = []
    if load == "carton":
        add("carton_0", -0.28 * length, 0.42 * length, -0.40 * width, 0.40 * width, 0.0, 0.45)
        add("carton_1", -0.15 * length, 0.30 * length, -0.30 * width, 0.15 * width, 0.45, 0.75)
    elif load == "irregular":
        add("carton_0", -0.46 * length, 0.05 * length, -0.45 * width, 0.05 * width, 0.0, 0.40)
        add("carton_1", 0.08 * length, 0.44 * length, -0.40 * width, 0.30 * width, 0.0, 0.28)
        add("carton_2", -0.40 * length, -0.05 * length, -0.40 * width, -0.02 * width, 0.40, 0.62)
        centres += [
            [-0.25 * length, 0.28 * width, 0.16],
            [0.05 * length, 0.32 * width, 0.15],
            [0.28 * length, 0.15 * width, 0.40],
            [-0.30 * length, 0.25 * width, 0.45],
        ]
        radii += [0.16, 0.15, 0.12, 0.14]
    return SceneModel(np.array(lo), np.array(hi), np.array(centres).reshape(-1, 3), np.array(radii), tuple(names))


def ground_plane(z: float = 0.0) -> Plane:
    """The level ground of frame ``o`` at height ``z``."""
    return Plane(np.array([0.0, 0.0, z]), np.array([0.0, 0.0, 1.0]))


def support_plane(T_o_pallet: np.ndarray, pallet_height: float, gap: float = 1e-4) -> Plane:
    """The surface a pallet at ``T_o_pallet`` rests on (its underside, ``gap`` lower)."""
    n = T_o_pallet[:3, 2]
    p = T_o_pallet[:3, 3] - (pallet_height + gap) * n
    return Plane(p, n)


def displaced_pallet_pose(
    T_o_pallet_carried: np.ndarray,
    relative_pitch: float = 0.0,
    height_offset: float = 0.0,
    pivot_x: float = 0.0,
    relative_roll: float = 0.0,
    pivot_z: float = 0.0,
) -> np.ndarray:
    """Ground truth: the pallet moved off the pose the fork would carry it at.

    Rotates the carried pallet by ``rot_y(relative_pitch) @ rot_x(relative_roll)`` about the
    line along y through ``(pivot_x, 0, pivot_z)`` of its own frame (a pallet tipping over
    its far bottom edge has ``pivot_x = length/2, pivot_z = -height``), then lifts it by ``height_offset`` along z of ``o``.
    The pitch of the result relative to the fork is exactly ``relative_pitch``; its rise in
    z is ``height_offset`` plus whatever the pivot adds (zero for ``pivot_x = 0``).
    """
    T_pallet_pivot = se3.translation(pivot_x, 0.0, pivot_z)
    T_rot = T_pallet_pivot @ se3.rot_y(relative_pitch) @ se3.rot_x(relative_roll) @ se3.invert(T_pallet_pivot)
    return se3.translation(0.0, 0.0, height_offset) @ T_o_pallet_carried @ T_rot
