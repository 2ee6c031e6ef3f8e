"""Batched data augmentations for point clouds and images, applied to replay-buffer samples.

From "On the Efficacy of 3D Point Cloud Reinforcement Learning" (https://arxiv.org/abs/2306.06799),
Sec. 4 and Appendix A: one random draw per sample, shared by all its points and stacked frames, and
independent draws across the batch (point jitter and dropout are per point by nature).

Every augmentation is an ``nn.Module`` acting on torch tensors on any device: a ``(B, k*N, C)`` cloud, a
``(B, C, H, W)`` image, or a dict observation (only the ``"points"`` / image entry is changed). Randomness
comes from the global torch RNG (seeded by SB3's ``set_random_seed``) or from a ``torch.Generator``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.preprocessing import is_image_space
from torch import nn

from sb3_pointcloud.common.preprocessing import is_point_cloud_space, visual_key
from sb3_pointcloud.pointcloud.layout import POINTS_KEY, default_layout, get_layout

Obs = th.Tensor | dict[str, th.Tensor]


class BaseAugmentation(nn.Module):
    """Base class: finds the tensor to augment (the obs, or its ``key`` entry) and draws random numbers.

    :param observation_space: the observation space (gives the channel layout and the Dict key).
    :param key: entry of Dict observations to augment; default ``"points"`` or the image entry.
    :param generator: optional ``torch.Generator`` (else the global torch RNG).

    Paper: https://arxiv.org/abs/2306.06799
    """

    #: Whether it moves each sample's xyz by one rigid motion (or not at all), point by point: distances
    #: between a sample's points, their order and their copies are kept, so a grouping by distance
    #: (farthest-point sampling, kNN) of an augmented copy is the un-augmented sample's
    rigid: bool = False
    #: Whether it only translates each sample's xyz (one offset per sample, the other channels as they are):
    #: then xyz relative to a point of the sample (a patch's centred coordinates) are the un-augmented
    #: sample's too. Implies :attr:`rigid`
    translation: bool = False

    def __init__(
        self,
        observation_space: spaces.Space | None = None,
        key: str | None = None,
        generator: th.Generator | None = None,
    ):
        super().__init__()
        if key is None and isinstance(observation_space, spaces.Dict):
            key = visual_key(observation_space)
        self.key = key
        self.generator = generator
        self.observation_space = observation_space

    def forward(self, obs: Obs) -> Obs:
        if isinstance(obs, Mapping):
            key = self.key or POINTS_KEY
            return {**obs, key: self.augment(obs[key])}
        return self.augment(obs)

    def augment(self, x: th.Tensor) -> th.Tensor:
        raise NotImplementedError

    def rand(self, *shape: int, like: th.Tensor) -> th.Tensor:
        """``Unif(0, 1)`` numbers on the device and dtype of ``like``, from the generator if any."""
        if self.generator is None:
            return th.rand(shape, device=like.device, dtype=like.dtype)
        r = th.rand(shape, generator=self.generator, device=self.generator.device)
        return r.to(device=like.device, dtype=like.dtype)

    def uniform(self, low: float, high: float, *shape: int, like: th.Tensor) -> th.Tensor:
        return low + (high - low) * self.rand(*shape, like=like)

    def randint(self, high: int, *shape: int, like: th.Tensor) -> th.Tensor:
        """Integers in ``[0, high)``."""
        r = self.rand(*shape, like=like)
        return (r * high).long().clamp_(max=high - 1)


class PointCloudAugmentation(BaseAugmentation):
    """Base class of point-cloud augmentations: knows the xyz / rgb slices and the frame count.

    :param observation_space: point-cloud space (``PointCloudBox``, ``Box((N, C))`` or Dict); if ``None``,
        xyz are channels 0-2 and rgb channels 3-5 when there are at least 6 channels.

    Paper: https://arxiv.org/abs/2306.06799
    """

    def __init__(
        self,
        observation_space: spaces.Space | None = None,
        key: str | None = None,
        generator: th.Generator | None = None,
    ):
        super().__init__(observation_space, key, generator)
        sub = observation_space
        if isinstance(sub, spaces.Dict):
            sub = sub[self.key or POINTS_KEY]
        self.layout = None if sub is None else (get_layout(sub) or default_layout(sub))

    def rgb_slice(self, x: th.Tensor) -> slice | None:
        if self.layout is not None:
            return self.layout.rgb_slice
        return slice(3, 6) if x.shape[-1] >= 6 else None

    def frame_stack(self) -> int:
        return 1 if self.layout is None else self.layout.frame_stack


class RandomShift3D(PointCloudAugmentation):
    """Add one ``Unif(-c, c)^3`` translation per sample to every point's xyz (paper: c = 0.15).

    Paper: https://arxiv.org/abs/2306.06799

    :param c: half-width of the shift, in the units of xyz: one for all axes, or one per axis ``(x, y, z)``
        (the paper's released DMC configs: ``[0.04, 0, 0.04]``, x and height only).
    """

    rigid = True
    translation = True

    def __init__(
        self, observation_space: spaces.Space | None = None, c: float | Sequence[float] = 0.15, **kwargs: Any
    ):
        super().__init__(observation_space, **kwargs)
        if not isinstance(c, (int, float)):
            c = [float(v) for v in c]
            if len(c) != 3 or min(c) < 0:
                raise ValueError(f"RandomShift3D's c is a half-width >= 0 or one per axis (x, y, z), got {c}")
        elif c < 0:
            raise ValueError(f"RandomShift3D's c is a half-width >= 0, got {c}")
        self.c = c

    def augment(self, x: th.Tensor) -> th.Tensor:
        if isinstance(self.c, list):  # per axis: the same draws, scaled per axis
            c = th.tensor(self.c, device=x.device, dtype=x.dtype)
            shift = (2 * self.rand(x.shape[0], 1, 3, like=x) - 1) * c
        else:
            shift = self.uniform(-self.c, self.c, x.shape[0], 1, 3, like=x)
        return th.cat([x[..., :3] + shift, x[..., 3:]], dim=-1)


class RandomZRotation(PointCloudAugmentation):
    """Rotate every point of a sample about the z axis by one angle ``Unif(-c, c)`` rad (paper: c = 0.15).

    Paper: https://arxiv.org/abs/2306.06799

    :param c: largest rotation angle in radians.
    """

    rigid = True

    def __init__(self, observation_space: spaces.Space | None = None, c: float = 0.15, **kwargs: Any):
        super().__init__(observation_space, **kwargs)
        self.c = c

    def augment(self, x: th.Tensor) -> th.Tensor:
        theta = self.uniform(-self.c, self.c, x.shape[0], 1, like=x)
        cos, sin = th.cos(theta), th.sin(theta)
        px, py = x[..., 0], x[..., 1]
        rx, ry = cos * px - sin * py, sin * px + cos * py
        return th.cat([rx[..., None], ry[..., None], x[..., 2:]], dim=-1)


class PointJitter(PointCloudAugmentation):
    """Per-point noise ``Unif(-sigma, sigma)^3`` on xyz (the one per-point draw; paper: sigma = 0.01).

    The paper's text says ``Unif(0, 0.01)``, its code draws from ``[-0.01, 0.01]``: the code's symmetric
    range is used, since a one-sided draw also moves the whole cloud by ``sigma / 2`` on average.

    Paper: https://arxiv.org/abs/2306.06799

    :param sigma: noise amplitude.
    """

    def __init__(self, observation_space: spaces.Space | None = None, sigma: float = 0.01, **kwargs: Any):
        super().__init__(observation_space, **kwargs)
        self.sigma = sigma

    def augment(self, x: th.Tensor) -> th.Tensor:
        noise = self.uniform(-self.sigma, self.sigma, x.shape[0], x.shape[1], 3, like=x)
        return th.cat([x[..., :3] + noise, x[..., 3:]], dim=-1)


class ColorJitter(PointCloudAugmentation):
    """torchvision-style colour jitter of the rgb channels, one draw per sample, in the fixed order
    brightness, contrast, saturation, hue; a no-op when the cloud has no rgb channels.

    Paper: https://arxiv.org/abs/2306.06799 (brightness, contrast, saturation, hue 0.5).

    :param brightness: factor drawn from ``[max(0, 1 - b), 1 + b]``.
    :param contrast: factor drawn from ``[max(0, 1 - c), 1 + c]`` (blend with the sample's mean grey).
    :param saturation: factor drawn from ``[max(0, 1 - s), 1 + s]`` (blend with the point's grey).
    :param hue: hue shift drawn from ``[-h, h]`` (fraction of the colour wheel, ``h <= 0.5``).
    """

    rigid = True

    def __init__(
        self,
        observation_space: spaces.Space | None = None,
        brightness: float = 0.5,
        contrast: float = 0.5,
        saturation: float = 0.5,
        hue: float = 0.5,
        **kwargs: Any,
    ):
        super().__init__(observation_space, **kwargs)
        if not 0 <= hue <= 0.5:
            raise ValueError(f"hue must be in [0, 0.5], got {hue}")
        self.brightness, self.contrast, self.saturation, self.hue = brightness, contrast, saturation, hue

    def _factor(self, amount: float, x: th.Tensor) -> th.Tensor:
        return self.uniform(max(0.0, 1 - amount), 1 + amount, x.shape[0], 1, 1, like=x)

    def augment(self, x: th.Tensor) -> th.Tensor:
        s = self.rgb_slice(x)
        if s is None:
            return x
        rgb = x[..., s]
        rgb = (rgb * self._factor(self.brightness, x)).clamp(0, 1)
        mean_grey = _grey(rgb).mean(dim=1, keepdim=True)
        rgb = _blend(rgb, mean_grey, self._factor(self.contrast, x))
        rgb = _blend(rgb, _grey(rgb), self._factor(self.saturation, x))
        if self.hue > 0:
            hsv = _rgb_to_hsv(rgb)
            h = (hsv[..., :1] + self.uniform(-self.hue, self.hue, x.shape[0], 1, 1, like=x)) % 1.0
            rgb = _hsv_to_rgb(th.cat([h, hsv[..., 1:]], dim=-1))
        return th.cat([x[..., : s.start], rgb, x[..., s.stop :]], dim=-1)


def _grey(rgb: th.Tensor) -> th.Tensor:
    return (0.299 * rgb[..., 0:1] + 0.587 * rgb[..., 1:2] + 0.114 * rgb[..., 2:3]).expand_as(rgb)


def _blend(a: th.Tensor, b: th.Tensor, ratio: th.Tensor) -> th.Tensor:
    return (ratio * a + (1 - ratio) * b).clamp(0, 1)


def _rgb_to_hsv(rgb: th.Tensor) -> th.Tensor:
    r, g, b = rgb.unbind(-1)
    maxc, _ = rgb.max(dim=-1)
    minc, _ = rgb.min(dim=-1)
    delta = maxc - minc
    safe = th.where(delta > 0, delta, th.ones_like(delta))
    rc, gc, bc = (maxc - r) / safe, (maxc - g) / safe, (maxc - b) / safe
    h = th.where(maxc == r, bc - gc, th.where(maxc == g, 2.0 + rc - bc, 4.0 + gc - rc))
    h = th.where(delta > 0, (h / 6.0) % 1.0, th.zeros_like(h))
    s = th.where(maxc > 0, delta / th.where(maxc > 0, maxc, th.ones_like(maxc)), th.zeros_like(maxc))
    return th.stack([h, s, maxc], dim=-1)


def _hsv_to_rgb(hsv: th.Tensor) -> th.Tensor:
    h, s, v = hsv.unbind(-1)
    k = th.stack([(5 + h * 6) % 6, (3 + h * 6) % 6, (1 + h * 6) % 6], dim=-1)
    return v[..., None] - (v * s)[..., None] * (th.minimum(k, 4 - k).clamp(0, 1))


class PointDropout(PointCloudAugmentation):
    """Drop a fraction ``p`` of the points of each frame and fill their slots with repeats of kept points of
    the same sample and frame: the shape (and frame ids) stay, and max-pooling networks only see kept points.

    Paper: https://arxiv.org/abs/2306.06799 (dropout of 20% of the points).

    :param p: fraction of points dropped per frame (rounded down; at least one point is kept).
    """

    def __init__(self, observation_space: spaces.Space | None = None, p: float = 0.2, **kwargs: Any):
        super().__init__(observation_space, **kwargs)
        if not 0 <= p < 1:
            raise ValueError(f"p must be in [0, 1), got {p}")
        self.p = p

    def augment(self, x: th.Tensor) -> th.Tensor:
        b, n, c = x.shape
        k = self.frame_stack()
        groups = x.reshape(b * k, n // k, c)  # one group per (sample, frame)
        g, m = groups.shape[:2]
        n_drop = min(int(self.p * m), m - 1)
        if n_drop == 0:
            return x
        order = th.argsort(self.rand(g, m, like=x), dim=1)
        kept, dropped = order[:, : m - n_drop], order[:, m - n_drop :]
        fill = th.gather(kept, 1, self.randint(m - n_drop, g, n_drop, like=x))
        index = th.arange(m, device=x.device).expand(g, m).scatter(1, dropped, fill)
        return th.gather(groups, 1, index[..., None].expand(g, m, c)).reshape(b, n, c)


class RandomShift2D(BaseAugmentation):
    """DrQ's random shift: replicate-pad by ``pad`` pixels and crop back at a random integer offset per sample
    (shared by all stacked channels). Exact integer shifts (a window of the padded image), also for
    non-square images.

    Paper: https://arxiv.org/abs/2306.06799 (2D baseline), DrQ: https://arxiv.org/abs/2004.13649

    :param pad: largest shift in pixels.
    """

    def __init__(self, observation_space: spaces.Space | None = None, pad: int = 4, **kwargs: Any):
        super().__init__(observation_space, **kwargs)
        self.pad = pad

    def augment(self, x: th.Tensor) -> th.Tensor:
        if x.dim() != 4:
            raise ValueError(f"RandomShift2D takes (B, C, H, W) images, got shape {tuple(x.shape)}")
        b, _, h, w = x.shape
        p = self.pad
        xf = x if x.is_floating_point() else x.float()
        padded = F.pad(xf, (p, p, p, p), mode="replicate")
        shift = self.randint(2 * p + 1, b, 2, like=xf)
        # every (h, w) window of the padded image as a view (B, C, 2p + 1, 2p + 1, H, W), then each sample's
        # window picked by one index: the pixels of two gathers, 2.8x faster on CPU (32 x 9 x 84 x 84)
        windows = padded.unfold(2, h, 1).unfold(3, w, 1)
        return windows[th.arange(b, device=x.device), :, shift[:, 0], shift[:, 1]]


class Augmentation(nn.Module):
    """Apply augmentations in sequence (``Augmentation(RandomShift3D(space), RandomZRotation(space))``).

    Paper: https://arxiv.org/abs/2306.06799
    """

    def __init__(self, *augmentations: nn.Module):
        super().__init__()
        self.augmentations = nn.ModuleList(augmentations)

    def forward(self, obs: Obs) -> Obs:
        for aug in self.augmentations:
            obs = aug(obs)
        return obs

    def __len__(self) -> int:
        return len(self.augmentations)

    @property
    def rigid(self) -> bool:
        """Whether every augmentation is rigid (:attr:`BaseAugmentation.rigid`; other modules are not)."""
        return all(getattr(aug, "rigid", False) for aug in self.augmentations)

    @property
    def translation(self) -> bool:
        """Whether every augmentation only translates (:attr:`BaseAugmentation.translation`)."""
        return all(getattr(aug, "translation", False) for aug in self.augmentations)


AUGMENTATIONS: dict[str, Callable[..., BaseAugmentation]] = {
    "shift": RandomShift3D,
    "rotate": RandomZRotation,
    "jitter": PointJitter,
    "color": ColorJitter,
    "dropout": PointDropout,
    "shift2d": RandomShift2D,
}


def default_augmentations(observation_space: spaces.Space) -> list[str]:
    """Defaults: ``["shift"]`` for point clouds (the paper applies one 3D augmentation, a shift *or* a
    z-rotation; the shift is the analogue of DrQ's), ``["shift2d"]`` for images, none otherwise (e.g. state
    vectors)."""
    sub = observation_space
    if isinstance(sub, spaces.Dict):
        try:
            sub = sub[visual_key(sub)]
        except ValueError:  # no visual entry
            return []
    if is_image_space(sub, check_channels=False):
        return ["shift2d"]
    return ["shift"] if is_point_cloud_space(sub) else []


def make_augmentation(
    names: str | Sequence[str] | Mapping[str, dict[str, Any]] | nn.Module | None,
    observation_space: spaces.Space | None = None,
    generator: th.Generator | None = None,
) -> Augmentation:
    """Build an :class:`Augmentation` from config names.

    :param names: ``"shift"``, ``"rotate"``, ``"jitter"``, ``"color"``, ``"dropout"``, ``"shift2d"``,
        ``"default"`` (the paper's for the space); a list of those (also ``"shift+rotate"``); a mapping
        ``{name: kwargs}``; a module (wrapped as is); or ``None`` (no augmentation).
    :param observation_space: gives channel layout and Dict key.
    :param generator: optional ``torch.Generator`` shared by all augmentations.
    """
    if names is None:
        return Augmentation()
    if isinstance(names, Augmentation):
        return names
    if isinstance(names, nn.Module):
        return Augmentation(names)
    if isinstance(names, str):
        if names == "default":
            if observation_space is None:
                raise ValueError("'default' augmentations need the observation space")
            names = default_augmentations(observation_space)
        else:
            names = [n for n in names.split("+") if n]
    items = names.items() if isinstance(names, Mapping) else [(n, {}) for n in names]
    augs = []
    for name, kwargs in items:
        if name not in AUGMENTATIONS:
            raise ValueError(f"Unknown augmentation {name!r}, choose from {sorted(AUGMENTATIONS)}")
        augs.append(AUGMENTATIONS[name](observation_space, generator=generator, **kwargs))
    return Augmentation(*augs)


class _AugmentedSampleMixin:
    """Augment ``observations`` and ``next_observations`` of every sampled batch (independent draws)."""

    def _init_augment(self, augmentations: Any) -> None:
        space, device = self.observation_space, self.device  # type: ignore[attr-defined]
        self.augment = make_augmentation(augmentations, space).to(device)

    def sample(self, batch_size: int, env: Any = None) -> Any:
        data = super().sample(batch_size, env)  # type: ignore[misc]
        return data._replace(
            observations=self.augment(data.observations),
            next_observations=self.augment(data.next_observations),
        )


class AugmentedReplayBuffer(_AugmentedSampleMixin, ReplayBuffer):
    """SB3 ``ReplayBuffer`` whose samples are augmented: the hook to use the paper's augmentations with
    plain SAC (RAD-style, SB3's gradient routing), e.g.
    ``SAC("PointCloudPolicy", env, replay_buffer_class=AugmentedReplayBuffer,
    replay_buffer_kwargs=dict(augmentations="shift"))``.
    For DrQ's averaged targets and routing use :class:`~sb3_pointcloud.drq.DrQ` instead.

    Paper: https://arxiv.org/abs/2306.06799

    :param augmentations: as for :func:`make_augmentation` (default: the paper's for the space).
    """

    def __init__(self, *args: Any, augmentations: Any = "default", **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._init_augment(augmentations)


class AugmentedDictReplayBuffer(_AugmentedSampleMixin, DictReplayBuffer):
    """:class:`AugmentedReplayBuffer` for Dict observations (only ``"points"`` / the image is augmented).

    Paper: https://arxiv.org/abs/2306.06799
    """

    def __init__(self, *args: Any, augmentations: Any = "default", **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._init_augment(augmentations)


__all__ = [
    "AUGMENTATIONS",
    "Augmentation",
    "AugmentedDictReplayBuffer",
    "AugmentedReplayBuffer",
    "BaseAugmentation",
    "ColorJitter",
    "PointDropout",
    "PointJitter",
    "RandomShift2D",
    "RandomShift3D",
    "RandomZRotation",
    "default_augmentations",
    "make_augmentation",
]
