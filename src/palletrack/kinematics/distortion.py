"""Brown–Conrady lens distortion in OpenCV's rational form, and its inversion.

Coordinates are normalised image coordinates (``x = X / Z``, ``y = Y / Z`` in the optical
frame C); pixels are ``u = fx * xd + cx``, ``v = fy * yd + cy``. The coefficients ``k`` are
in OpenCV's order ``(k1, k2, p1, p2, k3, k4, k5, k6)`` (:func:`coefficients` turns a ROS
``CameraInfo``'s ``plumb_bob`` or ``rational_polynomial`` ``d`` into them):

    r2 = x^2 + y^2
    radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
    xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
    yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y

Two inverses, both vectorised over arrays of points:

- :func:`undistort_fixed_point`: OpenCV's fixed point ``x = (xd - dx) / radial`` (what
  ``cv2.undistortPoints`` does); no convergence check.
- :func:`undistort_newton`: Newton's method with the model's Jacobian; returns the
  remaining error, so that a caller can reject the points where it did not converge.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DISTORTION_MODELS", "coefficients", "radial_tangential", "distort", "undistort_fixed_point", "undistort_newton"]

#: The ROS ``CameraInfo.distortion_model`` names this model covers.
DISTORTION_MODELS = ("plumb_bob", "rational_polynomial")

Coefficients = tuple[float, float, float, float, float, float, float, float]


def coefficients(model: str, d: tuple[float, ...]) -> Coefficients:
    """``(k1, k2, p1, p2, k3, k4, k5, k6)`` of a ROS distortion vector ``d`` (missing
    entries 0; ``plumb_bob``: k1 k2 p1 p2 k3, so k4..k6 = 0). The model name is not checked."""
    k = list(d) + [0.0] * (8 - len(d))
    if model == "plumb_bob":
        k[5:8] = [0.0, 0.0, 0.0]
    return tuple(k[:8])


def _terms(x, y, k: Coefficients):
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    r2 = x * x + y * y
    a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return r2, a, b, dx, dy


def radial_tangential(x, y, k: Coefficients):
    """The model's parts at undistorted ``(x, y)``: ``(radial, dx, dy)``, so that
    ``xd = x * radial + dx`` and ``yd = y * radial + dy``."""
    _, a, b, dx, dy = _terms(x, y, k)
    return a / b, dx, dy


def distort(x, y, k: Coefficients):
    """Undistorted normalised coordinates ``(x, y)`` to distorted ``(xd, yd)``."""
    radial, dx, dy = radial_tangential(x, y, k)
    return x * radial + dx, y * radial + dy


def _distort_with_jacobian(x, y, k: Coefficients):
    """``(xd, yd)`` and the Jacobian's entries ``d(xd, yd) / d(x, y)``: ``jxx, jxy, jyy``
    (it is symmetric)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = k
    r2, a, b, dx, dy = _terms(x, y, k)
    R = a / b
    dR = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) * b - a * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) / (b * b)  # dR/dr2
    jxx = R + 2 * x * x * dR + 2 * p1 * y + 6 * p2 * x
    jxy = 2 * x * y * dR + 2 * p1 * x + 2 * p2 * y
    jyy = R + 2 * y * y * dR + 6 * p1 * y + 2 * p2 * x
    return x * R + dx, y * R + dy, jxx, jxy, jyy


def undistort_fixed_point(xd, yd, k: Coefficients, iterations: int = 100):
    """The inverse of :func:`distort` by OpenCV's fixed point ``x = (xd - dx) / radial``,
    started at ``(xd, yd)``: undistorted ``(x, y)`` (not checked for convergence)."""
    x, y = xd.copy(), yd.copy()
    for _ in range(iterations):
        radial, dx, dy = radial_tangential(x, y, k)
        x, y = (xd - dx) / radial, (yd - dy) / radial
    return x, y


def undistort_newton(xd, yd, k: Coefficients, iterations: int = 30):
    """The inverse of :func:`distort` by Newton's method started at ``(xd, yd)``:
    undistorted ``(x, y)`` and the error left, ``distort(x, y) - (xd, yd)`` (``ex, ey``,
    normalised; NaN or large where it did not converge). Floating-point warnings are
    silenced."""
    x, y = xd.copy(), yd.copy()
    with np.errstate(all="ignore"):
        for _ in range(iterations):
            xd_i, yd_i, jxx, jxy, jyy = _distort_with_jacobian(x, y, k)
            ex, ey = xd_i - xd, yd_i - yd
            det = jxx * jyy - jxy * jxy
            x -= (jyy * ex - jxy * ey) / det
            y -= (jxx * ey - jxy * ex) / det
        xd_i, yd_i = distort(x, y, k)
        return x, y, xd_i - xd, yd_i - yd
