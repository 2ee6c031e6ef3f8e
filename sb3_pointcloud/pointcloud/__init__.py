"""The observation pipeline: camera frames → world-frame cloud → fixed-size cloud → stacked frames."""

from sb3_pointcloud.pointcloud.camera import (
    CameraFrame,
    DepthLifter,
    LiftedPoints,
    intrinsics_from_fovy,
    lift_depth,
    look_at,
    project_points,
)
from sb3_pointcloud.pointcloud.fusion import VoxelDeduplicate
from sb3_pointcloud.pointcloud.layout import PointCloudBox, PointCloudLayout, default_layout, get_layout
from sb3_pointcloud.pointcloud.processing import (
    BoxCrop,
    DistanceClip,
    DropGroups,
    GroundSplit,
    GroupSampler,
    PointCloud,
    PointCloudProcessor,
    ProcessedCloud,
    SegmentationGroups,
)
from sb3_pointcloud.pointcloud.stacking import FrameStacker, stack_frames

__all__ = [
    "BoxCrop",
    "CameraFrame",
    "DepthLifter",
    "DistanceClip",
    "DropGroups",
    "FrameStacker",
    "GroundSplit",
    "GroupSampler",
    "LiftedPoints",
    "PointCloud",
    "PointCloudBox",
    "PointCloudLayout",
    "PointCloudProcessor",
    "ProcessedCloud",
    "SegmentationGroups",
    "VoxelDeduplicate",
    "default_layout",
    "get_layout",
    "intrinsics_from_fovy",
    "lift_depth",
    "look_at",
    "project_points",
    "stack_frames",
]
