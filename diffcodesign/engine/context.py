"""What every engine of one problem shares on its device: the obstacles and contact parameters,
the packed layout of the policy, the kernels' argument structs, and the unpacking of per-world
gradients into per-design ones."""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

from ..kernels import batch_ops
from ..kernels.lanes import supports as lanes_support
from ..kernels.launch_structs import GradientOutputs, LossSeeds, RolloutOutputs, RolloutParams, SegmentStates
from ..kernels.mlp import Policy, policy_layout
from ..rows import MORPH_WIDTH, OBSTACLE_WIDTH
from .buffers import (kernel_worlds, nbytes, packed_policy_array, per_world_array, struct_arrays, sum_per_design,
                      total_bytes, worlds_of_designs, write_columns)
from .config import RolloutConfig
from .cpu_threads import cpu_thread_count, run_sliced
from .records import RolloutResult, WorldBatch


@dataclasses.dataclass
class ForwardLaunch:
    """A forward launch's arguments: inputs = [params, policy, worlds, obstacles], and its outputs."""

    inputs: list
    out: RolloutOutputs
    bytes: int  # device memory of the weights, inputs and outputs


@dataclasses.dataclass
class GradientLaunch:
    """A fused gradient launch's arguments: inputs = [segment, params, policy, worlds, obstacles,
    seeds], the segment states, and its outputs."""

    inputs: list
    states: SegmentStates
    out: GradientOutputs
    bytes: int  # device memory of the weights, inputs, states and outputs
    state_bytes: int  # of bytes, the segment states


