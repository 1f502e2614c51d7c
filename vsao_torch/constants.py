"""The numbers the torch oracles (``vsao_torch.methods``, ``vsao_torch.geometry``) and the fused
kernels (``vsao_torch.kernels``: numba and Triton) must share bit for bit, each defined once, with
why it has its value (after XeGTAO's ``XeGTAO.h``: one named constant per tuning choice, its reason
beside it).

This module imports nothing of the package (nor numba, nor triton, nor torch), so that every layer,
the Triton modules included, can read it without pulling in another. Each constant is written exactly
as the literal it replaced, so that every result keeps its bits:

- numba freezes a module-level number into the compiled code, as it would a literal; the kernels
  cast it as they cast the literal (``T(LIFT_BINS)`` where ``T(1.05)`` was), and a cached compile
  keeps the old value until the kernel's own file changes (delete ``__pycache__`` after editing a
  value here);
- Triton reads them as module attributes (``C.LIFT_BINS``, ``from .. import constants as C``), which
  its compiler folds in as it folds a literal (a bare global name would have to be a ``constexpr``).

Equations refer to the method's derivation in :func:`vsao_torch.methods.screen.ray_lift` and the
module notes of :mod:`vsao_torch.methods.vsao`.
"""
from __future__ import annotations

import math

__all__ = ["BAYER4", "BAYER4_FLAT", "BAYER_RANKS", "GOLDEN_ANGLE", "STEP_SPAN", "LIFT_BINS", "LIFT_PIXELS", "LIFT_PULLBACK",
           "IN_FRONT", "NORMAL_MIN_LENGTH", "NORMAL_FILL_PASSES", "NORMAL_LENGTH_FLOOR", "NORMAL_UNIT_TOLERANCE", "SHADING_NORMAL_LEAN", "FACING_MARGIN", "SSAO_INV_PHI", "SSAO_NEARER", "SSAO_MARGIN", "ORIGIN_LIFT", "VBAO_SECTORS", "BLUR_TAPS", "BLUR_TAP_SUM", "BLUR_SIGMA_DIVISOR",
           "BLUR_WEIGHT_FLOOR", "NOISE_BLOCK", "NOISE_EDGE", "NOISE_MAD", "NOISE_FLOOR", "SENSOR_NORMAL_HALF",
           "SENSOR_BIAS", "EXTENT_TOLERANCE", "THICKNESS_FLOOR", "EXTENT_CAP"]

# --------------------------------------------------------------------------
# ray sets: rotation, jitter, directions
# --------------------------------------------------------------------------

#: 4x4 ordered-dither (Bayer) ranks, row i % 4, column j % 4: neighbouring pixels get far-apart
#: rotations of their direction set (rank k turns it by 2 pi (k + 0.5) / 16) and jitters of their
#: step positions ((k + 0.5) / 16 of a step; rank of pixel (i + 2, j + 1), so rotation and jitter are
#: decorrelated), and any 4x4 block holds each rank exactly once, which the 5x5 blur's taps
#: (:data:`BLUR_TAPS`) then average out.
BAYER4 = ((0, 8, 2, 10), (12, 4, 14, 6), (3, 11, 1, 9), (15, 7, 13, 5))
#: :data:`BAYER4` row-major, as the Triton kernels index it (``(i % 4) * 4 + j % 4``).
BAYER4_FLAT = tuple(r for row in BAYER4 for r in row)
#: Ranks in :data:`BAYER4`: the direction and step tables have one row per rank.
BAYER_RANKS = 16

#: The golden angle pi (3 - sqrt 5): successive points of the Fibonacci disk turn by it, so M points
#: cover the disk evenly for any M; lifted to the hemisphere (Malley's method) they are the
#: cosine-distributed directions whose pdf (w . n) / pi cancels the AO integral's cosine (each ray
#: weighs 1 / M).
GOLDEN_ANGLE = math.pi * (3 - math.sqrt(5))

#: Bins one step of the step march tests at most: the half-step bin range of a step moving fast in
#: depth is capped to its last 64 bins, which span at most 3 32-bit words (the kernels' fixed word
#: loop); a step covering more is cut short on the side of its previous point.
STEP_SPAN = 64

# --------------------------------------------------------------------------
# the lift off the surface (methods.screen.ray_lift)
# --------------------------------------------------------------------------

