"""Input checks shared by the operators: each error names the argument, what it got and what it expects."""
from __future__ import annotations

import torch

_FLOATS = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


def check_depth(depth, name: str = "depth") -> None:
    if not isinstance(depth, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor of shape (B, 1, H, W), got {type(depth).__name__}")
    if depth.dim() != 4 or depth.shape[1] != 1:
        raise ValueError(f"`{name}` must have shape (B, 1, H, W), got {tuple(depth.shape)}")
    if depth.dtype not in _FLOATS:
        raise TypeError(f"`{name}` must be a float tensor (float16/bfloat16/float32/float64), got {depth.dtype}")


def check_normals(normals, depth, name: str = "normals") -> None:
    if not isinstance(normals, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor of shape (B, 3, H, W), got {type(normals).__name__}")
    B, _, H, W = depth.shape
    if tuple(normals.shape) != (B, 3, H, W):
        raise ValueError(f"`{name}` must have shape (B, 3, H, W) = {(B, 3, H, W)} to match depth, got {tuple(normals.shape)}")
    if normals.dtype not in _FLOATS:
        raise TypeError(f"`{name}` must be a float tensor, got {normals.dtype}")
    if normals.device != depth.device:
        raise ValueError(f"`{name}` is on {normals.device} but depth is on {depth.device}; put both on one device")


def check_K(K, depth, name: str = "K") -> torch.Tensor:
    """Returns K as (B, 3, 3)."""
    if not isinstance(K, torch.Tensor):
        raise TypeError(f"`{name}` must be a torch.Tensor of shape (3, 3) or (B, 3, 3), got {type(K).__name__}")
    B = depth.shape[0]
    if K.shape == (3, 3):
        K = K.expand(B, 3, 3)
    if K.dim() != 3 or K.shape[1:] != (3, 3) or K.shape[0] not in (1, B):
        raise ValueError(f"`{name}` must have shape (3, 3) or (B, 3, 3) with B = {B}, got {tuple(K.shape)}")
    if not K.dtype.is_floating_point:
        raise TypeError(f"`{name}` must be a float tensor, got {K.dtype}")
    if K.device != depth.device:
        raise ValueError(f"`{name}` is on {K.device} but depth is on {depth.device}; put both on one device")
    return K.expand(B, 3, 3)


def check_radius(radius, who: str) -> float:
    """A finite, non-negative AO distance in scene units, as a float."""
    import math

    if not isinstance(radius, (int, float)) or isinstance(radius, bool) or not math.isfinite(radius) or radius < 0:
        raise ValueError(f"{who} needs `radius`, a non-negative AO distance in scene units; got {radius!r}")
    return float(radius)


def check_count(value, name: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < 1:
        raise ValueError(f"`{name}` must be a positive integer, got {value!r}")
    return value
