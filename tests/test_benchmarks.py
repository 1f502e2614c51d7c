"""Every benchmarks/*.py script runs at its smallest size (``--smoke``) on the
one harness (vsao_torch.bench.harness): exit 0, its <name>.json (with the
machine and the command that reproduces it) and <name>.md written under
--out, and nothing written into the checked-in results.

All the scripts run in ONE real subprocess, from the repository root, each as
``python benchmarks/<name>.py --smoke --out DIR`` runs it (``runpy`` as
``__main__``, its own argv, its folder first on ``sys.path``, the environment
restored after it): a process per script cost two seconds of imports each,
half of this module's time. A new script is covered by being in benchmarks/.
"""
import glob
import hashlib
import json
import os
import subprocess
import sys
import tempfile

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BENCH = os.path.join(ROOT, "benchmarks")
SCRIPTS = sorted(os.path.splitext(os.path.basename(p))[0] for p in glob.glob(os.path.join(BENCH, "*.py")))
#: All the smoke runs together longer than this is a hang, not a slow machine (seconds).
SMOKE_TIMEOUT_S = 900
#: Results' file stems that are not the script's name (the docs read results/tune/tune.md).
STEMS = {"tune_presets": "tune"}

pytestmark = pytest.mark.xdist_group("test_benchmarks")  # one worker runs the module's one subprocess

#: The one process: each script as __main__ with its own argv; its exit status (SystemExit's code, 1 and
#: the traceback for an exception) in <out>/status.json.
DRIVER = r"""
import json, os, runpy, sys, traceback
root, out, names = sys.argv[1], sys.argv[2], sys.argv[3:]
status = {}
for name in names:
    rel = os.path.join("benchmarks", name + ".py")
    argv, path, env = sys.argv, list(sys.path), dict(os.environ)
    sys.argv = [rel, "--smoke", "--out", os.path.join(out, name)]
    sys.path.insert(0, os.path.join(root, "benchmarks"))
    print(f"==== {rel} --smoke", flush=True)
    print(f"==== {rel} --smoke", file=sys.stderr, flush=True)
    try:
        runpy.run_path(os.path.join(root, rel), run_name="__main__")
        status[name] = [0, ""]
    except SystemExit as e:
        code = 0 if e.code is None else e.code if isinstance(e.code, int) else 1
        status[name] = [code, "" if code == 0 else str(e.code)]
    except BaseException:
        status[name] = [1, traceback.format_exc()]
    sys.argv, sys.path[:] = argv, path
    os.environ.clear()
    os.environ.update(env)
    sys.stdout.flush()
    sys.stderr.flush()
with open(os.path.join(out, "status.json"), "w") as f:
    json.dump(status, f)
"""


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


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory):
    """Every script's --smoke run, in one subprocess: (out folder, status per script, the process's
    output, whether benchmarks/ is unchanged)."""
    before = _snapshot(BENCH)
    out = tmp_path_factory.mktemp("smoke")
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-c", DRIVER, ROOT, str(out), *SCRIPTS], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=SMOKE_TIMEOUT_S)
    assert r.returncode == 0 and (out / "status.json").exists(), \
        f"the smoke driver exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-6000:]}"
    return out, json.loads((out / "status.json").read_text()), r.stderr, _snapshot(BENCH) == before


def _own_output(text, name):
    """The part of the driver's output that one script printed."""
    marker = f"==== benchmarks/{name}.py --smoke"
    return text.split(marker, 1)[-1].split("==== benchmarks/", 1)[0] if marker in text else text


@pytest.mark.parametrize("name", SCRIPTS)
def test_smoke(name, smoke_runs):
    folder, status, stderr, unchanged = smoke_runs
    code, why = status[name]
    assert code == 0, f"{name} --smoke exited {code}:\n{why[-4000:]}\n{_own_output(stderr, name)[-4000:]}"
    out = folder / name
    stem = STEMS.get(name, name)
    data = json.loads((out / f"{stem}.json").read_text())
    assert data["machine"] and f"benchmarks/{name}.py" in data["command"] and "--smoke" in data["command"]
    assert data["smoke"] is True
    md = (out / f"{stem}.md").read_text()
    assert md.startswith("Machine: ") and md.strip().count("\n") >= 2, md
    assert unchanged, "a smoke run wrote into benchmarks/"


def test_harness_writes_machine_date_command_and_never_smokes_into_the_results(tmp_path, monkeypatch):
    """The harness itself, in process: flags and defaults, the table, the files it writes; a --smoke run
    without --out goes to a fresh temporary folder, not the script's results folder."""
    import torch

    from vsao_torch.bench.harness import Benchmark

    monkeypatch.setattr(torch, "set_num_threads", lambda n: None)  # keep this process's threads as they are
    results = tmp_path / "results"
    bench = Benchmark("tiny", "what it measures", repeats=4, out=str(results))
    bench.parser.add_argument("--radius", type=float, default=1.0)
    a = bench.parse(["--radius", "2"])
    assert (a.out, a.threads, a.device, a.repeats, a.smoke, a.radius) == (str(results), 2, "cpu", 4, False, 2.0)
    assert bench.timing.repeats == 4 and bench.timing.device == "cpu"
    table = bench.table(["a", "b"], [["x", 0.123456], [3, None]])
    assert table.splitlines() == ["| a | b |", "|---|---|", "| x | 0.1235 |", "| 3 |  |"]
    with pytest.raises(ValueError):
        bench.table(["a", "b"], [["only one"]])
    js, md = bench.write({"rows": [1, 2]}, table)
    data = json.loads(open(js).read())
    assert data["command"] == "python benchmarks/tiny.py --radius 2" and data["rows"] == [1, 2]
    assert data["args"]["radius"] == 2.0 and data["smoke"] is False and data["machine"] and data["date"]
    text = open(md).read()
    assert text.splitlines()[0] == f"Machine: {data['machine']}. Date: {data['date']}. Command: " \
                                   "`python benchmarks/tiny.py --radius 2`." and text.rstrip().endswith(table)
    with pytest.raises(SystemExit):  # a CPU study refuses another device rather than ignore it
        Benchmark("tiny", devices=("cpu",), out=str(results)).parse(["--device", "cuda"])
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))  # the smoke folder lands in tmp_path
    os.makedirs(tempfile.tempdir)
    smoke = Benchmark("tiny", out=str(results))
    a = smoke.parse(["--smoke", "--repeats", "9"])
    assert a.repeats == 1 and os.path.dirname(a.out) == tempfile.tempdir
    smoke.write({}, "x")
    assert sorted(os.listdir(a.out)) == ["tiny.json", "tiny.md"]
    assert sorted(os.listdir(results)) == ["tiny.json", "tiny.md"] and json.loads(open(js).read()) == data