class LaunchContext:
    def __init__(self, config: RolloutConfig, device=None, cpu_threads: int | None = None):
        self.config = config
        self.device = wp.get_device(device) if device is not None else wp.get_device()
        self.cpu_threads = cpu_thread_count(cpu_threads)
        self.lanes_fit = lanes_support(config.policy.hidden)
        self.obstacles = wp.array(np.asarray(config.obstacles, np.float32).reshape(-1, OBSTACLE_WIDTH), dtype=float,
                                  device=self.device)
        self.contact_params = wp.array(config.contact_model.row(), dtype=float, device=self.device)
        self.layout = policy_layout(config.policy)
        packed_index = config.policy.packed_index()
        self.n_blocks = packed_index.shape[0]
        self._packed_index = wp.array(packed_index, dtype=int, device=self.device)
        # where each flat parameter sits in the packed layout (block, lane): to unpack gradients
        blocks, lanes = np.nonzero(packed_index >= 0)
        order = np.argsort(packed_index[blocks, lanes])
        self._block_of, self._lane_of = blocks[order].astype(np.int32), lanes[order].astype(np.int32)

    def threads(self, n: int, min_per_thread: int) -> int:
        """CPU threads for n worlds (at least min_per_thread worlds each); one launch on CUDA."""
        return 1 if self.device.is_cuda else min(self.cpu_threads, max(1, n // min_per_thread))

    def segment(self, checkpoint_every: int | None) -> int:
        """Steps per checkpoint segment of the gradient paths (the horizon when not checkpointing)."""
        horizon = self.config.horizon
        return horizon if not checkpoint_every or checkpoint_every >= horizon else int(checkpoint_every)

    # ---- arguments ------------------------------------------------------------------------------
    def _weights_on_device(self, weights) -> wp.array:
        """The design rows as a wp.array on this device: read in place when they are one already
        (or a float32/float64 numpy array on the CPU), uploaded once otherwise; converted while packing."""
        if isinstance(weights, wp.array):
            if weights.dtype not in (wp.float32, wp.float64) or weights.device != self.device:
                raise ValueError(f"weights is a wp.array of {weights.dtype.__name__} on {weights.device}; "
                                 f"expected float32 or float64 on {self.device}")
            return weights
        weights = np.asarray(weights)
        if weights.dtype not in (np.float32, np.float64):
            weights = weights.astype(np.float64)
        return wp.array(weights, dtype=wp.float64 if weights.dtype == np.float64 else float, device=self.device,
                        copy=self.device.is_cuda)

    def pack(self, worlds: WorldBatch, packed: wp.array) -> wp.array:
        """Gather the policy weights of the design rows (float32 or float64, from column
        weight_offset) into the kernels' packed layout, on the device (over CPU threads on the CPU).
        Returns the weights' device array."""
        spec = self.config.policy
        weights = worlds.weights
        if weights.ndim != 2 or weights.shape[1] != worlds.weight_offset + spec.n_params:
            raise ValueError(f"weights has shape {tuple(weights.shape)}; expected (n_design, weight_offset + "
                             f"{spec.n_params}) = (n_design, {worlds.weight_offset + spec.n_params})")
        weights_wp = self._weights_on_device(weights)

        def launch(lo, hi):
            wp.launch(batch_ops.pack_policy, dim=(hi - lo, packed.shape[1]),
                      inputs=[lo, worlds.weight_offset, weights_wp, self._packed_index],
                      outputs=[packed], device=self.device, record_tape=False)

        run_sliced(launch, packed.shape[0], self.threads(packed.shape[0], 64))
        return weights_wp

    def policy(self, packed: wp.array) -> Policy:
        policy = Policy()
        policy.packed, policy.layout = packed, self.layout
        return policy

    def params(self, record: bool, metrics: bool = True) -> RolloutParams:
        c = self.config
        params = RolloutParams()
        params.horizon, params.dt, params.integrator = c.horizon, c.dt, c.integrator
        params.q0, params.qd0 = wp.vec2(*c.q0), wp.vec2(*c.qd0)
        params.penalty_dt, params.margin, params.smooth, params.record = c.dt, c.margin, c.smooth, int(record)
        params.terminal_weight = c.terminal_weight
        params.metrics = int(metrics)
        params.contact, params.contact_params = int(c.contact == "mujoco"), self.contact_params
        return params

    def _world_inputs(self, worlds: WorldBatch, record: bool, metrics: bool) -> tuple[list, list, wp.array]:
        """[params, policy, worlds, obstacles] for the fused kernels, the arrays behind them, the weights."""
        dev = self.device
        packed = packed_policy_array(worlds.n_design, self.n_blocks, dev)
        weights = self.pack(worlds, packed)
        morph = wp.array(worlds.morph_rows, dtype=float, device=dev)
        dow = wp.array(worlds.design_of_world, dtype=int, device=dev)
        tgt = wp.array(worlds.targets, dtype=wp.vec2, device=dev)
        inputs = [self.params(record, metrics), self.policy(packed), kernel_worlds(morph, dow, tgt), self.obstacles]
        return inputs, [packed, morph, dow, tgt, self.obstacles], weights

    def forward_launch(self, worlds: WorldBatch, record: bool, metrics: bool) -> ForwardLaunch:
        c, dev, n = self.config, self.device, worlds.n_world
        inputs, arrays, weights = self._world_inputs(worlds, record, metrics)
        out = RolloutOutputs()
        for name in ("task", "coll", "final_error", "min_distance"):
            setattr(out, name, wp.full(n, np.inf, dtype=float, device=dev))
        out.contact_steps = wp.full(n, -1, dtype=int, device=dev)
        rec_shape = (c.horizon + 1, n) if record else (1, 1)
        out.ee = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        out.q = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        return ForwardLaunch(inputs, out, nbytes(weights) + total_bytes(arrays + struct_arrays(out)))

    @staticmethod
    def rollout_result(out: RolloutOutputs, record: bool, metrics: bool) -> RolloutResult:
        res = RolloutResult(**{k: getattr(out, k).numpy().astype(np.float64) for k in ("task", "coll", "final_error")})
        if metrics:
            res.min_distance = out.min_distance.numpy().astype(np.float64)
            res.contact_steps = out.contact_steps.numpy()
        if record:
            res.ee = out.ee.numpy().transpose(1, 0, 2).astype(np.float64)
            res.q = out.q.numpy().transpose(1, 0, 2).astype(np.float64)
        return res

    def gradient_launch(self, worlds: WorldBatch, segment: int) -> GradientLaunch:
        dev, n = self.device, worlds.n_world
        n_segments = -(-self.config.horizon // segment)
        inputs, arrays, weights = self._world_inputs(worlds, record=False, metrics=True)
        seeds = LossSeeds()
        seeds.task = wp.array(worlds.task_weight, dtype=float, device=dev)
        seeds.coll = wp.array(worlds.collision_weight, dtype=float, device=dev)
        states = SegmentStates()
        states.q = per_world_array((n, segment + 1), dev, dtype=wp.vec2)
        states.qd = per_world_array((n, segment + 1), dev, dtype=wp.vec2)
        states.checkpoint_q = per_world_array((n, n_segments), dev, dtype=wp.vec2)
        states.checkpoint_qd = per_world_array((n, n_segments), dev, dtype=wp.vec2)
        out = GradientOutputs()
        out.task = wp.full(n, np.inf, dtype=float, device=dev)
        out.coll = wp.full(n, np.inf, dtype=float, device=dev)
        out.morph = wp.zeros((n, MORPH_WIDTH), dtype=float, device=dev)
        out.packed_world = packed_policy_array(n, self.n_blocks, dev)
        state_bytes = total_bytes(struct_arrays(states))
        all_bytes = total_bytes(arrays + struct_arrays(seeds) + struct_arrays(out)) + state_bytes
        return GradientLaunch([segment, *inputs, seeds], states, out, nbytes(weights) + all_bytes, state_bytes)

    # ---- per-world gradients -> per-design gradients -----------------------------------------------
    def gradient_result(self, worlds: WorldBatch, task: np.ndarray, coll: np.ndarray, per_world_packed: list,
                        per_world_morph: np.ndarray, grad_out=None, grad_column: int = 0) -> RolloutResult:
        n_design = worlds.n_design
        of_design, offsets = worlds_of_designs(worlds.design_of_world, n_design)
        return RolloutResult(task=task.astype(np.float64), coll=coll.astype(np.float64),
                             grad_weights=self.policy_gradients(per_world_packed, of_design, offsets, n_design,
                                                                grad_out, grad_column),
                             grad_morph=sum_per_design(per_world_morph, of_design, offsets, n_design))

    def policy_gradients(self, per_world: list, worlds: np.ndarray, offsets: np.ndarray, n_design: int,
                         grad_out: wp.array | None = None, grad_column: int = 0) -> np.ndarray | None:
        """The per-world packed parameter gradients (device arrays of consecutive world slices)
        summed over each design's worlds, flat layout: returned, or written into grad_out."""
        dev = self.device
        n_params = len(self._block_of)
        if dev.is_cuda:  # one slice: reduce on the device, copy n_design rows instead of nworld
            (grad_world,) = per_world
            out, column = (grad_out, grad_column) if grad_out is not None else (
                wp.empty((n_design, n_params), dtype=wp.float64, device=dev), 0)
            wp.launch(batch_ops.sum_world_gradients, dim=(n_params, n_design),
                      inputs=[column, wp.array(offsets, dtype=int, device=dev), wp.array(worlds, dtype=int, device=dev),
                              wp.array(self._block_of, dtype=int, device=dev),
                              wp.array(self._lane_of, dtype=int, device=dev), grad_world],
                      outputs=[out], device=dev)
            return None if grad_out is not None else out.numpy()
        packed = np.concatenate([g.numpy() for g in per_world])  # (nworld, blocks, PACKED_WIDTH)
        summed = sum_per_design(packed[:, self._block_of, self._lane_of], worlds, offsets, n_design)
        if grad_out is None:
            return summed
        write_columns(summed, grad_out, grad_column)
        return None


def capsule_distances(obstacles, morph_rows, q, device=None) -> np.ndarray:
    """Signed link-capsule/obstacle distances (nworld, nobs, 2) in metres for one pose per world.

    obstacles: Scene.obstacle_array() rows or a device array of them; negative = penetration.
    """
    device = wp.get_device(device) if device is not None else wp.get_device()
    if not isinstance(obstacles, wp.array):
        obstacles = wp.array(np.asarray(obstacles, np.float32).reshape(-1, OBSTACLE_WIDTH), dtype=float, device=device)
    n, nobs = len(morph_rows), obstacles.shape[0]
    out = wp.full((n, nobs, 2), np.inf, dtype=float, device=device)
    if nobs:
        wp.launch(batch_ops.pose_distance, dim=(n, nobs),
                  inputs=[wp.array(np.asarray(morph_rows, np.float32), dtype=float, device=device), obstacles,
                          wp.array(np.asarray(q, np.float32), dtype=wp.vec2, device=device)],
                  outputs=[out], device=device)
    return out.numpy().astype(np.float64)
