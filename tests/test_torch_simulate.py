"""diffcodesign.torch.simulate: differentiable open-loop rollouts from torch, checked by
torch.autograd.gradcheck in float64 (every input, both integrators) and by central differences
at the default 2 s horizon; float32 equals dcd.simulate bit for bit."""

import numpy as np
import pytest
import torch

import diffcodesign as dcd
from diffcodesign.torch import simulate

F64 = torch.float64


def _inputs(n=2, horizon=15, seed=0):
    g = torch.Generator().manual_seed(seed)
    lengths = torch.tensor([[0.15, 0.12], [0.2, 0.1]][:n], dtype=F64, requires_grad=True)
    tau = (0.05 * torch.randn(n, horizon, 2, generator=g, dtype=F64)).requires_grad_()
    q0 = torch.tensor([-0.7, 1.5], dtype=F64, requires_grad=True)
    qd0 = torch.tensor([[0.1, -0.2], [0.0, 0.3]][:n], dtype=F64, requires_grad=True)
    damping = torch.tensor([0.02, 0.03], dtype=F64, requires_grad=True)
    return lengths, tau, q0, qd0, damping


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_gradcheck_every_input_in_float64(integrator):
    def outputs(*args):
        traj = simulate(*args[:4], integrator=integrator, damping=args[4])
        return traj.q, traj.qd, traj.ee, traj.elbow

    assert torch.autograd.gradcheck(outputs, _inputs(), eps=1e-6, atol=1e-7, rtol=1e-5)


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_gradients_at_the_default_horizon_match_central_differences(integrator):
    lengths, tau, q0, qd0, damping = _inputs(n=2, horizon=200, seed=1)
    target = torch.tensor([0.1, 0.15], dtype=F64)

    def loss(L, t, d):
        traj = simulate(L, t, q0.detach(), qd0.detach(), integrator=integrator, damping=d)
        return ((traj.ee - target) ** 2).sum(-1).mean() + 0.1 * (traj.qd[:, -1] ** 2).sum()

    value = loss(lengths, tau, damping)
    value.backward()
    g = torch.Generator().manual_seed(2)
    for param, grad in ((lengths, lengths.grad), (tau, tau.grad), (damping, damping.grad)):
        direction = torch.randn(param.shape, generator=g, dtype=F64)
        h = 1e-6
        with torch.no_grad():
            args = {id(lengths): lengths, id(tau): tau, id(damping): damping}
            plus = [a + h * direction if a is param else a for a in args.values()]
            minus = [a - h * direction if a is param else a for a in args.values()]
            fd = (loss(*plus) - loss(*minus)) / (2 * h)
        assert float((grad * direction).sum()) == pytest.approx(float(fd), rel=1e-6, abs=1e-12)


def test_float32_equals_the_numpy_simulate_and_float64_agrees():
    lengths, tau, *_ = _inputs(horizon=200)
    morphs = [dcd.Morphology(link_lengths=tuple(row)) for row in lengths.detach().numpy()]
    ref = dcd.simulate(morphs, tau.detach().numpy())
    ours32 = simulate(lengths.detach().float(), tau.detach().float())
    assert ours32.ee.dtype == torch.float32 and ours32.ee.shape == (2, 201, 2)
    np.testing.assert_array_equal(ours32.ee.numpy(), ref.ee.astype(np.float32))
    np.testing.assert_array_equal(ours32.q.numpy(), ref.q.astype(np.float32))
    ours64 = simulate(lengths.detach(), tau.detach())
    assert ours64.q.dtype == F64
    np.testing.assert_allclose(ours64.ee.numpy(), ref.ee, atol=1e-6)


@pytest.mark.parametrize("kwargs, fragment", [
    ({"torques": torch.zeros(2, 5)}, "torques has shape"),
    ({"torques": torch.full((2, 5, 2), float("nan"))}, "NaN"),
    ({"link_lengths": torch.tensor([[0.1, -0.1], [0.1, 0.1]])}, "link_lengths must be > 0"),
    ({"link_lengths": torch.ones(3, 2) * 0.1}, r"link_lengths has shape \(3, 2\)"),
    ({"q0": torch.zeros(3)}, "q0 has shape"),
    ({"damping": torch.tensor([-0.1, 0.1])}, "damping must be >= 0"),
    ({"integrator": "leapfrog"}, "integrator="),
    ({"dt": 0.5}, "dt="),
])
def test_bad_input_names_the_argument(kwargs, fragment):
    args = {"link_lengths": torch.full((2, 2), 0.12), "torques": torch.zeros(2, 5, 2), **kwargs}
    with pytest.raises(ValueError, match=fragment):
        simulate(**args)


@pytest.mark.gpu
def test_cuda_tensors_stay_on_the_gpu_and_match_the_cpu():
    lengths, tau, q0, qd0, damping = _inputs(horizon=50)
    cpu = simulate(lengths, tau, q0, qd0, damping=damping)
    cuda_args = [a.detach().cuda().requires_grad_() for a in (lengths, tau, q0, qd0, damping)]
    gpu = simulate(*cuda_args[:4], damping=cuda_args[4])
    assert gpu.ee.is_cuda
    np.testing.assert_allclose(gpu.ee.detach().cpu().numpy(), cpu.ee.detach().numpy(), atol=1e-12)
    gpu.ee.sum().backward()
    cpu.ee.sum().backward()
    np.testing.assert_allclose(cuda_args[0].grad.cpu().numpy(), lengths.grad.numpy(), rtol=1e-9)
