from setuptools import find_packages, setup

setup(
    name="vsao_torch",
    version="0.1.0",
    description="Voxel-space ambient occlusion in PyTorch, with an Embree reference",
    long_description=open("README.md").read(),
    long_description_content_type="text/markdown",
    python_requires=">=3.10",
    packages=find_packages(include=["vsao_torch", "vsao_torch.*"]),
    package_data={"vsao_torch": ["shaders/*.vert", "shaders/*.frag"]},
    install_requires=[
        # torch is not listed here on purpose: a bare `torch` requirement lets
        # pip pull a multi-GB CUDA build. scripts/setup.sh installs
        # torch==2.13.0 (CPU) when none is present and accepts any installed torch.
        "numpy>=2.0",  # the pyrender fork below requires it
        "kornia>=0.7",
        "trimesh>=4.0",
        # The maintained fork (imports as `pyrender`): NumPy 2, current PyOpenGL,
        # whose OSMesa bindings the headless fallback needs. See README.
        "pyrender-maintained==1.0.1",
        "embreex>=4.3",
        "scikit-image>=0.22",
        "Pillow",
        # 16-bit RGB PNG (normals), which Pillow can neither write nor read
        "pypng",
        "openexr>=3.3",
        "matplotlib",
        "tqdm",
        # the fused CPU kernels (vsao_torch.kernels); without it the torch oracles run
        "numba>=0.61",
    ],
    extras_require={
        # triton: every default Linux build of torch brings it, and it crashed
        # a process that imported it after rendering (see render.py); the
        # suite runs with it so that stays fixed.
        "test": ["pytest>=7", "hypothesis", "pybullet", "ray[data]>=2.51", "webdataset>=0.2",
                 "triton>=3.0; platform_system == 'Linux' and platform_machine == 'x86_64'"],
        # `vsao bake --engine ray` and reading the --webdataset shards in a training pipeline
        "dataset": ["ray[data]>=2.51", "webdataset>=0.2"],
        "bench": ["pybullet"],
    },
    entry_points={"console_scripts": ["vsao=vsao_torch.cli:main"]},
)
