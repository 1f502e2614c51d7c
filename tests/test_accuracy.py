"""The oriented presets: properties the AO definition demands, on real renders."""
import numpy as np
import pytest
import torch
import trimesh

from vsao_torch import Camera, look_at, render_gbuffer, voxel_ao
from vsao_torch.voxel import fit_voxel_range, unpack_voxels, voxelize_mesh

ORIENTED = ["fast", "balanced", "accurate"]


def _plane(size=50.0):
    return trimesh.creation.box((size, 0.1, size), trimesh.transformations.translation_matrix((0, -0.05, 0)))


@pytest.mark.parametrize("preset", ORIENTED)
def test_open_plane_is_one(preset):
    cam = Camera.from_fov(64, 48, 60, look_at((0.5, 2.0, 3.0), (0, 0, 0)))
    gb = render_gbuffer(_plane(), cam)
    fg = gb.depth > 0
    assert fg.float().mean() > 0.5
    for normals in (gb.normals, None):  # rendered, and estimated from depth
        ao = voxel_ao(gb.depth, normals, gb.K, radius=1.0, preset=preset)
        assert (ao[fg] == 1).all(), float(ao[fg].min())
    near, far, bins = fit_voxel_range(gb.depth, 1.0, 24)
    vox = voxelize_mesh(_plane(), cam, near, far, bins)
    ao = voxel_ao(gb.depth, gb.normals, gb.K, radius=1.0, preset=preset, voxels=vox, near=near, far=far)
    assert (ao[fg] == 1).all()


def _crease_scene():
    return trimesh.util.concatenate([_plane(8.0), trimesh.creation.box((1, 1, 1),
                                     trimesh.transformations.translation_matrix((0, 0.5, 0)))])


def test_crease_darkens():
    cam = Camera.from_fov(80, 60, 55, look_at((2.0, 2.0, 3.0), (0, 0.3, 0)))
    gb = render_gbuffer(_crease_scene(), cam)
    ao = voxel_ao(gb.depth, gb.normals, gb.K, radius=0.8, preset="balanced")
    fg = gb.depth > 0
    assert ao[fg].min() < 0.75 and (ao[fg] > 0.99).float().mean() > 0.3


def test_invariant_to_camera_distance():
    """Dolly zoom: backing away 2x with 2x focal length keeps the image of the
    target plane; AO in scene units must not change (tolerance 0.03 MAE,
    parallax and sampling patterns differ)."""
    scene = _crease_scene()
    eye0, target = np.array([1.6, 1.8, 2.6]), np.array([0, 0.3, 0])
    aos = []
    for s in (1.0, 2.0):
        eye = target + s * (eye0 - target)
        cam = Camera(96, 72, 90.0 * s, 90.0 * s, 48, 36, znear=0.05, zfar=50, cam_to_world=look_at(eye, target))
        gb = render_gbuffer(scene, cam)
        aos.append((voxel_ao(gb.depth, gb.normals, gb.K, radius=0.8, preset="accurate"), gb.depth > 0))
    both = aos[0][1] & aos[1][1]
    mae = (aos[0][0] - aos[1][0]).abs()[both].mean().item()
    assert mae < 0.03, mae


def test_invariant_to_resolution():
    """The same view at 96x72 and 192x144; the fine image 2x2-averaged must match (MAE < 0.03)."""
    scene = _crease_scene()
    pose = look_at((1.6, 1.8, 2.6), (0, 0.3, 0))
    out = []
    for w, h in ((96, 72), (192, 144)):
        gb = render_gbuffer(scene, Camera.from_fov(w, h, 55, pose))
        out.append((voxel_ao(gb.depth, gb.normals, gb.K, radius=0.8, preset="accurate"), gb.depth > 0))
    fine = torch.nn.functional.avg_pool2d(out[1][0].float(), 2)
    fine_fg = torch.nn.functional.avg_pool2d(out[1][1].float(), 2) == 1
    both = out[0][1] & fine_fg
    mae = (out[0][0] - fine).abs()[both].mean().item()
    assert mae < 0.03, mae


def _two_boxes():
    a = trimesh.creation.box((1, 1, 1))
    b = trimesh.creation.box((1, 1, 1), trimesh.transformations.translation_matrix((0, 0, -3)))
    return trimesh.util.concatenate([a, b]), Camera(8, 8, 20.0, 20.0, 4, 4, cam_to_world=look_at((0, 0, 5), (0, 0, 0)))


def test_multilayer_sets_hidden_surfaces():
    mesh, cam = _two_boxes()
    vox = voxelize_mesh(mesh, cam, 3.0, 9.0, 64)
    bins = unpack_voxels(vox)[0, :, 4, 4].nonzero().flatten()
    # four crossings: front box at depth 4.5, 5.5 and the hidden box at 7.5, 8.5
    centres = 3.0 + (bins.double() + 0.5) * 6.0 / 64
    assert torch.allclose(centres, torch.tensor([4.5, 5.5, 7.5, 8.5], dtype=torch.float64), atol=6.0 / 64)


def test_solid_mode_fills_interiors():
    mesh, cam = _two_boxes()
    dense = unpack_voxels(voxelize_mesh(mesh, cam, 3.0, 9.0, 64, solid=True))[0, :, 4, 4]
    z = 3.0 + (torch.arange(64, dtype=torch.float64) + 0.5) * 6.0 / 64
    inside = ((z > 4.55) & (z < 5.45)) | ((z > 7.55) & (z < 8.45))
    outside = (z < 4.4) | ((z > 5.6) & (z < 7.4)) | (z > 8.6)
    assert dense[inside].all() and not dense[outside].any()


def test_oriented_presets_validate():
    d = torch.ones(1, 1, 8, 8)
    with pytest.raises(ValueError, match="radius"):
        voxel_ao(d, None, torch.eye(3), preset="fast")
    with pytest.raises(ValueError, match="K"):
        voxel_ao(d, None, None, radius=1.0, preset="fast")
    with pytest.raises(ValueError, match="near"):
        voxel_ao(d, None, torch.eye(3), radius=1.0, preset="fast", voxels=torch.zeros(1, 1, 8, 8, dtype=torch.int32))
    out = voxel_ao(d, None, torch.tensor([[8.0, 0, 4], [0, 8.0, 4], [0, 0, 1]]), radius=1.0, preset="fast")
    assert out.shape == d.shape and torch.isfinite(out).all()
