"""CUDA paths: the same results as the CPU reference paths (run where a GPU is present)."""

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
from diffcodesign.validation import EE_TOLERANCE, Q_TOLERANCE, random_morphologies, smooth_torques

pytestmark = pytest.mark.gpu


def _pair(condition="codesign", **kw):
    cpu = dcd.Objective(dcd.layout("e"), target=(0.1, 0.1), condition=condition, horizon=0.5, device="cpu", **kw)
    gpu = dcd.Objective(dcd.layout("e"), target=(0.1, 0.1), condition=condition, horizon=0.5, device="cuda", **kw)
    X = np.stack([cpu.x0(s) for s in range(64)])
    X[:, cpu.n_morph:] *= 3
    return cpu, gpu, X


@pytest.mark.parametrize("condition", ["codesign", "control"])
def test_cuda_fused_and_gradient_paths_match_cpu(condition):
    cpu, gpu, X = _pair(condition)
    np.testing.assert_allclose(gpu.evaluate(X), cpu.evaluate(X), rtol=1e-4, atol=1e-7)
    lc, gc = cpu.value_and_grad(X)
    lg, gg = gpu.value_and_grad(X)
    np.testing.assert_allclose(lg, lc, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(lg, gpu.evaluate(X), rtol=1e-5)
    scale = np.abs(gc).max(axis=1, keepdims=True)
    assert np.abs(gg - gc).max() <= 1e-3 * scale.max()


def test_cuda_graph_replay_is_repeatable():
    """Replays agree to float32 rounding (GPU atomics add in no fixed order), and see new inputs."""
    _, gpu, X = _pair()
    first = gpu.value_and_grad(X)
    second = gpu.value_and_grad(X + 0.0)
    third = gpu.value_and_grad(X * 1.01)
    np.testing.assert_allclose(second[0], first[0], rtol=1e-5)
    assert np.abs(second[1] - first[1]).max() <= 1e-5 * np.abs(first[1]).max()
    assert not np.allclose(first[0], third[0])


def test_cuda_simulator_matches_mujoco_and_mujoco_warp_on_gpu():
    morphs = random_morphologies(5, seed=0)
    tau = smooth_torques(morphs, 200, 0.01, seed=1)
    ours = dcd.simulate(morphs, tau, dt=0.01, device="cuda")
    ref = dcd.mjwarp_rollout(morphs, tau, dt=0.01, device="cuda")
    assert np.abs(ours.ee - ref["ee"]).max() <= EE_TOLERANCE
    assert np.abs(ours.q - ref["q"]).max() <= Q_TOLERANCE
    c = dcd.mujoco_rollout(morphs, tau, dt=0.01)
    assert np.abs(ours.ee - c["ee"]).max() <= EE_TOLERANCE


def test_cuda_is_available_here():
    assert wp.is_cuda_available()


def test_cuda_multi_target_gradients_summed_on_device_match_cpu():
    """k targets per design: CUDA sums the per-world gradients on the device (sum_world_gradients)."""
    targets = np.array([[(0.1, 0.1), (-0.12, 0.15), (0.05, -0.18)]])
    cpu = dcd.ProblemBatch(dcd.layout("b"), targets, "codesign", horizon=0.4, device="cpu")
    gpu = dcd.ProblemBatch(dcd.layout("b"), targets, "codesign", horizon=0.4, device="cuda")
    X = np.stack([cpu.x0(s) for s in range(16)])[None]
    X[..., cpu.n_morph:] *= 3
    lc, gc = cpu.value_and_grad(X)
    lg, gg = gpu.value_and_grad(X)
    np.testing.assert_allclose(lg, lc, rtol=1e-4, atol=1e-7)
    np.testing.assert_allclose(gpu.evaluate(X), cpu.evaluate(X), rtol=1e-4, atol=1e-7)
    assert np.abs(gg - gc).max() <= 1e-3 * np.abs(gc).max()


def test_cuda_ga_breeds_on_the_device_with_the_same_result():
    """A CUDA objective: device="auto" keeps the population on the GPU (evaluated in place);
    the run is bit-identical to breeding on the host."""
    import solvers

    scene = dcd.layout("b")
    batch = dcd.ProblemBatch(scene, dcd.target_grid(scene, spacing=0.1)[:5], "codesign", horizon=0.3, device="cuda")
    opt = solvers.GA.from_objective(batch, popsize=10)
    assert opt._device is not None and isinstance(opt.ask(), wp.array)
    on_device = solvers.minimize(batch, "ga", budget=4, seed=2, popsize=10, trust_region=0.005, random="host")
    on_host = solvers.minimize(batch, "ga", budget=4, seed=2, popsize=10, trust_region=0.005, device=None)
    np.testing.assert_array_equal(on_device.best_x, on_host.best_x)
    for a, b in zip(on_device.history, on_host.history):
        np.testing.assert_array_equal(a["mean_loss"], b["mean_loss"])


def test_cuda_fused_gradient_matches_the_taped_path_and_repeats_exactly():
    cpu, gpu, X = _pair()
    fused = gpu.value_and_grad(X)
    again = gpu.value_and_grad(X)
    np.testing.assert_array_equal(fused[1], again[1])  # no atomics in either kernel layout: exact
    gpu.batch.rollout.configure(gradient_path="taped")
    taped = gpu.value_and_grad(X)
    np.testing.assert_allclose(fused[0], taped[0], rtol=1e-5)
    assert np.abs(fused[1] - taped[1]).max() <= 2e-5 * np.abs(taped[1]).max()


@pytest.mark.parametrize("name, options", [("adam", {"starts": 3, "max_grad_norm": 0.05}),
                                           ("hybrid", {"popsize": 4, "select_every": 2, "trust_region": 0.004})])
def test_cuda_gradient_solvers_keep_the_population_on_the_gpu(name, options):
    import solvers

    batch = dcd.ProblemBatch(dcd.layout("b"), [[-0.15, 0.10], [0.12, 0.08]], "codesign", horizon=0.3, device="cuda")
    device = solvers.SOLVERS[name].from_objective(batch, seed=2, **options)  # device="auto": the GPU
    host = solvers.SOLVERS[name].from_objective(batch, seed=2, device=None, **options)
    assert isinstance(device.ask(), wp.array)
    for _ in range(4):
        X, Y = host.ask(), device.ask()
        np.testing.assert_allclose(Y.numpy(), X, rtol=1e-12, atol=1e-14)
        host.advance(X, *batch.value_and_grad(X))
        device.advance(Y, *batch.value_and_grad(Y))
    np.testing.assert_allclose(device.result()[1], host.result()[1], rtol=1e-9)


@pytest.mark.parametrize("condition, protocol", [("codesign", "equal-width"), ("control", "equal-width"),
                                                 ("codesign", "equal-params")])
def test_cuda_lanes_rollout_matches_the_thread_rollout(condition, protocol):
    """The lanes forward (kernels/lanes.py) against the one-thread-per-world reference on the same
    device, at the full 2 s horizon. Measured on an H100: 99.3-99.7 % of the worlds' losses within
    1e-5 relative, the worst seen 3e-4, and the metrics within 1e-3 but one final error of 612 at
    1.009e-3 (the compilers fuse different products into FMAs, and the closed loop amplifies that
    over 200 steps); on Warp's CPU device the two are bit-identical."""
    scene = dcd.layout("e")
    targets = dcd.target_grid(scene, spacing=0.05)
    lanes, thread = (dcd.ProblemBatch(scene, targets, condition, protocol=protocol, device="cuda", forward_kernel=k,
                                      contact="none") for k in ("lanes", "thread"))
    assert lanes.rollout.options.forward_kernel == "lanes"
    rng = np.random.default_rng(3)
    X = rng.normal(0.0, 0.7, (len(targets), 9, thread.dim))  # odd worlds: a half-padded last block
    if thread.n_morph:
        X[..., :2] = rng.uniform(0.08, 0.25, X.shape[:2] + (2,))
    got, ref = lanes.evaluate(X), thread.evaluate(X)
    relative = np.abs(got - ref) / np.abs(ref)
    assert relative.max() <= 1e-3 and np.mean(relative <= 1e-5) >= 0.98
    ref_m, got_m = thread.metrics(X), lanes.metrics(X)
    for key in ("trajectory_error", "final_error", "collision"):  # one world of 612 measured at 1.009e-3
        close = np.isclose(got_m[key], ref_m[key], rtol=1e-3, atol=1e-7)
        assert np.mean(close) >= 0.99 and np.allclose(got_m[key], ref_m[key], rtol=1e-2, atol=1e-6), key
    for key in ("contact_steps", "success"):  # counts and thresholds: a rare near-tie may flip
        assert np.mean(got_m[key] != ref_m[key]) <= 0.02, key


@pytest.mark.parametrize("condition", ["codesign", "control"])
def test_cuda_lanes_rollout_matches_the_thread_rollout_in_contact(condition):
    """As above with MuJoCo's contacts: stiff contact amplifies the FMA differences further; on an
    H200 the worst loss was 2.4e-3 to 5.5e-3 relative (bit-identical on Warp's CPU device)."""
    scene = dcd.layout("e")
    targets = dcd.target_grid(scene, spacing=0.05)
    lanes, thread = (dcd.ProblemBatch(scene, targets, condition, device="cuda", forward_kernel=k) for k in
                     ("lanes", "thread"))
    rng = np.random.default_rng(3)
    X = rng.normal(0.0, 0.7, (len(targets), 9, thread.dim))
    if thread.n_morph:
        X[..., :2] = rng.uniform(0.08, 0.25, X.shape[:2] + (2,))
    assert thread.metrics(X)["contact_steps"].sum() > 0
    relative = np.abs(lanes.evaluate(X) - thread.evaluate(X)) / np.abs(thread.evaluate(X))
    assert relative.max() <= 2e-2 and np.median(relative) <= 1e-6, (relative.max(), np.median(relative))


@pytest.mark.parametrize("kernel", ["thread", "lanes"])
def test_cuda_loss_alone_keeps_the_bits_of_the_full_rollout(kernel):
    """metrics=False (the solvers' evaluations) drops the distances and nothing else: task,
    C_coll and the final error are the full rollout's bits on CUDA too, where the loss alone runs
    a kernel of its own (compiled without the distance search)."""
    scene = dcd.layout("e")
    batch = dcd.ProblemBatch(scene, dcd.target_grid(scene, spacing=0.05), "codesign", device="cuda",
                             forward_kernel=kernel)
    X = np.random.default_rng(5).normal(0.0, 0.7, (len(batch.targets), 9, batch.dim))
    X[..., :2] = 0.15
    worlds, _ = batch.world_batch(batch.check_designs(X))
    full, loss_only = batch.rollout.evaluate(worlds), batch.rollout.evaluate(worlds, metrics=False)
    assert (full.contact_steps > 0).any()
    for key in ("task", "coll", "final_error"):
        np.testing.assert_array_equal(getattr(loss_only, key), getattr(full, key), err_msg=key)


@pytest.mark.parametrize("name", ["ga", "cmaes"])
def test_cuda_device_random_solvers_stay_on_the_gpu_and_repeat_exactly(name):
    """On a CUDA objective the GA (random="device") and the batched CMA-ES (its device engine)
    draw their numbers on the GPU: the same seed gives the same run there."""
    import solvers

    scene = dcd.layout("b")
    batch = dcd.ProblemBatch(scene, dcd.target_grid(scene, spacing=0.1)[:5], "codesign", horizon=0.3, device="cuda")
    opt = solvers.SOLVERS[name].from_objective(batch, popsize=10)
    assert opt._device is not None and isinstance(opt.ask(), wp.array)
    if name == "ga":
        assert opt.random == "device"
    runs = [solvers.minimize(batch, name, budget=6, seed=3, popsize=10) for _ in range(2)]
    np.testing.assert_array_equal(runs[0].best_x, runs[1].best_x)
    np.testing.assert_array_equal(runs[0].best_loss, runs[1].best_loss)
    assert runs[0].best_loss.mean() <= runs[0].history[0]["best_loss"].mean()


def test_cuda_lanes_gradient_matches_the_thread_gradient():
    """The lanes gradient on CUDA against fused_gradient on the same device at the full horizon
    (bit-identical on Warp's CPU device; on CUDA float32 contraction differs: loosely bounded)."""
    scene = dcd.layout("e")
    targets = dcd.target_grid(scene, spacing=0.05)
    thread, lanes = (dcd.ProblemBatch(scene, targets, "codesign", device="cuda", checkpoint_every=32, gradient_kernel=k)
                     for k in ("thread", "lanes"))
    rng = np.random.default_rng(4)
    X = rng.normal(0.0, 0.5, (len(targets), 3, thread.dim))
    X[..., :2] = rng.uniform(0.08, 0.25, X.shape[:2] + (2,))
    loss_ref, grad_ref = thread.value_and_grad(X)
    loss, grad = lanes.value_and_grad(X)
    relative = np.abs(loss - loss_ref) / np.abs(loss_ref)
    assert relative.max() <= 1e-3 and np.mean(relative <= 1e-5) >= 0.98
    rows = np.abs(grad - grad_ref).max(axis=-1) / np.abs(grad_ref).max(axis=-1)
    assert np.mean(rows <= 1e-4) >= 0.9  # measured on an H100: 94 % of the 204 rows
