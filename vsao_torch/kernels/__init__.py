"""Fused kernels for the hot paths of VSAO, each tested against the readable
oracle it replaces (tests/test_kernels.py):

- :func:`march`: the oriented march, per pixel, all rays and steps fused,
  stopping at a ray's first hit (``march_cpu``, serial rows on the shared pool); bitwise
  equal to :func:`vsao_torch.methods.vsao.march_voxels_torch` in float64;
  ``traversal="dda"`` and ``"pyramid"`` (stages "march_dda", "march_pyramid")
  bitwise their torch oracles (tests/test_march.py, tests/test_pyramid.py).
  On CUDA tensors Triton kernels (float32, tiles of 8 x 16 pixels), tested
  under ``TRITON_INTERPRET=1`` on CPU: ``march_triton`` for the steps
  (tests/test_kernels_triton.py), ``traverse_triton`` for both exact
  traversals, one kernel (tests/test_kernels_triton_traverse.py).
- :func:`voxelize_mesh`: every surface layer of a mesh by rasterizing its
  triangles once per view (Eisemann and Decoret's single pass, crossings
  resolved by the Embree voxelizer's own rules; ``meshvox_cpu``), against
  :func:`vsao_torch.voxel.mesh.voxelize_mesh_embree` (Embree multi-hit).
- :func:`pack_bins`: bin indices into voxel words, no temporaries
  (``pack_cpu``; CUDA: ``pack_triton``), bitwise
  :func:`vsao_torch.voxel.pack.pack_bins_torch`.
- :func:`box_counts`: the poster's box count, per pixel (``poster_cpu``;
  CUDA: ``poster_triton``), bitwise
  :func:`vsao_torch.methods.poster.box_counts_torch` (integers).
- :func:`edge_aware_blur`: the 5x5 edge-aware blur, per pixel, each pair's
  depth weight computed once (``blur_cpu``); bitwise
  :func:`vsao_torch.methods.screen.edge_aware_blur_torch` in float64. CUDA:
  ``blur_triton``, float32, within 2e-6 of the oracle.
- :func:`peer_ao`: the raw (pre-blur) AO of the screen-space peers SSAO, HBAO,
  GTAO and VBAO, per pixel, all samples fused (``peers_cpu``); against
  :func:`vsao_torch.methods.screen.peer_ao_torch` (tests/test_kernels_peers.py:
  within 1e-12 in float64, numba's libm acos/cos/sin against torch's MKL VML).

The Triton kernels are tested under ``TRITON_INTERPRET=1`` on CPU tensors
(tests/test_kernels_triton.py, tests/test_kernels_triton_stages.py).

One interface: every function here takes any tensor and picks what serves
it itself (:func:`backend`), its torch oracle included, so callers never
branch on the backend. The backend is chosen once, at import (as trimesh
picks Embree for rays): numba for CPU tensors when numba is importable, else
the torch oracles; the environment variable ``VSAO_KERNELS=torch`` forces
the oracles, and so does ``torch.compile`` while it traces. CUDA
tensors take the Triton kernels where triton is installed (CUDA builds of
torch bring it): the step march and the exact traversals (``march_dda``,
``march_pyramid``: the pyramid's levels are built by torch ops on the
device), packing, the box count, the blur and the mesh voxelizer
(``meshvox_triton``: triangles set up, rasterized into per-pixel crossing
lists and resolved on the device; ``methods.vsao.mesh_voxel_ao``). Range fitting is torch ops
on any device (:func:`vsao_torch.voxel.grid.foreground_quantiles`: topk, no
per-image loop). Compiled code is cached on disk by numba
(``cache=True``: beside the package, or under ``~/.cache/numba`` where the
package folder is read-only; ``NUMBA_CACHE_DIR`` moves it).
"""
from __future__ import annotations

import importlib.util
import os

__all__ = ["BACKEND", "TRITON", "CUDA_KERNELS", "available", "backend", "march", "voxelize_mesh", "pack_bins",
           "box_counts", "edge_aware_blur", "peer_ao", "PEERS"]

#: Whether ``VSAO_KERNELS=torch`` asks for the oracles everywhere.
_ORACLES_ONLY = os.environ.get("VSAO_KERNELS", "").lower() == "torch"
#: What serves CPU tensors: "numba" or "torch" (the oracles).
BACKEND = "torch" if _ORACLES_ONLY or importlib.util.find_spec("numba") is None else "numba"


#: Whether the Triton kernels serve CUDA tensors. Found, never imported here: triton loads at the
#: first CUDA launch (importing it after a GL render crashes; see vsao_torch.render). The Triton
#: modules import no numba module (what they share with the CPU kernels is in ``kernels.shared`` and
#: ``vsao_torch.constants``), so they serve without numba; ``VSAO_KERNELS=torch`` turns them off too.
TRITON = not _ORACLES_ONLY and importlib.util.find_spec("triton") is not None

