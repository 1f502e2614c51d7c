"""What the Triton test files share (imported as ``triton_harness``: pytest
puts this folder on sys.path). Nothing here imports the package: the
subprocess side of those files imports it only after TRITON_INTERPRET is set."""
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_script(script, args, env_extra, timeout=300):
    """``python script *args`` from the repository root with ``env_extra`` set
    (TRITON_INTERPRET only where given: it must be set before triton is first
    imported, hence a fresh process); asserts it succeeded."""
    env = {k: v for k, v in os.environ.items() if k != "TRITON_INTERPRET"}
    env.update(PYTHONPATH=os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")]), **env_extra)
    r = subprocess.run([sys.executable, os.path.abspath(script), *args], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, f"subprocess failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-6000:]}"
    return r
