"""Camera frames and lifting depth images to world-frame point clouds (paper, Algorithm 1, line 1).

Conventions, stated once and used everywhere:

- ``depth`` is the distance along the camera's optical axis, in metres (the z-buffer linearised), not the
  Euclidean distance to the camera centre.
- Pixel ``(row, col)`` has its centre at image coordinates ``u = col + 0.5``, ``v = row + 0.5``; row 0 is
  the top of the image. Intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` map camera-frame
  OpenCV coordinates to those image coordinates: ``u = fx * x / z + cx``.
- ``convention="opencv"``: the camera looks along its +z axis, x right, y down.
  ``convention="opengl"`` (MuJoCo, dm_control, SAPIEN's OpenGL frame): it looks along -z, x right, y up.
  ``cam_to_world`` is the 4x4 pose of *that* camera frame in the world.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

Convention = Literal["opengl", "opencv"]
CONVENTIONS = ("opengl", "opencv")

# OpenCV camera axes expressed in the OpenGL camera frame (and back: the matrix is its own inverse).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0])


def intrinsics_from_fovy(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole intrinsics of a camera with vertical field of view ``fovy_deg`` and square pixels
    (MuJoCo's model: ``fy = H / (2 tan(fovy / 2))``, principal point at the image centre)."""
    if not 0.0 < fovy_deg < 180.0:
        raise ValueError(f"fovy must be in (0, 180) degrees, got {fovy_deg}")
    f = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def _check_convention(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(f"Unknown camera convention {convention!r}; expected one of {CONVENTIONS}")


def opencv_pose(cam_to_world: np.ndarray, convention: Convention) -> np.ndarray:
    """The camera-to-world pose of the OpenCV-convention camera frame."""
    _check_convention(convention)
    if convention == "opencv":
        return np.asarray(cam_to_world, dtype=np.float64)
    pose = np.array(cam_to_world, dtype=np.float64)
    pose[:3, :3] = pose[:3, :3] @ _CV_TO_GL
    return pose


@dataclass(frozen=True)
class CameraFrame:
    """One RGB-D camera image with its camera model.

    :param rgb: ``(H, W, 3)`` uint8 colours.
    :param depth: ``(H, W)`` depth along the optical axis in metres; NaN / inf / non-positive = no return.
    :param intrinsics: ``(3, 3)`` pinhole matrix ``K`` (see module docstring for pixel centres).
    :param cam_to_world: ``(4, 4)`` pose of the camera frame of ``convention`` in the world frame.
    :param convention: ``"opengl"`` (looks along -z, y up; MuJoCo) or ``"opencv"`` (along +z, y down).
    :param segmentation: optional ``(H, W)`` integer ids (e.g. MuJoCo geom ids, ManiSkill actor ids).
    :param name: camera name, for messages and plots.
    """

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    cam_to_world: np.ndarray
    convention: Convention = "opengl"
    segmentation: np.ndarray | None = None
    name: str = "camera"

    def __post_init__(self) -> None:
        _check_convention(self.convention)
        depth = np.asarray(self.depth)
        if depth.ndim != 2:
            raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
        height, width = depth.shape
        rgb = np.asarray(self.rgb)
        if rgb.shape != (height, width, 3):
            raise ValueError(f"rgb must be (H, W, 3) = {(height, width, 3)} to match depth, got {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be uint8, got {rgb.dtype}")
        if self.segmentation is not None:
            seg = np.asarray(self.segmentation)
            if seg.shape != (height, width):
                raise ValueError(f"segmentation must be (H, W) = {(height, width)}, got {seg.shape}")
            if not np.issubdtype(seg.dtype, np.integer):
                raise ValueError(f"segmentation must hold integer ids, got {seg.dtype}")
        if np.shape(self.intrinsics) != (3, 3):
            raise ValueError(f"intrinsics must be 3x3, got {np.shape(self.intrinsics)}")
        if np.shape(self.cam_to_world) != (4, 4):
            raise ValueError(f"cam_to_world must be 4x4, got {np.shape(self.cam_to_world)}")

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape  # type: ignore[return-value]

    @property
    def position(self) -> np.ndarray:
        """Camera centre in the world frame."""
        return np.asarray(self.cam_to_world, dtype=np.float64)[:3, 3].copy()


@dataclass
class LiftedPoints:
    """Valid pixels of a frame lifted to the world frame.

    :param xyz: ``(M, 3)`` float32 world coordinates (metres).
    :param rgb: ``(M, 3)`` float32 colours in [0, 1].
    :param segmentation: ``(M,)`` ids or ``None``.
    :param num_invalid: pixels dropped because their depth was NaN, inf or non-positive.
    """

    xyz: np.ndarray
    rgb: np.ndarray
    segmentation: np.ndarray | None
    num_invalid: int


def _pixel_rays(intrinsics: np.ndarray, height: int, width: int) -> np.ndarray:
    """OpenCV camera-frame directions ``(H, W, 3)`` with unit z, one per pixel centre."""
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    skew = intrinsics[0, 1]
    v, u = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    y = (v - cy) / fy
    x = (u - cx - skew * y) / fx
    return np.stack([x, y, np.ones_like(x)], axis=-1)


class DepthLifter:
    """Lifts frames of a fixed camera size, caching the per-pixel rays (the lift is then one matmul).

    :param far: depths ``>= far`` (a renderer's far plane, i.e. background sky) are treated as no return.
    :param max_distance: also drop pixels farther than this from the camera centre (Euclidean, metres),
        tested on the depth image before lifting (distance = depth * ||ray||), which is cheaper than
        lifting every pixel and clipping afterwards.
    """

    def __init__(self, far: float = np.inf, max_distance: float | None = None):
        self.far = far
        self.max_distance = max_distance
        self._rays_key: tuple | None = None
        self._rays: np.ndarray | None = None
        self._ray_norms: np.ndarray | None = None

    def rays(self, intrinsics: np.ndarray, height: int, width: int) -> np.ndarray:
        key = (height, width, *np.asarray(intrinsics, dtype=np.float64).ravel().tolist())
        if key != self._rays_key:
            self._rays = _pixel_rays(np.asarray(intrinsics, dtype=np.float64), height, width).reshape(-1, 3)
            self._ray_norms = np.linalg.norm(self._rays, axis=1)
            self._rays_key = key
        assert self._rays is not None
        return self._rays

    def __call__(self, frame: CameraFrame) -> LiftedPoints:
        height, width = frame.shape
        depth = np.asarray(frame.depth).reshape(-1)
        valid = np.isfinite(depth) & (depth > 0) & (depth < self.far)
        num_invalid = int(depth.size - np.count_nonzero(valid))
        rays = self.rays(frame.intrinsics, height, width)
        if self.max_distance is not None:  # Euclidean clip; invalid depths already fail `valid`
            with np.errstate(invalid="ignore"):
                valid &= depth * self._ray_norms <= self.max_distance  # type: ignore[operator]
        # Gather by index (`take`): several times faster than boolean masks on (H*W, 3) arrays.
        index = np.flatnonzero(valid)
        cam_points = rays.take(index, axis=0) * depth.take(index).astype(np.float64)[:, None]  # OpenCV frame
        pose = opencv_pose(frame.cam_to_world, frame.convention)
        xyz = cam_points @ np.ascontiguousarray(pose[:3, :3].T) + pose[:3, 3]
        rgb = frame.rgb.reshape(-1, 3).take(index, axis=0).astype(np.float32) * np.float32(1.0 / 255.0)
        seg = None if frame.segmentation is None else np.asarray(frame.segmentation).reshape(-1).take(index)
        return LiftedPoints(xyz.astype(np.float32), rgb, seg, num_invalid)


def lift_depth(frame: CameraFrame, far: float = np.inf) -> LiftedPoints:
    """Back-project every valid pixel of ``frame`` to world coordinates (vectorised, no pixel loop)."""
    return DepthLifter(far)(frame)


def project_points(
    xyz_world: np.ndarray, intrinsics: np.ndarray, cam_to_world: np.ndarray, convention: Convention = "opengl"
) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(M, 3)`` → image coordinates ``(M, 2)`` as ``(u, v)`` and their depth ``(M,)``.

    ``floor(v), floor(u)`` is the pixel (row, col) that sees the point; the inverse of :func:`lift_depth`.
    """
    pose = opencv_pose(cam_to_world, convention)
    cam = (np.asarray(xyz_world, dtype=np.float64) - pose[:3, 3]) @ pose[:3, :3]
    z = cam[:, 2]
    uv = (cam / z[:, None]) @ np.asarray(intrinsics, dtype=np.float64).T
    return uv[:, :2], z


def look_at(
    eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """OpenGL-convention camera-to-world pose of a camera at ``eye`` looking at ``target``."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    up_vec = np.asarray(up, dtype=np.float64)
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up_vec, back)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: 'up' is parallel to the viewing direction")
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, true_up, back, eye
    return pose
