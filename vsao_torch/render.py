"""G-buffers: linear depth and a rendered view-space normal buffer, from pyrender (headless).

pyrender has no normal pass, so one is added: pyrender's segmentation pass (the
one pass it runs without multisampling, so every value is the one at the pixel
centre) with our shader swapped in, writing octahedrally encoded 16-bit normals
into its 8-bit RGBA target. Depth is pyrender's linearised depth buffer.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import sys
from dataclasses import dataclass

import numpy as np
import torch

from .camera import Camera, load_camera
from .errors import one_line
from .scenes import as_mesh

__all__ = ["GBuffer", "render_gbuffer", "render_gbuffer_embree", "GBUFFER_BACKENDS", "crease_normals", "select_gl_platform", "import_pyrender"]

#: How render_gbuffer makes a G-buffer: pyrender, Embree rays, or GL where it opens and Embree elsewhere.
GBUFFER_BACKENDS = ("auto", "gl", "embree")
_SHADER_DIR = os.path.join(os.path.dirname(__file__), "shaders")
_GL_PACKAGES = {
    "egl": "libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0",
    "osmesa": "libosmesa6",
}


def _egl_works() -> bool:
    """Initialise an EGL device display, as pyrender does, through ctypes and
    without importing PyOpenGL (which fixes its platform at first import)."""
    try:
        egl = ctypes.CDLL(ctypes.util.find_library("EGL") or "libEGL.so.1")
    except OSError:
        return False
    egl.eglGetProcAddress.restype = ctypes.c_void_p
    egl.eglGetProcAddress.argtypes = [ctypes.c_char_p]
    query = egl.eglGetProcAddress(b"eglQueryDevicesEXT")
    get_display = egl.eglGetProcAddress(b"eglGetPlatformDisplayEXT")
    if not query or not get_display:
        return False
    query = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                             ctypes.POINTER(ctypes.c_int))(query)
    get_display = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p)(get_display)
    devices, count = (ctypes.c_void_p * 8)(), ctypes.c_int()
    if not query(8, devices, ctypes.byref(count)) or count.value < 1:
        return False
    egl.eglInitialize.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    egl.eglTerminate.argtypes = [ctypes.c_void_p]
    dpy = get_display(0x313F, devices[0], None)  # EGL_PLATFORM_DEVICE_EXT
    major, minor = ctypes.c_int(), ctypes.c_int()
    if not dpy or not egl.eglInitialize(dpy, ctypes.byref(major), ctypes.byref(minor)):
        return False
    egl.eglTerminate(dpy)
    return True


def _osmesa_works() -> bool:
    name = ctypes.util.find_library("OSMesa")
    try:
        ctypes.CDLL(name or "libOSMesa.so.8")
    except OSError:
        return False
    return True


_TRITON_LOADED = False


def _preload_triton() -> None:
    """Load triton's native library, if triton is installed, before any GL.

    ``libtriton.so`` carries its own LLVM, linked in statically; Mesa's
    llvmpipe (EGL's swrast_dri.so, or libOSMesa) loads the system libLLVM
    into the global symbol scope. Loaded after that, about 12k of
    libtriton's LLVM references bind to the system LLVM and its static
    initialisers crash (SIGSEGV in ``llvm::StringMapImpl::LookupBucketFor``
    from ``cl::Option::addArgument``). ``torch._dynamo``, ``torch.compile``
    and the first ``torch.optim`` optimizer import triton, so "render, then
    Adam" died. Loaded first, libtriton binds only to itself and Python's
    later ``import triton`` reuses the handle. Costs about 25 ms (the full
    ``import triton`` costs about 130 ms); nothing when triton is absent.
    """
    global _TRITON_LOADED
    if _TRITON_LOADED:
        return
    _TRITON_LOADED = True
    if "triton" in sys.modules:
        return
    import importlib
    import importlib.util

    try:
        spec = importlib.util.find_spec("triton")
    except (ImportError, ValueError):
        return
    if spec is None:
        return
    for folder in spec.submodule_search_locations or ():
        lib = os.path.join(folder, "_C", "libtriton.so")
        if os.path.exists(lib):
            try:
                ctypes.CDLL(lib, mode=os.RTLD_NOW | os.RTLD_LOCAL)
                return
            except OSError:
                break
    try:  # should the library move: the whole package, which loads it
        importlib.import_module("triton")
    except Exception:  # a broken triton install must not stop rendering
        pass


def select_gl_platform() -> str:
    """Pick the headless OpenGL platform and export ``PYOPENGL_PLATFORM``.

    Loads triton's native library first when triton is installed (see
    :func:`_preload_triton`: after GL it would crash the process).
    An explicit ``PYOPENGL_PLATFORM`` wins. Otherwise EGL (Mesa's llvmpipe
    on a machine without a GPU, the vendor driver on one with), then OSMesa.
    Raises RuntimeError naming the Debian packages to install if neither loads.
    """
    _preload_triton()
    chosen = os.environ.get("PYOPENGL_PLATFORM")
    if chosen:
        return chosen
    for platform, works in (("egl", _egl_works), ("osmesa", _osmesa_works)):
        if works():
            os.environ["PYOPENGL_PLATFORM"] = platform
            return platform
    raise RuntimeError(
        "no headless OpenGL platform: EGL could not initialise a display and OSMesa is missing. "
        f"Install EGL with Mesa (apt-get install {_GL_PACKAGES['egl']}) "
        f"or OSMesa (apt-get install {_GL_PACKAGES['osmesa']}), or run scripts/setup.sh."
    )


def import_pyrender():
    """Import pyrender on a headless platform.

    The project installs ``pyrender-maintained`` (NumPy 2 ready). Upstream
    pyrender 0.1.45, if a user brings it, still reads ``np.infty`` in
    ``Mesh.bounds``, an alias NumPy 2 removed: the alias (exactly ``np.inf``)
    is restored so that it works too.
    """
    select_gl_platform()
    if not hasattr(np, "infty"):
        np.infty = np.inf
    import pyrender

    return pyrender


class _NormalProgramCache:
    """Stands in for pyrender's ShaderProgramCache: every draw gets the normal shader."""

    def __init__(self, pyrender):
        self._pyrender = pyrender
        self._programs = {}

    def get_program(self, vertex_shader, fragment_shader, geometry_shader=None, defines=None):
        key = tuple(sorted((defines or {}).items()))
        if key not in self._programs:
            self._programs[key] = self._pyrender.shader_program.ShaderProgram(
                os.path.join(_SHADER_DIR, "normals.vert"), os.path.join(_SHADER_DIR, "normals.frag"),
                defines=defines)
        return self._programs[key]

    def clear(self):
        for p in self._programs.values():
            p.delete()
        self._programs = {}


