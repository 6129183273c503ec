"""Lens distortion: the one convention, and every computation with it (through OpenCV).

Convention, stated once for the whole project:

* ``radtan`` is OpenCV's radial-tangential (Brown–Conrady) model on **normalised**
  coordinates.  An undistorted normalised point ``(x, y) = (X/Z, Y/Z)`` with
  ``r² = x² + y²`` maps to ::

      x_d = x·(1 + k1·r² + k2·r⁴ + k3·r⁶) + 2·p1·x·y + p2·(r² + 2·x²)
      y_d = y·(1 + k1·r² + k2·r⁴ + k3·r⁶) + p1·(r² + 2·y²) + 2·p2·x·y

  and then to the pixel ``u = fx·x_d + cx``, ``v = fy·y_d + cy`` — exactly what
  ``cv2.projectPoints`` computes with ``distCoeffs = (k1, k2, p1, p2, k3)``.  Pixel centres
  sit at integer coordinates, as everywhere in the project (OpenCV maps coordinates and is
  agnostic about where a pixel's centre is, so its functions are used unchanged).
* The radial map ``r ↦ r·(1 + k1·r² + k2·r⁴ + k3·r⁶)`` increases only up to
  :func:`radial_limit`, the first zero of its derivative ``1 + 3k1·r² + 5k2·r⁴ + 7k3·r⁶``;
  beyond it the polynomial folds back, so a point far outside the field of view would land
  inside the image.  :func:`project_distorted` drops points beyond it, and a camera whose
  image reaches past it is rejected (:func:`check_monotonic`).
* Distorted → undistorted always goes through OpenCV: ``cv2.undistortPoints`` iterated to
  convergence for points (:func:`undistort`), ``cv2.initUndistortRectifyMap`` for images
  (:func:`undistort_map`).  There is no inverse of our own.

All functions are pure; shapes and units are in each docstring (pixels, normalised
coordinates = dimensionless tangents, metres for 3-D points).
"""

from __future__ import annotations

import functools
import math
from typing import TYPE_CHECKING

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from dstdata.errors import IntrinsicsError, ShapeError

if TYPE_CHECKING:  # annotations only: Intrinsics checks its lens here when it is built
    from dstdata.types import Distortion, Intrinsics

__all__ = [
    "check_monotonic",
    "cv_coeffs",
    "distort",
    "monotonic_radii",
    "project_distorted",
    "radial_limit",
    "undistort",
    "undistort_map",
]

#: ``cv2.undistortPoints`` runs 5 fixed iterations by default, which leaves pixels of error at
#: the corners of a strongly distorted lens (measured: 11.7 px at the corner of a 93° lens with
#: k1 = -0.3), and its fixed-point iteration converges slowly there (100 iterations: 0.014 px
#: left).  Iterate until the reprojection error is below 1e-12 px, at most 1000 times
#: (measured: 5e-12 px over a whole 1920×1280 image of that lens).
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 1000, 1e-12)


def cv_coeffs(d: Distortion) -> NDArray[np.float64]:
    """OpenCV's ``distCoeffs`` vector for ``d`` (``radtan``: ``k1, k2, p1, p2, k3``, which is
    also the storage order); an empty vector for ``none``."""
    if d.model in ("none", "radtan"):
        return np.asarray(d.coeffs, dtype=np.float64)
    raise IntrinsicsError(f"distortion model {d.model!r} has no OpenCV form here")


def _radial_coeffs(d: Distortion) -> tuple[float, float, float]:
    c = d.as_dict()
    return c.get("k1", 0.0), c.get("k2", 0.0), c.get("k3", 0.0)


