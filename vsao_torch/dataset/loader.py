"""The AO channel on the fly inside a torch ``DataLoader``: :class:`AddAO`, a
transform for one sample dict or a collated batch, and :class:`WithAO`, a
map-style dataset that applies it to every sample of another.

An image's AO does not depend on its batch or on the process computing it:
per sample, per collated batch and in a worker it is bitwise one
:func:`~vsao_torch.voxel_ao` call's (tests/test_loader.py). Two recipes:

- CPU, in the workers: ``DataLoader(WithAO(ds, radius=0.1), num_workers=K)``;
  each worker computes its samples' AO (workers are forked or spawned: both
  classes pickle).
- GPU, in the main process: ``ao = AddAO(0.1, device="cuda")`` and
  ``batch = ao(batch)`` on each collated batch (CUDA cannot start in forked
  workers, and one batched call keeps the device busy). CUDA runs the
  float32 Triton kernels: close to the CPU's AO, not bitwise.

Example:
    >>> from torch.utils.data import DataLoader
    >>> loader = DataLoader(WithAO(dataset, radius=0.1), batch_size=8, num_workers=2)
    >>> batch = next(iter(loader))  # batch["ao"]: (8, 1, H, W)
"""
from __future__ import annotations

import inspect
from collections.abc import Mapping

import torch
from torch.utils.data import Dataset

from ..checks import check_device, check_radius
from ..methods import DEFAULT_PRESET, PRESETS, PosterPreset, configure, poster_ao, voxel_ao

__all__ = ["AddAO", "WithAO"]

#: Arguments of :func:`~vsao_torch.methods.voxel_ao` that a sample supplies
#: (by key) or that AddAO names itself, so they are not ``settings``.
_PER_SAMPLE = ("depth", "normals", "K", "radius", "preset")
#: voxel_ao's keywords that are not preset settings, read from its signature (one list to keep).
_CALL_SETTINGS = tuple(name for name, p in inspect.signature(voxel_ao).parameters.items()
                       if p.kind is p.KEYWORD_ONLY and name not in _PER_SAMPLE)