#: Bins of clearance, in depth on the pixel's own line of sight, of a ray's origin above the bin of
#: the surface under it: one bin (the surface's own, which a column stores at the pixel centre) and
#: 5 % margin for the roundings of the bin index, so an open plane never sees itself.
#: ``h = LIFT_BINS * bin * (n . r) / rz + LIFT_PIXELS * (depth / fx) * |n_xy|``.
LIFT_BINS = 1.05
#: Pixels across which the tangent plane's slope is added to the lift: half a pixel diagonal
#: (sqrt(2) / 2 = 0.7071, rounded up), the farthest a ray's crossing of the pixel column lies from the
#: pixel centre where the column's bin was taken. The screen peers' tangent-plane surface
#: (:class:`vsao_torch.methods.screen.Surface`) bounds its depth by the same reach.
LIFT_PIXELS = 0.71
#: Fraction of the lift the step march keeps where the lifted origin lands in a set bin of the column
#: it projects into: the tangent plane the lift clears models the surface across half a pixel, so a
#: lift into solid means a concave spot (a neighbouring column's solid at the pixel's own depth, under
#: an overhang), where every ray would be blocked at its first step (issue 21: AO 0.005 against a
#: reference 0.54). Half keeps the one-bin clearance of a surface facing the camera nearly intact
#: (a smaller one lets the pixel's own bin block it) and was enough on the cases measured.
LIFT_PULLBACK = 0.5

# --------------------------------------------------------------------------
# sensor depth (methods.screen.sensor_inputs; issue 22, benchmarks/results/sensor_depth.md)
# --------------------------------------------------------------------------

#: Pixels per side of the blocks over which the depth noise is estimated (the median of 2 x 64 second
#: differences of 1 / depth): robust to the depth edges and creases a block holds, fine enough to
#: follow noise that grows with depth.
NOISE_BLOCK = 8
#: A second difference whose neighbour lies this share of the depth nearer or farther reaches across
#: a depth edge, not noise (sensor noise is 0.1-1 % of depth: Kinect v1 at 4 m, 2.6 cm), and is left
#: out of the estimate: a block of a thin object's edges otherwise measured 0.3 % of depth on clean
#: renders (demo scene, 64 x 48).
NOISE_EDGE = 0.05
#: The median of ``|N(0, 1)|``: a median absolute deviation over this is the standard deviation.
NOISE_MAD = 0.6744897501960817
#: A noise estimate below this share of the pixel's depth is none: rendered depth (float32, or a 24-bit
#: buffer linearised) measures 3e-6 of depth at most on the suite (open_plane), sensors 3e-3 (Kinect v1
#: at 2 m: 6 mm) to 7e-4 (a D4xx at 0.3 m): the floor lies 30x above the one and 7x below the other, so
#: clean depth keeps its AO bit for bit.
NOISE_FLOOR = 1e-4
#: Half-width in pixels of the window over which noisy pixels' normals are averaged (7 x 7): normals
#: estimated from noisy depth tilt by tens of degrees (sigma ~ 1 bin against a pixel ~ 2 bins across)
#: and send the low rays into the surface they start on, the main cause of the darkening (Kinect:
#: flat AO 0.89 -> 0.96 from this alone; 5 x 5: 0.955, 9 x 9: 0.959).
SENSOR_NORMAL_HALF = 3
#: The default lift of a noisy pixel's ray origin toward the camera, in its noise's standard
#: deviations (``OrientedPreset.sensor_bias``): the surface columns its first steps cross lie up to
#: a few sigma nearer than its own. Measured (benchmarks/results/sensor_depth.md: 7 suite scenes x 3
#: views, 160 x 120, with the averaged normals; Kinect / RealSense-like): lift 1, 2, 3, 4 sigma gave
#: flat-region AO 0.983 / 0.955, 0.990 / 0.974, 0.993 / 0.983, 0.995 / 0.987 (clean 0.997; off 0.917 /
#: 0.840), SSIM against the reference 0.893 / 0.790, 0.914 / 0.848, 0.923 / 0.878, 0.925 / 0.889 (off
#: 0.48 / 0.39, clean 0.959) and MAE 0.031 / 0.051, 0.028 / 0.040, 0.028 / 0.037, 0.028 / 0.036. 3: the
#: best MAE on Kinect, within 0.002 of the best SSIM and MAE on both. The cost: occluded pixels (reference
#: < 0.8, 0.61) come out brighter, 0.76 / 0.78 (clean depth 0.63; 0.75 at 2 sigma).
SENSOR_BIAS = 3.0

# --------------------------------------------------------------------------
# the pixel frame and the projection
# --------------------------------------------------------------------------

#: A point is in front of the camera when its depth exceeds this fraction of the depth of the pixel
#: it was cast from: relative, so that scaling a scene changes nothing; far below any point a ray or
#: kernel reaches (a point behind it would project through the camera's centre, mirrored).
IN_FRONT = 1e-9

