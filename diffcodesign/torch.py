"""torch bridge: differentiable open-loop rollouts and the rollout loss as ``torch.autograd.Function``s.

    from diffcodesign.torch import simulate
    L = torch.tensor([[0.15, 0.12]], dtype=torch.float64, requires_grad=True)
    tau = torch.zeros(1, 200, 2, dtype=torch.float64, requires_grad=True)
    traj = simulate(L, tau)              # traj.q, traj.qd, traj.ee, traj.elbow: (N, T+1, 2)
    traj.ee[:, -1].square().sum().backward()   # L.grad, tau.grad through the Warp rollout

``simulate`` runs the Warp ``step`` kernels on a ``wp.Tape`` over the tensors' own memory
(``wp.from_torch``: no host copies, CPU or CUDA), in float32, or in float64 when the inputs are
float64 (the kernels are compiled for both). Its backward is Warp's adjoint of the same kernels
(with contacts, ``contact="mujoco"`` and a ``scene``, the contact step's own adjoint).

    from diffcodesign.torch import rollout_loss
    x = torch.tensor(obj.x0(0), requires_grad=True)
    loss = rollout_loss(obj, x)          # scalar for a 1-D x, (n,) for an (n, dim) x
    loss.backward()                      # x.grad = dL/dx through the whole Warp rollout

Forward runs ``objective.value_and_grad`` (one taped Warp rollout) and keeps the gradient
for backward, so the rollout is simulated once per forward/backward pair. Second-order
gradients are not supported.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import warp as wp

from .checks import check_dt, integrator_id
from .contact import ContactModel, check_contact, check_contact_scene, checked_contact_model
from .differentiable import launch_open_loop, record_closed_loop
from .morphology import DEFAULT_Q0, Morphology
from .rows import COL_DAMP1, COL_DAMP2, COL_L1, COL_L2, MORPH_WIDTH


@dataclasses.dataclass(frozen=True)
class TorchTrajectory:
    """Differentiable trajectories, every tensor (N, T+1, 2) in the inputs' dtype and device."""

    q: torch.Tensor  # joint angles, rad
    qd: torch.Tensor  # joint velocities, rad/s
    ee: torch.Tensor  # end effector, m
    elbow: torch.Tensor  # end of link 1, m


_VECTOR = {torch.float32: wp.vec2, torch.float64: wp.vec2d}
_SCALAR = {torch.float32: wp.float32, torch.float64: wp.float64}


def _warp(t: torch.Tensor, vector: bool, grad: torch.Tensor | None = None) -> wp.array:
    """A Warp view of a contiguous tensor (and of its gradient buffer): no copy."""
    dtype = _VECTOR[t.dtype] if vector else _SCALAR[t.dtype]
    g = None if grad is None else wp.from_torch(grad, dtype=dtype)
    return wp.from_torch(t, dtype=dtype, requires_grad=grad is not None, grad=g)


class _OpenLoop(torch.autograd.Function):
    @staticmethod
    def forward(ctx, rows, tau, q0, qd0, dt: float, integrator: str, scene, contact: str, contact_model):
        n, horizon = tau.shape[0], tau.shape[1]
        wp.init()  # (idempotent) the runtime must exist before torch memory is mapped
        zeros = torch.zeros_like
        tau_tm = tau.detach().transpose(0, 1).contiguous()  # (T, N, 2), time-major as the kernels read
        q = torch.empty((horizon + 1, n, 2), dtype=tau.dtype, device=tau.device)
        qd = torch.empty_like(q)
        q[0], qd[0] = q0.detach(), qd0.detach()
        elbow, ee = torch.empty_like(q), torch.empty_like(q)
        grads = {name: zeros(a) for name, a in (("rows", rows), ("tau", tau_tm), ("q", q), ("qd", qd),
                                                 ("elbow", elbow), ("ee", ee))}
        arrays = {"rows": _warp(rows.detach().contiguous(), False, grads["rows"]),
                  "tau": _warp(tau_tm, True, grads["tau"]), "q": _warp(q, True, grads["q"]),
                  "qd": _warp(qd, True, grads["qd"]), "elbow": _warp(elbow, True, grads["elbow"]),
                  "ee": _warp(ee, True, grads["ee"])}
        tape = wp.Tape()
        with tape:
            launch_open_loop(arrays["rows"], arrays["tau"], arrays["q"], arrays["qd"], arrays["elbow"], arrays["ee"],
                             dt, integrator, scene=scene, contact=contact, contact_model=contact_model)
        ctx.tape, ctx.arrays, ctx.grads = tape, arrays, grads
        world_major = lambda a: a.transpose(0, 1)  # noqa: E731
        return world_major(q), world_major(qd), world_major(elbow), world_major(ee)

    @staticmethod
    def backward(ctx, g_q, g_qd, g_elbow, g_ee):
        grads = ctx.grads
        ctx.tape.zero()  # every adjoint buffer (they are the tensors in grads): a backward may repeat
        for name, g in (("q", g_q), ("qd", g_qd), ("elbow", g_elbow), ("ee", g_ee)):
            if g is not None:
                grads[name] += g.transpose(0, 1)
        ctx.tape.backward()
        return (grads["rows"].clone(), grads["tau"].transpose(0, 1).clone(), grads["q"][0].clone(),
                grads["qd"][0].clone(), None, None, None, None, None)