def _decode_normals(rgba: np.ndarray) -> np.ndarray:
    """Invert the shader's octahedral 16-bit encoding: (H, W, 4) uint8 -> (H, W, 3)."""
    q = rgba.astype(np.float64)
    e = np.stack([q[..., 0] * 256 + q[..., 1], q[..., 2] * 256 + q[..., 3]], -1) / 65535.0 * 2 - 1
    z = 1 - np.abs(e[..., 0]) - np.abs(e[..., 1])
    t = np.clip(-z, 0, None)  # unfold the lower hemisphere
    x = e[..., 0] - np.copysign(t, e[..., 0])
    y = e[..., 1] - np.copysign(t, e[..., 1])
    n = np.stack([x, y, z], -1)
    return (n / np.linalg.norm(n, axis=-1, keepdims=True)).astype(np.float32)


def crease_normals(mesh, crease_angle_deg: float = 30.0):
    """Per-corner normals, smooth across edges and sharp across creases.

    A corner of face f at vertex v gets the area-weighted sum of the normals
    of the faces around v (vertices merged by position) that differ from f's
    normal by less than ``crease_angle_deg``. Returns (positions (3F, 3),
    normals (3F, 3)) for an unindexed triangle list.
    """
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    fn_unit = fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    tol = 1e-9 * max(float(np.linalg.norm(np.ptp(v, axis=0))), 1e-12)
    _, vid = np.unique(np.round(v / tol).astype(np.int64), axis=0, return_inverse=True)
    corner_v = vid.reshape(-1)[f.reshape(-1)]  # merged vertex of each corner
    corner_f = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(corner_v, kind="stable")
    count = np.bincount(corner_v)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    reps = count[corner_v]  # each corner pairs with every corner at its vertex
    i = np.repeat(np.arange(len(corner_v)), reps)
    first = np.repeat(np.cumsum(reps) - reps, reps)
    j = order[start[corner_v[i]] + (np.arange(len(i)) - first)]
    fi, fj = corner_f[i], corner_f[j]
    keep = np.einsum("ij,ij->i", fn_unit[fi], fn_unit[fj]) >= math.cos(math.radians(crease_angle_deg))
    n = np.zeros((len(corner_v), 3))
    for c in range(3):
        n[:, c] = np.bincount(i[keep], weights=fn[fj[keep], c], minlength=len(corner_v))
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(norm > 0, n / np.maximum(norm, 1e-300), fn_unit[corner_f])
    return tri.reshape(-1, 3), n


