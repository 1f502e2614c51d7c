"""AddAO / WithAO (vsao_torch.dataset.loader): the AO a transform adds, per
sample, per collated batch and inside DataLoader workers, is bitwise the AO
of a direct voxel_ao call on the same rendered G-buffers."""
import pickle
import subprocess
import sys

import pytest
import torch
from torch.utils.data import DataLoader, Dataset

import vsao_torch as vs
from vsao_torch.dataset.loader import AddAO, WithAO

RADIUS = 0.5  # scene units: the demo room is 6 units wide, so creases and contacts darken
W, H = 64, 48


@pytest.fixture(scope="module")
def gbuffer():
    """Four views of the demo scene (real renders), two of them from another side
    so the batch holds images with different fitted bin counts."""
    mesh, cam = vs.demo_scene(W, H)
    other = vs.Camera.from_fov(W, H, 55.0, vs.look_at((-2.0, 2.5, 4.0), (0.0, 0.5, -0.5)), znear=0.1, zfar=30.0)
    return vs.render_gbuffer(mesh, [cam, other, other, cam])


class Views(Dataset):
    """A map-style dataset of per-sample dicts, as a user's dataset gives them
    (module level, so it pickles)."""

    def __init__(self, gb, normals=True):
        self.gb, self.normals = gb, normals

    def __len__(self):
        return len(self.gb.depth)

    def __getitem__(self, i):
        s = {"depth": self.gb.depth[i], "K": self.gb.K[i], "index": i}
        if self.normals:
            s["normals"] = self.gb.normals[i]
        return s


@pytest.fixture(params=["cpu", "cuda"])
def device(request):
    if request.param == "cuda" and not torch.cuda.is_available():
        pytest.skip("needs CUDA")
    return torch.device(request.param)


def _direct(gb, normals=True, **kw):
    return vs.voxel_ao(gb.depth, gb.normals if normals else None, gb.K, radius=RADIUS, preset="balanced", **kw)


@pytest.mark.parametrize("normals", [True, False], ids=["normals", "from_depth"])
def test_per_sample_and_batched_equal_direct(gbuffer, normals):
    add = AddAO(RADIUS)
    want = _direct(gbuffer, normals)
    assert (want < 0.9).any() and (want == 1).any()  # real occlusion and real background
    ds = Views(gbuffer, normals)
    per = torch.stack([add(ds[i])["ao"] for i in range(len(ds))])
    assert per.shape == (4, 1, H, W) and torch.equal(per, want)
    batch = {"depth": gbuffer.depth, "K": gbuffer.K, **({"normals": gbuffer.normals} if normals else {})}
    assert torch.equal(add(batch)["ao"], want)
    # (H, W) depth in, (H, W) AO out
    flat = add({"depth": gbuffer.depth[1, 0], "K": gbuffer.K[1], "normals": gbuffer.normals[1] if normals else None})
    assert flat["ao"].shape == (H, W) and torch.equal(flat["ao"], want[1, 0])


def test_dataloader_workers_match_direct(gbuffer):
    want = _direct(gbuffer)
    loader = DataLoader(WithAO(Views(gbuffer), RADIUS), batch_size=2, num_workers=2)
    batches = list(loader)
    assert [b["index"].tolist() for b in batches] == [[0, 1], [2, 3]]
    assert torch.equal(torch.cat([b["ao"] for b in batches]), want)
    assert torch.equal(torch.cat([b["depth"] for b in batches]), gbuffer.depth)  # passed through


def test_on_collated_batch_on_device(gbuffer, device):
    # The GPU recipe: collate on the CPU, AO in the main process on `device`.
    add = AddAO(RADIUS, device=device, steps=8)
    for b in DataLoader(Views(gbuffer), batch_size=2):
        out = add(b)
        assert all(out[k].device.type == device.type for k in ("depth", "normals", "K", "ao"))
        assert b["depth"].device.type == "cpu"  # the caller's batch is not changed
        want = vs.voxel_ao(b["depth"].to(device), b["normals"].to(device), b["K"].to(device), radius=RADIUS,
                           preset="balanced", steps=8)
        assert torch.equal(out["ao"], want)


def test_keys_dtypes_and_passthrough(gbuffer):
    s = {"d": gbuffer.depth[0].double(), "n": gbuffer.normals[0], "cam": gbuffer.K[0], "rgb": "kept"}
    out = AddAO(RADIUS, preset="fast", key_depth="d", key_normals="n", key_K="cam", key_out="occ", blur=False)(s)
    assert set(out) == {"d", "n", "cam", "rgb", "occ"} and set(s) == {"d", "n", "cam", "rgb"}
    assert out["occ"].dtype == torch.float64 and out["rgb"] == "kept" and out["d"] is s["d"]
    want = vs.voxel_ao(s["d"][None], s["n"][None], s["cam"], radius=RADIUS, preset="fast", blur=False)
    assert torch.equal(out["occ"], want[0])
    # key_normals=None estimates normals even when the sample has some
    est = AddAO(RADIUS, key_normals=None)({"depth": gbuffer.depth[0], "normals": gbuffer.normals[0] * 0,
                                           "K": gbuffer.K[0]})
    assert torch.equal(est["ao"], _direct(gbuffer, normals=False)[0])
    # the poster's box count needs no K
    assert AddAO(RADIUS, preset="poster")({"depth": gbuffer.depth[0]})["ao"].shape == (1, H, W)


