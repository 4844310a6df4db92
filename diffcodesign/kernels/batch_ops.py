"""Kernels around a launch: packing the design rows' weights, the per-design sums of the
per-world gradients, column writes, the non-finite flags, and one pose's capsule distances."""

from __future__ import annotations

from typing import Any

import warp as wp

from ..rows import COL_RADIUS
from .dynamics import elbow, end_effector
from .geometry import segment_distance
from .mlp import PACKED_WIDTH, PackedBlock


@wp.kernel(enable_backward=False)
def pack_policy(
    design_offset: int,
    column_offset: int,
    params_in: wp.array2d(dtype=Any),
    index_in: wp.array2d(dtype=int),
    packed_out: wp.array2d(dtype=PackedBlock),
):
    """packed_out[design, block][j] = params_in[design, column_offset + index_in[block, j]] (0 where
    the index is -1).

    params_in is float32 or float64: the solvers' genomes, read without a host-side conversion
    (column_offset skips the morphology genes of a design vector)."""
    i, block = wp.tid()
    design = i + design_offset
    v = PackedBlock()
    for j in range(wp.static(PACKED_WIDTH)):
        k = index_in[block, j]
        if k >= 0:
            v[j] = float(params_in[design, column_offset + k])
    packed_out[design, block] = v


# explicit overloads: resolved at import, not raced by the first launches from several CPU threads
for _dtype in (wp.float32, wp.float64):
    wp.overload(pack_policy, {"params_in": wp.array2d(dtype=_dtype)})

@wp.kernel(enable_backward=False)
def pose_distance(
    morph_in: wp.array2d(dtype=float),
    obstacles_in: wp.array2d(dtype=float),
    q_in: wp.array(dtype=wp.vec2),
    dist_out: wp.array3d(dtype=float),
):
    """dist_out[world, k, link]: signed capsule-obstacle distance for one pose per world."""
    world, k = wp.tid()
    q = q_in[world]
    e = elbow(morph_in, world, q)
    ee = end_effector(morph_in, world, q)
    r = morph_in[world, COL_RADIUS]
    dist_out[world, k, 0] = segment_distance(obstacles_in, k, wp.vec2(0.0, 0.0), e, r)
    dist_out[world, k, 1] = segment_distance(obstacles_in, k, e, ee, r)


# ---- reductions and flags ------------------------------------------------------------------------
@wp.kernel(enable_backward=False)
def sum_world_gradients(
    column_offset: int, offsets_in: wp.array(dtype=int), worlds_in: wp.array(dtype=int),  # inputs
    block_of_in: wp.array(dtype=int), lane_of_in: wp.array(dtype=int), grad_world_in: wp.array2d(dtype=PackedBlock),
    grad_design_out: wp.array2d(dtype=wp.float64),  # outputs
):
    """grad_design_out[d, column_offset + p] (flat layout) = sum of the packed per-world gradient
    of flat parameter p (block block_of_in[p], lane lane_of_in[p]) over the worlds of design d
    (worlds_in[offsets_in[d]:offsets_in[d + 1]], ascending), in float64."""
    p, design = wp.tid()
    b = block_of_in[p]
    lane = lane_of_in[p]
    acc = wp.float64(0.0)
    for j in range(offsets_in[design], offsets_in[design + 1]):
        acc += wp.float64(grad_world_in[worlds_in[j], b][lane])
    grad_design_out[design, column_offset + p] = acc


@wp.kernel(enable_backward=False)
def write_columns(column_offset: int, values_in: wp.array2d(dtype=wp.float64), out: wp.array2d(dtype=wp.float64)):
    """out[row, column_offset + c] = values_in[row, c]."""
    row, c = wp.tid()
    out[row, column_offset + c] = values_in[row, c]


@wp.kernel(enable_backward=False)
def zero_flagged_rows(flags_in: wp.array(dtype=wp.int32), out: wp.array2d(dtype=wp.float64)):
    """out[row, :] = 0 where flags_in[row] != 0."""
    row, c = wp.tid()
    if flags_in[row] != 0:
        out[row, c] = wp.float64(0.0)


@wp.kernel(enable_backward=False)
def flag_nonfinite_rows(x_in: wp.array2d(dtype=wp.float64), bad_out: wp.array(dtype=wp.int32)):
    """bad_out[row] = 1 where any entry of the row is NaN or inf (bad_out zeroed before)."""
    row, col = wp.tid()
    if not wp.isfinite(x_in[row, col]):
        bad_out[row] = 1