def _pyrender_mesh(pyrender, mesh, crease_angle_deg):
    """Both windings of every triangle (pyrender's SEG pass always culls back
    faces; the copy carries negated normals), with :func:`crease_normals`."""
    pos, n = crease_normals(mesh, crease_angle_deg)
    pos, n = pos.astype(np.float32), n.astype(np.float32)
    idx = np.arange(len(pos), dtype=np.uint32).reshape(-1, 3)
    prim = pyrender.Primitive(
        positions=np.concatenate([pos, pos]), normals=np.concatenate([n, -n]),
        indices=np.concatenate([idx, idx[:, ::-1] + len(pos)]), mode=pyrender.constants.GLTF.TRIANGLES)
    return pyrender.Mesh([prim])


def _gl_size_limits() -> tuple[str, int, int]:
    """(renderer name, largest width, largest height) the current GL context can render.

    A view needs a colour and a depth renderbuffer of its size (pyrender's
    offscreen framebuffer) and a viewport of its size, so both limits apply.
    """
    from OpenGL import GL  # after import_pyrender: PyOpenGL's platform is fixed by then

    rb = int(GL.glGetIntegerv(GL.GL_MAX_RENDERBUFFER_SIZE))
    vp = np.asarray(GL.glGetIntegerv(GL.GL_MAX_VIEWPORT_DIMS)).reshape(-1)
    name = GL.glGetString(GL.GL_RENDERER)
    name = name.decode(errors="replace") if name else "unknown renderer"
    return name, min(rb, int(vp[0])), min(rb, int(vp[1]))


# pyrender's offscreen framebuffer objects, made in pairs (single- and multisampled)
_MAIN_FB_IDS = ("_main_fb", "_main_fb_ms", "_main_cb", "_main_cb_ms", "_main_db", "_main_db_ms")


def _delete_renderer(renderer) -> None:
    """``renderer.delete()``, also after a render that failed while making its framebuffer.

    Such a render leaves some of pyrender's framebuffer ids None, and
    pyrender's delete raises on them before it destroys the context (the
    context leaks, and the Renderer's ``__del__`` would later free ids in
    whatever context is current then). GL ignores id 0, so the missing ids
    become 0 and the delete runs to the end. PyOpenGL hears of the context's
    end first (:func:`_current_gl_context`), while it is still current.
    """
    if renderer._platform is not None:
        renderer._platform.make_current()
        _current_gl_context(track=False)
    inner = renderer._renderer
    if inner is not None:
        ids = [getattr(inner, n, None) for n in _MAIN_FB_IDS]
        if any(i is not None for i in ids):
            for n, i in zip(_MAIN_FB_IDS, ids):
                if i is None:
                    setattr(inner, n, 0)
    renderer.delete()


def _gl_dispatch():
    """PyOpenGL 4's ``OpenGL.dispatch``, or None where PyOpenGL has none (3.x: glGetError after each call)."""
    try:
        from OpenGL import dispatch
    except ImportError:
        return None
    return dispatch if hasattr(dispatch, "make_current") and hasattr(dispatch, "forget_context") else None


