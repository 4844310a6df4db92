"""The batched closed-loop rollout (arm + MLP controller + obstacle penalty) on a device.

Two paths over the same kernels' math:
- ``evaluate``: the fused kernel, one launch for the whole rollout of every world (no tape);
  on the CPU the worlds are split over threads (Warp releases the GIL during a launch);
- ``value_and_grad``: one launch per kernel per step on a ``wp.Tape``, states stored per step
  ``(T+1, nworld)``; the MLP's adjoint is the hand-written ``policy_backward`` recorded with
  ``Tape.record_func``. Parameter gradients go to a per-world buffer reduced afterwards (no
  contended atomics). Its buffers live in a workspace cached per world count; on CUDA the
  whole forward+backward is captured once as a CUDA graph and replayed.

Per-world 2-D arrays (weights, hidden scratch, gradient buffers) are stored world-minor on
CUDA (a transposed view), so neighbouring threads touch neighbouring addresses.

Worlds are indexed by ``design_of_world`` (which parameter row drives them) and carry their
own morphology row and target, so a population x a target grid is one launch.
"""

from __future__ import annotations

import dataclasses
import os
import threading

import numpy as np
import warp as wp

from . import kernels
from .morphology import MORPH_WIDTH
from .policy import PolicySpec
from .scene import OBSTACLE_WIDTH


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    policy: PolicySpec
    horizon: int  # steps T
    dt: float
    integrator: int
    q0: tuple[float, float]
    qd0: tuple[float, float]
    obstacles: np.ndarray  # (nobs, OBSTACLE_WIDTH), Scene.obstacle_array()
    lambda_coll: float
    margin: float  # m, penalty starts this far outside the obstacle
    smooth: float  # m, width of the quadratic part of the hinge


def per_world_array(shape, device, values=None, requires_grad=False) -> wp.array:
    """A (rows, cols) float array; on CUDA a transposed view of a (cols, rows) buffer (coalesced)."""
    rows, cols = shape
    if device.is_cuda:
        if values is not None:  # one pass: transpose and convert together
            host = np.asarray(np.asarray(values).T, dtype=np.float32, order="C")
            return wp.array(host, dtype=float, device=device, requires_grad=requires_grad).transpose()
        return wp.zeros((cols, rows), dtype=float, device=device, requires_grad=requires_grad).transpose()
    if values is not None:
        return wp.array(np.asarray(values, np.float32), dtype=float, device=device, requires_grad=requires_grad)
    return wp.zeros(shape, dtype=float, device=device, requires_grad=requires_grad)


def packed_policy_array(n_design: int, n_blocks: int, device) -> wp.array:
    """(n_design, n_blocks) weight blocks in the packed layout; world-minor on CUDA like per_world_array."""
    if device.is_cuda:
        return wp.zeros((n_blocks, n_design), dtype=kernels.PackedBlock, device=device).transpose()
    return wp.zeros((n_design, n_blocks), dtype=kernels.PackedBlock, device=device)


def _bytes(arrays) -> int:
    return sum(a.capacity for a in arrays) + sum(a.grad.capacity for a in arrays if a.grad is not None)


class _PolicyBuffers:
    """Flat and packed weights of the gradient path, loaded once per call and read by every workspace."""

    def __init__(self, rollout: "ClosedLoopRollout", n_design: int):
        dev = rollout.device
        self.n_design = n_design
        self.params = per_world_array((n_design, rollout.config.policy.n_params), dev)
        self.packed = packed_policy_array(n_design, rollout.packed_index.shape[0], dev)
        self.rollout = rollout

    def load(self, params):
        if self.rollout.device.is_cuda:
            self.params.transpose().assign(np.asarray(np.asarray(params).T, dtype=np.float32, order="C"))
        else:
            self.params.assign(np.asarray(params, np.float32))
        self.rollout.pack(self.params, self.packed)

    def allocated_bytes(self) -> int:
        return _bytes([self.params, self.packed])


