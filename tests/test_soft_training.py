"""The differentiable VSAO where training code runs it: under torch.compile
(the compiled forward and backward equal eager), in DataLoader worker
processes (forward and backward there equal the main process's), and on
every available device (CUDA equal to CPU where a GPU exists)."""
import pytest
import torch
from torch.utils.data import DataLoader, Dataset

import vsao_torch as vs
from vsao_torch.methods import voxel_ao

#: One worker runs the module: its crops fixture is module-scoped.
pytestmark = pytest.mark.xdist_group("test_soft_training")

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])

#: A fixed voxel range (a fitted one reads the depth: a graph break, and a
#: range that moves with the input) and few rays: fast, as training would set it.
FIXED = dict(radius=1.0, preset="fast", near=1.0, far=20.0, bins=256)


@pytest.fixture(scope="module", params=["depth only", "mesh layers"])
def crops(request):
    """Four 18 x 24 crops of the demo render (foreground, silhouettes and
    background), and for "mesh layers" the same crops of the mesh's voxels
    (a column is a pixel's: cropping voxels crops their image)."""
    mesh, cam = vs.demo_scene(48, 36)
    gb = vs.render_gbuffer(mesh, cam)
    tiles = [(0, 0), (0, 24), (18, 0), (18, 24)]

    def crop(t):
        return torch.cat([t[..., i:i + 18, j:j + 24] for i, j in tiles])

    vox = None
    if request.param == "mesh layers":
        vox = crop(vs.kernels.voxelize_mesh(mesh, cam, FIXED["near"], FIXED["far"], FIXED["bins"], solid=True))
    return crop(gb.depth), crop(gb.normals), gb.K.clone(), vox


def ao_and_depth_grad(depth, normals, K, voxels=None, differentiable="soft"):
    """AO of one batch and its gradients in depth and normals (float64 leaves, so that they compare tightly)."""
    d = depth.detach().double().requires_grad_(True)
    n = normals.detach().double().requires_grad_(True)
    ao = voxel_ao(d, n, K, differentiable=differentiable, voxels=voxels, **FIXED)
    ao.sum().backward()
    return ao.detach(), d.grad, n.grad


def _item(voxels, i):
    return None if voxels is None else voxels[i:i + 1]


class SoftAODataset(Dataset):
    """Each item: the crop's AO and its gradients, computed in the worker."""

    def __init__(self, depth, normals, K, voxels, differentiable):
        self.depth, self.normals, self.K, self.voxels, self.differentiable = depth, normals, K, voxels, differentiable

    def __len__(self):
        return self.depth.shape[0]

    def __getitem__(self, i):
        return ao_and_depth_grad(self.depth[i:i + 1], self.normals[i:i + 1], self.K, _item(self.voxels, i),
                                 self.differentiable)


@pytest.mark.parametrize("differentiable", ["soft", "straight_through"])
def test_forward_and_backward_in_dataloader_workers_equal_the_main_process(crops, differentiable):
    depth, normals, K, vox = crops
    main = [ao_and_depth_grad(depth[i:i + 1], normals[i:i + 1], K, _item(vox, i), differentiable)
            for i in range(depth.shape[0])]
    got = list(DataLoader(SoftAODataset(depth, normals, K, vox, differentiable), batch_size=None, num_workers=2))
    assert len(got) == len(main)
    for (a, gd, gn), (b, hd, hn) in zip(main, got):
        assert torch.equal(a.isnan(), b.isnan()) and torch.allclose(a, b, atol=1e-12, equal_nan=True)
        assert torch.isfinite(hd).all() and torch.allclose(gd, hd, atol=1e-10)
        assert torch.allclose(gn, hn, atol=1e-10)
        assert gd.abs().sum() > 0  # the crops have occluded foreground: a gradient, not zeros


def test_soft_path_under_torch_compile_aot_eager(crops):
    """Dynamo traces the soft march (graph breaks where the input checks read
    values) and AOTAutograd builds its backward: both equal eager. The
    inductor backend compiles the same graphs to C++ (minutes on 2 cores;
    tests/test_soft.py runs it with VSAO_COMPILE_TESTS=1)."""
    depth, normals, K, vox = crops
    d = depth[:1].double()
    n = normals[:1].double()

    def ao(dd, nn):
        return voxel_ao(dd, nn, K, differentiable="soft", voxels=_item(vox, 0), **FIXED)

    results = []
    for fn in (ao, torch.compile(ao, backend="aot_eager")):
        di, ni = d.clone().requires_grad_(True), n.clone().requires_grad_(True)
        out = fn(di, ni)
        out.sum().backward()
        results.append((out.detach(), di.grad, ni.grad))
    (a, ga, gna), (b, gb, gnb) = results
    assert torch.allclose(a, b, atol=1e-12, equal_nan=True)
    assert torch.allclose(ga, gb, atol=1e-10) and torch.allclose(gna, gnb, atol=1e-10)
    assert ga.abs().sum() > 0


@pytest.mark.skipif(len(DEVICES) < 2, reason="needs a CUDA device")
@pytest.mark.parametrize("differentiable", ["soft", "straight_through"])
def test_cuda_forward_and_backward_equal_cpu(crops, differentiable):
    """The soft march is torch ops: on CUDA its forward and backward are the
    CPU's up to float64 rounding. Straight-through's forward is the hard
    march, float32 on CUDA (its Triton kernel), so it is held to the kernel's
    own tolerance: at most 0.1 % of pixels one ray apart."""
    depth, normals, K, vox = crops
    cpu = ao_and_depth_grad(depth, normals, K, vox, differentiable)
    gpu = ao_and_depth_grad(depth.cuda(), normals.cuda(), K.cuda(), None if vox is None else vox.cuda(), differentiable)
    a, b = cpu[0], gpu[0].cpu()
    if differentiable == "soft":
        assert torch.allclose(a, b, atol=1e-9, equal_nan=True)
    else:
        off = ((a - b).abs() > 1e-6) & a.isfinite()
        assert off.float().mean() <= 1e-3
    for g, h in zip(cpu[1:], gpu[1:]):
        assert torch.isfinite(h).all() and torch.allclose(g, h.cpu(), atol=1e-8)