def _current_gl_context(track: bool):
    """Tell PyOpenGL that the current context is new (``track``) or about to be destroyed.

    PyOpenGL 4 checks errors through a GL_KHR_debug callback it installs in a
    context, with one checker for the process (ctypes path). pyrender never
    reports its contexts, so after the first renderer's context was destroyed
    the checker went on reading a flag that no later context sets: a later
    context's GL error surfaced dozens of calls on, at an unrelated call
    (issue 21: glRenderbufferStorage's error raised by glEnable or
    glCreateShader, only after an earlier render in the process).
    """
    dispatch = _gl_dispatch()
    if dispatch is None:
        return
    from OpenGL import platform

    handle = platform.PLATFORM.GetCurrentContext()
    if track:
        dispatch.make_current(handle)
    else:
        dispatch.forget_context(handle)


@dataclass
class GBuffer:
    """Rendered views, batched per the conventions.

    depth: (B, 1, H, W) float32, view-space linear depth, 0 = background.
    normals: (B, 3, H, W) float32 unit view-space normals (0 on background).
    K: (B, 3, 3) float32 intrinsics. cam_to_world: (B, 4, 4) float64 poses.
    """

    depth: torch.Tensor
    normals: torch.Tensor
    K: torch.Tensor
    cam_to_world: torch.Tensor
    cameras: list

    def to(self, device):
        return GBuffer(self.depth.to(device), self.normals.to(device), self.K.to(device),
                       self.cam_to_world.to(device), self.cameras)


#: The keywords of :func:`render_gbuffer` that stand for ``cameras``.
RAW_CAMERA_KEYS = ("K", "poses", "width", "height", "znear", "zfar")


def _as_cameras(cameras, raw: dict) -> list[Camera]:
    unknown = sorted(set(raw) - set(RAW_CAMERA_KEYS))
    if unknown:
        raise TypeError(f"render_gbuffer got an unexpected keyword argument {unknown[0]!r} (it takes `cameras`, "
                        f"or {', '.join(f'`{k}`' for k in RAW_CAMERA_KEYS)}, and crease_angle, device, backend)")
    K, poses, width, height = (raw.get(k) for k in ("K", "poses", "width", "height"))
    znear, zfar = raw.get("znear", 0.05), raw.get("zfar", 100.0)
    if cameras is None:
        if K is None or poses is None or width is None or height is None:
            raise ValueError("render_gbuffer: give `cameras` (Camera objects or camera.json paths) "
                             "or all of `K`, `poses`, `width`, `height`")
        poses = np.asarray(poses, np.float64).reshape(-1, 4, 4)
        K = np.asarray(K, np.float64)
        K = np.broadcast_to(K, (len(poses), 3, 3)) if K.shape == (3, 3) else K.reshape(-1, 3, 3)
        if len(K) != len(poses):
            raise ValueError(f"render_gbuffer: `K` has {len(K)} cameras but `poses` has {len(poses)}")
        return [Camera(width, height, k[0, 0], k[1, 1], k[0, 2], k[1, 2], znear, zfar, p) for k, p in zip(K, poses)]
    if isinstance(cameras, (Camera, str, os.PathLike)):
        cameras = [cameras]
    cams = [load_camera(c) if isinstance(c, (str, os.PathLike)) else c for c in cameras]
    if not cams:
        raise ValueError("render_gbuffer: `cameras` is empty")
    if len({(c.width, c.height) for c in cams}) != 1:
        raise ValueError("render_gbuffer: all cameras of one batch must share width and height, got "
                         f"{sorted({(c.width, c.height) for c in cams})}")
    return cams


