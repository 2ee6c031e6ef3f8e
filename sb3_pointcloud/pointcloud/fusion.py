"""Fusing the clouds of several cameras (the paper's ManiSkill clouds fuse multiple cameras, Sec. 5.2).

:meth:`PointCloud.from_frames <sb3_pointcloud.pointcloud.PointCloud.from_frames>` already lifts every
camera into the **world frame** and concatenates the points, so fusion is a matter of what to do where
the cameras' views overlap: a surface seen by two cameras would otherwise have twice the point density
there, and uniform per-group sampling would draw it twice as often as a surface seen by one camera.

:class:`VoxelDeduplicate` removes that bias: it keeps **one point per occupied voxel and group**, the one
closest to the camera that saw it (the nearer view has the finer pixel footprint and, for a z-buffer,
the smaller depth error). Points of different groups in the same voxel are all kept, so a robot finger
touching an object loses neither. After de-duplication the density is per surface area (up to the voxel
size), whichever cameras saw the surface; the per-group targets of
:class:`~sb3_pointcloud.pointcloud.GroupSampler` then apply to the fused cloud.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sb3_pointcloud.pointcloud.processing import PointCloud


def voxel_representatives(
    xyz: np.ndarray, groups: np.ndarray, priority: np.ndarray, voxel_size: float
) -> np.ndarray:
    """Sorted indices of one point per occupied ``(group, voxel)``: the one of lowest ``priority``
    (ties: the lower index).

    :param xyz: ``(M, 3)`` coordinates.
    :param groups: ``(M,)`` group index of each point.
    :param priority: ``(M,)`` e.g. the distance to the camera that saw the point.
    :param voxel_size: voxel edge length (same unit as ``xyz``).
    """
    if len(xyz) == 0:
        return np.zeros(0, dtype=np.int64)
    ijk = np.floor(np.asarray(xyz, dtype=np.float64) / voxel_size).astype(np.int64)
    # lexsort: last key is the primary one; ties keep the input order (stable), so index breaks them.
    order = np.lexsort((priority, ijk[:, 2], ijk[:, 1], ijk[:, 0], groups))
    keys = np.column_stack([groups, ijk])[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(keys[1:] != keys[:-1], axis=1)
    return np.sort(order[first])


@dataclass
class VoxelDeduplicate:
    """Keep one point per occupied voxel of each group, the one nearest to its camera (a processing
    step: put it after the grouping steps and before sampling).

    :param voxel_size: voxel edge in metres; choose it about the size of one pixel's footprint on the
        nearest surface (e.g. 5 mm for 128x128 cameras 1 m away with a 45° field of view).
    """

    voxel_size: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.voxel_size) and self.voxel_size > 0):
            raise ValueError(f"voxel_size must be a positive number of metres, got {self.voxel_size}")

    def __call__(self, cloud: PointCloud) -> PointCloud:
        offsets = cloud.xyz - cloud.camera_positions[cloud.camera_index]
        distance = np.einsum("ij,ij->i", offsets, offsets)
        keep = np.zeros(len(cloud), dtype=bool)
        keep[voxel_representatives(cloud.xyz, cloud.groups, distance, self.voxel_size)] = True
        return cloud.select(keep)
