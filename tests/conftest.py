import os

import numpy as np
import pytest
import trimesh

from vsao_torch import Camera, as_mesh, look_at
from vsao_torch.scenes import pybullet_data_path


def pytest_configure(config):
    """Under pytest-xdist (scripts/test.sh runs a worker per core) each worker gets its share of the
    cores: torch's threads (which the numba kernels follow) and, through OMP_NUM_THREADS, those of the
    processes the tests start. Two workers each running a team of two OpenMP threads on two cores would
    spin-wait for each other's descheduled threads (the load the issue-22 timings measured)."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1 and "PYTEST_XDIST_WORKER" in os.environ:
        import torch

        share = max(1, (os.cpu_count() or 1) // workers)
        torch.set_num_threads(share)
        os.environ.setdefault("OMP_NUM_THREADS", str(share))


# The quick tier (`pytest -m "not slow"`, the edit loop) leaves out what is long by nature: whole
# modules whose every test starts processes (the commands, Ray, a fresh venv, sphinx, the benchmark
# scripts) or interprets Triton kernels, the docs' examples, torch.compile traces, and a few cases
# that start a process of their own. One place for that choice.
SLOW_MODULES = {"test_install", "test_ray_engine", "test_benchmarks", "test_api_docs", "test_cli",
                "test_cli_filesystem", "test_bake", "test_bounds", "test_manifest_trust", "test_dataset_names",
                "test_ao_command", "test_setup_gl", "test_kernels_triton", "test_kernels_triton_traverse",
                "test_kernels_triton_stages", "test_kernels_triton_meshvox", "test_kernels_triton_peers"}
SLOW_NAMES = ("torch_compile", "python_block_runs_verbatim", "test_bench_reports_the_hold_out_by_scene",
              "test_render_then_triton_does_not_crash")


def pytest_collection_modifyitems(config, items):
    slow = pytest.mark.slow
    for item in items:
        module = item.module.__name__.rsplit(".", 1)[-1] if item.module else ""
        if module in SLOW_MODULES or any(n in item.name for n in SLOW_NAMES):
            item.add_marker(slow)


@pytest.fixture(scope="session")
def bunny_on_floor():
    """A real mesh (pybullet_data's bunny) on a floor slab, and a camera that sees both."""
    bunny = as_mesh(pybullet_data_path("bunny.obj"))
    floor = trimesh.creation.box((4, 4, 0.02), trimesh.transformations.translation_matrix(
        (0, 0, bunny.bounds[0, 2] - 0.01)))
    scene = trimesh.util.concatenate([bunny, floor])
    c = bunny.centroid
    return scene, lambda w, h: Camera.from_fov(w, h, 50, look_at(c + np.array([2.2, -2.6, 1.6]), c, up=(0, 0, 1)))


@pytest.fixture(autouse=True)
def _torch_seeded_per_test(request):
    """torch's global generator seeded per test from pytest-randomly's seed, as it seeds random and numpy:
    a test's unseeded torch.rand then draws the same values whatever ran before it."""
    seed = getattr(request.config.option, "randomly_seed", None)
    if isinstance(seed, int) and request.config.getoption("randomly_reset_seed", True):
        import zlib

        import torch

        torch.manual_seed((seed + zlib.crc32(request.node.nodeid.encode())) % 2**32)
    yield


def pytest_terminal_summary(terminalreporter, config):
    """The random order's seed, also under -q (scripts/test.sh), where pytest drops the header that names it."""
    seed = getattr(config.option, "randomly_seed", None)
    if isinstance(seed, int) and config.getoption("randomly_reorganize", True):
        terminalreporter.write_line(f"Using --randomly-seed={seed} (rerun this order with --randomly-seed={seed})")
