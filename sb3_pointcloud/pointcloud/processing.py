"""Point-cloud post-processing ``f(o)`` (paper Sec. 3.2 and Appendix A): clip, crop, group, sample.

A :class:`PointCloud` is a variable-size cloud whose points each belong to a named *group* (``"agent"``,
``"ground"``, ``"robot"``, ``"target"``, ...). Steps are small callables ``step(cloud) -> cloud`` that drop
points or relabel groups; :class:`GroupSampler` then draws each group's target count, so the network
always sees a fixed ``N`` points. :class:`PointCloudProcessor` chains lifting, steps and sampling.

Fixed size without dummy points: a group with fewer points than its target is padded by repeating its
own points (chosen at random), never with zeros, so a max-pooling network sees exactly the same set.
A group with no point at all gives its quota to the non-empty groups (in proportion to their targets).
A cloud with no valid point at all comes out as ``N`` all-zero points and is flagged ``empty``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from sb3_pointcloud.pointcloud.camera import CameraFrame, DepthLifter
from sb3_pointcloud.pointcloud.layout import RGB, XYZ, PointCloudLayout

DEFAULT_GROUP = "agent"
GROUND_GROUP = "ground"


@dataclass
class PointCloud:
    """A variable-size cloud before sampling.

    :param xyz: ``(M, 3)`` float32 world coordinates.
    :param rgb: ``(M, 3)`` float32 colours in [0, 1].
    :param groups: ``(M,)`` int indices into ``group_names``.
    :param group_names: names of the groups.
    :param camera_index: ``(M,)`` which camera saw each point (indices into ``camera_positions``).
    :param camera_positions: ``(n_cameras, 3)`` camera centres.
    :param segmentation: ``(M,)`` renderer ids, or ``None``.
    :param num_invalid: pixels dropped for invalid depth (NaN, inf, <= 0, far plane).
    """

    xyz: np.ndarray
    rgb: np.ndarray
    groups: np.ndarray
    group_names: list[str]
    camera_index: np.ndarray
    camera_positions: np.ndarray
    segmentation: np.ndarray | None = None
    num_invalid: int = 0

    def __len__(self) -> int:
        return len(self.xyz)

    def select(self, mask: np.ndarray) -> PointCloud:
        """The sub-cloud of the points where ``mask`` is true."""
        index = np.flatnonzero(mask)  # `take` by index: much faster than boolean masks on (M, 3) arrays
        seg = None if self.segmentation is None else self.segmentation.take(index)
        return replace(
            self,
            xyz=self.xyz.take(index, axis=0),
            rgb=self.rgb.take(index, axis=0),
            groups=self.groups.take(index),
            camera_index=self.camera_index.take(index),
            segmentation=seg,
        )

    def group_id(self, name: str) -> int:
        """Index of group ``name``, added to ``group_names`` if new."""
        if name not in self.group_names:
            self.group_names = [*self.group_names, name]
        return self.group_names.index(name)

    def counts(self) -> dict[str, int]:
        """Number of points per group."""
        binc = np.bincount(self.groups, minlength=len(self.group_names))
        return {name: int(binc[i]) for i, name in enumerate(self.group_names)}

    @staticmethod
    def from_frames(frames: Sequence[CameraFrame], lifter: DepthLifter | None = None) -> PointCloud:
        """Lift and merge the frames of one time step (all points start in :data:`DEFAULT_GROUP`)."""
        if len(frames) == 0:
            raise ValueError("At least one camera frame is needed to build a point cloud")
        lifter = lifter or DepthLifter()
        lifted = [lifter(frame) for frame in frames]
        has_seg = [lp.segmentation is not None for lp in lifted]
        if any(has_seg) and not all(has_seg):
            raise ValueError("Either every camera frame has a segmentation or none has")
        return PointCloud(
            xyz=np.concatenate([lp.xyz for lp in lifted]),
            rgb=np.concatenate([lp.rgb for lp in lifted]),
            groups=np.zeros(sum(len(lp.xyz) for lp in lifted), dtype=np.int64),
            group_names=[DEFAULT_GROUP],
            camera_index=np.concatenate([np.full(len(lp.xyz), i) for i, lp in enumerate(lifted)]),
            camera_positions=np.stack([frame.position for frame in frames]),
            segmentation=np.concatenate([lp.segmentation for lp in lifted]) if all(has_seg) else None,  # type: ignore[misc]
            num_invalid=sum(lp.num_invalid for lp in lifted),
        )


def points_cloud(
    xyz: np.ndarray,
    rgb: np.ndarray | None = None,
    segmentation: np.ndarray | None = None,
    sensor_position: Sequence[float] = (0.0, 0.0, 0.0),
) -> PointCloud:
    """A :class:`PointCloud` from points that no camera of this package lifted (a LiDAR, another simulator,
    an env that returns points): every point in :data:`DEFAULT_GROUP`, seen from ``sensor_position``
    (what :class:`DistanceClip` and ``frame="camera_xy"`` measure from).

    :param xyz: ``(M, 3)`` world coordinates.
    :param rgb: ``(M, 3)`` colours in [0, 1], or ``None`` (zeros).
    :param segmentation: ``(M,)`` integer labels, or ``None``.
    :param sensor_position: the sensor's centre in the world frame.
    """
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    n = len(xyz)
    colours = np.zeros((n, 3), np.float32) if rgb is None else np.asarray(rgb, dtype=np.float32)
    return PointCloud(
        xyz=xyz,
        rgb=colours,
        groups=np.zeros(n, dtype=np.int64),
        group_names=[DEFAULT_GROUP],
        camera_index=np.zeros(n, dtype=np.int64),
        camera_positions=np.asarray(sensor_position, dtype=np.float64).reshape(1, 3),
        segmentation=None if segmentation is None else np.asarray(segmentation).reshape(-1),
    )


@dataclass
class DistanceClip:
    """Drop points farther than ``max_distance`` (Euclidean, metres) from the camera that saw them
    (paper: 10 on DMC)."""

    max_distance: float

    def __post_init__(self) -> None:
        if not self.max_distance > 0:
            raise ValueError(f"max_distance must be positive, got {self.max_distance}")

    def __call__(self, cloud: PointCloud) -> PointCloud:
        offsets = cloud.xyz - cloud.camera_positions[cloud.camera_index]
        return cloud.select(np.einsum("ij,ij->i", offsets, offsets) <= self.max_distance**2)


@dataclass
class BoxCrop:
    """Keep the points inside the axis-aligned world box ``[low, high]`` (inclusive)."""

    low: Sequence[float]
    high: Sequence[float]

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, dtype=np.float64), np.asarray(self.high, dtype=np.float64)
        if low.shape != (3,) or high.shape != (3,) or np.any(low > high):
            raise ValueError(f"BoxCrop needs 3-vectors with low <= high, got {self.low}, {self.high}")
        self._low, self._high = low, high

    def __call__(self, cloud: PointCloud) -> PointCloud:
        return cloud.select(np.all((cloud.xyz >= self._low) & (cloud.xyz <= self._high), axis=1))


@dataclass
class GroundSplit:
    """Label as ``ground`` the points with ``z < min z + tolerance`` (paper: tolerance 0.008 on DMC).

    The paper takes ``min z`` over all points of the frame; if the ground is out of view this labels the
    lowest agent points as ground. Pass ``ground_height`` to use a known floor plane instead.
    """

    tolerance: float = 0.008
    ground_height: float | None = None
    group: str = GROUND_GROUP

    def __call__(self, cloud: PointCloud) -> PointCloud:
        if len(cloud) == 0:
            cloud.group_id(self.group)
            return cloud
        floor = float(cloud.xyz[:, 2].min()) if self.ground_height is None else self.ground_height
        groups = cloud.groups.copy()
        groups[cloud.xyz[:, 2] < floor + self.tolerance] = cloud.group_id(self.group)
        return replace(cloud, groups=groups)


@dataclass
class SegmentationGroups:
    """Relabel points by renderer segmentation id: ``mapping[id] -> group name``; other ids get
    ``default`` (or keep their current group when ``default`` is ``None``)."""

    mapping: Mapping[int, str]
    default: str | None = None

    def __call__(self, cloud: PointCloud) -> PointCloud:
        if cloud.segmentation is None:
            raise ValueError("SegmentationGroups needs camera frames with a segmentation image")
        groups = cloud.groups.copy()
        if self.default is not None:
            groups[:] = cloud.group_id(self.default)
        for seg_id, name in self.mapping.items():
            groups[cloud.segmentation == seg_id] = cloud.group_id(name)
        return replace(cloud, groups=groups)


@dataclass
class DropGroups:
    """Remove whole groups (e.g. ``background``, or ``ground`` as on ManiSkill)."""

    names: Sequence[str]

    def __call__(self, cloud: PointCloud) -> PointCloud:
        drop = [cloud.group_names.index(n) for n in self.names if n in cloud.group_names]
        return cloud.select(~np.isin(cloud.groups, drop)) if drop else cloud


def farthest_point_indices(xyz: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Farthest-point sampling of ``count <= len(xyz)`` indices, started at a random point."""
    n = len(xyz)
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = rng.integers(n)
    dist = np.full(n, np.inf)
    for i in range(1, count):
        delta = xyz - xyz[chosen[i - 1]]
        dist = np.minimum(dist, np.einsum("ij,ij->i", delta, delta))
        chosen[i] = int(np.argmax(dist))
    return chosen


