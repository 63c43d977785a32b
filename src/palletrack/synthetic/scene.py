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
    "load_model",
    "ground_plane",
    "support_plane",
    "displaced_pallet_pose",
]

LOADS = ("none", "carton", "irregular")  # the test and study loads; "box" (any height) besides


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . (p - point) = 0`` in frame ``o``: infinite, or with an edge
    (``x_min_o``: only where x in ``o`` >= this, e.g. a truck bed's edge, so that a sensor
    low on the chassis can see a pallet held over it)."""

    point_o: np.ndarray
    normal_o: np.ndarray
    x_min_o: float = -np.inf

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

    def combined(self, other: "SceneModel") -> "SceneModel":
        """Both models' primitives in one (same frame)."""
        return SceneModel(
            np.vstack([self.box_lo, other.box_lo]),
            np.vstack([self.box_hi, other.box_hi]),
            np.vstack([self.sphere_centres, other.sphere_centres]),
            np.concatenate([self.sphere_radii, other.sphere_radii]),
            self.names + other.names,
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of all primitives in the pallet frame."""
        los = [self.box_lo]
        his = [self.box_hi]
        if len(self.sphere_radii):
            los.append(self.sphere_centres - self.sphere_radii[:, None])
            his.append(self.sphere_centres + self.sphere_radii[:, None])
        return np.min(np.vstack(los), axis=0), np.max(np.vstack(his), axis=0)


class _Primitives:
    """Collects named axis-aligned boxes and spheres into a :class:`SceneModel`."""

    def __init__(self) -> None:
        self.lo: list[list[float]] = []
        self.hi: list[list[float]] = []
        self.names: list[str] = []
        self.centres: list[list[float]] = []
        self.radii: list[float] = []

    def box(self, name: str, x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> None:
        self.lo.append([x0, y0, z0])
        self.hi.append([x1, y1, z1])
        self.names.append(name)

    def sphere(self, centre: list[float], radius: float) -> None:
        self.centres.append(centre)
        self.radii.append(radius)

    def model(self) -> SceneModel:
        return SceneModel(
            np.array(self.lo).reshape(-1, 3),
            np.array(self.hi).reshape(-1, 3),
            np.array(self.centres).reshape(-1, 3),
            np.array(self.radii),
            tuple(self.names),
        )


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
    load_size: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> SceneModel:
    """A double-faced pallet (deck boards across the tines, along y) and a load.

    Parameters
    ----------
    length, width, height, deck_thickness : float
        Pallet size (m); ``length`` runs along the tines (x).
    load : {"none", "carton", "irregular", "box"}
        ``"carton"``: a two-carton stack; ``"irregular"``: cartons of several sizes and
        spheres (sacks, drums), so the load has curved and oblique surfaces; ``"box"``: one
        box of ``load_size`` (length, width, height in m) centred on the deck (tall loads).
    supports : {"stringers", "blocks"}
        Between the decks: three stringers along x (two-way, like JIS T11), or nine blocks
        in a 3x3 grid (four-way, like EPAL).
    """
    if supports not in ("stringers", "blocks"):
        raise ValueError(f"supports must be 'stringers' or 'blocks', got {supports!r}")
    t = deck_thickness
    parts = _Primitives()
    add = parts.box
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

    return parts.model().combined(load_model(length, width, load, load_size))


def load_model(length: float, width: float, load: str = "carton", load_size: tuple[float, float, float] = (1.0, 1.0, 1.0)) -> SceneModel:
    """The load alone, in the pallet frame (see :func:`pallet_model`); ``"none"`` is empty.
    Render it as a body of its own to move it on the pallet."""
    if load not in LOADS + ("box",):
        raise ValueError(f"load must be one of {LOADS + ('box',)}, got {load!r}")
    parts = _Primitives()
    add = parts.box
    if load == "carton":
        add("carton_0", -0.28 * length, 0.42 * length, -0.40 * width, 0.40 * width, 0.0, 0.45)
        add("carton_1", -0.15 * length, 0.30 * length, -0.30 * width, 0.15 * width, 0.45, 0.75)
    elif load == "box":
        bl, bw, bh = load_size
        add("box", -bl / 2, bl / 2, -bw / 2, bw / 2, 0.0, bh)
    elif load == "irregular":
        add("carton_0", -0.46 * length, 0.05 * length, -0.45 * width, 0.05 * width, 0.0, 0.40)
        add("carton_1", 0.08 * length, 0.44 * length, -0.40 * width, 0.30 * width, 0.0, 0.28)
        add("carton_2", -0.40 * length, -0.05 * length, -0.40 * width, -0.02 * width, 0.40, 0.62)
        parts.sphere([-0.25 * length, 0.28 * width, 0.16], 0.16)
        parts.sphere([0.05 * length, 0.32 * width, 0.15], 0.15)
        parts.sphere([0.28 * length, 0.15 * width, 0.40], 0.12)
        parts.sphere([-0.30 * length, 0.25 * width, 0.45], 0.14)
    return parts.model()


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