def render_gbuffer(scene, cameras=None, *, crease_angle: float = 30.0, device=None, backend: str | None = None,
                   **raw_cameras) -> GBuffer:
    """Render depth and normal buffers of a scene from one or many cameras.

    Args:
        scene: a mesh path (anything ``trimesh.load`` reads), ``trimesh.Trimesh``,
            ``trimesh.Scene`` or list of meshes.
        cameras: a :class:`Camera`, a camera.json path, or a list of them (same size).
        **raw_cameras: instead of ``cameras``, keywords ``K``, ``poses``,
            ``width``, ``height`` and optionally ``znear`` (0.05), ``zfar``
            (100): (3, 3) or (B, 3, 3) intrinsics, (B, 4, 4) OpenGL
            cam_to_world poses, the image size and the clip planes (they bound
            the 24-bit depth buffer's precision).
        crease_angle: normals are smoothed across edges whose faces differ by
            less than this (degrees) and kept sharp across others.
        device: where the returned tensors go (default CPU).
        backend: ``"gl"`` (pyrender), ``"embree"`` (:func:`render_gbuffer_embree`:
            one primary ray per pixel centre, no OpenGL) or ``"auto"``: GL, and
            Embree where no headless GL platform opens (a warning says so).
            Default: ``VSAO_GBUFFER`` from the environment, else ``"auto"``.

    Returns:
        :class:`GBuffer` with depth (B, 1, H, W), normals (B, 3, H, W), K, poses.

    Raises:
        ValueError: the camera size exceeds the GL driver's renderbuffer or
            viewport limit (the message names the driver and the limit).
        RuntimeError: no offscreen context could be made, or a render failed
            (an allocation, say); one line naming the size and the platform.

    One offscreen renderer serves every view of the call; it is deleted on
    every path out, so a later call in the same process renders normally.
    """
    cams = _as_cameras(cameras, raw_cameras)
    backend = backend or os.environ.get("VSAO_GBUFFER") or "auto"
    if backend not in GBUFFER_BACKENDS:
        raise ValueError(f"`backend` (or VSAO_GBUFFER) must be one of {', '.join(GBUFFER_BACKENDS)}, got {backend!r}")
    if backend == "auto":
        try:
            select_gl_platform()
            backend = "gl"
        except RuntimeError as e:
            import warnings

            warnings.warn(f"{e} Rendering G-buffers with Embree primary rays instead (render_gbuffer_embree).",
                          RuntimeWarning, stacklevel=2)
            backend = "embree"
    if backend == "embree":
        return render_gbuffer_embree(scene, cams, crease_angle=crease_angle, device=device)
    pyrender = import_pyrender()
    mesh = as_mesh(scene)
    w, h = cams[0].width, cams[0].height
    pscene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.zeros(3))
    node = pscene.add(_pyrender_mesh(pyrender, mesh, crease_angle))
    try:
        renderer = pyrender.OffscreenRenderer(w, h)
    except Exception as e:
        raise RuntimeError(
            f"pyrender could not create a {w}x{h} offscreen context on PYOPENGL_PLATFORM="
            f"{os.environ.get('PYOPENGL_PLATFORM')}: {e}. Install EGL with Mesa "
            f"(apt-get install {_GL_PACKAGES['egl']}) or OSMesa (apt-get install {_GL_PACKAGES['osmesa']})."
        ) from e
    flags = pyrender.RenderFlags.SEG | pyrender.RenderFlags.RGBA
    depths, normals = [], []
    try:
        _current_gl_context(track=True)  # current since construction: errors checked in this context
        # The context is current after construction. Checked here, a too large
        # camera is one clear error instead of a GL failure deep in pyrender.
        gl_name, max_w, max_h = _gl_size_limits()
        if w > max_w or h > max_h:
            raise ValueError(f"camera size {w}x{h} exceeds what the GL driver ({gl_name}) can render: "
                             f"at most {max_w}x{max_h}")
        renderer._renderer._program_cache = _NormalProgramCache(pyrender)
        cam_node = None
        for c in cams:
            pcam = pyrender.IntrinsicsCamera(c.fx, c.fy, c.cx, c.cy, znear=c.znear, zfar=c.zfar)
            if cam_node is not None:
                pscene.remove_node(cam_node)
            cam_node = pscene.add(pcam, pose=c.cam_to_world)
            try:
                rgba, depth = renderer.render(pscene, flags=flags, seg_node_map={node: (0, 0, 0)})
            except Exception as e:  # e.g. the driver could not allocate the framebuffer
                raise RuntimeError(f"rendering a {w}x{h} view failed on PYOPENGL_PLATFORM="
                                   f"{os.environ.get('PYOPENGL_PLATFORM')} ({gl_name}): "
                                   f"{one_line(e, typed=True)}") from e
            if rgba.shape[-1] == 3:
                # OSMesa has no framebuffer objects and pyrender reads back RGB
                # only; the RGBA bytes are in the context's own buffer (bottom row first).
                rgba = np.flip(np.asarray(renderer._platform._buffer, np.uint8).reshape(h, w, 4), 0)
            depth = np.array(depth, np.float32)
            n = _decode_normals(np.asarray(rgba))
            n[depth <= 0] = 0
            depths.append(depth)
            normals.append(n)
    except BaseException:
        try:
            _delete_renderer(renderer)
        except Exception:  # the first error is the one to report
            pass
        raise
    _delete_renderer(renderer)
    return _gbuffer(depths, normals, cams, device)


