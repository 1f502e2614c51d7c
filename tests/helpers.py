"""What several test files share (imported as ``helpers``: pytest puts this
folder on sys.path): grazing-plane scenes for the march tests, and the
real ``vsao`` command with readers of the folder a dataset run writes."""
import json
import os
import subprocess
import sys

import numpy as np
import torch
import trimesh

from vsao_torch import Camera, look_at, render_gbuffer
from vsao_torch.voxel import depth_bins, fit_voxel_range, pack_bins, thickness_bins, voxelize_mesh_embree


# ---- grazing planes ------------------------------------------------------------------------------

def slab(top, size=40.0):
    """A 0.1-thick square slab whose top face is the plane y = ``top``."""
    return trimesh.creation.box((size, 0.1, size), trimesh.transformations.translation_matrix((0, top - 0.05, 0)))


def world_up(gb, cam):
    """(B, 1, H, W) world-space y of the rendered normals."""
    rot = torch.as_tensor(cam.cam_to_world[:3, :3], dtype=torch.float32)
    return torch.einsum("ij,bjhw->bihw", rot, gb.normals.float())[:, 1:2]


def plane_view(eye_height, elevation, width, height, size=200.0):
    """An open plane (a ``size`` slab) seen from ``eye_height`` at ``elevation`` degrees:
    (plane, camera, G-buffer, mask of the plane's top face, not the slab's far edge)."""
    plane = slab(0.0, size)
    d = eye_height / np.tan(np.radians(elevation))
    cam = Camera.from_fov(width, height, 60, look_at((0.3 * d, eye_height, d), (0, 0, 0)), znear=0.01, zfar=1000)
    gb = render_gbuffer(plane, cam)
    return plane, cam, gb, (gb.depth > 0) & (world_up(gb, cam) > 0.99)


def depth_and_mesh_voxels(mesh, cam, gb, radius, bins_per_radius=24):
    """(near, far, bins, [depth-only voxels with a 0.5 R thickness, the mesh's solid voxels])."""
    near, far, bins = fit_voxel_range(gb.depth, radius, bins_per_radius)
    return near, far, bins, [
        pack_bins(depth_bins(gb.depth, near, far, bins), bins, thickness_bins(0.5 * radius, near, far, bins)),
        voxelize_mesh_embree(mesh, cam, near, far, bins, solid=True)]


# ---- the dataset commands ------------------------------------------------------------------------

def run_vsao(*args, check=True, **kw):
    """``python -m vsao_torch ARGS...`` in a subprocess; raises with its stderr unless it exits 0 (``check``)."""
    p = subprocess.run([sys.executable, "-m", "vsao_torch", *map(str, args)], capture_output=True, text=True,
                       timeout=300, **kw)
    if check and p.returncode != 0:
        raise AssertionError(f"exit {p.returncode}\n{p.stderr[-3000:]}")
    return p


def folder_bytes(folder, skip=("manifest.jsonl", "run.json")):
    """Relative path -> bytes of every file under ``folder`` whose name is not in ``skip``."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            if f not in skip:
                p = os.path.join(root, f)
                out[os.path.relpath(p, folder)] = open(p, "rb").read()
    return out


def manifest_lines(folder):
    """Every line of ``folder``'s manifest, parsed, in order (duplicates included)."""
    return [json.loads(line) for line in open(os.path.join(folder, "manifest.jsonl"))]
