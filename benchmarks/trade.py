"""The speed/accuracy trade of every AO method against ray tracing; the same as `vsao bench`.

    python benchmarks/trade.py [--out benchmarks/results/trade] [--full] [--scenes ...] [--sizes 320x240 ...]

Default: every scene of the suite at 320x240 and the cost study up to 1280x720 (hours on 2 cores);
``--quick``: six scenes; ``--full``: 320x240 to 1920x1080, more settings. ``--smoke``: box_on_plane
at 32x24, view 0, a 16-spp reference, each family's default setting, no cost study (seconds).
See vsao_torch/bench/ for what is timed and how.
"""
import os
import sys

from vsao_torch.bench import main

if __name__ == "__main__":
    results = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "trade")
    sys.exit(main(out=results, description=__doc__))