def _as_rows(name: str, value, n: int, like: torch.Tensor) -> torch.Tensor:
    """A (2,) or (N, 2) input as an (N, 2) tensor of the batch's dtype and device."""
    t = torch.as_tensor(value, dtype=like.dtype, device=like.device)
    if t.shape == (2,):
        t = t.expand(n, 2)
    if t.shape != (n, 2):
        raise ValueError(f"{name} has shape {tuple(t.shape)}; expected (2,) or ({n}, 2)")
    if not torch.isfinite(t.detach()).all():
        raise ValueError(f"{name} contains NaN or inf")
    return t


def simulate(link_lengths, torques, q0=None, qd0=None, dt: float = 0.01, integrator: str = "euler", damping=None,
             morphology: Morphology | None = None, scene=None, contact: str = "none",
             contact_model: ContactModel | None = None) -> TorchTrajectory:
    """Open-loop rollouts, differentiable with respect to every tensor argument.

    link_lengths (N, 2) m; torques (N, T, 2) N m (clamped to the limits, as MuJoCo clamps ctrl);
    q0, qd0 (2,) or (N, 2) (default: the documented start pose, at rest); damping (2,) or (N, 2)
    N m s/rad (default: the morphology's). The other physical parameters come from
    `morphology` (default the baseline). float64 inputs run the float64 kernels; the result
    lives on the torques' device. contact="mujoco": the links collide with the obstacles of
    `scene` through MuJoCo's soft contacts (contact_model, default ContactModel()), as
    ``diffcodesign.simulate``; the default "none" has no obstacles.
    """
    if not isinstance(torques, torch.Tensor):
        raise ValueError(f"torques must be a torch.Tensor, got {type(torques).__name__}")
    if torques.dim() != 3 or torques.shape[2] != 2 or torques.shape[1] < 1:
        raise ValueError(f"torques has shape {tuple(torques.shape)}; expected (N, T, 2) with T >= 1")
    floats = [a for a in (link_lengths, torques, q0, qd0, damping) if isinstance(a, torch.Tensor)]
    dtype = torch.float64 if any(a.dtype == torch.float64 for a in floats) else torch.float32
    tau = torques.to(dtype)
    if not torch.isfinite(tau.detach()).all():
        raise ValueError("torques contain NaN or inf; every entry must be finite")
    n = tau.shape[0]
    lengths = _as_rows("link_lengths", link_lengths, n, tau)
    if (lengths.detach() <= 0).any():
        raise ValueError(f"link_lengths must be > 0 m, got min {float(lengths.detach().min())}")
    base = torch.as_tensor((morphology or Morphology()).to_row(), dtype=dtype, device=tau.device)
    rows = base.expand(n, MORPH_WIDTH).clone()
    rows[:, COL_L1:COL_L2 + 1] = lengths
    if damping is not None:
        d = _as_rows("damping", damping, n, tau)
        if (d.detach() < 0).any():
            raise ValueError("damping must be >= 0")
        rows[:, COL_DAMP1:COL_DAMP2 + 1] = d
    start = _as_rows("q0", DEFAULT_Q0 if q0 is None else q0, n, tau)
    start_velocity = _as_rows("qd0", (0.0, 0.0) if qd0 is None else qd0, n, tau)
    integrator_id(integrator)  # a ValueError naming it, before anything runs
    if check_contact(contact) == "mujoco":
        check_contact_scene(scene)
        checked_contact_model(contact_model)
    q, qd, elbow, ee = _OpenLoop.apply(rows, tau, start, start_velocity, check_dt(dt), integrator, scene, contact,
                                       contact_model)
    return TorchTrajectory(q=q, qd=qd, ee=ee, elbow=elbow)


class RolloutLoss(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, objective):
        rows = x.detach().cpu().double().numpy()
        loss, grad = objective.value_and_grad(np.atleast_2d(rows))
        ctx.save_for_backward(torch.as_tensor(grad, dtype=x.dtype, device=x.device).reshape(x.shape))
        out = torch.as_tensor(loss, dtype=x.dtype, device=x.device)
        return out.reshape(()) if x.dim() == 1 else out

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (grad,) = ctx.saved_tensors
        scale = grad_out if grad_out.dim() == 0 else grad_out[:, None]
        return scale * grad, None


