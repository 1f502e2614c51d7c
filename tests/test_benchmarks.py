"""Every benchmarks/*.py script runs at its smallest size (``--smoke``) on the
one harness (vsao_torch.bench.harness): exit 0, its <name>.json (with the
machine and the command that reproduces it) and <name>.md written under
--out, and nothing written into the checked-in results.

One real subprocess per script, from the repository root, as a user runs it;
a new script is covered by being in benchmarks/.
"""
import glob
import hashlib
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH = os.path.join(ROOT, "benchmarks")
SCRIPTS = sorted(os.path.splitext(os.path.basename(p))[0] for p in glob.glob(os.path.join(BENCH, "*.py")))
#: A smoke run longer than this is a hang, not a slow machine (seconds).
SMOKE_TIMEOUT_S = 300
#: Scripts whose smallest run still takes more than ~10 s on 2 busy cores: each starts fresh
#: processes that import torch and compile numba kernels with an empty cache, which is what they measure.
SLOW = {"first_call", "dataset_speed", "kernels_speed", "kernel_strategies"}


def _snapshot(folder):
    """path -> (size, mtime, sha256) of every file under ``folder`` (bytecode caches left out)."""
    out = {}
    for dirpath, dirnames, files in os.walk(folder):
        dirnames[:] = [d for d in dirnames if d != "__pycache__"]
        for f in files:
            p = os.path.join(dirpath, f)
            st = os.stat(p)
            with open(p, "rb") as fh:
                out[os.path.relpath(p, folder)] = (st.st_size, st.st_mtime_ns, hashlib.sha256(fh.read()).hexdigest())
    return out


@pytest.mark.parametrize("name", [pytest.param(s, marks=pytest.mark.slow) if s in SLOW else s for s in SCRIPTS])
def test_smoke(name, tmp_path):
    before = _snapshot(BENCH)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, os.path.join("benchmarks", f"{name}.py"), "--smoke", "--out", str(out)],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=SMOKE_TIMEOUT_S)
    assert r.returncode == 0, f"{name} --smoke exited {r.returncode}:\n{r.stdout[-2000:]}\n{r.stderr[-4000:]}"
    data = json.loads((out / f"{name}.json").read_text())
    assert data["machine"] and f"benchmarks/{name}.py" in data["command"] and "--smoke" in data["command"]
    assert data["smoke"] is True
    md = (out / f"{name}.md").read_text()
    assert md.startswith("Machine: ") and md.strip().count("\n") >= 2, md
    assert _snapshot(BENCH) == before, "a smoke run wrote into benchmarks/"
