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


def ptx_op_counts(kernel, signature, constexprs, predicated=False):
    """{PTX instruction: count} of a Triton ``kernel`` compiled for sm_90
    without a GPU, FMA contraction off as at launch; ptxas must have run.
    ``predicated``: also count instructions under a guard (``@%p1 op``)."""
    import re

    import triton
    from triton.backends.compiler import GPUTarget
    from triton.compiler import ASTSource

    compiled = triton.compile(ASTSource(fn=kernel, signature=signature, constexprs=constexprs),
                              target=GPUTarget("cuda", 90, 32), options={"enable_fp_fusion": False})
    assert compiled.asm.get("cubin"), "ptxas did not run"
    guard = r"(?:@!?%p\d+\s+)?" if predicated else ""
    counts = {}
    for op in re.findall(r"^\s*" + guard + r"([a-z][a-z0-9]*(?:\.[a-z0-9]+)*)", compiled.asm["ptx"], re.M):
        counts[op] = counts.get(op, 0) + 1
    return counts


def script_main(interpret_main, ptx_main):
    """The subprocess side of a Triton test file: ``interpret IN OUT`` or ``ptx OUT``."""
    if sys.argv[1] == "interpret":
        interpret_main(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "ptx":
        ptx_main(sys.argv[2])
    else:
        sys.exit(f"unknown mode {sys.argv[1]!r}")