def allocate_quota(targets: Sequence[int], available: Sequence[int]) -> np.ndarray:
    """Per-group counts summing to ``sum(targets)``: empty groups give their quota to the non-empty
    ones in proportion to those groups' targets (largest remainders get the leftover points)."""
    targets_arr = np.asarray(targets, dtype=np.int64)
    nonempty = np.asarray(available) > 0
    total = int(targets_arr.sum())
    if not nonempty.any():
        return np.zeros_like(targets_arr)
    spare = int(targets_arr[~nonempty].sum())
    quota = np.where(nonempty, targets_arr, 0)
    if spare:
        weights = np.where(nonempty, targets_arr, 0).astype(np.float64)
        if weights.sum() == 0:  # only zero-target groups have points
            weights = nonempty.astype(np.float64)
        share = spare * weights / weights.sum()
        extra = np.floor(share).astype(np.int64)
        order = np.argsort(-(share - extra), kind="stable")
        extra[order[: spare - int(extra.sum())]] += 1
        quota = quota + extra
    assert quota.sum() == total
    return quota


@dataclass
class GroupSampler:
    """Draw exactly ``targets[group]`` points from each group (paper: uniform downsampling, or padding
    when a group has too few points).

    :param targets: points per group; groups not named here are dropped.
    :param method: ``"uniform"`` (random without replacement) or ``"fps"`` (farthest-point sampling).
    """

    targets: Mapping[str, int]
    method: str = "uniform"

    def __post_init__(self) -> None:
        if not self.targets:
            raise ValueError("GroupSampler needs at least one group target")
        for name, count in self.targets.items():
            if not isinstance(count, int | np.integer) or count < 0:
                raise ValueError(f"Target count of group {name!r} must be a non-negative int, got {count!r}")
        if sum(self.targets.values()) <= 0:
            raise ValueError(f"The total target count must be positive, got {dict(self.targets)}")
        if self.method not in ("uniform", "fps"):
            raise ValueError(f"Unknown sampling method {self.method!r}; expected 'uniform' or 'fps'")

    @property
    def num_points(self) -> int:
        return int(sum(self.targets.values()))

    def indices(self, cloud: PointCloud, rng: np.random.Generator) -> np.ndarray:
        """Indices into ``cloud`` of the fixed-size sample (empty if the cloud has no point)."""
        members = []
        for name in self.targets:
            gid = cloud.group_names.index(name) if name in cloud.group_names else -1
            members.append(np.flatnonzero(cloud.groups == gid))
        quota = allocate_quota(list(self.targets.values()), [len(m) for m in members])
        picked = [self._draw(cloud.xyz, m, int(q), rng) for m, q in zip(members, quota, strict=True) if q]
        return np.concatenate(picked) if picked else np.zeros(0, dtype=np.int64)

    def _draw(self, xyz: np.ndarray, members: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
        if len(members) >= count:
            if self.method == "fps":
                return members[farthest_point_indices(xyz[members], count, rng)]
            return rng.choice(members, size=count, replace=False)
        # Too few points: keep all of them, then repeat random ones of them (never dummy points).
        return np.concatenate([members, rng.choice(members, size=count - len(members), replace=True)])


@dataclass
class ProcessedCloud:
    """Output of :class:`PointCloudProcessor` for one time step.

    :param points: ``(N, C)`` float32 in the processor's ``layout`` (``x y z r g b [group one-hot]``).
    :param groups: ``(N,)`` group index of each output point (into ``group_names``).
    :param counts: points per group *before* sampling (after clipping and filtering).
    :param empty: the cloud had no valid point; ``points`` is then all zeros.
    :param origin: the world position of the cloud's coordinate origin: zeros in the ``"world"`` frame, the
        camera's ``(x, y, 0)`` in ``"camera_xy"`` (what frame stacking needs to put several instants in one
        origin).
    """

    points: np.ndarray
    groups: np.ndarray
    group_names: list[str]
    counts: dict[str, int]
    num_invalid: int
    empty: bool
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3, dtype=np.float32))


