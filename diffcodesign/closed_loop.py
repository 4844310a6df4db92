"""The batched closed-loop rollout (arm + MLP controller + obstacle penalty) on a device.

Three paths over the same kernels' math:
- ``evaluate``: one launch for the whole rollout of every world (no tape). With
  ``forward_kernel="thread"`` it runs ``fused_rollout``, one thread per world; on the CPU the
  worlds are split over threads (Warp releases the GIL during a launch). With ``"lanes"`` it
  runs ``kernels/lanes.py``, 32 threads per world with the weights in registers. ``"auto"``
  (the default) picks lanes on a GPU that the thread kernel's worlds cannot fill, thread
  otherwise (``kernel_layout``);
- ``value_and_grad`` with ``gradient_path="fused"`` (the default): ``fused_gradient``, one
  launch for the rollout and its reverse sweep, every adjoint written by hand; about four
  forward passes of work and 16 B per world-step. ``gradient_kernel="lanes"`` runs it with 32
  threads per world, weights and their gradients in registers (kernels/lanes.py; bit-identical
  on the CPU); ``"auto"`` chooses as for the forward;
- ``value_and_grad`` with ``gradient_path="taped"`` (the reference the fused path is tested
  against): one launch per kernel per step on a ``wp.Tape``, states stored per step
  ``(T+1, nworld)``, Warp's own adjoints for the dynamics and costs (with contacts, the contact
  acceleration's from kernels/contact_taped.py); the MLP's adjoint is the
  hand-written ``policy_backward`` recorded with ``Tape.record_func``. Its buffers live in a
  workspace cached per world count; on CUDA the whole forward+backward is captured once as a
  CUDA graph and replayed.
Parameter gradients go to a per-world buffer reduced afterwards (no contended atomics).

Per-world 2-D arrays (weights, hidden scratch, gradient buffers) are stored world-minor on
CUDA (a transposed view), so neighbouring threads touch neighbouring addresses.

Both paths take a ``WorldBatch`` (launch_records.py): worlds are indexed by ``design_of_world``
(which design row drives them) and carry their own morphology row and target, so a population x
a target grid is one launch. Both return a ``RolloutResult``; the loss is assembled by the
objective, not here.
"""

from __future__ import annotations

import dataclasses
import os
import threading

import numpy as np
import warp as wp

from .contact import ContactModel
from .kernels import lanes as lanes_rollout
from .kernels import launchable as kernels
from .kernels.contact_taped import taped_step_with_contacts
from .kernels.mlp import MAX_DEFERRED_STEPS, PackedBlock, Policy, PolicyScratch, policy_layout
from .launch_records import RolloutResult, WorldBatch
from .policy import NUM_FEATURES, PolicySpec
from .rows import MORPH_WIDTH, OBSTACLE_WIDTH


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    policy: PolicySpec
    horizon: int  # steps T
    dt: float
    integrator: int
    q0: tuple[float, float]
    qd0: tuple[float, float]
    obstacles: np.ndarray  # (nobs, OBSTACLE_WIDTH), Scene.obstacle_array()
    margin: float  # m, penalty starts this far outside the obstacle
    smooth: float  # m, width of the quadratic part of the hinge
    contact: str = "none"  # contact.CONTACT_MODES: "mujoco" steps MuJoCo's soft contacts
    contact_model: ContactModel = ContactModel()


# The fused gradient's memory per world-step, the parameter-gradient buffer apart: what the taped
# path needs (q, qd and the torque with their adjoints). Groups of reverse steps fill what the
# checkpoint states leave of it.
GRADIENT_BYTES_PER_WORLD_STEP = 48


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


def kernel_worlds(morph: wp.array, design_of_world: wp.array, targets: wp.array) -> kernels.Worlds:
    worlds = kernels.Worlds()
    worlds.morph, worlds.design_of_world, worlds.target = morph, design_of_world, targets
    return worlds


def _nbytes(a: wp.array) -> int:
    """Bytes of an array's elements (``capacity`` undercounts a transposed view: the CUDA layouts)."""
    return a.size * wp.types.type_size_in_bytes(a.dtype)


