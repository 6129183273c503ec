"""Camera maths: pure functions, no I/O (the lens model lives in :mod:`dstdata.lens`).

Conventions, stated once for the whole project:

* intrinsics are in pixels of the stored image; **pixel centres sit at integer
  coordinates**, so an image ``W × H`` covers ``[-0.5, W-0.5] × [-0.5, H-0.5]``;
* resizing an image from ``W`` to ``W'`` scales by ``s = W'/W`` per axis and maps a pixel
  coordinate ``u`` to ``s·(u + 0.5) − 0.5``; hence ``f' = s·f`` and ``c' = s·(c + 0.5) − 0.5``;
* cropping at top-left pixel ``(x0, y0)`` shifts ``c' = c − x0``;
* depth is z-depth along the optical axis in metres (not ray length);
* camera frame is OpenCV's: x right, y down, z forward.

The two scalar formulas :func:`fov_deg` and :func:`focal_from_fov` are defined in
:mod:`dstdata.types` (``Intrinsics.fov_x_deg`` and ``Intrinsics.from_fov`` use them; the
types import nothing of the camera maths) and are part of this module's API.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dstdata.errors import ShapeError, UsageError
from dstdata.types import Intrinsics, focal_from_fov, fov_deg

__all__ = [
    "ASPECT_TOLERANCE",
    "affine_between",
    "apply_affine",
    "aspect_conflict",
    "backproject",
    "check_aspect",
    "check_principal_point",
    "crop_intrinsics",
    "equal_fov_crop_size",
    "focal_from_fov",
    "fov_deg",
    "invert_affine",
    "project",
    "resize_intrinsics",
]


#: A size whose aspect ratio differs from its reference's by more than this factor (pixels
#: stretched by more than 25 %), or whose orientation (landscape / portrait) is the other one,
#: is taken for a mistake (a size written H×W where W×H is meant) unless forced.  The paper's
#: own canvases stay well inside it (nuScenes 1600×900 on 800×488: 8 %).
ASPECT_TOLERANCE = 1.25


def _orientation(width: int, height: int) -> str:
    return "landscape" if width > height else "portrait" if height > width else "square"


def aspect_conflict(width: int, height: int, ref_width: int, ref_height: int) -> str | None:
    """Why an image ``width × height`` cannot stand for a camera of ``ref_width ×
    ref_height`` pixels (None when it can): the other orientation, or an aspect ratio more
    than :data:`ASPECT_TOLERANCE` away.

    >>> aspect_conflict(1024, 320, 1242, 375) is None
    True
    >>> aspect_conflict(320, 1024, 1242, 375)
    'portrait (aspect 0.31) where the reference is landscape (aspect 3.31)'
    """
    a, ref = width / height, ref_width / ref_height
    o, ro = _orientation(width, height), _orientation(ref_width, ref_height)
    flipped = {o, ro} == {"landscape", "portrait"}
    if not flipped and max(a / ref, ref / a) <= ASPECT_TOLERANCE:
        return None
    return f"{o} (aspect {a:.2f}) where the reference is {ro} (aspect {ref:.2f})"


def check_aspect(size: tuple[int, int], reference: tuple[int, int], *, what: str,
                 reference_what: str, force: bool = False,
                 force_flag: str | None = "--force-aspect") -> None:
    """:class:`UsageError` when ``size`` ``(W, H)`` contradicts the aspect of ``reference``
    ``(W, H)`` (:func:`aspect_conflict`), unless ``force``.  The message names ``what`` (the
    option or key that gave the size), the reference, the W×H convention, the swapped size
    when that one fits, and ``force_flag`` (None: there is no override)."""
    (w, h), (rw, rh) = size, reference
    why = None if force else aspect_conflict(w, h, rw, rh)
    if why is None:
        return
    swap = f"; did you mean {h}x{w}?" if aspect_conflict(h, w, rw, rh) is None else ""
    raise UsageError(
        f"{what} {w}x{h} is {why.replace('the reference', f'{reference_what} {rw}x{rh}')}: "
        f"sizes are WxH, width first (docs/cli.md){swap}"
        + (f" (to stretch the pixels on purpose: {force_flag})" if force_flag else ""))


def check_principal_point(size: tuple[int, int], cx: float, cy: float, *, what: str,
                          force: bool = False) -> None:
    """:class:`UsageError` (unless ``force``) when the principal point ``(cx, cy)`` sits
    far nearer the centre of the image with ``size`` ``(W, H)`` swapped than of ``size``
    itself (less than half the distance): a size written H×W where W×H is meant, for an
    explicit camera that has no other camera to be checked against."""
    w, h = size
    off = abs(cx - (w - 1) / 2) + abs(cy - (h - 1) / 2)
    swapped = abs(cx - (h - 1) / 2) + abs(cy - (w - 1) / 2)
    if force or w == h or not 2 * swapped < off:
        return
    raise UsageError(
        f"{what} {w}x{h} puts the principal point ({cx:g}, {cy:g}) {off:.1f} px from the "
        f"image centre, but only {swapped:.1f} px from the centre of {h}x{w}: sizes are WxH, "
        f"width first (docs/cli.md); did you mean {h}x{w}? (to keep it: --force-aspect)")


def resize_intrinsics(k: Intrinsics, width: int, height: int) -> Intrinsics:
    """Intrinsics of ``k``'s image resized to ``width × height`` (each axis scaled separately).

    >>> k = Intrinsics(100, 100, 49.5, 24.5, 100, 50)
    >>> resize_intrinsics(k, 200, 100)
    Intrinsics(fx=200.0, fy=200.0, cx=99.5, cy=49.5, width=200, height=100)
    """
    sx, sy = width / k.width, height / k.height
    return Intrinsics(
        fx=k.fx * sx,
        fy=k.fy * sy,
        cx=sx * (k.cx + 0.5) - 0.5,
        cy=sy * (k.cy + 0.5) - 0.5,
        width=width,
        height=height,
        distortion=k.distortion,  # coefficients act on normalised coordinates: unchanged
    )


def crop_intrinsics(k: Intrinsics, x0: int, y0: int, width: int, height: int) -> Intrinsics:
    """Intrinsics of the ``width × height`` window whose top-left pixel is ``(x0, y0)``.

    The window may extend past the image (padding); only its size must be positive.

    >>> crop_intrinsics(Intrinsics(100, 100, 49.5, 24.5, 100, 50), 10, 5, 80, 40)
    Intrinsics(fx=100.0, fy=100.0, cx=39.5, cy=19.5, width=80, height=40)
    """
    return Intrinsics(k.fx, k.fy, k.cx - x0, k.cy - y0, width, height, k.distortion)


def project(
    k: Intrinsics, points_cam: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Project ``(N, 3)`` camera-frame points (metres) to pixels.

    Returns ``(uv, z)``: ``uv`` ``(N, 2)`` sub-pixel coordinates and ``z`` ``(N,)`` depths.
    Points with ``z ≤ 0`` get ``uv = NaN``.  Through a distorted camera the normalised point
    goes through the lens model first (:func:`dstdata.lens.distort`), and points beyond the
    radius where the radial map stops increasing get ``uv = NaN`` too: a polynomial lens model
    would fold them back into the image.

    A point on the optical axis lands on the principal point; one 1 m right at 10 m lands
    ``fx/10`` px to its right:

    >>> k = Intrinsics(100, 100, 49.5, 24.5, 100, 50)
    >>> uv, z = project(k, [[0.0, 0.0, 5.0], [1.0, 0.0, 10.0], [0.0, 0.0, -1.0]])
    >>> uv.tolist()[:2], z.tolist()
    ([[49.5, 24.5], [59.5, 24.5]], [5.0, 10.0, -1.0])
    >>> bool(np.isnan(uv[2]).all())
    True
    """
    p = np.asarray(points_cam, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ShapeError(f"points have shape {p.shape}, expected (N, 3)", actual=p.shape)
    z = p[:, 2]
    if not k.is_pinhole:
        from dstdata.lens import project_distorted

        return project_distorted(k, p), z
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k.fx * p[:, 0] / z + k.cx
        v = k.fy * p[:, 1] / z + k.cy
    uv = np.stack([u, v], axis=1)
    uv[z <= 0] = np.nan
    return uv, z


def backproject(k: Intrinsics, uv: ArrayLike, depth: ArrayLike) -> NDArray[np.float64]:
    """Lift ``(N, 2)`` pixel coordinates with z-depths ``(N,)`` (metres) to ``(N, 3)`` points.

    The inverse of :func:`project` (depth is z, not ray length); a distorted camera's pixels
    are undistorted first with OpenCV (:func:`dstdata.lens.undistort`):

    >>> k = Intrinsics(100, 100, 49.5, 24.5, 100, 50)
    >>> backproject(k, [[59.5, 24.5], [49.5, 44.5]], [10.0, 2.0]).tolist()
    [[1.0, 0.0, 10.0], [0.0, 0.4, 2.0]]
    """
    q = np.asarray(uv, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 2 or z.shape != (q.shape[0],):
        raise ShapeError(
            f"uv {q.shape} and depth {z.shape}, expected (N, 2) and (N,)",
            actual=(q.shape, z.shape),
        )
    if not k.is_pinhole:
        from dstdata.lens import undistort

        n = undistort(k, q)
        return np.stack([n[:, 0] * z, n[:, 1] * z, z], axis=1)
    x = (q[:, 0] - k.cx) / k.fx * z
    y = (q[:, 1] - k.cy) / k.fy * z
    return np.stack([x, y, z], axis=1)


def affine_between(src: Intrinsics, dst: Intrinsics) -> NDArray[np.float64]:
    """The 2×3 map of pixel coordinates ``p_dst = A · [p_src, 1]`` for two pinhole cameras
    that share their optical centre and orientation: ``A = (K_dst · K_src⁻¹)[:2]``.

    It scales by ``f_dst / f_src`` per axis and shifts so the principal points coincide.
    Because both use integer pixel centres, ``A`` is what ``cv2.warpAffine`` expects.  Only
    K enters: for a distorted ``src`` it maps the pixels of its *undistorted* (pinhole)
    image, so the full map from distorted pixels is ``A · [undistort(p), 1]``.

    Halving the focal length (same centre of a 100×50 image onto 50×25) maps the image edge
    ``-0.5`` to ``-0.5``:

    >>> a = affine_between(Intrinsics(100, 100, 49.5, 24.5, 100, 50),
    ...                    Intrinsics(50, 50, 24.5, 12, 50, 25))
    >>> a.tolist()
    [[0.5, 0.0, -0.25], [0.0, 0.5, -0.25]]
    >>> apply_affine(a, [[-0.5, -0.5], [99.5, 49.5]]).tolist()
    [[-0.5, -0.5], [49.5, 24.5]]
    """
    ax, ay = dst.fx / src.fx, dst.fy / src.fy
    return np.array(
        [[ax, 0.0, dst.cx - ax * src.cx], [0.0, ay, dst.cy - ay * src.cy]], dtype=np.float64
    )


def apply_affine(a: ArrayLike, uv: ArrayLike) -> NDArray[np.float64]:
    """Apply a 2×3 affine ``a`` to ``(N, 2)`` pixel coordinates."""
    m = np.asarray(a, dtype=np.float64)
    q = np.asarray(uv, dtype=np.float64)
    if m.shape != (2, 3):
        raise ShapeError(f"affine has shape {m.shape}, expected (2, 3)", actual=m.shape)
    return q @ m[:, :2].T + m[:, 2]


def invert_affine(a: ArrayLike) -> NDArray[np.float64]:
    """Inverse of a 2×3 affine map.

    >>> invert_affine([[0.5, 0.0, -0.25], [0.0, 2.0, 1.0]]).tolist()
    [[2.0, 0.0, 0.5], [0.0, 0.5, -0.5]]
    """
    m = np.vstack([np.asarray(a, dtype=np.float64), [0.0, 0.0, 1.0]])
    return np.linalg.inv(m)[:2]


def equal_fov_crop_size(src: Intrinsics, dst: Intrinsics) -> tuple[float, float]:
    """The source-image window ``(w, h)`` that spans the destination's field of view:
    the paper's ``w_S→T = w_T·f_S/f_T`` (and the same for the height).

    A source with twice the target's focal length needs a window twice the target's size:

    >>> equal_fov_crop_size(Intrinsics(200, 200, 99.5, 49.5, 400, 200),
    ...                     Intrinsics(100, 100, 63.5, 31.5, 128, 64))
    (256.0, 128.0)
    """
    return dst.width * src.fx / dst.fx, dst.height * src.fy / dst.fy
