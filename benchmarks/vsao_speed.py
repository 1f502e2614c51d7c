"""VSAO time per preset against resolution on the built-in scene (R = 1), in
one process with the same threads: median of --repeats runs after one
warm-up. The G-buffer render is not included; voxelization is.
The oriented presets run up to 640x480 unless --all-sizes.

    python benchmarks/vsao_speed.py [--out benchmarks/results] [--all-sizes]

--smoke: 32x24 only, every preset.
"""
import sys

from vsao_torch import demo_scene, poster_ao, render_gbuffer, voxel_ao
from vsao_torch.bench.harness import Benchmark

SIZES = ((320, 240), (640, 480), (1280, 720), (1920, 1080))
PRESETS = ("poster", "fast", "balanced", "accurate")

bench = Benchmark("vsao_speed", __doc__, repeats=3, devices=("cpu",))
bench.parser.add_argument("--all-sizes", action="store_true",
                          help="the oriented presets above 640x480 too (default: poster only there)")


def main(argv=None):
    a = bench.parse(argv)
    rows = []
    for w, h in [(32, 24)] if a.smoke else SIZES:
        mesh, cam = demo_scene(w, h)
        gb = render_gbuffer(mesh, cam)
        fg = int((gb.depth > 0).sum())
        for preset in PRESETS:
            if preset != "poster" and w > 640 and not a.all_sizes:
                continue
            # the poster's box count is poster_ao (voxel_ao(preset="poster") is its deprecated alias)
            run = (lambda: poster_ao(gb.depth)) if preset == "poster" else \
                (lambda: voxel_ao(gb.depth, gb.normals, gb.K, radius=1.0, preset=preset))
            ms = bench.timing.measure(run)[1]
            rows.append(dict(size=f"{w}x{h}", preset=preset, foreground_px=fg, vsao_ms=ms,
                             ns_per_fg_px=ms * 1e6 / fg))
            print(f"{w}x{h} {preset}: {fg} foreground px, {ms:.1f} ms median, {ms * 1e6 / fg:.0f} ns/px",
                  file=sys.stderr)
    md = bench.table(["size", "preset", "foreground px", "voxel_ao (ms)", "ns per foreground px"],
                     [[r["size"], r["preset"], r["foreground_px"], f"{r['vsao_ms']:.1f}", f"{r['ns_per_fg_px']:.0f}"]
                      for r in rows])
    bench.write(dict(rows=rows), f"Median of {a.repeats} after a warm-up, {a.device}.\n\n{md}")


if __name__ == "__main__":
    main()