def radial_limit(d: Distortion) -> float:
    """The undistorted normalised radius up to which the radial map keeps increasing: the
    smallest ``r > 0`` with ``1 + 3k1·r² + 5k2·r⁴ + 7k3·r⁶ = 0``, or ``inf`` if none.

    Barrel distortion ``k1 = -0.2`` alone stops increasing at ``r = 1/sqrt(0.6)``:

    >>> from dstdata.types import Distortion
    >>> round(radial_limit(Distortion("radtan", (-0.2, 0.0, 0.0, 0.0, 0.0))), 6)
    1.290994
    >>> radial_limit(Distortion("radtan", (0.1, 0.01, 0.0, 0.0, 0.0)))
    inf
    """
    k1, k2, k3 = _radial_coeffs(d)
    roots = np.roots([7.0 * k3, 5.0 * k2, 3.0 * k1, 1.0])  # in s = r², leading zeros dropped
    s = [float(z.real) for z in np.atleast_1d(roots) if abs(z.imag) < 1e-12 and z.real > 0]
    return math.sqrt(min(s)) if s else math.inf


def _radial(d: Distortion, r: float) -> float:
    k1, k2, k3 = _radial_coeffs(d)
    r2 = r * r
    return r * (1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2)


def monotonic_radii(
    d: Distortion, fx: float, fy: float, cx: float, cy: float, width: int, height: int
) -> tuple[float, float]:
    """``(corner, limit)``: the largest distorted normalised radius of the corners of a
    ``width × height`` image with pinhole part ``fx fy cx cy`` (px; the image spans
    ``[-0.5, W-0.5] × [-0.5, H-0.5]``), and the distorted radius at :func:`radial_limit`
    (``inf`` when the map never turns).  The radial map of ``d`` is monotonic over the whole
    image when ``corner < limit`` (tangential terms are not counted).  Plain numbers, so
    ``validate`` can check values that would not make an :class:`Intrinsics`.

    A 90° camera (corners at radius √2) with ``k1 = -0.2`` folds over inside its image:

    >>> from dstdata.types import Distortion
    >>> d = Distortion("radtan", (-0.2, 0.0, 0.0, 0.0, 0.0))
    >>> [round(v, 4) for v in monotonic_radii(d, 50.0, 50.0, 49.5, 49.5, 100, 100)]
    [1.4142, 0.8607]
    """
    xs = (np.array([-0.5, width - 0.5]) - cx) / fx
    ys = (np.array([-0.5, height - 0.5]) - cy) / fy
    corner = float(np.sqrt(np.max(xs**2) + np.max(ys**2)))
    r_lim = radial_limit(d)
    return corner, (math.inf if math.isinf(r_lim) else _radial(d, r_lim))


def check_monotonic(k: Intrinsics) -> None:
    """Raise :class:`IntrinsicsError` unless the radial map increases over the whole image
    (the image's corners lie inside the distorted radius where the map turns)."""
    corner, limit = monotonic_radii(k.distortion, k.fx, k.fy, k.cx, k.cy, k.width, k.height)
    if not corner < limit:
        raise IntrinsicsError(
            f"distortion {k.distortion.model} {k.distortion.as_dict()} folds over inside the "
            f"{k.width}x{k.height} image: its radial map stops increasing at distorted radius "
            f"{limit:.4g}, but the image corners reach {corner:.4g} (normalised); expected a "
            "lens model that is monotonic over the whole image (check the coefficients, their "
            "order k1 k2 p1 p2 k3, and that fx, fy are in pixels of this image)"
        )


