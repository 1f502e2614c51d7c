"""VSAO (poster preset) time against resolution on the built-in scene, in one
process: median of --repeats runs after one warm-up, with the render and the
voxelization included in neither (they are timed apart).

    python benchmarks/vsao_speed.py [--out benchmarks/results]
"""
import argparse
import json
import os
import platform
import time

import torch

from vsao_torch import demo_scene, render_gbuffer, voxel_ao
from vsao_torch.io import atomic_write_text


def median_ms(fn, repeats):
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return sorted(ts)[len(ts) // 2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    rows = []
    for w, h in [(320, 240), (640, 480), (1280, 720), (1920, 1080)]:
        mesh, cam = demo_scene(w, h)
        gb = render_gbuffer(mesh, cam)
        fg = int((gb.depth > 0).sum())
        ms = median_ms(lambda: voxel_ao(gb.depth), a.repeats)
        rows.append(dict(size=f"{w}x{h}", foreground_px=fg, vsao_ms=ms, ns_per_fg_px=ms * 1e6 / fg))
        print(f"{w}x{h}: {fg} foreground px, voxel_ao(poster) {ms:.1f} ms median, {ms * 1e6 / fg:.0f} ns/px")
    machine = f"{platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} threads"
    os.makedirs(a.out, exist_ok=True)
    atomic_write_text(os.path.join(a.out, "vsao_speed.json"), json.dumps(dict(machine=machine, rows=rows), indent=1))
    md = [f"Machine: {machine}", "", "| size | foreground px | voxel_ao poster (ms) | ns per foreground px |",
          "|---|---|---|---|"] + [f"| {r['size']} | {r['foreground_px']} | {r['vsao_ms']:.1f} | {r['ns_per_fg_px']:.0f} |"
                                  for r in rows]
    atomic_write_text(os.path.join(a.out, "vsao_speed.md"), "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
