"""No gross errors with mesh layers on isolated meshes seen from outside
(issue 21, "black specks at silhouettes"): mesh-layer balanced within 0.5
of a 1024-spp Embree reference on every foreground pixel of sphere views,
as `vsao bake` places them.

The specks came from smoothed normals past a silhouette: a visible surface
faces the camera, but a normal interpolated across its neighbours' faces
leans past the line of sight there, and negating it (as a reversed normal is
negated) turned it into the mesh, so every ray started inside its solid voxels. A concave spot under an
overhang did the same with a right normal: the lift put the ray origin in the
neighbouring column's solid (the march now keeps LIFT_PULLBACK of the lift there).
"""
import numpy as np
import pytest
import torch
import trimesh

from vsao_torch import Camera, as_mesh, look_at, mesh_voxel_ao, reference_ao, render_gbuffer
from vsao_torch.dataset.views import view_cameras
from vsao_torch.embree import EmbreeScene
from vsao_torch.geometry import usable_normals
from vsao_torch.scenes import pybullet_data_path

#: all 6 sphere views: the 6th of the bunny at this size had a pixel off by 0.53 (a concave spot whose
#: lifted ray origin lay in a neighbouring column's solid at the pixel's own depth: LIFT_PULLBACK),
#: not a silhouette
W, H, VIEWS = 64, 48, 6
#: the radius as a fraction of the bounding-box diagonal (`vsao bake --radius 0.1x`)
RADIUS = 0.1


def _mesh(name):
    return trimesh.creation.icosphere(3) if name == "icosphere" else as_mesh(pybullet_data_path(name))


@pytest.mark.parametrize("name", ["duck.obj", "bunny.obj", "teddy2_VHACD_CHs.obj", "soccerball.obj", "icosphere"])
def test_isolated_mesh_has_no_gross_error(name):
    mesh = _mesh(name)
    scene = EmbreeScene.of(mesh)
    cams = view_cameras(mesh.bounds, VIEWS, W, H)
    radius = RADIUS * float(np.linalg.norm(mesh.extents))
    # Embree's G-buffer: the same crease normals as GL's, and no GL needed
    gb = render_gbuffer(mesh, cams, backend="embree")
    ao = mesh_voxel_ao(scene, cams, gb.depth, gb.normals, gb.K, radius, "balanced")
    ref = reference_ao(scene, cams, radius, spp=1024, seed=0)
    fg = (gb.depth > 0) & (ref.depth > 0)
    assert fg.sum() > 0.1 * fg.numel()
    err = (ao - ref.ao).abs()[fg]
    worst = (ao - ref.ao).abs().masked_fill(~fg, 0).flatten().argmax()
    assert err.max() <= 0.5, f"{name}: {int((err > 0.5).sum())} pixels off by > 0.5, worst at flat index {int(worst)}"


def test_normal_leaning_past_the_silhouette_is_mirrored_not_negated():
    """A normal facing away by a little is mirrored across the plane normal to
    the line of sight (its sideways, outward part kept); one facing right away
    is still negated by the methods, as a reversed normal."""
    depth = torch.full((1, 1, 1, 1), 2.0)
    K = torch.tensor([[[10.0, 0, 0.5], [0, 10.0, 0.5], [0, 0, 1]]])  # the pixel's ray is the view axis
    lean = torch.tensor([0.99, 0.0, -0.1]).div(torch.tensor([0.99, 0.0, -0.1]).norm()).view(1, 3, 1, 1)
    n = usable_normals(lean, depth, K)[0, :, 0, 0]
    assert n[0] > 0.99 and 0 < n[2] < 0.11 and abs(float(n.norm()) - 1) < 1e-6
    away = -torch.tensor([0.6, 0.0, 0.8]).view(1, 3, 1, 1)
    assert torch.equal(usable_normals(away, depth, K), away)


def test_mesh_wound_inconsistently_fills_no_air():
    """The solid fill pairs each entry (a face turned to the camera) with the
    exit behind it; with one face wound inward (box A's back), A's front
    paired with the floor's bottom and filled the air behind A, and the floor
    between A and box B went black (56 pixels off by > 0.5 before). A mesh
    whose winding is inconsistent gets the thickness behind each crossing."""
    floor = trimesh.creation.box((8, 0.1, 8), trimesh.transformations.translation_matrix((0, -0.05, 0)))
    a = trimesh.creation.box((3, 2, 0.4), trimesh.transformations.translation_matrix((0, 1.0, 1.0)))
    b = trimesh.creation.box((2, 1, 0.4), trimesh.transformations.translation_matrix((0, 0.5, -1.0)))
    faces = a.faces.copy()
    back = np.flatnonzero(a.face_normals[:, 2] < -0.9)
    faces[back] = faces[back][:, ::-1]
    mesh = trimesh.util.concatenate([floor, trimesh.Trimesh(a.vertices, faces, process=False), b])
    assert not mesh.is_winding_consistent
    cam = Camera.from_fov(64, 48, 50, look_at((0, 6.0, 4.0), (0, 0.0, -0.5)))
    scene = EmbreeScene.of(mesh)
    gb = render_gbuffer(mesh, [cam], backend="embree")
    ao = mesh_voxel_ao(scene, [cam], gb.depth, gb.normals, gb.K, 1.5, "balanced")
    ref = reference_ao(scene, [cam], 1.5, spp=1024, seed=0)
    fg = (gb.depth > 0) & (ref.depth > 0)
    assert (ao - ref.ao).abs()[fg].max() <= 0.5
