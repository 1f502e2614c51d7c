"""Scores of an AO image against a reference, on the same pixels.

``ssim``: scikit-image's SSIM, data_range 1, background set to 1 in both
images so that only geometry is compared; by default over scikit-image's
uniform 7x7 window (every figure of this project uses it), with
``gaussian=True`` over Wang et al.'s 11x11 Gaussian window (sigma 1.5,
population covariances), as papers report it. ``mae``: mean ``|a - b|`` over
foreground pixels. ``contact_mae``: the same over contact pixels, where the
reference is below 0.9 (creases and contact shadows, where AO matters).
``gross``: the share of foreground pixels off by more than 0.5 (an occluder
missed or invented: the errors a viewer sees as specks or holes).
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["ssim", "mae", "contact_mae", "gross", "score"]

#: ``|ao - ref|`` above which a pixel counts as a gross error (``gross``): half the
#: range, so the pixel is nearer the wrong end than the right one.
GROSS_ERROR = 0.5

#: Side of the Gaussian SSIM window: 2 * round(3.5 sigma) + 1 at sigma 1.5.
GAUSSIAN_WINDOW = 11


def _np(x):
    if isinstance(x, torch.Tensor):
        x = x.detach().float().cpu().numpy()
    return np.squeeze(np.asarray(x, dtype=np.float64))


def _prep(ao, ref, mask):
    a, r = _np(ao), _np(ref)
    if a.shape != r.shape or a.ndim != 2:
        raise ValueError(f"expected two (H, W) images of one shape, got {a.shape} and {r.shape}")
    m = np.ones_like(a, bool) if mask is None else _np(mask).astype(bool)
    if m.shape != a.shape:
        raise ValueError(f"`mask` must have shape {a.shape}, got {m.shape}")
    return a, r, m


def ssim(ao, ref, mask=None, gaussian: bool = False) -> float:
    """SSIM (scikit-image, data_range=1) with background (~mask) set to 1 in both.

    ``gaussian=False``: uniform 7x7 window (this project's figures);
    ``gaussian=True``: Wang et al. 2004's Gaussian window, sigma 1.5 (11x11),
    ``use_sample_covariance=False``, as papers report SSIM.
    """
    from skimage.metrics import structural_similarity

    a, r, m = _prep(ao, ref, mask)
    a, r = np.where(m, a, 1.0), np.where(m, r, 1.0)
    if gaussian:
        if min(a.shape) < GAUSSIAN_WINDOW:
            raise ValueError(f"Gaussian-window SSIM needs images of at least {GAUSSIAN_WINDOW}x{GAUSSIAN_WINDOW} "
                             f"pixels, got {a.shape}")
        return float(structural_similarity(a, r, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                           use_sample_covariance=False))
    win = min(7, *a.shape) if min(a.shape) >= 3 else None
    if win is None:
        raise ValueError(f"ssim needs images of at least 3x3 pixels, got {a.shape}")
    return float(structural_similarity(a, r, data_range=1.0, win_size=win - (1 - win % 2)))


def mae(ao, ref, mask=None) -> float:
    """Mean absolute difference over the mask (foreground); NaN if the mask is empty."""
    a, r, m = _prep(ao, ref, mask)
    return float(np.abs(a - r)[m].mean()) if m.any() else float("nan")


def contact_mae(ao, ref, mask=None, threshold: float = 0.9) -> float:
    """MAE over foreground pixels where the reference is below ``threshold``."""
    a, r, m = _prep(ao, ref, mask)
    return mae(a, r, m & (r < threshold))


def gross(ao, ref, mask=None, threshold: float = GROSS_ERROR) -> float:
    """Fraction of foreground pixels with ``|ao - ref|`` > ``threshold``; NaN if the mask is empty."""
    a, r, m = _prep(ao, ref, mask)
    return float((np.abs(a - r)[m] > threshold).mean()) if m.any() else float("nan")


def score(ao, ref, mask) -> dict:
    """``ssim`` (uniform 7x7 window), ``ssim_gaussian`` (Wang et al.'s window;
    NaN below 11x11 pixels), ``mae``, ``contact_mae`` and ``gross`` (share of
    foreground pixels off by more than 0.5)."""
    small = min(_np(ao).shape) < GAUSSIAN_WINDOW
    return {"ssim": ssim(ao, ref, mask), "ssim_gaussian": float("nan") if small else ssim(ao, ref, mask, gaussian=True),
            "mae": mae(ao, ref, mask), "contact_mae": contact_mae(ao, ref, mask), "gross": gross(ao, ref, mask)}
