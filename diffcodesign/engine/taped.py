"""The taped reference engine: one launch per kernel per step on a ``wp.Tape``, states stored per
step ``(T+1, nworld)``, Warp's own adjoints for the dynamics and costs (with contacts, the contact
acceleration's from kernels/contact_taped.py) and the hand-written ``policy_backward`` recorded
with ``Tape.record_func``. The fused engines are tested against it. Its buffers live in a
workspace cached per world count; on CUDA the whole forward+backward is captured once as a CUDA
graph and replayed. It also records whole rollouts with their trajectories for losses of the
user's own (``record``).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels import taped_steps
from ..kernels.launch_structs import PolicyAdjoint
from ..kernels.mlp import Policy
from ..rows import MORPH_WIDTH
from .buffers import kernel_worlds, packed_policy_array, policy_scratch, struct_arrays, total_bytes
from .config import EngineOptions
from .context import LaunchContext
from .cpu_threads import run_sliced
from .recorded import RecordedRollout
from .records import EngineStats, RolloutResult, WorldBatch


class TapedWorkspace:
    """Buffers, tape and (on CUDA) graph of the taped rollout for one world count.

    With ``checkpoint_every = K`` the tape holds one segment of K steps at a time: a first
    forward pass (no tape) stores the state every K steps, then each segment, last first, is
    recomputed on a tape and back-propagated from the adjoint of its end state. Memory grows
    as (K + T/K) instead of T per world, for about one extra forward pass.
    """

    def __init__(self, context: LaunchContext, n: int, policy: Policy, checkpoint_every: int | None):
        c, dev = context.config, context.device
        self.segment = context.segment(checkpoint_every)
        self.n_segments = -(-c.horizon // self.segment)
        seg = self.segment
        self.n, self.context = n, context
        self.checkpoint_every = checkpoint_every
        self.policy = policy  # the packed weights, shared by the workspaces of all threads
        self.morph = wp.zeros((n, MORPH_WIDTH), dtype=float, device=dev, requires_grad=True)
        self.dow = wp.zeros(n, dtype=int, device=dev)
        self.targets = wp.zeros(n, dtype=wp.vec2, device=dev)
        self.task_weights = wp.zeros(n, dtype=float, device=dev)
        self.coll_weights = wp.zeros(n, dtype=float, device=dev)
        self.q = wp.zeros((seg + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self.qd = wp.zeros((seg + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self.tau = wp.zeros((seg, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self.scratch = policy_scratch(n, c.policy, dev, adjoints=True)  # recomputed in the adjoint
        self.grad_params = packed_policy_array(n, context.n_blocks, dev)  # per world, packed layout
        self.task = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        self.coll = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        if self.n_segments > 1:
            self.checkpoint_q = wp.zeros((self.n_segments + 1, n), dtype=wp.vec2, device=dev)
            self.checkpoint_qd = wp.zeros((self.n_segments + 1, n), dtype=wp.vec2, device=dev)
            self.segment_task = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
            self.segment_coll = wp.zeros(n, dtype=float, device=dev, requires_grad=True)
        self.q0 = wp.array(np.tile(np.asarray(c.q0, np.float32), (n, 1)), dtype=wp.vec2, device=dev)
        self.qd0 = wp.array(np.tile(np.asarray(c.qd0, np.float32), (n, 1)), dtype=wp.vec2, device=dev)
        self.worlds = kernel_worlds(self.morph, self.dow, self.targets)
        self.adjoint = PolicyAdjoint()
        self.adjoint.q, self.adjoint.qd = self.q.grad, self.qd.grad
        self.adjoint.morph, self.adjoint.packed_world = self.morph.grad, self.grad_params
        self.graph = None

    def load(self, worlds: WorldBatch, lo: int, hi: int):
        """This workspace's slice [lo, hi) of the launch's worlds."""
        self.morph.assign(worlds.morph_rows[lo:hi])
        self.dow.assign(worlds.design_of_world[lo:hi])
        self.targets.assign(worlds.targets[lo:hi])
        self.task_weights.assign(worlds.task_weight[lo:hi])
        self.coll_weights.assign(worlds.collision_weight[lo:hi])

    def _launch(self, tape: wp.Tape | None, kernel, dim, inputs, outputs):
        """Launch, and record on `tape` explicitly: Warp's `with tape:` is process-global, and each
        CPU thread runs its own tape."""
        wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=self.context.device, record_tape=False)
        if tape is not None:
            tape.record_launch(kernel, dim, 0, inputs, outputs, self.context.device)
            if wp.config.verify_autograd_array_access:  # what `with tape:` would check (write after read)
                tape._check_kernel_array_access(kernel, [*inputs, *outputs])

    def _steps(self, count: int, task: wp.array, coll: wp.array, tape: wp.Tape | None, last: bool,
               penalty: wp.array | None = None):
        """Launch `count` closed-loop steps from row 0 of the segment buffers (taped if tape).
        last: the steps end the rollout, so the terminal error's weight joins the task term there.
        penalty (T+1, n): also the penalty of every pose, penalty[t + 1] after step t."""
        ctx = self.context
        c, dev = ctx.config, ctx.device
        n = self.n
        nobs = ctx.obstacles.shape[0]
        contact = int(c.contact == "mujoco")

        def policy_adjoint(t):
            def backward():
                wp.launch(taped_steps.policy_backward, dim=n,
                          inputs=[t, self.policy, self.worlds, self.q, self.qd, self.tau.grad, self.scratch],
                          outputs=[self.adjoint], device=dev, record_tape=False)
            return backward

        for t in range(count):
            wp.launch(taped_steps.policy_forward, dim=n,
                      inputs=[t, self.policy, self.worlds, self.q, self.qd, self.scratch],
                      outputs=[self.tau], device=dev, record_tape=False)
            if tape is not None:
                tape.record_func(policy_adjoint(t), arrays=[self.tau, self.q, self.qd, self.morph])
            self._launch(tape, taped_steps.step, n,
                         [t, self.morph, self.tau, c.dt, c.integrator, contact, ctx.obstacles, ctx.contact_params],
                         [self.q, self.qd])
            self._launch(tape, taped_steps.task_cost, n, [t + 1, 1.0 / c.horizon, self.morph, self.targets, self.q],
                         [task])
            if nobs:
                self._launch(tape, taped_steps.collision_cost, (n, nobs),
                             [t + 1, c.dt, c.margin, c.smooth, self.morph, ctx.obstacles, self.q], [coll])
                if penalty is not None:
                    self._launch(tape, taped_steps.collision_cost, (n, nobs),
                                 [t + 1, 1.0, c.margin, c.smooth, self.morph, ctx.obstacles, self.q], [penalty[t + 1]])
        if last and c.terminal_weight:
            self._launch(tape, taped_steps.task_cost, n, [count, c.terminal_weight, self.morph, self.targets, self.q],
                         [task])

    def record(self, worlds: WorldBatch) -> RecordedRollout:
        """The whole rollout on a tape with every trajectory kept (see TapedEngine.record)."""
        n, horizon = self.n, self.context.config.horizon
        dev = self.context.device
        for a in (self.task, self.coll):
            a.zero_()
        wp.copy(self.q, self.q0, count=n)
        wp.copy(self.qd, self.qd0, count=n)
        rec = RecordedRollout(self, worlds)
        rec.penalty = wp.zeros((horizon + 1, n), dtype=float, device=dev, requires_grad=True)
        rec.elbow = wp.zeros((horizon + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        rec.ee = wp.zeros((horizon + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self._steps(horizon, self.task, self.coll, rec.tape, True, rec.penalty)
        self._launch(rec.tape, taped_steps.forward_kinematics, (horizon + 1, n), [self.morph, self.q],
                     [rec.elbow, rec.ee])
        return rec

    def _segment_length(self, seg: int) -> int:
        return min(self.segment, self.context.config.horizon - seg * self.segment)

    def run(self):
        """Zero the accumulators, run the rollout forward, back-propagate (by segments if checkpointing)
        from the seeds d loss / d task = task_weights and d loss / d C_coll = coll_weights."""
        n = self.n
        for a in (self.task, self.coll):
            a.zero_()
        for a in (self.q, self.qd, self.tau, self.task, self.coll, self.morph):
            a.grad.zero_()
        self.grad_params.zero_()
        wp.copy(self.q, self.q0, count=n)
        wp.copy(self.qd, self.qd0, count=n)
        if self.n_segments == 1:
            tape = wp.Tape()
            self._steps(self.segment, self.task, self.coll, tape, True)
            wp.copy(self.task.grad, self.task_weights)
            wp.copy(self.coll.grad, self.coll_weights)
            tape.backward()
            return
        # pass 1: forward only, keeping the state at every segment boundary
        wp.copy(self.checkpoint_q, self.q0, count=n)
        wp.copy(self.checkpoint_qd, self.qd0, count=n)
        for seg in range(self.n_segments):
            count = self._segment_length(seg)
            wp.copy(self.q, self.checkpoint_q, src_offset=seg * n, count=n)
            wp.copy(self.qd, self.checkpoint_qd, src_offset=seg * n, count=n)
            self._steps(count, self.task, self.coll, None, seg == self.n_segments - 1)
            wp.copy(self.checkpoint_q, self.q, dest_offset=(seg + 1) * n, src_offset=count * n, count=n)
            wp.copy(self.checkpoint_qd, self.qd, dest_offset=(seg + 1) * n, src_offset=count * n, count=n)
        # pass 2: segments last to first, each recomputed on a tape from its checkpoint
        carry_q = wp.zeros(n, dtype=wp.vec2, device=self.context.device)
        carry_qd = wp.zeros(n, dtype=wp.vec2, device=self.context.device)
        for seg in reversed(range(self.n_segments)):
            count = self._segment_length(seg)
            for a in (self.q, self.qd, self.tau):
                a.grad.zero_()
            self.segment_task.zero_()
            self.segment_coll.zero_()
            wp.copy(self.q, self.checkpoint_q, src_offset=seg * n, count=n)
            wp.copy(self.qd, self.checkpoint_qd, src_offset=seg * n, count=n)
            tape = wp.Tape()
            self._steps(count, self.segment_task, self.segment_coll, tape, seg == self.n_segments - 1)
            wp.copy(self.segment_task.grad, self.task_weights)
            wp.copy(self.segment_coll.grad, self.coll_weights)
            wp.copy(self.q.grad, carry_q, dest_offset=count * n, count=n)
            wp.copy(self.qd.grad, carry_qd, dest_offset=count * n, count=n)
            tape.backward()
            wp.copy(carry_q, self.q.grad, count=n)
            wp.copy(carry_qd, self.qd.grad, count=n)

    def allocated_bytes(self) -> int:
        """Bytes of this workspace's buffers (with gradients), the shared packed weights excluded."""
        arrays = [v for v in vars(self).values() if isinstance(v, wp.array)] + struct_arrays(self.scratch)
        return total_bytes(arrays)

    def per_step_bytes(self) -> int:
        """Bytes of the buffers that grow with the steps held on the tape (one segment)."""
        return total_bytes([self.q, self.qd, self.tau])

    def execute(self, use_graph: bool):
        if not (use_graph and self.context.device.is_cuda):
            self.run()
            return
        if self.graph is None:
            with wp.ScopedCapture(device=self.context.device) as capture:
                self.run()
            self.graph = capture.graph
        wp.capture_launch(self.graph)