def rollout_loss(objective, x: torch.Tensor) -> torch.Tensor:
    """Loss of design row(s) x under a diffcodesign Objective, differentiable w.r.t. x."""
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"x must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() not in (1, 2) or x.shape[-1] != objective.dim:
        raise ValueError(f"x has shape {tuple(x.shape)}; expected ({objective.dim},) or (n, {objective.dim})")
    return RolloutLoss.apply(x, objective)


# ---- closed loop: trajectories of design rows under a problem ---------------------------------
@dataclasses.dataclass(frozen=True)
class ClosedLoopTrajectories:
    """Differentiable closed-loop trajectories of design rows x (...,  dim) under a problem with
    k targets per design: ee, elbow, q, qd (..., k, T+1, 2), torques (..., k, T, 2), penalty
    (..., k, T+1) (the collision integrand of every pose, m^2; C_coll = dt x its sum), and the
    targets (..., k, 2) and dt, for losses of the user's own."""

    ee: torch.Tensor
    elbow: torch.Tensor
    q: torch.Tensor
    qd: torch.Tensor
    torques: torch.Tensor
    penalty: torch.Tensor
    targets: torch.Tensor
    dt: float


_OUTPUTS = ("ee", "elbow", "q", "qd", "tau", "penalty")


class _ClosedLoop(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, batch):
        shape = x.shape
        X = x.detach().to("cpu", torch.float64).numpy().reshape(batch.n_problems, -1, batch.dim)
        rec = record_closed_loop(batch, X)
        k = batch.targets_per_problem
        arrays = rec.arrays()
        outs = []
        for name in _OUTPUTS:
            a = arrays[name].numpy()  # (T(+1), nworld[, 2]) time-major
            a = np.moveaxis(a, 0, 1).reshape(*shape[:-1], k, *a.shape[:1], *a.shape[2:])
            outs.append(torch.as_tensor(a, dtype=torch.float32, device=x.device))  # the dtype it ran in
        ctx.rec, ctx.shape, ctx.dtype, ctx.device = rec, shape, x.dtype, x.device
        return tuple(outs)

    @staticmethod
    def backward(ctx, *grads):
        rec = ctx.rec
        seeds = {}
        for name, g in zip(_OUTPUTS, grads):
            if g is not None:
                g = g.detach().to("cpu", torch.float64).numpy()
                g = g.reshape(-1, *g.shape[-1 if name == "penalty" else -2:])  # (nworld, T(+1)[, 2])
                seeds[name] = np.moveaxis(g, 1, 0)
        rec.backward(seeds)
        grad = rec.design_gradient()
        return torch.as_tensor(grad.reshape(ctx.shape), dtype=ctx.dtype, device=ctx.device), None


def rollout(x: torch.Tensor, problem) -> ClosedLoopTrajectories:
    """The closed-loop rollout of design rows x under an Objective ((n, dim) or (dim,)) or a
    ProblemBatch ((P, n, dim)), differentiable with respect to x (weights and link lengths).

    The rollout runs on the problem's device in float32 with its trajectories kept on a Warp
    tape (Warp's adjoints of the dynamics and costs, the MLP's by hand: the taped reference
    path; with contacts the contact step's own adjoint), so memory grows with T; gradients are
    those of the design at its projected morphology, like ``value_and_grad``.

    The trajectories are float32 tensors whatever x's dtype, since that is the precision they
    were computed in (a float64 x gets its gradient in float64, accumulated from float32
    adjoints). For a float64 finite-difference check use ``diffcodesign.gradcheck``, whose
    reference is a float64 rollout, or ``simulate`` (open loop) with float64 inputs.
    """
    batch = getattr(problem, "batch", problem)
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"x must be a torch.Tensor, got {type(x).__name__}")
    if x.shape[-1] != batch.dim or (problem is not batch and x.dim() not in (1, 2)) or \
            (problem is batch and (x.dim() != 3 or x.shape[0] != batch.n_problems)):
        expected = f"({batch.n_problems}, n, {batch.dim})" if problem is batch else f"(n, {batch.dim}) or ({batch.dim},)"
        raise ValueError(f"x has shape {tuple(x.shape)}; expected {expected}")
    ee, elbow, q, qd, tau, penalty = _ClosedLoop.apply(x, batch)
    targets = torch.as_tensor(batch.targets, dtype=torch.float32, device=x.device)  # (P, k, 2)
    lead = x.shape[:-1]
    targets = targets.reshape(batch.n_problems, *([1] * (len(lead) - 1)), *targets.shape[1:]).expand(
        *lead, *targets.shape[1:]) if problem is batch else targets[0].expand(*lead, *targets.shape[1:])
    return ClosedLoopTrajectories(ee=ee, elbow=elbow, q=q, qd=qd, torques=tau, penalty=penalty, targets=targets,
                                  dt=batch.dt)
