"""diffcodesign.torch.rollout: closed-loop trajectories differentiable from torch. A user loss
written from the trajectories reproduces the objective's loss and gradient (2 s, obstacles,
several targets); a loss of the user's own (energy, smoothness) matches central differences."""

import numpy as np
import pytest
import torch

import diffcodesign as dcd
from diffcodesign.torch import rollout


def _objective_loss(tr, lambda_coll):
    task = ((tr.ee[..., 1:, :] - tr.targets[..., None, :]) ** 2).sum(-1).mean(-1)  # (..., k)
    return (task + lambda_coll * tr.dt * tr.penalty.sum(-1)).mean(-1)


@pytest.mark.parametrize("condition", ["codesign", "control"])
def test_the_objective_rewritten_from_trajectories_gives_its_loss_and_gradient(condition):
    obj = dcd.Objective(dcd.layout("e"), target=(0.1, 0.1), condition=condition)
    X = np.stack([obj.x0(s) for s in range(3)])
    X[:, obj.n_morph:] *= 3
    x = torch.tensor(X, requires_grad=True)
    tr = rollout(x, obj)
    assert tr.ee.shape == (3, 1, 201, 2) and tr.torques.shape == (3, 1, 200, 2) and tr.penalty.shape == (3, 1, 201)
    assert (tr.penalty > 0).any()  # the collision term is exercised
    loss = _objective_loss(tr, obj.lambda_coll)
    np.testing.assert_allclose(loss.detach().numpy(), obj.evaluate(X), rtol=1e-5)
    loss.sum().backward()
    _, grad = obj.value_and_grad(X)
    assert np.abs(x.grad.numpy() - grad).max() <= 1e-5 * np.abs(grad).max()


def test_a_batch_with_several_targets_per_design():
    targets = np.array([[(0.1, 0.1), (-0.12, 0.15)], [(0.05, 0.2), (0.15, -0.05)]])
    batch = dcd.ProblemBatch(dcd.layout("b"), targets, "codesign", horizon=0.5)
    X = np.stack([np.stack([batch.x0(s) for s in range(2)]) for _ in range(2)])
    x = torch.tensor(X, requires_grad=True)
    tr = rollout(x, batch)
    assert tr.ee.shape == (2, 2, 2, 51, 2) and tr.targets.shape == (2, 2, 2, 2)
    loss = _objective_loss(tr, batch.lambda_coll)
    np.testing.assert_allclose(loss.detach().numpy(), batch.evaluate(X), rtol=1e-5)
    loss.sum().backward()
    _, grad = batch.value_and_grad(X)
    assert np.abs(x.grad.numpy() - grad).max() <= 1e-5 * np.abs(grad).max()


def test_a_loss_of_the_users_own_matches_central_differences():
    obj = dcd.Objective(dcd.layout("b"), target=(-0.15, 0.10), condition="codesign", horizon=0.5)
    X = np.stack([obj.x0(s) for s in range(2)])
    X[:, 2:] *= 3

    def user_loss(x):
        tr = rollout(x, obj)
        energy = (tr.torques ** 2).sum((-1, -2)).mean(-1)
        smooth = ((tr.torques[..., 1:, :] - tr.torques[..., :-1, :]) ** 2).sum((-1, -2)).mean(-1)
        final = ((tr.ee[..., -1, :] - tr.targets) ** 2).sum(-1).mean(-1)
        return (energy + 10 * smooth + final).sum()

    x = torch.tensor(X, requires_grad=True)
    user_loss(x).backward()
    rng = np.random.default_rng(0)
    for cols, h in ((slice(0, 2), 1e-3), (slice(2, None), 1e-2)):  # link lengths; weights (float32 FD steps)
        d = np.zeros_like(X)
        d[:, cols] = rng.normal(size=d[:, cols].shape) * (obj.scale[cols] if cols.start else 1.0)
        with torch.no_grad():
            fd = (user_loss(torch.tensor(X + h * d)) - user_loss(torch.tensor(X - h * d))) / (2 * h)
        assert float((x.grad.numpy() * d).sum()) == pytest.approx(float(fd), rel=2e-2)


def test_trajectories_carry_the_dtype_they_were_computed_in():
    obj = dcd.Objective(dcd.layout("b"), target=(0.15, 0.12), condition="control", horizon=0.2)
    x = torch.tensor(obj.x0(0)[None], dtype=torch.float64, requires_grad=True)
    traj = rollout(x, obj)
    assert traj.ee.dtype == traj.q.dtype == traj.penalty.dtype == torch.float32  # float32 kernels
    (traj.ee[..., -1, :] - traj.targets).square().sum().backward()
    assert x.grad.dtype == torch.float64 and torch.isfinite(x.grad).all()


def test_bad_shapes_are_refused():
    obj = dcd.Objective(dcd.layout("a"), target=(0.1, 0.12), horizon=0.1)
    with pytest.raises(ValueError, match="x has shape"):
        rollout(torch.zeros(2, 5), obj)
    with pytest.raises(ValueError, match="torch.Tensor"):
        rollout(np.zeros((2, obj.dim)), obj)