def distort(d: Distortion, xy: ArrayLike) -> NDArray[np.float64]:
    """``(N, 2)`` undistorted normalised points → ``(N, 2)`` distorted normalised points
    (``cv2.projectPoints`` with an identity camera matrix).

    >>> from dstdata.types import Distortion
    >>> distort(Distortion("radtan", (0.1, 0.0, 0.0, 0.0, 0.0)), [[0.5, 0.0]]).round(6).tolist()
    [[0.5125, 0.0]]
    """
    q = np.asarray(xy, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 2:
        raise ShapeError(f"points have shape {q.shape}, expected (N, 2)", actual=q.shape)
    if q.shape[0] == 0 or d.is_identity:
        return q.copy()
    obj = np.concatenate([q, np.ones((len(q), 1))], axis=1).reshape(-1, 1, 3)
    zero = np.zeros(3)
    out, _ = cv2.projectPoints(obj, zero, zero, np.eye(3), cv_coeffs(d))
    return np.asarray(out, dtype=np.float64).reshape(-1, 2)


def project_distorted(k: Intrinsics, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(N, 3)`` camera-frame points (metres) → ``(N, 2)`` pixels through the lens model;
    NaN for points with ``z ≤ 0`` and for points whose undistorted normalised radius is at or
    beyond :func:`radial_limit` (the polynomial would fold them back into the image)."""
    p = np.asarray(points_cam, dtype=np.float64)
    z = p[:, 2]
    uv = np.full((len(p), 2), np.nan)
    front = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = p[front, :2] / z[front, None]
    ok = np.sum(xy**2, axis=1) < radial_limit(k.distortion) ** 2
    idx = np.flatnonzero(front)[ok]
    xd = distort(k.distortion, xy[ok])
    uv[idx, 0] = k.fx * xd[:, 0] + k.cx
    uv[idx, 1] = k.fy * xd[:, 1] + k.cy
    return uv


def undistort(k: Intrinsics, uv: ArrayLike) -> NDArray[np.float64]:
    """``(N, 2)`` pixels of the distorted image ``k`` → ``(N, 2)`` undistorted normalised
    coordinates ``(X/Z, Y/Z)`` (``cv2.undistortPoints`` iterated to convergence).  Pixels
    whose distorted radius lies beyond the turning point of the radial map have no inverse:
    NaN.  A pinhole ``k`` gives ``((u - cx)/fx, (v - cy)/fy)``."""
    q = np.asarray(uv, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 2:
        raise ShapeError(f"pixels have shape {q.shape}, expected (N, 2)", actual=q.shape)
    xd = (q[:, 0] - k.cx) / k.fx
    yd = (q[:, 1] - k.cy) / k.fy
    if k.is_pinhole or q.shape[0] == 0:
        return np.stack([xd, yd], axis=1)
    d = k.distortion
    out = np.full(q.shape, np.nan)
    r_lim = radial_limit(d)
    rho_lim = math.inf if math.isinf(r_lim) else _radial(d, r_lim)
    ok = np.isfinite(xd) & np.isfinite(yd) & (xd**2 + yd**2 < rho_lim**2)
    if ok.any():
        src = q[ok].reshape(-1, 1, 2)
        iterate = getattr(cv2, "undistortPointsIter", None)  # OpenCV 4.x spells it so
        if iterate is not None:
            n = iterate(src, k.matrix(), cv_coeffs(d), None, None, _CRITERIA)
        else:
            n = cv2.undistortPoints(src, k.matrix(), cv_coeffs(d), criteria=_CRITERIA)
        out[ok] = np.asarray(n, dtype=np.float64).reshape(-1, 2)
    return out


@functools.lru_cache(maxsize=8)
def undistort_map(
    src: Intrinsics, dst: Intrinsics
) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_]]:
    """For every pixel centre of the pinhole camera ``dst`` (its K; its distortion is
    ignored), the position in ``src``'s distorted image of the same ray:
    ``(map_x, map_y, inside)``, each ``(dst.height, dst.width)``.  ``map_x, map_y`` float32
    pixels of ``src`` (what ``cv2.remap`` takes), from ``cv2.initUndistortRectifyMap(K_src,
    D_src, I, K_dst)``; ``inside`` is False where the ray lies at or beyond the turning point
    of ``src``'s radial map (its map value is meaningless there).  The frames of a domain
    share their camera, so the last few maps are kept (read-only arrays)."""
    size = (dst.width, dst.height)
    map_x, map_y = cv2.initUndistortRectifyMap(
        src.matrix(), cv_coeffs(src.distortion), np.eye(3), dst.matrix(), size, cv2.CV_32FC1
    )
    xs = (np.arange(dst.width, dtype=np.float64) - dst.cx) / dst.fx
    ys = (np.arange(dst.height, dtype=np.float64) - dst.cy) / dst.fy
    inside = xs[None, :] ** 2 + ys[:, None] ** 2 < radial_limit(src.distortion) ** 2
    out = (np.asarray(map_x, np.float32), np.asarray(map_y, np.float32), inside)
    for a in out:
        a.setflags(write=False)
    return out
