"""Samples per second through a torch DataLoader that adds the AO channel
(``vsao_torch.dataset.loader``): ``WithAO`` in 0 or 2 workers (fork and
spawn), and ``AddAO`` on the collated batch in the main process. Every
epoch's AO is checked bitwise against one direct ``voxel_ao`` call.
Medians of --repeats epochs after a warm-up epoch, the configurations
interleaved (round-robin) in one process.

    python benchmarks/loader_speed.py [--size 256] [--views 16] [--out benchmarks/results]

--smoke: 4 views at 32x32, the main-process configurations only (no workers to start).
"""
import math
import statistics
import time

import torch
from torch.utils.data import DataLoader, Dataset

import vsao_torch as vs
from vsao_torch.bench.harness import Benchmark
from vsao_torch.dataset.loader import AddAO, WithAO

RADIUS, BATCH = 0.5, 4

bench = Benchmark("loader_speed", __doc__, repeats=7, devices=("cpu",))
bench.parser.add_argument("--size", type=int, default=256, help="image width and height (default: %(default)s)")
bench.parser.add_argument("--views", type=int, default=16, help="views of the demo scene (default: %(default)s)")


class Views(Dataset):
    """Pre-rendered G-buffers of the demo scene, one sample dict per view."""

    def __init__(self, gb):
        self.depth, self.normals, self.K = gb.depth, gb.normals, gb.K

    def __len__(self):
        return len(self.depth)

    def __getitem__(self, i):
        return {"depth": self.depth[i], "normals": self.normals[i], "K": self.K[i]}


def render_views(n, size):
    mesh, _ = vs.demo_scene(size, size)
    cams = []
    for k in range(n):  # an orbit around the room corner
        a = 2 * math.pi * k / n
        eye = (-0.6 + 5.5 * math.cos(a), 3.0, -0.8 + 5.5 * math.sin(a))
        cams.append(vs.Camera.from_fov(size, size, 55.0, vs.look_at(eye, (-0.6, 0.5, -0.8)), znear=0.1, zfar=30.0))
    return vs.render_gbuffer(mesh, cams)


def epoch(loader, want, transform=None):
    t = time.perf_counter()
    got = [transform(b)["ao"] if transform else b["ao"] for b in loader]
    t = time.perf_counter() - t
    assert torch.equal(torch.cat(got), want), "the loader's AO differs from the direct call"
    return t


def main(argv=None):
    a = bench.parse(argv)
    size, views = (32, 4) if a.smoke else (a.size, a.views)
    gb = render_views(views, size)
    ds = Views(gb)
    want = vs.voxel_ao(gb.depth, gb.normals, gb.K, radius=RADIUS, preset="balanced")
    rows = [("WithAO, num_workers=0", DataLoader(WithAO(ds, RADIUS), batch_size=BATCH), None)]
    for ctx in () if a.smoke else ("fork", "spawn"):
        rows.append((f"WithAO, num_workers=2 ({ctx})",
                     DataLoader(WithAO(ds, RADIUS), batch_size=BATCH, num_workers=2, persistent_workers=True,
                                multiprocessing_context=ctx), None))
    rows.append(("AddAO on the collated batch, main process", DataLoader(ds, batch_size=BATCH), AddAO(RADIUS)))
    first = [epoch(loader, want, tf) for _, loader, tf in rows]  # starts the persistent workers
    times = [[] for _ in rows]
    for _ in range(a.repeats):
        for t, (_, loader, tf) in zip(times, rows):
            t.append(epoch(loader, want, tf))
    out = []
    for (name, _, _), t, t0 in zip(rows, times, first):
        med = statistics.median(t)
        out.append(dict(config=name, epoch_ms=med * 1e3, samples_per_s=views / med, first_epoch_s=t0))
        print(f"{name:44s} {views / med:6.1f} samples/s (epoch median {med * 1e3:.0f} ms; first epoch {t0:.2f} s)")
    md = [f"{views} views of the demo scene at {size}x{size}, `balanced`, R = {RADIUS}, batch {BATCH}, "
          f"{a.threads} torch threads; medians of {a.repeats} epochs after one.", "",
          bench.table(["configuration", "samples/s", "epoch ms"],
                      [[r["config"], f"{r['samples_per_s']:.1f}", f"{r['epoch_ms']:.0f}"] for r in out])]
    bench.write(dict(size=size, views=views, batch=BATCH, rows=out), "\n".join(md))


if __name__ == "__main__":
    main()
