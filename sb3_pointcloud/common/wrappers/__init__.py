"""Composable Gymnasium wrappers for point-cloud observations."""

from sb3_pointcloud.common.wrappers.external import DepthCamera, DepthToPointCloud, RawPointCloud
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
    "CameraFrameSource",
    "DepthCamera",
    "DepthToPointCloud",
    "PointCloudFrameStack",
    "PointCloudObservation",
    "PointCloudSequenceObservation",
    "RawPointCloud",
]
