"""Core value types: :class:`Intrinsics`, :class:`Pose`, :class:`Frame`.

All are frozen dataclasses that validate on construction and raise a typed error
(:mod:`dstdata.errors`) naming the value and what was expected.

Conventions (see ``docs/architecture.md``): metres, pixels, seconds (timestamps are int64
microseconds); OpenCV camera frame (x right, y down, z forward); pixel centres at integer
coordinates, so an image of ``W×H`` spans ``[-0.5, W-0.5] × [-0.5, H-0.5]``; poses are
``a_T_b`` 4×4 float64 matrices mapping points from frame ``b`` to frame ``a``; depth is
z-depth in metres with 0 meaning invalid.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dstdata.errors import IntrinsicsError, PoseError, ShapeError

__all__ = ["DEPTH_KINDS", "DISTORTION_MODELS", "NO_DISTORTION", "Distortion", "EncodedImage",
           "Frame", "Intrinsics", "Pose", "focal_from_fov", "fov_deg"]

#: What a frame's depth array holds: sparse LiDAR returns, a dense render/annotation, nothing.
DEPTH_KINDS = ("lidar", "dense", "none")

# How far outside the image the principal point may lie before the intrinsics are rejected
# as nonsense (as a fraction of the image size on each side).  Validation flags anything
# outside the image itself; this only catches values that cannot belong to the image.
_PRINCIPAL_POINT_SLACK = 0.5


#: Lens models and their coefficient names, in the order the coefficients are stored.
#: ``radtan`` is OpenCV's radial-tangential (Brown–Conrady) model on normalised coordinates
#: (see :mod:`dstdata.lens`); ``none`` is the ideal pinhole.
DISTORTION_MODELS: dict[str, tuple[str, ...]] = {
    "none": (),
    "radtan": ("k1", "k2", "p1", "p2", "k3"),
}


@dataclass(frozen=True, slots=True)
class Distortion:
    """A lens distortion model: ``model`` (a key of :data:`DISTORTION_MODELS`) and its
    ``coeffs`` in that model's order (dimensionless, on normalised image coordinates).

    The convention is stated once, in :mod:`dstdata.lens`: ``radtan`` maps an undistorted
    normalised point ``(x, y) = (X/Z, Y/Z)`` to the distorted one exactly as OpenCV's
    ``projectPoints`` does with ``distCoeffs = (k1, k2, p1, p2, k3)``; pixels are then
    ``u = fx·x_d + cx``, ``v = fy·y_d + cy`` with pixel centres at integer coordinates.

    >>> Distortion("radtan", (-0.1, 0.01, 0.0, 0.0, 0.0)).names
    ('k1', 'k2', 'p1', 'p2', 'k3')
    >>> Distortion().is_identity, Distortion("radtan", (0.0,) * 5).is_identity
    (True, True)
    """

    model: str = "none"
    coeffs: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        names = DISTORTION_MODELS.get(self.model)
        if names is None:
            raise IntrinsicsError(
                f"distortion model {self.model!r} is not known; expected one of "
                f"{sorted(DISTORTION_MODELS)}"
            )
        coeffs = tuple(float(c) for c in self.coeffs)
        if len(coeffs) != len(names):
            raise IntrinsicsError(
                f"distortion model {self.model!r} takes {len(names)} coefficients "
                f"{names}, got {len(coeffs)}: {list(coeffs)}"
            )
        bad = [f"{n}={c!r}" for n, c in zip(names, coeffs, strict=True) if not math.isfinite(c)]
        if bad:
            raise IntrinsicsError(
                f"distortion {self.model}: {', '.join(bad)}; expected finite coefficients"
            )
        object.__setattr__(self, "coeffs", coeffs)

    @property
    def names(self) -> tuple[str, ...]:
        """The coefficient names of :attr:`model`, in storage order."""
        return DISTORTION_MODELS[self.model]

    @property
    def is_identity(self) -> bool:
        """True when the model changes no point (``none``, or every coefficient 0)."""
        return all(c == 0.0 for c in self.coeffs)

    def as_dict(self) -> dict[str, float]:
        """``{name: coefficient}``."""
        return dict(zip(self.names, self.coeffs, strict=True))


#: The ideal pinhole: no distortion.
NO_DISTORTION = Distortion()


def _finite_positive(name: str, value: float, what: str) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise IntrinsicsError(f"{what}: {name}={value!r}, expected a finite value > 0")
    return value


def fov_deg(focal_px: float, size_px: float) -> float:
    """Field of view ``2·atan(size / (2·focal))`` in degrees.

    A focal length of half the image size is a 90° field of view:

    >>> fov_deg(500.0, 1000)
    90.0
    """
    if focal_px <= 0:
        raise IntrinsicsError(f"focal={focal_px!r} px, expected > 0")
    return math.degrees(2.0 * math.atan(size_px / (2.0 * focal_px)))


def focal_from_fov(fov_deg_value: float, size_px: float) -> float:
    """Focal length in pixels that gives ``fov_deg_value`` degrees over ``size_px`` pixels.

    >>> round(focal_from_fov(90.0, 1000), 9)
    500.0
    >>> round(fov_deg(focal_from_fov(47.3, 1936), 1936), 9)
    47.3
    """
    if not 0 < fov_deg_value < 180:
        raise IntrinsicsError(f"fov={fov_deg_value!r}°, expected 0 < fov < 180")
    return size_px / (2.0 * math.tan(math.radians(fov_deg_value) / 2.0))


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Camera intrinsics in pixels of the stored image.

    ``fx, fy`` focal lengths (px), ``cx, cy`` principal point (px, pixel centres at integer
    coordinates), ``width, height`` image size (px), ``distortion`` the lens model
    (:class:`Distortion`; the ideal pinhole by default).  A distorted camera must be
    invertible over its whole image: its radial map must keep increasing out to the image's
    farthest corner (:func:`dstdata.lens.check_monotonic`), or the intrinsics are rejected.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    distortion: Distortion = NO_DISTORTION

    def __repr__(self) -> str:
        text = (f"Intrinsics(fx={self.fx!r}, fy={self.fy!r}, cx={self.cx!r}, cy={self.cy!r}, "
                f"width={self.width!r}, height={self.height!r}")
        if self.distortion.model != "none":
            text += f", distortion={self.distortion!r}"
        return text + ")"

    def __post_init__(self) -> None:
        what = "Intrinsics"
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, float) and not v.is_integer():
                raise IntrinsicsError(f"{what}: {name}={v!r}, expected a positive integer")
            if int(v) <= 0:
                raise IntrinsicsError(f"{what}: {name}={v!r}, expected a positive integer")
            object.__setattr__(self, name, int(v))
        for name in ("fx", "fy"):
            object.__setattr__(self, name, _finite_positive(name, getattr(self, name), what))
        for name, size in (("cx", self.width), ("cy", self.height)):
            v = float(getattr(self, name))
            lo, hi = -_PRINCIPAL_POINT_SLACK * size, (1 + _PRINCIPAL_POINT_SLACK) * size
            if not math.isfinite(v) or not lo <= v <= hi:
                raise IntrinsicsError(
                    f"{what}: {name}={v!r} is far outside the {self.width}x{self.height} image, "
                    f"expected a value in [{lo:g}, {hi:g}] (near the image centre {size / 2:g})"
                )
            object.__setattr__(self, name, v)
        if not isinstance(self.distortion, Distortion):
            raise IntrinsicsError(
                f"{what}: distortion={self.distortion!r}, expected a Distortion"
            )
        if not self.distortion.is_identity:
            from dstdata.lens import check_monotonic

            check_monotonic(self)

    @property
    def is_pinhole(self) -> bool:
        """True when the lens model changes no point (no distortion, or all coefficients 0)."""
        return self.distortion.is_identity

    def pinhole(self) -> Intrinsics:
        """The same K without distortion (the camera ``adjust`` undistorts onto)."""
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height)

    @classmethod
    def from_matrix(
        cls, K: ArrayLike, width: int, height: int, distortion: Distortion = NO_DISTORTION
    ) -> Intrinsics:
        """Build from a 3×3 (or 3×4 projection) matrix whose skew is zero."""
        m = np.asarray(K, dtype=np.float64)
        if m.shape not in ((3, 3), (3, 4)):
            raise ShapeError(
                f"intrinsics matrix has shape {m.shape}, expected (3, 3) or (3, 4)",
                actual=m.shape,
                expected=(3, 3),
            )
        if abs(m[0, 1]) > 1e-9 * max(abs(m[0, 0]), 1.0):
            raise IntrinsicsError(f"intrinsics matrix has skew K[0,1]={m[0, 1]!r}, expected 0")
        return cls(m[0, 0], m[1, 1], m[0, 2], m[1, 2], width, height, distortion)

    @classmethod
    def from_fov(cls, fov_x_deg: float, width: int, height: int) -> Intrinsics:
        """Square pixels, centred principal point, horizontal FOV in degrees."""
        f = focal_from_fov(fov_x_deg, width)
        return cls(f, f, (width - 1) / 2, (height - 1) / 2, width, height)

    @property
    def fov_x_deg(self) -> float:
        """Horizontal field of view ``2·atan(W / (2·fx))`` in degrees."""
        return fov_deg(self.fx, self.width)

    @property
    def fov_y_deg(self) -> float:
        """Vertical field of view ``2·atan(H / (2·fy))`` in degrees."""
        return fov_deg(self.fy, self.height)

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return self.width, self.height

    def matrix(self) -> NDArray[np.float64]:
        """The 3×3 float64 camera matrix ``K``."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def to_dict(self) -> dict[str, Any]:
        """``fx fy cx cy width height``, plus ``distortion_model`` and ``distortion`` (the
        coefficient list) when the lens model is not ``none``."""
        d: dict[str, Any] = {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }
        if self.distortion.model != "none":
            d["distortion_model"] = self.distortion.model
            d["distortion"] = list(self.distortion.coeffs)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Intrinsics:
        try:
            dist = Distortion(d.get("distortion_model") or "none",
                              tuple(d.get("distortion") or ()))
            return cls(d["fx"], d["fy"], d["cx"], d["cy"], d["width"], d["height"], dist)
        except KeyError as e:
            raise IntrinsicsError(
                f"intrinsics record lacks field {e.args[0]!r}; "
                "expected fx, fy, cx, cy, width, height"
            ) from None