#: The stages with a Triton kernel for CUDA tensors.
CUDA_KERNELS = ("march", "march_dda", "march_pyramid", "pack_bins", "box_counts", "edge_aware_blur", "voxelize_mesh",
                "ssao", "hbao", "gtao", "vbao")


def backend(device, kernel: str) -> str:
    """What serves stage ``kernel`` for tensors on ``device``: "numba" (CPU), "triton" (CUDA, the
    stages of :data:`CUDA_KERNELS`) or "torch" (the oracle: ``VSAO_KERNELS=torch``, numba missing,
    other devices, CUDA without triton, and while ``torch.compile`` traces, since dynamo cannot
    trace into numba or Triton). Every ``kernels.X`` decides by it; no caller needs to."""
    import torch

    if torch.compiler.is_compiling():  # give dynamo the torch oracle
        return "torch"
    device = str(device)
    if device == "cpu":
        return BACKEND
    if kernel in CUDA_KERNELS and TRITON and device.startswith("cuda"):
        return "triton"
    return "torch"


def available(device, kernel: str) -> bool:
    """Whether a fused kernel (numba or Triton) serves ``kernel`` for tensors on ``device``
    (:func:`backend` is not "torch"); for tests and benchmarks that report it."""
    return backend(device, kernel) != "torch"


def march(voxels, near, far, depth, normals, K, radius, directions, steps, traversal="steps", pyramid=None):
    """The oriented march (contract of ``march_voxels_torch``): (B, 1, H, W) float64, NaN on background.
    ``traversal``: "steps", "dda" or "pyramid". CPU tensors: numba, bitwise the oracle in float64.
    CUDA: Triton in float32 (at most 0.1 % of pixels one ray apart from the oracle;
    tests/test_kernels_triton.py, tests/test_kernels_triton_traverse.py). Else the oracle
    (``march_voxels_torch``, ``march_voxels_dda_torch``, ``march_voxels_pyramid_torch``).
    ``pyramid``: for "pyramid" on a kernel, the flattened levels (``voxel.pyramid.flatten_pyramid``);
    built here from ``voxels`` when None (the oracle builds its own)."""
    how = backend(depth.device, {"steps": "march", "dda": "march_dda"}.get(traversal, "march_pyramid"))
    if how == "torch":
        from ..methods.vsao import march_voxels_torch  # the methods import this module: import on call

        return march_voxels_torch(voxels, near, far, depth, normals, K, radius, directions, steps, traversal)
    if traversal == "pyramid" and pyramid is None:
        from ..voxel.pyramid import build_pyramid, flatten_pyramid, pyramid_levels

        H, W = voxels.shape[-2:]
        pyramid = flatten_pyramid(build_pyramid(voxels.detach().contiguous(), pyramid_levels(H, W)))
    if how == "triton":  # triton loads (and compiles, once) on first use
        if traversal == "steps":
            from .march_triton import march_triton

            return march_triton(voxels, near, far, depth, normals, K, radius, directions, steps)
        from .traverse_triton import traverse_triton

        return traverse_triton(voxels, near, far, depth, normals, K, radius, directions, traversal=traversal,
                               pyramid=pyramid)
    from .march_cpu import oriented_ao_numba  # numba loads (and compiles, once) on first use

    return oriented_ao_numba(voxels, near, far, depth, normals, K, radius, directions, steps, traversal=traversal,
                             pyramid=pyramid)


def voxelize_mesh(mesh, cameras, near, far, bins, solid=True, thickness_bins=1):
    """Every surface layer of ``mesh`` seen from ``cameras`` (contract of
    :func:`vsao_torch.voxel.mesh.voxelize_mesh_embree`), on ``near``'s device: CUDA
    tensors take the Triton rasterizer (float32 coverage test, float64
    depths: bitwise the CPU kernel on the cases tested, <= 0.1 % of columns
    allowed; tests/test_kernels_triton_meshvox.py), anything else the CPU
    kernel (CUDA ranges without triton are read to the host, the voxels come back on the CPU).
    Without numba (or ``VSAO_KERNELS=torch``, or while ``torch.compile`` traces): the Embree
    multi-hit voxelizer, its oracle (voxels on the CPU)."""
    device = near.device if getattr(near, "is_cuda", False) else "cpu"  # numbers have no is_cuda
    how = backend(device, "voxelize_mesh")
    if how == "triton":
        from .meshvox_triton import voxelize_mesh_raster as on_device  # triton loads on first use

        return on_device(mesh, cameras, near, far, bins, solid=solid, thickness=thickness_bins)
    if getattr(near, "is_cuda", False):
        near, far = near.cpu(), far.cpu()
    if backend("cpu", "voxelize_mesh") == "torch":
        from ..voxel.mesh import voxelize_mesh_embree  # Embree loads only when mesh layers are asked for

        return voxelize_mesh_embree(mesh, cameras, near, far, bins, solid=solid, thickness_bins=thickness_bins)
    from .meshvox_cpu import voxelize_mesh_raster

    return voxelize_mesh_raster(mesh, cameras, near, far, bins, solid=solid, thickness=thickness_bins)


