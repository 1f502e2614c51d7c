"""Samples per second through a torch DataLoader that adds the AO channel
(``vsao_torch.dataset.loader``): ``WithAO`` in 0 or 2 workers (fork and
spawn), and ``AddAO`` on the collated batch in the main process. Every
epoch's AO is checked bitwise against one direct ``voxel_ao`` call.
Medians of --repeats epochs after a warm-up epoch, the configurations
interleaved (round-robin) in one process.

    python benchmarks/loader_speed.py [--size 256] [--views 16] [--out benchmarks/results]
"""
import argparse
import json
import math
import os
import statistics
import time

import torch
from torch.utils.data import DataLoader, Dataset

import vsao_torch as vs
from vsao_torch.bench import machine_info
from vsao_torch.dataset.loader import AddAO, WithAO
from vsao_torch.io import atomic_write_text

RADIUS, BATCH = 0.5, 4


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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--views", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    gb = render_views(a.views, a.size)
    ds = Views(gb)
    want = vs.voxel_ao(gb.depth, gb.normals, gb.K, radius=RADIUS, preset="balanced")
    rows = [("WithAO, num_workers=0", DataLoader(WithAO(ds, RADIUS), batch_size=BATCH), None)]
    for ctx in ("fork", "spawn"):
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
        out.append(dict(config=name, epoch_ms=med * 1e3, samples_per_s=a.views / med, first_epoch_s=t0))
        print(f"{name:44s} {a.views / med:6.1f} samples/s (epoch median {med * 1e3:.0f} ms; first epoch {t0:.2f} s)")
    machine = machine_info()
    os.makedirs(a.out, exist_ok=True)
    atomic_write_text(os.path.join(a.out, "loader_speed.json"),
                      json.dumps(dict(machine=machine, size=a.size, views=a.views, batch=BATCH, rows=out), indent=1))
    md = [f"Machine: {machine}. {a.views} views of the demo scene at {a.size}x{a.size}, `balanced`, R = {RADIUS}, "
          f"batch {BATCH}; medians of {a.repeats} epochs after one.", "",
          "| configuration | samples/s | epoch ms |", "|---|---|---|"]
    md += [f"| {r['config']} | {r['samples_per_s']:.1f} | {r['epoch_ms']:.0f} |" for r in out]
    atomic_write_text(os.path.join(a.out, "loader_speed.md"), "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
