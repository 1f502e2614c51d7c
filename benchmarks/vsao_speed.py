"""VSAO time per preset against resolution on the built-in scene (R = 1), in
one process with the same threads: median of --repeats runs after one
warm-up. The G-buffer render is not included; voxelization is.
The oriented presets run up to 640x480 unless --all-sizes.

    python benchmarks/vsao_speed.py [--out benchmarks/results]
"""
import argparse
import json
import os

from vsao_torch import demo_scene, render_gbuffer, voxel_ao
from vsao_torch.bench import machine_info, measure
from vsao_torch.io import atomic_write_text


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--all-sizes", action="store_true")
    a = ap.parse_args()
    rows = []
    for w, h in [(320, 240), (640, 480), (1280, 720), (1920, 1080)]:
        mesh, cam = demo_scene(w, h)
        gb = render_gbuffer(mesh, cam)
        fg = int((gb.depth > 0).sum())
        for preset in ("poster", "fast", "balanced", "accurate"):
            if preset != "poster" and w > 640 and not a.all_sizes:
                continue
            kw = {} if preset == "poster" else dict(radius=1.0)
            ms = measure(lambda: voxel_ao(gb.depth, gb.normals, gb.K, preset=preset, **kw), repeats=a.repeats,
                         budget_s=None)[1]
            rows.append(dict(size=f"{w}x{h}", preset=preset, foreground_px=fg, vsao_ms=ms,
                             ns_per_fg_px=ms * 1e6 / fg))
            print(f"{w}x{h} {preset}: {fg} foreground px, {ms:.1f} ms median, {ms * 1e6 / fg:.0f} ns/px")
    machine = machine_info()
    os.makedirs(a.out, exist_ok=True)
    atomic_write_text(os.path.join(a.out, "vsao_speed.json"), json.dumps(dict(machine=machine, rows=rows), indent=1))
    md = [f"Machine: {machine}", "", "| size | preset | foreground px | voxel_ao (ms) | ns per foreground px |",
          "|---|---|---|---|---|"] + [f"| {r['size']} | {r['preset']} | {r['foreground_px']} | {r['vsao_ms']:.1f} | "
                                      f"{r['ns_per_fg_px']:.0f} |" for r in rows]
    atomic_write_text(os.path.join(a.out, "vsao_speed.md"), "\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
