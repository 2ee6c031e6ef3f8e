"""Visualisation of point-cloud observations: per-step images and GIFs (``python -m sb3_pointcloud.viz``).

:mod:`~sb3_pointcloud.viz.render` and :mod:`~sb3_pointcloud.viz.view` need matplotlib (the ``extra``
dependencies); they are imported on first use, so :mod:`~sb3_pointcloud.pointcloud.colors` stays light.
"""

from __future__ import annotations

import importlib
from typing import Any

from sb3_pointcloud.pointcloud.colors import GROUP_COLORS

_LAZY = {
    "PointCloudFigure": "render",
    "save_gif": "render",
    "save_png": "render",
    "EpisodeViewer": "view",
    "main": "view",
    "run_viewer": "view",
}

__all__ = ["GROUP_COLORS", "EpisodeViewer", "PointCloudFigure", "main", "run_viewer", "save_gif", "save_png"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"sb3_pointcloud.viz.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