def test_pickles_and_repr(gbuffer):
    ds = WithAO(Views(gbuffer), RADIUS, preset="fast", directions=4)
    back = pickle.loads(pickle.dumps(ds))
    assert len(back) == 4 and torch.equal(back[2]["ao"], ds[2]["ao"])
    assert repr(back.transform) == "AddAO(radius=0.5, preset='fast', directions=4)"


def test_errors(gbuffer):
    add = AddAO(RADIUS)
    d, n, K = gbuffer.depth, gbuffer.normals, gbuffer.K
    cases = [
        ({"K": K[0]}, KeyError, "no key 'depth'"),
        ({"depth": d[0]}, KeyError, "needs the intrinsics: no key 'K'"),
        ({"depth": d[0].numpy(), "K": K[0]}, TypeError, r"sample\['depth'\] must be a torch.Tensor.*from_numpy"),
        ({"depth": d[:2, 0], "K": K[0]}, ValueError, r"sample\['depth'\] must have shape \(1, H, W\).*\(2, 48, 64\)"),
        ({"depth": n, "K": K}, ValueError, r"sample\['depth'\].*\(B, 1, H, W\) for a batch; got \(4, 3, 48, 64\)"),
        ({"depth": d[0], "K": K[0], "normals": n}, ValueError, r"sample\['normals'\] must have shape \(3, 48, 64\)"),
        ({"depth": d, "K": K, "normals": n[:, :2]}, ValueError, r"sample\['normals'\] must have shape \(4, 3, 48,"),
        ({"depth": d[0], "K": K}, ValueError, r"sample\['K'\] must have shape \(3, 3\) \(B = 1\)"),
        ({"depth": d, "K": K[:2]}, ValueError, r"sample\['K'\] must have shape \(3, 3\) or \(B, 3, 3\) \(B = 4\)"),
    ]
    for sample, err, match in cases:
        with pytest.raises(err, match=match):
            add(sample)
    with pytest.raises(TypeError, match="sample dict"):
        add(d[0])
    with pytest.raises(ValueError, match="preset"):
        AddAO(RADIUS, preset="best")
    with pytest.raises(ValueError, match="radius"):
        WithAO(Views(gbuffer), -1.0)
    with pytest.raises(TypeError, match="keyword arguments of voxel_ao"):
        AddAO(RADIUS, direction=4)
    with pytest.raises(TypeError, match="come from the sample"):
        AddAO(RADIUS, normals=n)


# A fresh process, as a training script is: the main process never computes AO, its workers do. Then,
# in the same process, the thread count: DataLoader workers run torch on one thread, and the first AO
# call must not undo that (set to 1 here, then an AO call, as in a worker).
FRESH = """
import sys, torch
from torch.utils.data import DataLoader
from vsao_torch.dataset.loader import AddAO, WithAO
gb = torch.load(sys.argv[1])
samples = [{"depth": d, "K": k} for d, k in zip(gb["depth"], gb["K"])]
torch.full((1 << 22,), 1.0).sin().sum()  # the main process's torch work, as a script has (an OpenMP team)
ao = torch.cat([b["ao"] for b in DataLoader(WithAO(samples, 0.5), batch_size=2, num_workers=2, timeout=15)])
torch.save(ao, sys.argv[1] + ".ao")
torch.set_num_threads(1)
AddAO(0.5)(samples[0])
print(torch.get_num_threads())
"""


@pytest.fixture(scope="module")
def fresh_run(gbuffer, tmp_path_factory):
    """The FRESH process's result and the folder's gb.pt (its input; gb.pt.ao its workers' AO)."""
    path = tmp_path_factory.mktemp("loader") / "gb.pt"
    torch.save({"depth": gbuffer.depth, "K": gbuffer.K}, path)
    return subprocess.run([sys.executable, "-c", FRESH, str(path)], capture_output=True, text=True, timeout=90), path


@pytest.mark.xdist_group("test_loader_fresh")
def test_ao_keeps_torch_thread_count(fresh_run):
    r, _ = fresh_run
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["1"]


@pytest.mark.xdist_group("test_loader_fresh")
def test_fresh_process_workers_match_direct(gbuffer, fresh_run):
    r, path = fresh_run
    assert r.returncode == 0, r.stderr[-2000:]
    assert torch.equal(torch.load(f"{path}.ao"), _direct(gbuffer, normals=False))