class TapedEngine:
    """value_and_grad on the tape; evaluate is the forward of the thread engine given at
    construction (the same math; the tests hold the two equal)."""

    def __init__(self, context: LaunchContext, stats: EngineStats, options: EngineOptions, forward):
        self.context, self.stats, self.options, self.forward = context, stats, options, forward
        self.workspaces = []
        self._policy = None

    def evaluate(self, worlds: WorldBatch, record: bool = False, metrics: bool = True) -> RolloutResult:
        return self.forward.evaluate(worlds, record, metrics)

    def value_and_grad(self, worlds: WorldBatch, grad_out=None, grad_column: int = 0) -> RolloutResult:
        ctx = self.context
        n, n_design = worlds.n_world, worlds.n_design
        threads = ctx.threads(n, 32)
        bounds = np.linspace(0, n, threads + 1).astype(int)
        sizes = [int(b - a) for a, b in zip(bounds[:-1], bounds[1:])]
        if self._policy is None or self._policy.packed.shape[0] != n_design:
            self._policy = ctx.policy(packed_policy_array(n_design, ctx.n_blocks, ctx.device))
            self.workspaces = []
        cache = self.workspaces
        every = self.options.checkpoint_every
        if [ws.n for ws in cache] != sizes or any(ws.checkpoint_every != every for ws in cache):
            cache = self.workspaces = [TapedWorkspace(ctx, size, self._policy, every) for size in sizes]
        ctx.pack(worlds, self._policy.packed)  # before the workspaces run (same stream on CUDA)
        starts = {int(a): ws for a, ws in zip(bounds[:-1], cache)}

        def work(lo, hi):
            ws = starts[lo]
            ws.load(worlds, lo, hi)
            ws.execute(self.options.use_graph)

        self.stats.gradient_threads = run_sliced(work, n, threads)
        self.stats.gradient_bytes = total_bytes([self._policy.packed]) + sum(ws.allocated_bytes() for ws in cache)
        self.stats.gradient_per_step_bytes = sum(ws.per_step_bytes() for ws in cache)
        return ctx.gradient_result(worlds, np.concatenate([ws.task.numpy() for ws in cache]),
                                   np.concatenate([ws.coll.numpy() for ws in cache]),
                                   [ws.grad_params for ws in cache],
                                   np.concatenate([ws.morph.grad.numpy() for ws in cache]), grad_out, grad_column)

    def record(self, worlds: WorldBatch) -> RecordedRollout:
        """The rollout of every world on a tape with its trajectories, for losses of the user's
        own (diffcodesign.torch.rollout): one thread, the whole horizon on the tape (checkpointing
        does not apply), Warp's adjoints for the dynamics and costs as in value_and_grad."""
        ctx = self.context
        policy = ctx.policy(packed_policy_array(worlds.n_design, ctx.n_blocks, ctx.device))
        ctx.pack(worlds, policy.packed)
        ws = TapedWorkspace(ctx, worlds.n_world, policy, checkpoint_every=None)
        ws.load(worlds, 0, worlds.n_world)
        return ws.record(worlds)