def _bytes(arrays) -> int:
    return sum(_nbytes(a) for a in arrays) + sum(_nbytes(a.grad) for a in arrays if a.grad is not None)


def _struct_arrays(struct) -> list:
    return [v for v in (getattr(struct, name) for name in struct._cls.vars) if isinstance(v, wp.array)]


def run_sliced(work, n: int, threads: int) -> int:
    """work(lo, hi) over [0, n) split into `threads` contiguous slices, each on its own thread (Warp
    CPU kernels are single-threaded and release the GIL; the slices are independent, so the
    result does not depend on the split). Returns the number of slices run."""
    threads = max(1, min(threads, n))
    bounds = np.linspace(0, n, threads + 1).astype(int)
    slices = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    if len(slices) == 1:
        work(*slices[0])
        return 1
    workers = [threading.Thread(target=work, args=sl) for sl in slices]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    return len(slices)


class _GradientWorkspace:
    """Buffers, tape and (on CUDA) graph of the taped rollout for one world count.

    With ``checkpoint_every = K`` the tape holds one segment of K steps at a time: a first
    forward pass (no tape) stores the state every K steps, then each segment, last first, is
    recomputed on a tape and back-propagated from the adjoint of its end state. Memory grows
    as (K + T/K) instead of T per world, for about one extra forward pass.
    """

    def __init__(self, rollout: "ClosedLoopRollout", n: int, policy: Policy, whole_horizon: bool = False):
        c, dev = rollout.config, rollout.device
        k = None if whole_horizon else rollout.checkpoint_every
        self.segment = c.horizon if not k or k >= c.horizon else int(k)
        self.n_segments = -(-c.horizon // self.segment)
        seg = self.segment
        self.n, self.rollout = n, rollout
        self.checkpoint_every = k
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
        self.grad_params = packed_policy_array(n, rollout.n_blocks, dev)  # per world, packed layout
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
        self.adjoint = kernels.PolicyAdjoint()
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
        wp.launch(kernel, dim=dim, inputs=inputs, outputs=outputs, device=self.rollout.device, record_tape=False)
        if tape is not None:
            tape.record_launch(kernel, dim, 0, inputs, outputs, self.rollout.device)
            if wp.config.verify_autograd_array_access:  # what `with tape:` would check (write after read)
                tape._check_kernel_array_access(kernel, [*inputs, *outputs])

    def _steps(self, count: int, task: wp.array, coll: wp.array, tape: wp.Tape | None,
               penalty: wp.array | None = None):
        """Launch `count` closed-loop steps from row 0 of the segment buffers (taped if tape).
        penalty (T+1, n): also the penalty of every pose, penalty[t + 1] after step t."""
        r = self.rollout
        c, dev = r.config, r.device
        n = self.n
        nobs = r.obstacles.shape[0]

        def policy_adjoint(t):
            def backward():
                wp.launch(kernels.policy_backward, dim=n,
                          inputs=[t, self.policy, self.worlds, self.q, self.qd, self.tau.grad, self.scratch],
                          outputs=[self.adjoint], device=dev, record_tape=False)
            return backward

        for t in range(count):
            wp.launch(kernels.policy_forward, dim=n, inputs=[t, self.policy, self.worlds, self.q, self.qd, self.scratch],
                      outputs=[self.tau], device=dev, record_tape=False)
            if tape is not None:
                tape.record_func(policy_adjoint(t), arrays=[self.tau, self.q, self.qd, self.morph])
            if c.contact == "mujoco":
                self._launch(tape, taped_step_with_contacts, n,
                             [t, self.morph, self.tau, c.dt, c.integrator, r.obstacles, r.contact_params],
                             [self.q, self.qd])
            else:
                self._launch(tape, kernels.step, n, [t, self.morph, self.tau, c.dt, c.integrator], [self.q, self.qd])
            self._launch(tape, kernels.task_cost, n, [t + 1, 1.0 / c.horizon, self.morph, self.targets, self.q], [task])
            if nobs:
                self._launch(tape, kernels.collision_cost, (n, nobs),
                             [t + 1, c.dt, c.margin, c.smooth, self.morph, r.obstacles, self.q], [coll])
                if penalty is not None:
                    self._launch(tape, kernels.collision_cost, (n, nobs),
                                 [t + 1, 1.0, c.margin, c.smooth, self.morph, r.obstacles, self.q], [penalty[t + 1]])

    def record(self) -> "RecordedRollout":
        """The whole rollout on a tape with every trajectory kept (see ClosedLoopRollout.record)."""
        n, horizon = self.n, self.rollout.config.horizon
        dev = self.rollout.device
        for a in (self.task, self.coll):
            a.zero_()
        wp.copy(self.q, self.q0, count=n)
        wp.copy(self.qd, self.qd0, count=n)
        rec = RecordedRollout(self)
        rec.penalty = wp.zeros((horizon + 1, n), dtype=float, device=dev, requires_grad=True)
        rec.elbow = wp.zeros((horizon + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        rec.ee = wp.zeros((horizon + 1, n), dtype=wp.vec2, device=dev, requires_grad=True)
        self._steps(horizon, self.task, self.coll, rec.tape, rec.penalty)
        self._launch(rec.tape, kernels.forward_kinematics, (horizon + 1, n), [self.morph, self.q], [rec.elbow, rec.ee])
        return rec

    def _segment_length(self, seg: int) -> int:
        return min(self.segment, self.rollout.config.horizon - seg * self.segment)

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
            self._steps(self.segment, self.task, self.coll, tape)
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
            self._steps(count, self.task, self.coll, None)
            wp.copy(self.checkpoint_q, self.q, dest_offset=(seg + 1) * n, src_offset=count * n, count=n)
            wp.copy(self.checkpoint_qd, self.qd, dest_offset=(seg + 1) * n, src_offset=count * n, count=n)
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
            wp.copy(self.segment_task.grad, self.task_weights)
            wp.copy(self.segment_coll.grad, self.coll_weights)
            wp.copy(self.q.grad, carry_q, dest_offset=count * n, count=n)
            wp.copy(self.qd.grad, carry_qd, dest_offset=count * n, count=n)
            tape.backward()
            wp.copy(carry_q, self.q.grad, count=n)
            wp.copy(carry_qd, self.qd.grad, count=n)

    def allocated_bytes(self) -> int:
        """Bytes of this workspace's buffers (with gradients), the shared packed weights excluded."""
        arrays = [v for v in vars(self).values() if isinstance(v, wp.array)] + _struct_arrays(self.scratch)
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


GRADIENT_PATHS = ("fused", "taped")
KERNEL_LAYOUTS = ("auto", "thread", "lanes")  # forward_kernel, gradient_kernel: one thread or LANES a world
# fused_rollout and fused_gradient use 255 registers a thread on an H100 (Nsight Compute): 256
# threads fit an SM. Fewer worlds than that leave SMs idle and the lanes layout is faster there
# (1.9x the forward at 5184 distinct designs, 3.8x the gradient at 648); with more, the thread
# layout is faster (1.6x the forward at 2^16 distinct designs, 6x the gradient at 2^16 worlds).
# docs/performance.md has the numbers.
THREAD_KERNEL_THREADS_PER_SM = 256


class RecordedRollout:
    """A closed-loop rollout held on a tape with its trajectories (time-major device arrays):
    q, qd, ee, elbow (T+1, n) vec2, tau (T, n) vec2, penalty (T+1, n) (the penalty integrand
    of each pose; 0 at t = 0). ``backward(seeds)`` back-propagates any adjoints of them."""

    def __init__(self, workspace: "_GradientWorkspace"):
        self.workspace = workspace
        self.tape = wp.Tape()
        self.q, self.qd, self.tau = workspace.q, workspace.qd, workspace.tau

    def arrays(self) -> dict:
        return {"q": self.q, "qd": self.qd, "tau": self.tau, "ee": self.ee, "elbow": self.elbow,
                "penalty": self.penalty}

    def backward(self, seeds: dict) -> None:
        """seeds: name -> numpy adjoint of that trajectory (time-major, as arrays())."""
        self.tape.zero()
        self.workspace.grad_params.zero_()
        arrays = self.arrays()
        for name, seed in seeds.items():
            arrays[name].grad.assign(np.ascontiguousarray(seed, np.float32))
        self.tape.backward()

    def per_world_gradients(self) -> tuple[wp.array, np.ndarray]:
        """After a backward: (packed per-world policy gradients, morphology-row gradients)."""
        return self.workspace.grad_params, self.workspace.morph.grad.numpy()

    def design_gradient(self) -> np.ndarray:
        """After a backward (``backward(seeds)``, or ``tape.backward`` of a loss of your own):
        d loss / d X in the design space of the problem it was recorded for, X's shape."""
        batch = self.problem
        grad_weights, grad_morph = batch.rollout.design_gradients(self)
        grad = np.zeros((self.n_design, batch.dim))
        grad[:, batch.n_morph:] = grad_weights
        if batch.n_morph:
            grad[:, :batch.n_morph] = grad_morph[:, list(batch.morphology.design_columns)]
        grad[self.bad] = 0.0  # a neutralised (non-finite) row has no gradient
        return grad.reshape(self.design_shape)


class ClosedLoopRollout:
    def __init__(self, config: RolloutConfig, device=None, cpu_threads: int | None = None, use_graph: bool = True,
                 checkpoint_every: int | None = None, gradient_path: str = "fused", forward_kernel: str = "auto",
                 gradient_kernel: str = "auto"):
        if gradient_path not in GRADIENT_PATHS:
            raise ValueError(f"gradient_path is {gradient_path!r}; expected one of {', '.join(GRADIENT_PATHS)}")
        fits = lanes_rollout.supports(config.policy.hidden)
        for name, value in (("forward_kernel", forward_kernel), ("gradient_kernel", gradient_kernel)):
            if value not in KERNEL_LAYOUTS:
                raise ValueError(f"{name} is {value!r}; expected one of {', '.join(KERNEL_LAYOUTS)}")
            if value == "lanes" and not fits:
                raise ValueError(f"{name} 'lanes' needs hidden widths of at most {lanes_rollout.LANES}; the policy's "
                                 f"are {config.policy.hidden}")
        if gradient_kernel == "lanes" and gradient_path != "fused":
            raise ValueError(f"gradient_kernel 'lanes' is a layout of the fused gradient; gradient_path is "
                             f"{gradient_path!r}")
        self.config = config
        self.checkpoint_every = checkpoint_every
        self.gradient_path = gradient_path
        self.device = wp.get_device(device) if device is not None else wp.get_device()
        self.forward_kernel = forward_kernel  # as asked; "auto" is resolved per launch (kernel_layout)
        self.gradient_kernel = gradient_kernel if gradient_path == "fused" else "thread"
        self._lanes_fit = fits
        self.obstacles = wp.array(np.asarray(config.obstacles, np.float32).reshape(-1, OBSTACLE_WIDTH), dtype=float,
                                  device=self.device)
        self.contact_params = wp.array(config.contact_model.row(), dtype=float, device=self.device)
        self.cpu_threads = max(1, cpu_threads or os.cpu_count() or 1)
        self.use_graph = use_graph
        self.layout = policy_layout(config.policy)
        self.packed_index = config.policy.packed_index()
        self.n_blocks = self.packed_index.shape[0]
        self._packed_index_wp = wp.array(self.packed_index, dtype=int, device=self.device)
        # where each flat parameter sits in the packed layout (block, lane): to unpack gradients
        blocks, lanes = np.nonzero(self.packed_index >= 0)
        order = np.argsort(self.packed_index[blocks, lanes])
        self._block_of, self._lane_of = blocks[order].astype(np.int32), lanes[order].astype(np.int32)
        self._workspaces = []
        self._gradient_policy = None
        self.last_evaluate_bytes = 0
        self.last_gradient_bytes = 0
        self.last_gradient_per_step_bytes = 0  # of last_gradient_bytes, what grows with the taped steps
        self.last_gradient_threads = 0  # CPU threads (workspaces) the last value_and_grad ran on
        self.deferred_steps = MAX_DEFERRED_STEPS

    @property
    def deferred_steps(self) -> int:
        """Reverse steps of the fused thread gradient whose parameter gradients are added at once
        (the same bits for any value, kernels/mlp.py): the gradient row is read and written once a
        group. An integer in [1, MAX_DEFERRED_STEPS]; the lanes layout keeps its gradients in
        registers and does not use it."""
        return self._deferred_steps_option

    @deferred_steps.setter
    def deferred_steps(self, k) -> None:
        if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not 1 <= k <= MAX_DEFERRED_STEPS:
            raise ValueError(f"deferred_steps is {k!r}; expected an integer in [1, {MAX_DEFERRED_STEPS}]")
        self._deferred_steps_option = int(k)

    def kernel_layout(self, choice: str, n_world: int) -> str:
        """The layout ("thread" or "lanes") a launch over n_world worlds runs for the option
        `choice`. "auto" is "lanes" on a CUDA device while the thread kernel cannot fill it,
        that is for fewer worlds than THREAD_KERNEL_THREADS_PER_SM x its SMs, and "thread"
        otherwise and on the CPU (where the two give the same bits). A rule of the device and the
        world count alone, never of a timing: the same launch always runs the same kernel."""
        if choice != "auto":
            return choice
        fills = n_world >= THREAD_KERNEL_THREADS_PER_SM * max(1, self.device.sm_count)
        return "lanes" if self.device.is_cuda and self._lanes_fit and not fills else "thread"

    def _threads(self, n: int, min_per_thread: int) -> int:
        return 1 if self.device.is_cuda else min(self.cpu_threads, max(1, n // min_per_thread))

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
            wp.launch(kernels.pack_policy, dim=(hi - lo, packed.shape[1]),
                      inputs=[lo, worlds.weight_offset, weights_wp, self._packed_index_wp],
                      outputs=[packed], device=self.device, record_tape=False)

        run_sliced(launch, packed.shape[0], self._threads(packed.shape[0], 64))
        return weights_wp

    def _policy(self, packed: wp.array) -> Policy:
        policy = Policy()
        policy.packed, policy.layout = packed, self.layout
        return policy

    def _params(self, record: bool, metrics: bool = True) -> kernels.RolloutParams:
        c = self.config
        params = kernels.RolloutParams()
        params.horizon, params.dt, params.integrator = c.horizon, c.dt, c.integrator
        params.q0, params.qd0 = wp.vec2(*c.q0), wp.vec2(*c.qd0)
        params.penalty_dt, params.margin, params.smooth, params.record = c.dt, c.margin, c.smooth, int(record)
        params.metrics = int(metrics)
        params.contact, params.contact_params = int(c.contact == "mujoco"), self.contact_params
        return params

    def _segment(self) -> int:
        """Steps per checkpoint segment of the gradient paths (the horizon when not checkpointing)."""
        k, horizon = self.checkpoint_every, self.config.horizon
        return horizon if not k or k >= horizon else int(k)

    def _steps_per_group(self, state_bytes_per_world: int) -> int:
        """Steps a group of the fused gradient: deferred_steps, fewer where their scratch rows and
        the checkpoint states would exceed GRADIENT_BYTES_PER_WORLD_STEP (one row at least)."""
        k = self.deferred_steps
        h1, h2 = self.config.policy.hidden
        row_bytes = 4 * (NUM_FEATURES + 2 * h1 + 2 * h2 + 2)  # features, activations, adjoints
        horizon = self.config.horizon
        fit = (GRADIENT_BYTES_PER_WORLD_STEP * horizon - state_bytes_per_world) // row_bytes
        return int(max(1, min(k, fit, horizon)))

    # ---- forward: fused -------------------------------------------------------------------
    def evaluate(self, worlds: WorldBatch, record: bool = False, metrics: bool = True) -> RolloutResult:
        """Per-world task, C_coll, final error, minimum distance and contact steps (and the
        trajectories ee, q when record), from one fused launch. metrics=False skips the
        capsule-obstacle distances (min_distance and contact_steps are then None): it runs a kernel
        compiled without them (fused_rollout_loss, or the lanes kernel's loss_only build), and task
        and C_coll are the same bits, at a lower cost, for evaluations that need a loss alone."""
        c, dev = self.config, self.device
        n = worlds.n_world
        packed = packed_policy_array(worlds.n_design, self.n_blocks, dev)
        weights_wp = self.pack(worlds, packed)
        morph = wp.array(worlds.morph_rows, dtype=float, device=dev)
        dow = wp.array(worlds.design_of_world, dtype=int, device=dev)
        tgt = wp.array(worlds.targets, dtype=wp.vec2, device=dev)
        out = kernels.RolloutOutputs()
        for name in ("task", "coll", "final_error", "min_distance"):
            setattr(out, name, wp.full(n, np.inf, dtype=float, device=dev))
        out.contact_steps = wp.full(n, -1, dtype=int, device=dev)
        rec_shape = (c.horizon + 1, n) if record else (1, 1)
        out.ee = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        out.q = wp.full(rec_shape, wp.vec2(np.inf, np.inf), dtype=wp.vec2, device=dev)
        inputs = [self._params(record, metrics), self._policy(packed), kernel_worlds(morph, dow, tgt), self.obstacles]
        arrays = [packed, morph, dow, tgt, self.obstacles] + _struct_arrays(out)
        if self.kernel_layout(self.forward_kernel, n) == "lanes":
            lanes_rollout.launch_lanes_rollout(n, inputs, out, dev)
        else:
            scratch = policy_scratch(n, c.policy, dev, adjoints=False)
            arrays += _struct_arrays(scratch)

            kernel = kernels.fused_rollout if metrics else kernels.fused_rollout_loss

            def launch(lo, hi):
                wp.launch(kernel, dim=hi - lo, inputs=[lo, *inputs, scratch], outputs=[out], device=dev)

            run_sliced(launch, n, self._threads(n, 16))
        self.last_evaluate_bytes = _nbytes(weights_wp) + _bytes(arrays)
        res = RolloutResult(**{k: getattr(out, k).numpy().astype(np.float64) for k in ("task", "coll", "final_error")})
        if metrics:
            res.min_distance = out.min_distance.numpy().astype(np.float64)
            res.contact_steps = out.contact_steps.numpy()
        if record:
            res.ee = out.ee.numpy().transpose(1, 0, 2).astype(np.float64)
            res.q = out.q.numpy().transpose(1, 0, 2).astype(np.float64)
        return res

    # ---- forward + backward ----------------------------------------------------------------
    def value_and_grad(self, worlds: WorldBatch, grad_out: wp.array | None = None,
                       grad_column: int = 0) -> RolloutResult:
        """Per-world task and C_coll, and the gradients of sum_w (task_weight_w task_w +
        collision_weight_w C_coll_w) with respect to each design's policy weights and each
        design's morphology row (summed over the design's worlds; the fused path fills the
        columns that can be design coordinates, link lengths and damping, and leaves the others 0).

        grad_out: a float64 (n_design, >= grad_column + n_params) array on this device; the
        policy gradients are then written there, from column grad_column, and not copied to the
        host (``grad_weights`` is None).

        On the CPU the worlds are split over threads (worlds are independent, so the result is
        the same as one launch over all of them).
        """
        if self.gradient_path == "fused":
            return self._fused_value_and_grad(worlds, grad_out, grad_column)
        return self._taped_value_and_grad(worlds, grad_out, grad_column)

    def _fused_value_and_grad(self, worlds: WorldBatch, grad_out, grad_column: int) -> RolloutResult:
        c, dev = self.config, self.device
        n, n_design = worlds.n_world, worlds.n_design
        segment = self._segment()
        n_segments = -(-c.horizon // segment)
        packed = packed_policy_array(n_design, self.n_blocks, dev)
        weights_wp = self.pack(worlds, packed)
        morph = wp.array(worlds.morph_rows, dtype=float, device=dev)
        dow = wp.array(worlds.design_of_world, dtype=int, device=dev)
        tgt = wp.array(worlds.targets, dtype=wp.vec2, device=dev)
        seeds = kernels.LossSeeds()
        seeds.task = wp.array(worlds.task_weight, dtype=float, device=dev)
        seeds.coll = wp.array(worlds.collision_weight, dtype=float, device=dev)
        states = kernels.SegmentStates()
        states.q = per_world_array((n, segment + 1), dev, dtype=wp.vec2)
        states.qd = per_world_array((n, segment + 1), dev, dtype=wp.vec2)
        states.checkpoint_q = per_world_array((n, n_segments), dev, dtype=wp.vec2)
        states.checkpoint_qd = per_world_array((n, n_segments), dev, dtype=wp.vec2)
        out = kernels.GradientOutputs()
        out.task = wp.full(n, np.inf, dtype=float, device=dev)
        out.coll = wp.full(n, np.inf, dtype=float, device=dev)
        out.morph = wp.zeros((n, MORPH_WIDTH), dtype=float, device=dev)
        out.packed_world = packed_policy_array(n, self.n_blocks, dev)
        inputs = [segment, self._params(False), self._policy(packed), kernel_worlds(morph, dow, tgt), self.obstacles,
                  seeds]
        arrays = [packed, morph, dow, tgt, self.obstacles] + _struct_arrays(seeds) + _struct_arrays(states) + \
            _struct_arrays(out)
        if self.kernel_layout(self.gradient_kernel, n) == "lanes":
            group_bytes = 0
            lanes_rollout.launch_lanes_gradient(n, [*inputs, states], out, dev)
            self.last_gradient_threads = 1
        else:
            deferred = self._steps_per_group(_bytes(_struct_arrays(states)) // n)
            scratch = policy_scratch(n, c.policy, dev, adjoints=True, deferred=deferred)
            arrays += _struct_arrays(scratch)
            group_bytes = _bytes(_struct_arrays(scratch)) * (deferred - 1) // deferred  # the rows beyond one a world

            def launch(lo, hi):
                wp.launch(kernels.fused_gradient, dim=hi - lo, inputs=[lo, *inputs, scratch, states], outputs=[out],
                          device=dev)

            self.last_gradient_threads = run_sliced(launch, n, self._threads(n, 16))
        self.last_gradient_bytes = _nbytes(weights_wp) + _bytes(arrays)
        self.last_gradient_per_step_bytes = _bytes(_struct_arrays(states)) + group_bytes
        worlds_of_design, offsets = self._worlds_of_designs(worlds.design_of_world, n_design)
        return RolloutResult(task=out.task.numpy().astype(np.float64), coll=out.coll.numpy().astype(np.float64),
                             grad_weights=self._policy_gradients([out.packed_world], worlds_of_design, offsets,
                                                                 n_design, grad_out, grad_column),
                             grad_morph=_sum_per_design(out.morph.numpy(), worlds_of_design, offsets, n_design))

    def _taped_value_and_grad(self, worlds: WorldBatch, grad_out, grad_column: int) -> RolloutResult:
        n, n_design = worlds.n_world, worlds.n_design
        threads = self._threads(n, 32)
        bounds = np.linspace(0, n, threads + 1).astype(int)
        sizes = [int(b - a) for a, b in zip(bounds[:-1], bounds[1:])]
        if self._gradient_policy is None or self._gradient_policy.packed.shape[0] != n_design:
            self._gradient_policy = self._policy(packed_policy_array(n_design, self.n_blocks, self.device))
            self._workspaces = []
        cache = self._workspaces
        if [ws.n for ws in cache] != sizes or any(ws.checkpoint_every != self.checkpoint_every for ws in cache):
            cache = self._workspaces = [_GradientWorkspace(self, size, self._gradient_policy) for size in sizes]
        self.pack(worlds, self._gradient_policy.packed)  # before the workspaces run (same stream on CUDA)
        starts = {int(a): ws for a, ws in zip(bounds[:-1], cache)}

        def work(lo, hi):
            ws = starts[lo]
            ws.load(worlds, lo, hi)
            ws.execute(self.use_graph)

        self.last_gradient_threads = run_sliced(work, n, threads)
        self.last_gradient_bytes = _bytes([self._gradient_policy.packed]) + sum(ws.allocated_bytes() for ws in cache)
        self.last_gradient_per_step_bytes = sum(ws.per_step_bytes() for ws in cache)
        worlds_of_design, offsets = self._worlds_of_designs(worlds.design_of_world, n_design)
        per_world_morph = np.concatenate([ws.morph.grad.numpy() for ws in cache])
        return RolloutResult(task=np.concatenate([ws.task.numpy() for ws in cache]).astype(np.float64),
                             coll=np.concatenate([ws.coll.numpy() for ws in cache]).astype(np.float64),
                             grad_weights=self._policy_gradients([ws.grad_params for ws in cache], worlds_of_design,
                                                                 offsets, n_design, grad_out, grad_column),
                             grad_morph=_sum_per_design(per_world_morph, worlds_of_design, offsets, n_design))

    def record(self, worlds: WorldBatch) -> RecordedRollout:
        """The rollout of every world on a tape with its trajectories, for losses of the user's
        own (diffcodesign.torch.rollout): one thread, the whole horizon on the tape (checkpointing
        does not apply), Warp's adjoints for the dynamics and costs as in the taped path."""
        n, n_design = worlds.n_world, worlds.n_design
        policy = self._policy(packed_policy_array(n_design, self.n_blocks, self.device))
        self.pack(worlds, policy.packed)
        ws = _GradientWorkspace(self, n, policy, whole_horizon=True)
        ws.load(worlds, 0, n)
        rec = ws.record()
        rec.design_of_world, rec.n_design = worlds.design_of_world, n_design
        return rec

    def design_gradients(self, rec: RecordedRollout) -> tuple[np.ndarray, np.ndarray]:
        """A recorded rollout's adjoints summed per design: (n_design, n_params) policy gradients
        (flat layout) and (n_design, MORPH_WIDTH) morphology-row gradients."""
        grad_params, grad_morph = rec.per_world_gradients()
        worlds_of_design, offsets = self._worlds_of_designs(rec.design_of_world, rec.n_design)
        return (self._policy_gradients([grad_params], worlds_of_design, offsets, rec.n_design),
                _sum_per_design(grad_morph, worlds_of_design, offsets, rec.n_design))

    @staticmethod
    def _worlds_of_designs(design_of_world: np.ndarray, n_design: int) -> tuple[np.ndarray, np.ndarray]:
        """The worlds of each design, ascending: worlds[offsets[d]:offsets[d + 1]] drive design d."""
        worlds = np.argsort(design_of_world, kind="stable").astype(np.int32)
        offsets = np.searchsorted(design_of_world[worlds], np.arange(n_design + 1)).astype(np.int32)
        return worlds, offsets

    def _policy_gradients(self, per_world: list, worlds: np.ndarray, offsets: np.ndarray, n_design: int,
                          grad_out: wp.array | None = None, grad_column: int = 0) -> np.ndarray | None:
        """The per-world packed parameter gradients (device arrays of consecutive world slices)
        summed over each design's worlds, flat layout: returned, or written into grad_out."""
        dev = self.device
        n_params = len(self._block_of)
        if dev.is_cuda:  # one slice: reduce on the device, copy n_design rows instead of nworld
            (grad_world,) = per_world
            out, column = (grad_out, grad_column) if grad_out is not None else (
                wp.empty((n_design, n_params), dtype=wp.float64, device=dev), 0)
            wp.launch(kernels.sum_world_gradients, dim=(n_params, n_design),
                      inputs=[column, wp.array(offsets, dtype=int, device=dev), wp.array(worlds, dtype=int, device=dev),
                              wp.array(self._block_of, dtype=int, device=dev),
                              wp.array(self._lane_of, dtype=int, device=dev), grad_world],
                      outputs=[out], device=dev)
            return None if grad_out is not None else out.numpy()
        packed = np.concatenate([g.numpy() for g in per_world])  # (nworld, blocks, PACKED_WIDTH)
        summed = _sum_per_design(packed[:, self._block_of, self._lane_of], worlds, offsets, n_design)
        if grad_out is None:
            return summed
        write_columns(summed, grad_out, grad_column)
        return None

    def pose_distance(self, morph_rows, q) -> np.ndarray:
        return capsule_distances(self.obstacles, morph_rows, q, self.device)


def _sum_per_design(per_world: np.ndarray, worlds: np.ndarray, offsets: np.ndarray, n_design: int) -> np.ndarray:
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
        wp.launch(kernels.write_columns, dim=values.shape, device=out.device, inputs=[
            column, wp.array(np.ascontiguousarray(values, np.float64), dtype=wp.float64, device=out.device)],
            outputs=[out])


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