@dataclass
class PointCloudProcessor:
    """Camera frames of one time step → fixed-size ``(N, C)`` cloud (paper Algorithm 1, ``f(o)``).

    :param sampler: per-group target counts (``N`` is their sum).
    :param steps: clipping / cropping / grouping steps applied in order before sampling.
    :param group_channels: groups to append as one-hot channels ``seg_<name>`` (e.g. robot / target).
    :param far: depths at or beyond this are no return (renderer far plane).
    :param frame: ``"world"``, or ``"camera_xy"``: world orientation and height with the origin moved
        under the (first) camera, i.e. camera x, y subtracted (the paper's choice for tracking cameras).
    """

    sampler: GroupSampler
    steps: Sequence = field(default_factory=tuple)
    group_channels: Sequence[str] = ()
    far: float = np.inf
    frame: str = "world"

    def __post_init__(self) -> None:
        if self.frame not in ("world", "camera_xy"):
            raise ValueError(f"Unknown coordinate frame {self.frame!r}; expected 'world' or 'camera_xy'")
        # A leading DistanceClip runs inside the lift, on the depth image (same points, less work).
        steps = list(self.steps)
        first_clip = steps.pop(0) if steps and isinstance(steps[0], DistanceClip) else None
        self._lifter = DepthLifter(self.far, None if first_clip is None else first_clip.max_distance)
        self._remaining_steps = steps
        self.layout = PointCloudLayout(
            XYZ + RGB + tuple(f"seg_{g}" for g in self.group_channels), self.sampler.num_points
        )

    @property
    def num_points(self) -> int:
        return self.sampler.num_points

    def filter(self, frames: Sequence[CameraFrame]) -> PointCloud:
        """Lift ``frames`` and apply the steps (everything but sampling)."""
        cloud = PointCloud.from_frames(frames, self._lifter)
        for step in self._remaining_steps:
            cloud = step(cloud)
        return cloud

    def filter_points(self, cloud: PointCloud) -> PointCloud:
        """Apply every step to a cloud this processor did not lift (:func:`points_cloud`): a leading
        :class:`DistanceClip` too, which :meth:`filter` runs inside the lift."""
        for step in self.steps:
            cloud = step(cloud)
        return cloud

    def __call__(self, frames: Sequence[CameraFrame], rng: np.random.Generator) -> ProcessedCloud:
        return self.sample(self.filter(frames), rng)

    def process_points(self, cloud: PointCloud, rng: np.random.Generator) -> ProcessedCloud:
        """A variable-size cloud from elsewhere (:func:`points_cloud`) to the fixed-size layout: the steps,
        then the per-group sampling (padding by repetition)."""
        return self.sample(self.filter_points(cloud), rng)

    def sample(self, cloud: PointCloud, rng: np.random.Generator) -> ProcessedCloud:
        """Draw the fixed-size sample of a filtered cloud and write it in the processor's layout."""
        index = self.sampler.indices(cloud, rng)
        points = np.zeros(self.layout.shape, dtype=np.float32)
        groups = np.full(self.num_points, -1, dtype=np.int64)
        origin = np.zeros(3, dtype=np.float32)
        if self.frame == "camera_xy" and len(cloud.camera_positions):
            origin[:2] = cloud.camera_positions[0, :2]
        if len(index):
            xyz = cloud.xyz.take(index, axis=0)
            if self.frame == "camera_xy":
                xyz -= origin
            points[:, 0:3] = xyz
            points[:, 3:6] = cloud.rgb.take(index, axis=0)
            groups = cloud.groups.take(index)
            for j, name in enumerate(self.group_channels):
                if name in cloud.group_names:
                    points[:, 6 + j] = groups == cloud.group_names.index(name)
        return ProcessedCloud(
            points, groups, cloud.group_names, cloud.counts(), cloud.num_invalid, not len(index), origin
        )