class AddAO:
    r"""Adds the VSAO accessibility of a sample's depth (and normals, K) to it.

    Args:
        radius: AO radius R in scene units.
        preset: a VSAO preset name (:data:`~vsao_torch.methods.PRESETS`).
        key_depth, key_normals, key_K: where the inputs are in the sample.
            A missing (or None) normals entry is estimated from depth by the
            operator; ``key_normals=None`` always estimates them.
        key_out: where the AO goes.
        device: where to compute: depth, normals and K are moved there first
            and returned there, with the AO (default: where the depth is).
        **settings: further keyword arguments of :func:`~vsao_torch.voxel_ao`
            (``directions``, ``steps``, ``blur``, ``thickness``, ``bins``, ...).

    Returns:
        ``__call__(sample)``: a new dict, the sample's entries (inputs moved
        to ``device`` when given) and ``key_out``: the accessibility in
        [0, 1], the depth's dtype and shape, background 1.

    Shape:
        One sample: depth (1, H, W) or (H, W), normals (3, H, W), K (3, 3).
        A collated batch: depth (B, 1, H, W), normals (B, 3, H, W), K (B, 3, 3)
        or (3, 3). AO: the depth's shape.

    The sample's own tensors are not changed; entries other than the three
    inputs are passed through as they are.
    """

    def __init__(self, radius: float, preset: str = DEFAULT_PRESET, key_depth: str = "depth",
                 key_normals: str | None = "normals", key_K: str = "K", key_out: str = "ao", device=None,
                 **settings):
        self.radius = check_radius(radius, "AddAO")
        if preset not in PRESETS:
            raise ValueError(f"AddAO: `preset` must be one of {sorted(PRESETS)}, got {preset!r}")
        taken = sorted(set(settings) & set(_PER_SAMPLE))
        if taken:
            raise TypeError(f"AddAO: {taken} come from the sample or from AddAO's own arguments, not from **settings")
        try:  # fail here, not in a worker at the first batch
            configure(preset, {k: v for k, v in settings.items() if k not in _CALL_SETTINGS})
        except ValueError as e:
            raise TypeError(f"AddAO: `settings` must be settings of the preset or keyword arguments of voxel_ao: {e}") \
                from None
        self.preset, self.settings = preset, settings
        self.key_depth, self.key_normals, self.key_K, self.key_out = key_depth, key_normals, key_K, key_out
        self.device = check_device(device)

    def __call__(self, sample: Mapping) -> dict:
        if not isinstance(sample, Mapping):
            raise TypeError(f"AddAO takes a sample dict (or a collated batch of them), got {type(sample).__name__}")
        out = dict(sample)
        depth = self._get(out, self.key_depth)
        batched = depth.dim() == 4
        if not ((batched and depth.shape[1] == 1) or depth.dim() == 2 or (depth.dim() == 3 and depth.shape[0] == 1)):
            raise ValueError(f"AddAO: sample[{self.key_depth!r}] must have shape (1, H, W) or (H, W) for one "
                             f"sample, (B, 1, H, W) for a batch; got {tuple(depth.shape)}")
        B, (H, W) = (depth.shape[0] if batched else 1), depth.shape[-2:]

        normals = None
        if self.key_normals is not None and out.get(self.key_normals) is not None:
            normals = self._get(out, self.key_normals)
            want = (B, 3, H, W) if batched else (3, H, W)
            if tuple(normals.shape) != want:
                raise ValueError(f"AddAO: sample[{self.key_normals!r}] must have shape {want} to match "
                                 f"sample[{self.key_depth!r}] {tuple(depth.shape)}; got {tuple(normals.shape)}")

        K = None
        if self.key_K in out:
            K = self._get(out, self.key_K)
            want = "(3, 3) or (B, 3, 3)" if batched else "(3, 3)"
            if not (K.shape == (3, 3) or (batched and K.shape == (B, 3, 3))):
                raise ValueError(f"AddAO: sample[{self.key_K!r}] must have shape {want} (B = {B}); "
                                 f"got {tuple(K.shape)}")
        elif not isinstance(PRESETS[self.preset], PosterPreset):
            raise KeyError(f"AddAO: preset {self.preset!r} needs the intrinsics: no key {self.key_K!r} in the "
                           f"sample (keys: {sorted(map(str, out))}); set key_K to where they are")

        if self.device is not None:  # the inputs go with the AO, so a training step finds all on one device
            depth = out[self.key_depth] = depth.to(self.device)
            if normals is not None:
                normals = out[self.key_normals] = normals.to(self.device)
            if K is not None:
                K = out[self.key_K] = K.to(self.device)
        with torch.no_grad():
            if isinstance(PRESETS[self.preset], PosterPreset):  # the box count: no radius, normals or K
                ao = poster_ao(depth.reshape(B, 1, H, W), preset=self.preset, **self.settings)
            else:
                ao = voxel_ao(depth.reshape(B, 1, H, W), None if normals is None else normals.reshape(B, 3, H, W),
                              K, radius=self.radius, preset=self.preset, **self.settings)
        out[self.key_out] = ao.reshape(depth.shape)
        return out

    def _get(self, sample, key):
        if key not in sample:
            raise KeyError(f"AddAO: no key {key!r} in the sample (keys: {sorted(map(str, sample))})")
        v = sample[key]
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"AddAO: sample[{key!r}] must be a torch.Tensor, got {type(v).__name__}"
                            + (" (torch.from_numpy it in the dataset)" if hasattr(v, "__array__") else ""))
        return v

    def __repr__(self):
        keys = (("key_depth", self.key_depth, "depth"), ("key_normals", self.key_normals, "normals"),
                ("key_K", self.key_K, "K"), ("key_out", self.key_out, "ao"), ("device", self.device, None))
        extra = [f"{k}={v!r}" for k, v, default in keys if v != default]
        extra += [f"{k}={v!r}" for k, v in self.settings.items()]
        return f"AddAO(radius={self.radius!r}, preset={self.preset!r}" + "".join(", " + e for e in extra) + ")"


class WithAO(Dataset):
    """A map-style dataset of sample dicts, each returned with its AO added
    by :class:`AddAO` (``len`` and indexing delegate to ``dataset``).

    Args:
        dataset: a map-style dataset whose items are dicts with depth (1, H, W)
            or (H, W), K (3, 3) and optionally normals (3, H, W).
        radius, **kwargs: the arguments of :class:`AddAO`.
    """

    def __init__(self, dataset, radius: float, **kwargs):
        self.dataset = dataset
        self.transform = AddAO(radius, **kwargs)

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, index):
        return self.transform(self.dataset[index])

    def __repr__(self):
        return f"WithAO({self.dataset!r}, {self.transform!r})"
