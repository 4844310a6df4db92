"""torch bridge: the differentiable rollout loss as a ``torch.autograd.Function``.

    from diffcodesign.torch import rollout_loss
    x = torch.tensor(obj.x0(0), requires_grad=True)
    loss = rollout_loss(obj, x)          # scalar for a 1-D x, (n,) for an (n, dim) x
    loss.backward()                      # x.grad = dL/dx through the whole Warp rollout

Forward runs ``objective.value_and_grad`` (one taped Warp rollout) and keeps the gradient
for backward, so the rollout is simulated once per forward/backward pair. Second-order
gradients are not supported.
"""

from __future__ import annotations

import numpy as np
import torch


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
