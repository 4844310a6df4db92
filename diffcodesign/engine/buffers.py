"""Device buffers of the engines and their sizes, and the per-design sums of per-world rows.

Per-world 2-D arrays (weights, hidden scratch, gradient buffers) are stored world-minor on CUDA
(a transposed view), so neighbouring threads touch neighbouring addresses."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels import batch_ops
from ..kernels.launch_structs import Worlds
from ..kernels.mlp import PackedBlock, PolicyScratch
from ..policy import NUM_FEATURES, PolicySpec


def per_world_array(shape, device, requires_grad=False, dtype=float) -> wp.array:
    """A zeroed (rows, cols) array; on CUDA a transposed view of a (cols, rows) buffer (coalesced)."""
    rows, cols = shape
    if device.is_cuda:
        return wp.zeros((cols, rows), dtype=dtype, device=device, requires_grad=requires_grad).transpose()
    return wp.zeros(shape, dtype=dtype, device=device, requires_grad=requires_grad)


def packed_policy_array(n_design: int, n_blocks: int, device) -> wp.array:
    """(n_design, n_blocks) weight blocks in the packed layout; world-minor on CUDA like per_world_array."""
    if device.is_cuda:
        return wp.zeros((n_blocks, n_design), dtype=PackedBlock, device=device).transpose()
    return wp.zeros((n_design, n_blocks), dtype=PackedBlock, device=device)


def policy_scratch(n: int, spec: PolicySpec, device, adjoints: bool, deferred: int = 1) -> PolicyScratch:
    """Per-world features and activations (and their adjoints for the gradient paths). With
    deferred = K (the fused gradient) every world has K rows, one for each step of a group of
    the reverse sweep whose parameter gradients are added at once."""
    rows = n * deferred
    scratch = PolicyScratch()
    scratch.deferred, scratch.row_step = deferred, n
    scratch.feat = per_world_array((rows, NUM_FEATURES), device)
    scratch.h1 = per_world_array((rows, spec.hidden[0]), device)
    scratch.h2 = per_world_array((rows, spec.hidden[1]), device)
    if adjoints:
        scratch.adj_h1 = per_world_array((rows, spec.hidden[0]), device)
        scratch.adj_h2 = per_world_array((rows, spec.hidden[1]), device)
        scratch.adj_z = per_world_array((rows, 2), device)
    return scratch


def kernel_worlds(morph: wp.array, design_of_world: wp.array, targets: wp.array) -> Worlds:
    worlds = Worlds()
    worlds.morph, worlds.design_of_world, worlds.target = morph, design_of_world, targets
    return worlds


def nbytes(a: wp.array) -> int:
    """Bytes of an array's elements (``capacity`` undercounts a transposed view: the CUDA layouts)."""
    return a.size * wp.types.type_size_in_bytes(a.dtype)


def total_bytes(arrays) -> int:
    """Bytes of the arrays and of their gradients."""
    return sum(nbytes(a) for a in arrays) + sum(nbytes(a.grad) for a in arrays if a.grad is not None)


def struct_arrays(struct) -> list:
    return [v for v in (getattr(struct, name) for name in struct._cls.vars) if isinstance(v, wp.array)]


def worlds_of_designs(design_of_world: np.ndarray, n_design: int) -> tuple[np.ndarray, np.ndarray]:
    """The worlds of each design, ascending: worlds[offsets[d]:offsets[d + 1]] drive design d."""
    worlds = np.argsort(design_of_world, kind="stable").astype(np.int32)
    offsets = np.searchsorted(design_of_world[worlds], np.arange(n_design + 1)).astype(np.int32)
    return worlds, offsets


def sum_per_design(per_world: np.ndarray, worlds: np.ndarray, offsets: np.ndarray, n_design: int) -> np.ndarray:
    """(n_design, ...) float64 sums of per-world rows over each design's worlds (ascending order);
    the same order as the device's sum_world_gradients."""
    if n_design == len(worlds) and np.array_equal(worlds, np.arange(n_design)):
        return per_world.astype(np.float64)  # one world per design, in order
    out = np.zeros((n_design, *per_world.shape[1:]))
    used = offsets[1:] > offsets[:-1]
    out[used] = np.add.reduceat(per_world[worlds], offsets[:-1][used], axis=0, dtype=np.float64)
    return out


def write_columns(values: np.ndarray, out: wp.array, column: int) -> None:
    """out[:, column:column + values.shape[1]] = values (float64, out on its device)."""
    if values.shape[1]:
        wp.launch(batch_ops.write_columns, dim=values.shape, device=out.device, inputs=[
            column, wp.array(np.ascontiguousarray(values, np.float64), dtype=wp.float64, device=out.device)],
            outputs=[out])
