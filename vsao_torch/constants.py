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
           "IN_FRONT", "NORMAL_MIN_LENGTH", "NORMAL_LENGTH_FLOOR", "NORMAL_UNIT_TOLERANCE", "SHADING_NORMAL_LEAN", "FACING_MARGIN", "BLUR_TAPS", "BLUR_TAP_SUM", "BLUR_SIGMA_DIVISOR",
           "BLUR_WEIGHT_FLOOR"]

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