_ROTATION_TOL = 1e-6
_QUAT_NORM_TOL = 1e-3


@dataclass(frozen=True, slots=True, eq=False)
class Pose:
    """A rigid transform ``a_T_b``: a 4×4 float64 matrix mapping points from frame b to a.

    Compose with ``@``: ``a_T_c = a_T_b @ b_T_c``.  Construct from quaternions only through
    the constructors that name their order (:meth:`from_quat_wxyz`, :meth:`from_quat_xyzw`).
    """

    matrix: NDArray[np.float64]

    def __post_init__(self) -> None:
        m = np.array(self.matrix, dtype=np.float64, copy=True)
        if m.shape != (4, 4):
            raise ShapeError(
                f"pose matrix has shape {m.shape}, expected (4, 4)", actual=m.shape, expected=(4, 4)
            )
        if not np.all(np.isfinite(m)):
            raise PoseError(f"pose matrix has non-finite entries:\n{m}")
        if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9):
            raise PoseError(f"pose matrix last row is {m[3].tolist()}, expected [0, 0, 0, 1]")
        r = m[:3, :3]
        err = float(np.abs(r @ r.T - np.eye(3)).max())
        if err > _ROTATION_TOL or np.linalg.det(r) < 0:
            raise PoseError(
                f"pose rotation is not orthonormal with det +1 (max |R·Rᵀ − I| = {err:.3g}, "
                f"det = {np.linalg.det(r):.6g}); expected a rigid transform"
            )
        m.setflags(write=False)
        object.__setattr__(self, "matrix", m)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(4))

    @classmethod
    def from_rt(cls, rotation: ArrayLike, translation: ArrayLike) -> Pose:
        """From a 3×3 rotation and a 3-vector translation (metres)."""
        m = np.eye(4)
        m[:3, :3] = np.asarray(rotation, dtype=np.float64)
        m[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
        return cls(m)

    @classmethod
    def from_quat_wxyz(cls, q: Sequence[float], translation: ArrayLike) -> Pose:
        """From a unit quaternion in ``w, x, y, z`` order (DGP, nuScenes) and a translation."""
        return cls.from_rt(_quat_wxyz_to_matrix(np.asarray(q, dtype=np.float64)), translation)

    @classmethod
    def from_quat_xyzw(cls, q: Sequence[float], translation: ArrayLike) -> Pose:
        """From a unit quaternion in ``x, y, z, w`` order (scipy) and a translation."""
        x, y, z, w = np.asarray(q, dtype=np.float64)
        return cls.from_quat_wxyz([w, x, y, z], translation)

    @property
    def rotation(self) -> NDArray[np.float64]:
        return self.matrix[:3, :3]

    @property
    def translation(self) -> NDArray[np.float64]:
        return self.matrix[:3, 3]

    def quat_wxyz(self) -> NDArray[np.float64]:
        """Rotation as a unit quaternion ``w, x, y, z`` with ``w ≥ 0``."""
        return _matrix_to_quat_wxyz(self.rotation)

    def inverse(self) -> Pose:
        """``b_T_a`` for this ``a_T_b``."""
        r = self.rotation
        m = np.eye(4)
        m[:3, :3] = r.T
        m[:3, 3] = -r.T @ self.translation
        return Pose(m)

    def __matmul__(self, other: Pose) -> Pose:
        if not isinstance(other, Pose):
            return NotImplemented
        return Pose(self.matrix @ other.matrix)

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        """Map ``(N, 3)`` points from frame b to frame a."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ShapeError(
                f"points have shape {p.shape}, expected (N, 3)", actual=p.shape, expected="(N, 3)"
            )
        return p @ self.rotation.T + self.translation

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Pose) and bool(np.array_equal(self.matrix, other.matrix))

    def __hash__(self) -> int:
        return hash(self.matrix.tobytes())

    def __repr__(self) -> str:
        t = ", ".join(f"{v:.4g}" for v in self.translation)
        q = ", ".join(f"{v:.4g}" for v in self.quat_wxyz())
        return f"Pose(t=[{t}], q_wxyz=[{q}])"


def _quat_wxyz_to_matrix(q: NDArray[np.float64]) -> NDArray[np.float64]:
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise PoseError(f"quaternion {q.tolist()} must be 4 finite numbers in w, x, y, z order")
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > _QUAT_NORM_TOL:
        raise PoseError(
            f"quaternion (w, x, y, z) = {q.tolist()} has norm {n:.6g}, expected a unit "
            f"quaternion (|norm − 1| ≤ {_QUAT_NORM_TOL})"
        )
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _matrix_to_quat_wxyz(r: NDArray[np.float64]) -> NDArray[np.float64]:
    # Shepperd's method: pick the largest diagonal term for numerical stability.
    tr = np.trace(r)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    out = np.asarray(q, dtype=np.float64)
    out /= np.linalg.norm(out)
    return out if out[0] >= 0 else -out


def _check_plane(name: str, arr: NDArray[Any] | None, shape: tuple[int, ...], where: str) -> None:
    if arr is not None and arr.shape != shape:
        raise ShapeError(
            f"{where}: {name} has shape {arr.shape}, expected {shape} (from the intrinsics' size)",
            actual=arr.shape,
            expected=shape,
        )


@dataclass(frozen=True, slots=True, eq=False)
class EncodedImage:
    """An image file's bytes exactly as the dataset ships them (``format`` ``"jpeg"`` or
    ``"png"``) and ``decoded``, the ``(H, W, 3)`` uint8 RGB array they decode to
    (:func:`dstdata.imagefile.decode`).  A :class:`Frame` whose ``image`` is that very array
    carries it as ``image_file``, so a store can keep the file's bytes instead of the pixels
    (the ``source`` image codec)."""

    data: bytes
    format: str
    decoded: NDArray[np.uint8]


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One camera frame with its ground truth and provenance.

    Arrays: ``image`` ``(H, W, 3)`` uint8 RGB; ``depth`` ``(H, W)`` float32 z-depth in metres,
    0 = invalid; ``semantic`` ``(H, W)`` uint8 Cityscapes trainIds (255 = ignore);
    ``instance`` ``(H, W)`` uint16 (0 = none); ``motion`` ``(H, W)`` uint8 (1 = moving).
    ``H, W`` equal ``intrinsics.height, intrinsics.width``.  ``image_file``: the file
    ``image`` was decoded from (:class:`EncodedImage`), when the adapter read one; it is
    dropped when ``image`` is not the array it decoded to (e.g. ``dataclasses.replace`` with
    a warped image), so it never describes other pixels.
    """

    image: NDArray[np.uint8]
    intrinsics: Intrinsics
    dataset: str
    sequence: str
    frame_key: str
    camera: str
    timestamp_us: int
    depth: NDArray[np.float32] | None = None
    depth_kind: str = "none"
    semantic: NDArray[np.uint8] | None = None
    instance: NDArray[np.uint16] | None = None
    motion: NDArray[np.uint8] | None = None
    world_T_camera: Pose | None = None
    camera_height_m: float | None = None
    split: str = ""
    source_files: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)
    image_file: EncodedImage | None = None

    @property
    def name(self) -> str:
        """``dataset/sequence/frame_key``: how errors and findings name this frame."""
        return f"{self.dataset}/{self.sequence}/{self.frame_key}"

    def __post_init__(self) -> None:
        where = f"frame {self.name} ({self.camera})"
        h, w = self.intrinsics.height, self.intrinsics.width
        img = self.image
        if img.dtype != np.uint8 or img.shape != (h, w, 3):
            raise ShapeError(
                f"{where}: image has shape {img.shape} dtype {img.dtype}, expected ({h}, {w}, 3) "
                "uint8 RGB",
                actual=(img.shape, str(img.dtype)),
                expected=((h, w, 3), "uint8"),
            )
        if self.image_file is not None and self.image_file.decoded is not img:
            object.__setattr__(self, "image_file", None)  # the pixels are not that file's
        _check_plane("depth", self.depth, (h, w), where)
        _check_plane("semantic", self.semantic, (h, w), where)
        _check_plane("instance", self.instance, (h, w), where)
        _check_plane("motion", self.motion, (h, w), where)
        if self.depth_kind not in DEPTH_KINDS:
            raise ShapeError(
                f"{where}: depth_kind={self.depth_kind!r}, expected one of {DEPTH_KINDS}"
            )
        if self.depth is not None:
            d = self.depth if self.depth.dtype == np.float32 else self.depth.astype(np.float32)
            object.__setattr__(self, "depth", d)
            if not np.all(np.isfinite(d)) or bool((d < 0).any()):
                raise ShapeError(
                    f"{where}: depth holds NaN, inf or negative values; expected metres ≥ 0 "
                    "with 0 for invalid (replace NaN/inf/sky with 0 before building the frame)"
                )
            if self.depth_kind == "none":
                raise ShapeError(f"{where}: depth given with depth_kind='none'")
        elif self.depth_kind != "none":
            raise ShapeError(f"{where}: depth_kind={self.depth_kind!r} but no depth array")
        if self.camera_height_m is not None and not (
            math.isfinite(self.camera_height_m) and self.camera_height_m > 0
        ):
            raise ShapeError(
                f"{where}: camera_height_m={self.camera_height_m!r}, expected metres > 0"
            )