#: A normal shorter than this is no normal (zero, or NaN, which fails the comparison): the pixel
#: faces the camera instead. Far below the length of any unit normal stored in half precision.
NORMAL_MIN_LENGTH = 1e-6
#: The divisor's floor when a normal is normalised (torch's ``clamp_min``): never reached past
#: :data:`NORMAL_MIN_LENGTH`, kept so the oracle's expression is the kernels'.
NORMAL_LENGTH_FLOOR = 1e-30
#: Passes of normals_from_depth's fill of the pixels with no tangent (holes beside them along a row or
#: a column): each reaches one pixel further, 3 a strip of 6 between two pixels with normals.
NORMAL_FILL_PASSES = 3
#: A given normal whose length is within this of 1 is used as it is (rendered, estimated and
#: half-precision unit normals: bit for bit what every method read before); a longer or shorter
#: one is normalised first, so the march, the blur and the peers read one unit normal.
NORMAL_UNIT_TOLERANCE = 1e-2
#: A unit normal leaning away from the camera by less than this (``-n . v``, v toward the camera) is a
#: shading normal past a silhouette, not a reversed one: a visible surface faces the camera, and a
#: normal smoothed across its neighbours' faces (render_gbuffer's crease normals, any renderer's
#: interpolated vertex normals) leans past the line of sight at the silhouette by at most the smoothing
#: angle (30 degrees: 0.5; the rendered ones measured lean by 0.19 at most). Negating such a normal, as
#: a reversed one is negated, turns it *into* the object: every ray then starts inside the mesh's solid
#: voxels and the pixel goes black (issue 21). It is mirrored across the plane normal to the line of
#: sight instead, which keeps its outward, sideways part. A normal leaning further is taken as reversed.
SHADING_NORMAL_LEAN = 0.5
#: ``n . v`` at least this after the mirror: the frames' own test ``n . v < 0`` (float32 in some
#: kernels) can then never negate a mirrored normal through rounding (1e-3: 0.06 degrees).
FACING_MARGIN = 1e-3

# --------------------------------------------------------------------------
# the screen-space peers (methods.ssao, methods.slices, methods.vbao; kernels.peers_triton)
# --------------------------------------------------------------------------

#: 1 / golden ratio: SSAO's kernel lengths follow the sequence frac(m / phi + jitter), a
#: low-discrepancy order decorrelated from the directions' Fibonacci (golden-angle) order.
SSAO_INV_PHI = 0.6180339887498949
#: An SSAO kernel point is occluded where the surface on its ray is nearer than this fraction of its
#: depth: a relative margin so that points on the surface itself (rounding) do not count.
SSAO_MARGIN = 1e-9
SSAO_NEARER = 1 - SSAO_MARGIN
#: The slice methods (HBAO, GTAO, VBAO) measure angles from the pixel lifted this fraction of its depth
#: above its tangent plane, toward the camera (:func:`vsao_torch.methods.slices.slice_origin` says why).
ORIGIN_LIFT = 2e-4
#: VBAO's sectors per slice: one 32-bit word, counted with popcount.
VBAO_SECTORS = 32

# --------------------------------------------------------------------------
# the depth-only thickness model (voxel.thickness; issue 22)
# --------------------------------------------------------------------------

#: Two neighbouring pixels lie on one surface when each one's tangent plane predicts the other's
#: depth within this fraction of it: a rendered plane, slanted or curved, predicts its neighbours to
#: far better than 1 % (creases between flat faces break a run only where they fold by more), while
#: a silhouette over a floor misses by the gap beneath it.
EXTENT_TOLERANCE = 0.02
#: The least thickness behind a depth-only sample, in units of R: a ray's step must not jump over a
#: slab thinner than a bin or two at the steps of the presets (R / 16 per step).
THICKNESS_FLOOR = 0.1
#: The most thickness behind a depth-only sample under the extent model, in units of R, unless a
#: ``thickness`` is given: chosen by cross-validation over the suite's scenes with c (issue 22,
#: benchmarks/results/thickness.md: 1 R beat 2 R at every c, and 0.5 R lost on the first 16 scenes).
#: Mesh layers keep ``thickness_per_radius`` (0.5 R) behind open surfaces: 1 R there cost the
#: samurai monastery 0.026 SSIM.
EXTENT_CAP = 1.0

# --------------------------------------------------------------------------
# the edge-aware blur (methods.screen.edge_aware_blur)
# --------------------------------------------------------------------------

