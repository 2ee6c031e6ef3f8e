"""Headless rendering of camera frames and point clouds with matplotlib's Agg canvas (no pyplot, so no
global backend is changed and no display is needed).

One figure per time step: for each camera its RGB image and depth map, beside the processed point cloud
seen from two viewpoints. Clouds are drawn as 2D scatter plots of an orthographic projection, painted
back to front (depth sorting), which is much faster than ``mplot3d`` and looks the same for points.
The figure is built once and its artists are updated in place, so a step costs one Agg draw.

Point colours (``color=``, see :mod:`sb3_pointcloud.pointcloud.colors`):

- ``"rgb"``: the points' own colours (``r g b`` channels; height if the cloud has none).
- ``"group"``: one fixed colour per group (ground grey ``(0.6, 0.6, 0.6)``, agent orange, object blue,
  robot green, target red, points of unknown group near-black, other groups in further colours).
- ``"frame"``: the frame a point comes from in a stacked observation (``viridis`` from the oldest
  frame, dark purple, to the newest, yellow).

The world is z-up; a view is given by matplotlib's ``(azimuth, elevation)`` in degrees.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from sb3_pointcloud.pointcloud.camera import CameraFrame
from sb3_pointcloud.pointcloud.colors import (
    GROUP_COLORS,
    UNKNOWN_GROUP,
    frame_colors,
    group_color,
    group_colors,
    height_colors,
)

__all__ = [
    "COLOR_MODES",
    "DEFAULT_VIEWS",
    "GROUP_COLORS",
    "UNKNOWN_GROUP",
    "Bounds",
    "PointCloudFigure",
    "frame_colors",
    "group_color",
    "group_colors",
    "height_colors",
    "project",
    "save_gif",
    "save_png",
    "view_basis",
]

COLOR_MODES = ("rgb", "group", "frame")
DEFAULT_VIEWS: tuple[tuple[float, float], ...] = ((-60.0, 25.0), (30.0, 65.0))


def view_basis(azim: float, elev: float) -> np.ndarray:
    """``(3, 3)`` rows: screen right, screen up and towards-the-viewer unit vectors of a view from
    azimuth ``azim`` and elevation ``elev`` (degrees, matplotlib's convention, z up)."""
    a, e = np.deg2rad(azim), np.deg2rad(elev)
    towards = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    right = np.array([-np.sin(a), np.cos(a), 0.0])
    up = np.cross(towards, right)
    return np.stack([right, up, towards])


def project(xyz: np.ndarray, azim: float, elev: float) -> tuple[np.ndarray, np.ndarray]:
    """Orthographic projection: ``(P, 2)`` screen coordinates and ``(P,)`` depth (larger = nearer)."""
    coords = np.asarray(xyz, dtype=np.float64) @ view_basis(azim, elev).T
    return coords[:, :2], coords[:, 2]


class Bounds:
    """Running axis-aligned bounds of the clouds of an episode, so views do not jump between steps."""

    def __init__(self) -> None:
        self.low: np.ndarray | None = None
        self.high: np.ndarray | None = None

    def update(self, xyz: np.ndarray) -> None:
        if len(xyz) == 0:
            return
        low, high = xyz.min(axis=0), xyz.max(axis=0)
        self.low = low if self.low is None else np.minimum(self.low, low)
        self.high = high if self.high is None else np.maximum(self.high, high)

    def sphere(self) -> tuple[np.ndarray, float]:
        """Centre and radius of the bounding sphere (radius at least 0.05)."""
        if self.low is None or self.high is None:
            return np.zeros(3), 1.0
        centre = (self.low + self.high) / 2.0
        return centre, max(float(np.linalg.norm(self.high - self.low)) / 2.0, 0.05)


class PointCloudFigure:
    """A reusable figure: per camera an RGB and a depth panel, and the cloud from ``views``.

    :param num_cameras: camera rows (0: clouds only).
    :param views: ``(azimuth, elevation)`` pairs in degrees, one cloud panel each.
    :param dpi: resolution; the image is ``figsize * dpi`` pixels (see :attr:`size`).
    :param point_size: marker area in points²; default scales with the panel size.
    :param max_depth: depth maps are coloured up to this depth (e.g. the processor's distance clip);
        farther pixels are white, like pixels without a return.
    """

    def __init__(
        self,
        num_cameras: int = 1,
        views: Sequence[tuple[float, float]] = DEFAULT_VIEWS,
        dpi: int = 80,
        point_size: float | None = None,
        max_depth: float | None = None,
    ):
        self.num_cameras = num_cameras
        self.max_depth = max_depth
        self.views = tuple(views)
        rows = max(num_cameras, 1)
        image_cols = 2 if num_cameras else 0
        panel = 3.0
        width = image_cols * panel * 0.8 + len(self.views) * panel * 1.1
        self.fig = Figure(figsize=(width, rows * panel * 0.8 + 0.5), dpi=dpi)
        FigureCanvasAgg(self.fig)
        ratios = [0.8] * image_cols + [1.1 * rows] * len(self.views)
        grid = self.fig.add_gridspec(
            rows, image_cols + len(self.views), width_ratios=ratios, left=0.01, right=0.99, bottom=0.02,
            top=1.0 - 0.5 / (rows * panel * 0.8 + 0.5) - 0.02, wspace=0.05, hspace=0.15,
        )  # fmt: skip
        self._rgb_axes = [self.fig.add_subplot(grid[r, 0]) for r in range(num_cameras)]
        self._depth_axes = [self.fig.add_subplot(grid[r, 1]) for r in range(num_cameras)]
        self._view_axes = [self.fig.add_subplot(grid[:, image_cols + i]) for i in range(len(self.views))]
        for ax in (*self._rgb_axes, *self._depth_axes, *self._view_axes):
            ax.set_xticks([])
            ax.set_yticks([])
        for ax in self._view_axes:
            ax.set_aspect("equal")
        self._images: list = [None] * num_cameras
        self._depths: list = [None] * num_cameras
        size = point_size if point_size is not None else 4.0 * (dpi / 80.0) ** 2
        self._scatters = [ax.scatter([], [], s=size, edgecolors="none") for ax in self._view_axes]
        self._triads = [self._make_triad(ax) for ax in self._view_axes]
        self._legend_key: tuple | None = None
        self._title = self.fig.suptitle("", fontsize=9)
        self.bounds = Bounds()

    @staticmethod
    def _make_triad(ax) -> list:
        colors = ("tab:red", "tab:green", "tab:blue")
        lines = [ax.plot([], [], color=c, lw=1.2)[0] for c in colors]
        labels = [
            ax.text(0, 0, n, color=c, fontsize=7, ha="center", va="center")
            for n, c in zip("xyz", colors, strict=True)
        ]
        return lines + labels

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` of the rendered image in pixels."""
        width, height = self.fig.canvas.get_width_height()
        return int(width), int(height)

    def reset(self) -> None:
        """Forget the running bounds (call at the start of an episode)."""
        self.bounds = Bounds()

    def update(
        self,
        frames: Sequence[CameraFrame],
        xyz: np.ndarray,
        colors: np.ndarray,
        title: str = "",
        legend: Mapping[str, tuple[float, float, float]] | None = None,
    ) -> None:
        """Draw ``frames`` (the first ``num_cameras`` of them) and the cloud ``xyz`` ``(P, 3)`` with
        ``colors`` ``(P, 3)`` in [0, 1]; ``legend`` maps labels to colours (shown on the first view)."""
        for i, frame in enumerate(list(frames)[: self.num_cameras]):
            self._show_frame(i, frame)
        self.bounds.update(xyz)
        centre, radius = self.bounds.sphere()
        colors = np.clip(np.asarray(colors, dtype=np.float32), 0.0, 1.0)
        for ax, scatter, triad, (azim, elev) in zip(
            self._view_axes, self._scatters, self._triads, self.views, strict=True
        ):
            uv, depth = project(xyz, azim, elev)
            order = np.argsort(depth, kind="stable")  # far first: nearer points are painted on top
            scatter.set_offsets(uv[order] if len(uv) else np.zeros((0, 2)))
            scatter.set_facecolor(colors[order] if len(uv) else np.zeros((0, 3)))  # type: ignore[arg-type]
            centre_uv, _ = project(centre[None], azim, elev)
            cu, cv = float(centre_uv[0, 0]), float(centre_uv[0, 1])
            ax.set_xlim(cu - radius, cu + radius)
            ax.set_ylim(cv - radius, cv + radius)
            ax.set_title(f"azim {azim:g}°, elev {elev:g}°", fontsize=8)
            self._update_triad(triad, (cu - 0.8 * radius, cv - 0.8 * radius), 0.15 * radius, azim, elev)
        if legend is not None and tuple(legend) != self._legend_key:
            handles = [Patch(color=c, label=n) for n, c in legend.items()]
            self._view_axes[0].legend(handles=handles, loc="upper left", fontsize=7, framealpha=0.6)
            self._legend_key = tuple(legend)
        self._title.set_text(title)

    @staticmethod
    def _update_triad(triad: list, origin: tuple[float, float], length: float, azim: float, elev: float):
        basis = view_basis(azim, elev)
        for axis in range(3):
            du, dv = basis[0, axis] * length, basis[1, axis] * length
            triad[axis].set_data([origin[0], origin[0] + du], [origin[1], origin[1] + dv])
            triad[3 + axis].set_position((origin[0] + 1.35 * du, origin[1] + 1.35 * dv))

    def _show_frame(self, i: int, frame: CameraFrame) -> None:
        depth = np.asarray(frame.depth, dtype=np.float64)
        valid = np.isfinite(depth) & (depth > 0)
        masked = np.ma.masked_array(depth, ~valid)
        shown = valid if self.max_depth is None else valid & (depth <= self.max_depth)
        clipped = bool((valid & ~shown).any())
        low, high = (float(depth[shown].min()), float(depth[shown].max())) if shown.any() else (0.0, 1.0)
        if self._images[i] is None or self._images[i].get_array().shape[:2] != frame.rgb.shape[:2]:
            self._rgb_axes[i].clear()
            self._depth_axes[i].clear()
            for ax in (self._rgb_axes[i], self._depth_axes[i]):
                ax.set_xticks([])
                ax.set_yticks([])
            self._images[i] = self._rgb_axes[i].imshow(frame.rgb, interpolation="nearest")
            cmap = colormaps["viridis"].with_extremes(bad="white", over="white")
            self._depths[i] = self._depth_axes[i].imshow(masked, cmap=cmap, interpolation="nearest")
        else:
            self._images[i].set_data(frame.rgb)
            self._depths[i].set_data(masked)
        self._depths[i].set_clim(low, high if high > low else low + 1e-6)
        self._rgb_axes[i].set_title(f"{frame.name}: rgb", fontsize=8)
        clip = " (clip)" if clipped else ""
        self._depth_axes[i].set_title(f"depth {low:.2f} to {high:.2f} m{clip}", fontsize=8)

    def to_array(self) -> np.ndarray:
        """Draw the figure and return it as an ``(H, W, 3)`` uint8 image."""
        canvas = self.fig.canvas
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()  # type: ignore[attr-defined]


def save_png(image: np.ndarray, path) -> None:
    """Write an ``(H, W, 3)`` uint8 image as PNG (fast zlib level)."""
    from PIL import Image

    Image.fromarray(image).save(path, compress_level=1)


def save_gif(images: Sequence[np.ndarray], path, fps: float = 10.0) -> None:
    """Write ``images`` as a looping GIF animation (Pillow, matplotlib's own dependency; no ffmpeg)."""
    from PIL import Image

    if not images:
        raise ValueError("save_gif needs at least one image")
    frames = [Image.fromarray(image) for image in images]
    frames[0].save(
        path,
        save_all=True,
        append_images=frames[1:],
        duration=max(int(1000 / fps), 20),
        loop=0,
        optimize=False,
    )
