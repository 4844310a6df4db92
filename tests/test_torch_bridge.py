"""The torch bridge: gradients against central differences, and training with torch.optim."""

import numpy as np
import torch

import diffcodesign as dcd
from diffcodesign.torch import rollout_loss
from gradcheck import relative_error, richardson_directional


def test_torch_gradients_match_finite_differences():
    obj = dcd.Objective(dcd.layout("a"), target=(0.15, 0.12), condition="codesign", horizon=0.4)
    X = np.stack([obj.x0(s) for s in range(3)])
    X[:, 2:] *= 3
    x = torch.tensor(X, dtype=torch.float64, requires_grad=True)
    loss = rollout_loss(obj, x)
    weights = torch.tensor([1.0, -0.5, 2.0], dtype=torch.float64)
    (weights * loss).sum().backward()
    rng = np.random.default_rng(0)
    for _ in range(2):
        D = rng.standard_normal(X.shape) * obj.scale
        numeric = richardson_directional(obj.evaluate, X, D, h=1e-2)
        analytic = (x.grad.numpy() * D).sum(1) / weights.numpy()
        # tolerance: float32 rollout, Richardson central differences (docs/objective.md)
        assert relative_error(analytic, numeric, floor=1e-4).max() <= 1e-2


def test_scalar_form_and_training_with_torch_optim():
    obj = dcd.Objective(dcd.layout("a"), target=(0.15, 0.12), condition="codesign", horizon=0.5)
    x = torch.tensor(obj.x0(0), requires_grad=True)
    opt = torch.optim.Adam([x], lr=0.02)
    first = None
    for _ in range(25):
        opt.zero_grad()
        loss = rollout_loss(obj, x)
        assert loss.dim() == 0
        loss.backward()
        opt.step()
        with torch.no_grad():
            x[:2] = torch.as_tensor(obj.project(x.detach().numpy())[:2])
        first = float(loss.detach()) if first is None else first
    assert float(rollout_loss(obj, x).detach()) < 0.7 * first
