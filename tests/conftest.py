import numpy as np
import pytest
import trimesh

from vsao_torch import Camera, as_mesh, look_at
from vsao_torch.scenes import pybullet_data_path


@pytest.fixture(scope="session")
def bunny_on_floor():
    """A real mesh (pybullet_data's bunny) on a floor slab, and a camera that sees both."""
    bunny = as_mesh(pybullet_data_path("bunny.obj"))
    floor = trimesh.creation.box((4, 4, 0.02), trimesh.transformations.translation_matrix(
        (0, 0, bunny.bounds[0, 2] - 0.01)))
    scene = trimesh.util.concatenate([bunny, floor])
    c = bunny.centroid
    return scene, lambda w, h: Camera.from_fov(w, h, 50, look_at(c + np.array([2.2, -2.6, 1.6]), c, up=(0, 0, 1)))