class _GradientWorkspace:
    """Buffers, tape and (on CUDA) graph of the taped rollout for one world count.

    With ``checkpoint_every = K`` the tape holds one segment of K steps at a time: a first
    forward pass (no tape) stores the state every K steps, then each segment, last first, is
    recomputed on a tape and back-propagated from the adjoint of its end state. Memory grows
    as (K + T/K) instead of T per world, for about one extra forward pass.
    """

    def __init__(self, rollout: "ClosedLoopRollout", n: int, policy: "_PolicyBuffers"):
        c, spec, dev = rollout.config, rollout.config.policy, rollout.device
        n_design = policy.n_design
        k = rollout.checkpoint_every
        self.segment = c.horizon if not k or k >= c.horizon else int(k)
        self.n_segments = -(-c.horizon // self.segment)
        seg = self.segment
        h1n, h2n = spec.hidden
        self.n, self.n_design, self.rollout = n, n_design, rollout
        self.checkpoint_every = k
        self.params, self.packed = policy.params, policy.packed  # shared by the workspaces of all threads
        self.morph = wp.zeros((n, MORPH_WIDTH), dtype=float, device=dev, requires_grad=True)
        self.dow = wp.zeros(n, dtype=int, device=dev)
        self.targets = wp.zeros(n, dtype=wp.vec2, device=dev)
        self.weights = wp.zeros(n, dtype=float, device=dev)
        self.coll_weights = wp.zeros(n, dtype=float, device=dev)
        self.q = wp.zeros((seg + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self.qd = wp.zeros((seg + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self.tau = wp.zeros((seg, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self.feat = per_world_array((n, kernels.NUM_FEATURES), dev)  # scratch: recomputed in the adjoint
        self.h1 = per_world_array((n, h1n), dev)
        self.h2 = per_world_array((n, h2n), dev)
        self.adj_h1 = per_world_array((n, h1n), dev)
        self.adj_h2 = per_world_array((n, h2n), dev)
        self.grad_params = packed_policy_array(n, rollout.packed_index.shape[0], dev)  # per world, packed layout
        self.task = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        self.coll = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        self.loss = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        if self.n_segments > 1:
            self.checkpoint_q = wp.zeros((self.n_segments + 1, n), dtype=wp.vec2, device=dev)
            self.checkpoint_qd = wp.zeros((self.n_segments + 1, n), dtype=wp.vec2, device=dev)
            self.segment_task = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
            self.segment_coll = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        self.q0 = wp.array(np.tile(np.asarray(c.q0, np.float32), (n, 1)), dtype=wp.vec2, device=dev)
        self.qd0 = wp.array(np.tile(np.asarray(c.qd0, np.float32), (n, 1)), dtype=wp.vec2, device=dev)
        self.graph = None

    def load(self, morph_rows, design_of_world, targets, world_weight):
        self.morph.assign(np.asarray(morph_rows, np.float32))
        self.dow.assign(np.asarray(design_of_world, np.int32))
        self.targets.assign(np.asarray(targets, np.float32))
        w = np.asarray(world_weight, np.float32)
        self.weights.assign(w)
        self.coll_weights.assign(w * np.float32(self.rollout.config.lambda_coll))

    def _launch(self, tape: wp.Tape | None, kernel, dim, inputs, outputs):
        """Launch, and record on `tape` explicitly: Warp's `with tape:` is process-global, and each
        CPU thread runs its own tape."""
        wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=self.rollout.device, record_tape=False)
        if tape is not None:
            tape.record_launch(kernel, dim, 0, inputs, outputs, self.rollout.device)

    def _steps(self, count: int, task: wp.array, coll: wp.array, tape: wp.Tape | None):
        """Launch `count` closed-loop steps from row 0 of the segment buffers (taped if tape)."""
        r = self.rollout
        c, spec, dev = r.config, r.config.policy, r.device
        n = self.n
        dims = [spec.n_inputs, *spec.hidden]
        nobs = r.obstacles.shape[0]

        def policy_adjoint(t):
            def backward():
                wp.launch(kernels.policy_backward, dim=n,
                          inputs=[t, *dims, self.packed, self.dow, self.morph, self.targets, self.q,
                                  self.qd, self.tau.grad, self.feat, self.h1, self.h2, self.adj_h1, self.adj_h2],
                          outputs=[self.q.grad, self.qd.grad, self.morph.grad, self.grad_params], device=dev,
                          record_tape=False)
            return backward

        for t in range(count):
            wp.launch(kernels.policy_forward, dim=n,
                      inputs=[t, *dims, self.packed, self.dow, self.morph, self.targets, self.q, self.qd, self.feat,
                              self.h1, self.h2],
                      outputs=[self.tau], device=dev, record_tape=False)
            if tape is not None:
                tape.record_func(policy_adjoint(t), arrays=[self.tau, self.q, self.qd, self.morph])
            self._launch(tape, kernels.step, n, [t, self.morph, self.tau, c.dt, c.integrator], [self.q, self.qd])
            self._launch(tape, kernels.task_cost, n, [t + 1, 1.0 / c.horizon, self.morph, self.targets, self.q], [task])
            if nobs:
                self._launch(tape, kernels.collision_cost, (n, nobs),
                             [t + 1, c.dt, c.margin, c.smooth, self.morph, r.obstacles, self.q], [coll])

    def _segment_length(self, seg: int) -> int:
        return min(self.segment, self.rollout.config.horizon - seg * self.segment)

    def run(self):
        """Zero the accumulators, run the rollout forward, back-propagate (by segments if checkpointing)."""
        n, lam = self.n, self.rollout.config.lambda_coll
        for a in (self.task, self.coll, self.loss):
            a.zero_()
        for a in (self.q, self.qd, self.tau, self.task, self.coll, self.loss, self.morph):
            a.grad.zero_()
        self.grad_params.zero_()
        wp.copy(self.q, self.q0, count=n)
        wp.copy(self.qd, self.qd0, count=n)
        if self.n_segments == 1:
            tape = wp.Tape()
            self._steps(self.segment, self.task, self.coll, tape)
            self._launch(tape, kernels.combine_loss, n, [self.task, self.coll, lam], [self.loss])
            tape.backward(grads={self.loss: self.weights})
            return
        # pass 1: forward only, keeping the state at every segment boundary
        wp.copy(self.checkpoint_q, self.q0, count=n)
        wp.copy(self.checkpoint_qd, self.qd0, count=n)
        for seg in range(self.n_segments):
            count = self._segment_length(seg)
            wp.copy(self.q, self.checkpoint_q, src_offset=seg * n, count=n)
            wp.copy(self.qd, self.checkpoint_qd, src_offset=seg * n, count=n)
            self._steps(count, self.task, self.coll, None)
            wp.copy(self.checkpoint_q, self.q, dest_offset=(seg + 1) * n, src_offset=count * n, count=n)
            wp.copy(self.checkpoint_qd, self.qd, dest_offset=(seg + 1) * n, src_offset=count * n, count=n)
        self._launch(None, kernels.combine_loss, n, [self.task, self.coll, lam], [self.loss])
        # pass 2: segments last to first, each recomputed on a tape from its checkpoint
        carry_q = wp.zeros(n, dtype=wp.vec2, device=self.rollout.device)
        carry_qd = wp.zeros(n, dtype=wp.vec2, device=self.rollout.device)
        for seg in reversed(range(self.n_segments)):
            count = self._segment_length(seg)
            for a in (self.q, self.qd, self.tau):
                a.grad.zero_()
            self.segment_task.zero_()
            self.segment_coll.zero_()
            wp.copy(self.q, self.checkpoint_q, src_offset=seg * n, count=n)
            wp.copy(self.qd, self.checkpoint_qd, src_offset=seg * n, count=n)
            tape = wp.Tape()
            self._steps(count, self.segment_task, self.segment_coll, tape)
            wp.copy(self.segment_task.grad, self.weights)
            wp.copy(self.segment_coll.grad, self.coll_weights)
            wp.copy(self.q.grad, carry_q, dest_offset=count * n, count=n)
            wp.copy(self.qd.grad, carry_qd, dest_offset=count * n, count=n)
            tape.backward()
            wp.copy(carry_q, self.q.grad, count=n)
            wp.copy(carry_qd, self.qd.grad, count=n)

    def allocated_bytes(self) -> int:
        """Bytes of this workspace's buffers (with gradients), the shared policy buffers excluded."""
        arrays = [v for k, v in vars(self).items() if isinstance(v, wp.array) and k not in ("params", "packed")]
        return _bytes(arrays)

    def per_step_bytes(self) -> int:
        """Bytes of the buffers that grow with the steps held on the tape (one segment)."""
        return _bytes([self.q, self.qd, self.tau])

    def execute(self, use_graph: bool):
        if not (use_graph and self.rollout.device.is_cuda):
            self.run()
            return
        if self.graph is None:
            with wp.ScopedCapture(device=self.rollout.device) as capture:
                self.run()
            self.graph = capture.graph
        wp.capture_launch(self.graph)


class ClosedLoopRollout:
    def __init__(self, config: RolloutConfig, device=None, cpu_threads: int | None = None, use_graph: bool = True,
                 checkpoint_every: int | None = None):
        self.config = config
        self.checkpoint_every = checkpoint_every
        self.device = wp.get_device(device) if device is not None else wp.get_device()
        self.obstacles = wp.array(np.asarray(config.obstacles, np.float32).reshape(-1, OBSTACLE_WIDTH), dtype=float, device=self.device)
        self.cpu_threads = max(1, cpu_threads or os.cpu_count() or 1)
        self.use_graph = use_graph
        self.packed_index = config.policy.packed_index()
        self._packed_index_wp = wp.array(self.packed_index, dtype=int, device=self.device)
        # where each flat parameter sits in the packed layout (block, lane): to unpack gradients
        blocks, lanes = np.nonzero(self.packed_index >= 0)
        order = np.argsort(self.packed_index[blocks, lanes])
        self._block_of, self._lane_of = blocks[order].astype(np.int32), lanes[order].astype(np.int32)
        self._workspaces = []
        self._policy_buffers = None
        self.last_evaluate_bytes = 0
        self.last_gradient_bytes = 0
        self.last_gradient_per_step_bytes = 0  # of last_gradient_bytes, what grows with the taped steps

    def pack(self, params: wp.array, packed: wp.array, column_offset: int = 0):
        """Gather flat (n_design, column_offset + P) weights (float32 or float64) into the kernels'
        packed layout, on the device (over CPU threads on the CPU)."""
        def launch(offset, count):
            wp.launch(kernels.pack_policy, dim=(count, packed.shape[1]),
                      inputs=[offset, column_offset, params, self._packed_index_wp],
                      outputs=[packed], device=self.device, record_tape=False)

        self._split(launch, packed.shape[0], 64)

    def _split(self, launch, n: int, min_per_thread: int):
        """launch(offset, count) over [0, n): once on CUDA; on the CPU over threads (Warp CPU kernels
        are single-threaded and release the GIL; the slices are independent)."""
        threads = 1 if self.device.is_cuda else min(self.cpu_threads, max(1, n // min_per_thread))
        if threads == 1:
            launch(0, n)
            return
        bounds = np.linspace(0, n, threads + 1).astype(int)
        workers = [threading.Thread(target=launch, args=(int(a), int(b - a))) for a, b in zip(bounds[:-1], bounds[1:])]
        for w in workers:
            w.start()
        for w in workers:
            w.join()

    # ---- forward: fused -------------------------------------------------------------------
    def evaluate(self, params, morph_rows, design_of_world, targets, record: bool = False,
                 param_offset: int = 0) -> dict:
        """Per-world numpy results: task, coll, loss, final_error, min_distance, contact_steps
        (and ee, q as (nworld, T+1, 2) when record).

        params: (n_design, param_offset + P); the policy weights start at column param_offset
        (a whole contiguous design matrix uploads without a host-side copy of its weight columns).
        It may be a float32/float64 wp.array on this device (read in place)."""
        c, spec, dev = self.config, self.config.policy, self.device
        n = len(design_of_world)
        if isinstance(params, wp.array):
            if params.dtype not in (wp.float32, wp.float64) or params.device != dev:
                raise ValueError(f"params is a wp.array of {params.dtype.__name__} on {params.device}; "
                                 f"expected float32 or float64 on {dev}")
        else:
            # the genomes as they are (float64, maybe a strided view): aliased on the CPU, uploaded
            # once on CUDA, converted while packing, so no host-side conversion pass
            params = np.asarray(params)
            if params.dtype not in (np.float32, np.float64):
                params = params.astype(np.float64)
        if params.ndim != 2 or params.shape[1] != param_offset + spec.n_params:
            raise ValueError(f"params has shape {tuple(params.shape)}; expected (n_design, param_offset + "
                             f"{spec.n_params}) = (n_design, {param_offset + spec.n_params})")
        if isinstance(params, wp.array):
            params_wp = params
        else:
            params_wp = wp.array(params, dtype=wp.float64 if params.dtype == np.float64 else float, device=dev,
                                 copy=dev.is_cuda)
        packed = packed_policy_array(params.shape[0], self.packed_index.shape[0], dev)
        self.pack(params_wp, packed, param_offset)
        morph = wp.array(np.asarray(morph_rows, np.float32), dtype=float, device=dev)
        dow = wp.array(np.asarray(design_of_world, np.int32), dtype=int, device=dev)
        tgt = wp.array(np.asarray(targets, np.float32), dtype=wp.vec2, device=dev)
        feat = per_world_array((n, kernels.NUM_FEATURES), dev)
        h1 = per_world_array((n, spec.hidden[0]), dev)
        h2 = per_world_array((n, spec.hidden[1]), dev)
        out = {k: wp.full(n, np.inf, dtype=float, device=dev) for k in ("task", "coll", "final_error", "min_distance")}
        contacts = wp.full(n, -1, dtype=int, device=dev)
        rec_shape = (c.horizon + 1, n) if record else (1, 1)
        ee = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        q = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        fixed = [c.horizon, c.dt, c.integrator, spec.n_inputs, spec.hidden[0], spec.hidden[1], wp.vec2(*c.q0),
                 wp.vec2(*c.qd0), c.dt, c.margin, c.smooth, int(record), packed, dow, morph, tgt, self.obstacles,
                 feat, h1, h2]
        outputs = [out["task"], out["coll"], out["final_error"], out["min_distance"], contacts, ee, q]
        self.last_evaluate_bytes = params_wp.capacity + sum(a.capacity for a in fixed + outputs if isinstance(a, wp.array))

        def launch(offset, count):
            wp.launch(kernels.fused_rollout, dim=count, inputs=[offset, *fixed], outputs=outputs, device=dev)

        self._split(launch, n, 16)
        res = {k: v.numpy().astype(np.float64) for k, v in out.items()}
        res["contact_steps"] = contacts.numpy()
        res["loss"] = res["task"] + c.lambda_coll * res["coll"]
        if record:
            res["ee"] = ee.numpy().transpose(1, 0, 2).astype(np.float64)
            res["q"] = q.numpy().transpose(1, 0, 2).astype(np.float64)
        return res

    # ---- forward + backward: taped --------------------------------------------------------
    def value_and_grad(self, params, morph_rows, design_of_world, targets, world_weight):
        """Per-world loss (nworld,), d(sum_w weight_w loss_w)/d params per design (n_design, P)
        (the per-world buffers summed over each design's worlds, on the device on CUDA) and
        per-world morphology-row gradients (nworld, MORPH_WIDTH).

        On the CPU the worlds are split over threads, each with its own workspace and tape
        (worlds are independent, so the result is the same as one launch over all of them).
        """
        n, n_design = len(design_of_world), len(params)
        threads = 1 if self.device.is_cuda else min(self.cpu_threads, max(1, n // 32))
        bounds = np.linspace(0, n, threads + 1).astype(int)
        slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        if self._policy_buffers is None or self._policy_buffers.n_design != n_design:
            self._policy_buffers = _PolicyBuffers(self, n_design)
            self._workspaces = []
        policy = self._policy_buffers
        cache = self._workspaces
        if len(cache) != len(slices) or any(ws.n != sl.stop - sl.start or ws.checkpoint_every != self.checkpoint_every
                                            for ws, sl in zip(cache, slices)):
            cache = self._workspaces = [_GradientWorkspace(self, sl.stop - sl.start, policy) for sl in slices]
        morph_rows, design_of_world = np.asarray(morph_rows), np.asarray(design_of_world)
        targets, world_weight = np.asarray(targets), np.asarray(world_weight)
        policy.load(params)  # before the workspaces run (same stream on CUDA; before the threads on CPU)

        def work(ws, sl):
            ws.load(morph_rows[sl], design_of_world[sl], targets[sl], world_weight[sl])
            ws.execute(self.use_graph)

        if len(cache) == 1:
            work(cache[0], slices[0])
        else:
            workers = [threading.Thread(target=work, args=(ws, sl)) for ws, sl in zip(cache, slices)]
            for w in workers:
                w.start()
            for w in workers:
                w.join()
        self.last_gradient_bytes = policy.allocated_bytes() + sum(ws.allocated_bytes() for ws in cache)
        self.last_gradient_per_step_bytes = sum(ws.per_step_bytes() for ws in cache)
        return (np.concatenate([ws.loss.numpy() for ws in cache]).astype(np.float64),
                self._design_gradients(cache, design_of_world, n_design),
                np.concatenate([ws.morph.grad.numpy() for ws in cache]).astype(np.float64))

    def _design_gradients(self, cache, design_of_world, n_design: int) -> np.ndarray:
        """Sum the per-world parameter gradients over each design's worlds (ascending world order)."""
        worlds = np.argsort(design_of_world, kind="stable").astype(np.int32)
        offsets = np.searchsorted(design_of_world[worlds], np.arange(n_design + 1)).astype(np.int32)
        if self.device.is_cuda:  # one workspace: reduce on the device, copy n_design rows instead of nworld
            (ws,) = cache
            dev = self.device
            out = wp.empty((n_design, len(self._block_of)), dtype=wp.float64, device=dev)
            wp.launch(kernels.sum_world_gradients, dim=(out.shape[1], n_design),
                      inputs=[wp.array(offsets, dtype=int, device=dev), wp.array(worlds, dtype=int, device=dev),
                              wp.array(self._block_of, dtype=int, device=dev),
                              wp.array(self._lane_of, dtype=int, device=dev), ws.grad_params],
                      outputs=[out], device=dev)
            return out.numpy()
        packed = np.concatenate([ws.grad_params.numpy() for ws in cache])  # (nworld, blocks, PACKED_WIDTH)
        per_world = packed[:, self._block_of, self._lane_of]  # flat layout
        if n_design == len(design_of_world) and np.array_equal(worlds, np.arange(n_design)):
            return per_world.astype(np.float64)  # one world per design, in order
        out = np.zeros((n_design, per_world.shape[1]))
        used = offsets[1:] > offsets[:-1]
        out[used] = np.add.reduceat(per_world[worlds], offsets[:-1][used], axis=0, dtype=np.float64)
        return out

    def pose_distance(self, morph_rows, q) -> np.ndarray:
        return capsule_distances(self.obstacles, morph_rows, q, self.device)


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
        wp.launch(kernels.pose_distance, dim=(n, nobs),
                  inputs=[wp.array(np.asarray(morph_rows, np.float32), dtype=float, device=device), obstacles,
                          wp.array(np.asarray(q, np.float32), dtype=wp.vec2, device=device)],
                  outputs=[out], device=device)
    return out.numpy().astype(np.float64)