#: Taps per axis of the 5x5 blur, over :data:`BLUR_TAP_SUM`: (1, 2, 2, 2, 1) / 8 weighs every residue
#: mod 4 equally (1 + 1 for the two ends), so the 16 rotations of :data:`BAYER4` average out.
BLUR_TAPS = (1.0, 2.0, 2.0, 2.0, 1.0)
#: The sum of :data:`BLUR_TAPS` (a power of two: every tap weight and product of two is exact).
BLUR_TAP_SUM = 8
#: The depth weight exp(-((z_q - z_p) / sigma)^2) takes sigma = R / this: a neighbour a quarter of the
#: AO radius away in depth is across an edge (weight 1 / e) and one R / 2 away nearly dropped.
BLUR_SIGMA_DIVISOR = 4
#: Floor of the summed weight (torch's ``clamp_min``): a pixel whose every tap was dropped keeps a
#: finite value (its own tap weighs 1 / 16 at least, so only NaN normals reach it).
BLUR_WEIGHT_FLOOR = 1e-12

# --------------------------------------------------------------------------
# the dataset tools' bounds (vsao bake, vsao ao; issue 21)
# --------------------------------------------------------------------------

#: The most views ``vsao bake --views`` places around one mesh. A Fibonacci sphere of a million points
#: spaces them sqrt(4 pi / 1e6) = 0.2 degrees apart, two pixels of a 512-pixel 50-degree view: more
#: views repeat each other. Planning a million views takes about 0.5 s and 60 MB; 1e9 ran out of
#: memory after 46 s instead of saying so.
MAX_VIEWS = 1_000_000

#: Pixels of one AO batch (a bake's views, ``vsao ao``'s maps of one size): a batch holds fewer images
#: where theirs would pass it (the bytes are the same: an image's AO does not depend on its batch), and
#: one image past it is refused. Peak memory grows with the pixels; measured (ru_maxrss slope between
#: two sizes, each in a fresh process after a warm-up, CPU, one thread, ``balanced``): ``vsao
#: ao`` 120-160 B/px (1000^2 -> 2000^2: 121), ``vsao bake`` (render, mesh layers, AO) 196 B/px
#: (256^2 -> 768^2). 4096 x 4096 is so about 2 to 3.3 GB over the process's own 0.5 GB; an 8000 x 8000
#: map (7.2 GB and 192 s before) is refused.
MAX_PIXELS = 4096 * 4096
#: Triangles of one mesh past which ``vsao bake`` refuses it. Measured as above: 2400 B a triangle
#: (icosphere 5 -> 7 on a floor, 2 views of 64 x 64: 20492 -> 327692 triangles, peak 0.66 -> 1.40 GB),
#: so a million is about 2.4 GB; the 2-million-triangle mesh that peaked at 4.6 GB is refused.
MAX_TRIANGLES = 1_000_000
#: Environment variables that raise (or lower) the two limits above, for a machine with the memory.
MAX_PIXELS_ENV = "VSAO_MAX_PIXELS"
MAX_TRIANGLES_ENV = "VSAO_MAX_TRIANGLES"

#: The farthest from the origin (any coordinate, scene units) a mesh ``vsao bake`` renders may reach.
#: Its loader (trimesh) merges vertices on a 1e-8 grid counted in 64-bit integers, which overflow past
#: 9.2e10: measured, a sphere scaled by 1e11 loads with its faces scrambled (40 % of the foreground
#: left, GL and Embree alike), one scaled by 1e10 bakes within 1e-6 of the unit one. Nearer, the
#: distance costs nothing: the bake re-centres each mesh before rendering and voxelizing in float32
#: (a sphere 1e7 from the origin baked mean AO 0.29 against 1.00 at it, and now bakes the same bytes).
#: Vertices scaled by 1e30 baked "ok" with no foreground.
MAX_COORDINATE = 1e10
#: A mesh whose bounding-box centre lies farther than this many bounding-box diagonals from the origin
#: is re-centred before the bake renders and voxelizes it; a nearer one keeps its coordinates, which
#: float32 then resolves to 16 x 6e-8 = 1e-6 of its size, far below a pixel of a 4096-pixel view
#: (2.4e-4 of it), and its views stay bitwise what ``render_gbuffer`` and ``mesh_voxel_ao`` compute in
#: the world frame (as they were before: folders baked then resume with the same bytes).
RECENTRE_BEYOND = 16

__all__ += ["MAX_VIEWS", "MAX_PIXELS", "MAX_TRIANGLES", "MAX_PIXELS_ENV", "MAX_TRIANGLES_ENV", "MAX_COORDINATE", "RECENTRE_BEYOND"]
