"""Composable Gymnasium wrappers for point-cloud observations."""

from sb3_pointcloud.common.wrappers.external import (
    TINY_RENDERER_OFFSET,
    DepthCamera,
    DepthToPointCloud,
    RawPointCloud,
    opengl_camera,
)
from sb3_pointcloud.common.wrappers.pointcloud import (
    POINTS_KEY,
    STATE_KEY,
    CameraFrameSource,
    PointCloudFrameStack,
    PointCloudObservation,
    PointCloudSequenceObservation,
)

__all__ = [
    "POINTS_KEY",
    "STATE_KEY",
    "TINY_RENDERER_OFFSET",
    "CameraFrameSource",
    "DepthCamera",
    "DepthToPointCloud",
    "PointCloudFrameStack",
    "PointCloudObservation",
    "PointCloudSequenceObservation",
    "RawPointCloud",
    "opengl_camera",
]
