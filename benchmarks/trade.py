"""The speed/accuracy trade of every AO method against ray tracing; the same as `vsao bench`.

    python benchmarks/trade.py [--out benchmarks/results/trade] [--full] [--scenes ...] [--sizes 320x240 ...]

Default (a light subset, about 12 minutes on 2 cores): three suite scenes at
320x240 and the cost study up to 1280x720. ``--full``: every scene, 320x240 to
1920x1080, more settings. See vsao_torch/bench/ for what is timed and how.
"""
import os
import sys

from vsao_torch.bench import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    if not any(a == "--out" or a.startswith("--out=") for a in argv):
        argv = ["--out", os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "trade")] + argv
    sys.exit(main(argv))