#: For each stage served through :func:`_serving`: (module, function) of its Triton kernel and its
#: numba kernel, modules relative to this package (imported on first use: triton and numba load only
#: when a kernel runs). The oracles are imported by import statements, which dynamo traces.
_KERNELS = {
    "pack_bins": ((".pack_triton", "pack_bins_triton"), (".pack_cpu", "pack_bins_numba")),
    "box_counts": ((".poster_triton", "box_counts_triton"), (".poster_cpu", "box_counts_numba")),
    "edge_aware_blur": ((".blur_triton", "edge_aware_blur_triton"), (".blur_cpu", "edge_aware_blur_numba")),
}


def _serving(kernel: str, how: str):
    """The kernel of stage ``kernel`` that :func:`backend`'s answer ``how`` ("triton" or "numba") names."""
    module, name = _KERNELS[kernel][("triton", "numba").index(how)]
    return getattr(importlib.import_module(module, __name__), name)


def pack_bins(k, bins, thickness):
    """Bin indices packed into voxel words (contract of :func:`vsao_torch.voxel.pack.pack_bins`;
    ``thickness`` an int, None, (B,) integers, one per image, or (B, 1, H, W), one per pixel). CUDA: Triton,
    CPU: numba; both bitwise the oracle (:func:`vsao_torch.voxel.pack.pack_bins_torch`, else)."""
    how = backend(k.device, "pack_bins")
    if how == "torch":
        from ..voxel.pack import pack_bins_torch as oracle  # the methods import this module: import on call

        return oracle(k, bins, thickness)
    return _serving("pack_bins", how)(k, bins, thickness)


def box_counts(voxels, bins_idx, window):
    """The poster's box count (contract of :func:`vsao_torch.methods.poster.box_counts_torch`;
    CUDA: Triton, CPU: numba; both bitwise the oracle, which serves anything else)."""
    how = backend(voxels.device, "box_counts")
    if how == "torch":
        from ..methods.poster import box_counts_torch as oracle

        return oracle(voxels, bins_idx, window)
    return _serving("box_counts", how)(voxels, bins_idx, window)


def edge_aware_blur(ao, depth, normals, radius):
    """The edge-aware blur of ``ao`` (contract of :func:`vsao_torch.methods.screen.edge_aware_blur_torch`).
    float64 ``ao``: CPU: numba, bitwise the oracle; CUDA: Triton in float32, within 2e-6 of it
    (tests/test_kernels_triton_stages.py). Other dtypes and devices: the oracle."""
    import torch

    how = backend(ao.device, "edge_aware_blur") if ao.dtype == torch.float64 else "torch"
    if how == "torch":
        from ..methods.screen import edge_aware_blur_torch as oracle

        return oracle(ao, depth, normals, radius)
    return _serving("edge_aware_blur", how)(ao, depth, normals, radius)


#: The screen-space peers :func:`peer_ao` serves.
PEERS = ("ssao", "hbao", "gtao", "vbao")


def peer_ao(name, depth, normals, K, radius, **params):
    """Raw (pre-blur) AO of peer ``name`` (one of :data:`PEERS`; contract of
    :func:`vsao_torch.methods.screen.peer_ao_torch`, ``params`` that method's: ssao ``samples``;
    hbao ``directions, steps``; gtao ``directions, steps, falloff``; vbao ``directions, steps,
    thickness``). ``normals`` as :func:`vsao_torch.methods.screen.prepare` returns them, K (B, 3, 3),
    radius > 0. Returns (ao (B, 1, H, W) float64, NaN on background; the oriented normals the blur
    reads, or None for the caller to compute them, methods.screen.facing_normals).

    CPU tensors: numba (``peers_cpu``), within 1e-12 of the oracle (tests/test_kernels_peers.py).

    CUDA tensors: Triton (``peers_triton``: float32 math, within 2e-5 of the oracle on all but
    threshold flips, tests/test_kernels_triton_peers.py under the interpreter), with the oriented
    normals its surface pass made. Anything else (``VSAO_KERNELS=torch``, torch.compile tracing, no
    triton): the torch oracle.
    """
    if name not in PEERS:
        raise ValueError(f"`name` must be one of {PEERS}, got {name!r}")
    how = backend(depth.device, name)
    if how == "torch":
        from ..methods.screen import peer_ao_torch as oracle  # the methods import this module: import on call

        return oracle(name, depth, normals, K, radius, **params)
    if how == "triton":
        from . import peers_triton

        ao = getattr(peers_triton, f"{name}_triton")(depth, normals, K, radius, **params)
        return ao, peers_triton.oriented_normals_triton(depth, normals, K)
    from .peers_cpu import peer_ao_numba  # numba loads (and compiles, once) on first use

    return peer_ao_numba(name, depth, normals, K, radius, **params)