def _gbuffer(depths, normals, cams, device) -> GBuffer:
    """A :class:`GBuffer` from per-view (H, W) depths and (H, W, 3) normals."""
    dev = torch.device(device) if device is not None else torch.device("cpu")
    return GBuffer(
        depth=torch.from_numpy(np.stack(depths))[:, None].to(dev),
        normals=torch.from_numpy(np.stack(normals)).permute(0, 3, 1, 2).contiguous().to(dev),
        K=torch.stack([c.K for c in cams]).to(dev),
        cam_to_world=torch.from_numpy(np.stack([c.cam_to_world for c in cams])).to(dev),
        cameras=cams,
    )


def render_gbuffer_embree(scene, cameras, *, crease_angle: float = 30.0, device=None) -> GBuffer:
    """The G-buffer without OpenGL: one Embree ray through each pixel centre.

    Depth is the hit's view depth (the rays' camera-space z is -1, so the ray
    parameter is the depth), clipped to each camera's [znear, zfar] as GL
    clips: rays start at znear. Normals are the :func:`crease_normals` the GL
    path renders, interpolated at the hit with Embree's barycentrics (u, v),
    in view space, negated where the face's back is seen, as the GL path's
    back-face copy carries them. Differs from the GL path only where rasterization and a ray through
    the centre disagree (pixels on silhouettes) and by the 24-bit depth
    buffer's rounding (``tests/test_render.py`` states the tolerances).

    Args and Returns: as :func:`render_gbuffer` (``cameras``: Camera objects or paths).
    """
    from .camera import world_rays
    from .embree import EmbreeScene

    cams = _as_cameras(cameras, {})
    es = EmbreeScene.of(scene)
    _, corner_n = crease_normals(es.mesh, crease_angle)  # corners in face order, as Embree's primID
    tri = np.asarray(es.mesh.triangles, np.float64)
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # the winding GL culls by
    depths, normals = [], []
    for c in cams:
        o, d = world_rays(c)
        start = (o + c.znear * d).astype(np.float32)
        r = es.embree.run(start, np.ascontiguousarray(d, np.float32),
                          dists=np.full(len(d), c.zfar - c.znear, np.float32), output=1)
        hit = r["geomID"] >= 0
        depth = np.where(hit, r["tfar"].astype(np.float64) + c.znear, 0.0)
        prim = np.where(hit, r["primID"], 0).astype(np.int64)
        u, v = r["u"].astype(np.float64)[:, None], r["v"].astype(np.float64)[:, None]
        n = (1 - u - v) * corner_n[3 * prim] + u * corner_n[3 * prim + 1] + v * corner_n[3 * prim + 2]
        back = np.sum(face_n[prim] * d, axis=1) > 0  # the face's back is seen: GL draws the copy, with -n
        n = np.where(back[:, None], -n, n) @ c.cam_to_world[:3, :3]  # world -> view: R^T n, row vectors
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        n[~hit] = 0
        depths.append(depth.reshape(c.height, c.width).astype(np.float32))
        normals.append(n.reshape(c.height, c.width, 3).astype(np.float32))
    return _gbuffer(depths, normals, cams, device)

