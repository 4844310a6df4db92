"""The lanes rollout (kernels/lanes.py, 32 threads per world) gives the one-thread-per-world
fused_rollout's results, run here on Warp's CPU device (cooperative CPU blocks); the CUDA twin is
in test_gpu.py.

Tolerance: float32 reduction order. Each hidden unit is summed in the reference's order. The
torque's products may round differently where a compiler fuses them into FMAs, and the
penalty's terms are summed over the lanes. That is rtol 1e-5 on losses and metrics and 1e-5 m
on trajectories. On the CPU only C_coll differs, by ~1e-10; the minimum distance and the
contact steps are identical.
"""

import types

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign.engine.layout import THREAD_KERNEL_THREADS_PER_SM, kernel_layout

# (condition, protocol): 9 and 7 inputs, hidden width 32 and 31 (a lane idle)
POLICIES = [("codesign", "equal-width"), ("control", "equal-width"), ("codesign", "equal-params")]
RTOL = 1e-5


def _pair(condition, protocol, layout="e", n_targets=5):
    scene = dcd.layout(layout)
    targets = dcd.target_grid(scene, spacing=0.1)[:n_targets]
    thread, lanes = (dcd.ProblemBatch(scene, targets, condition, protocol=protocol, device="cpu", forward_kernel=k)
                     for k in ("thread", "lanes"))
    rng = np.random.default_rng(7)
    X = rng.normal(0.0, 0.7, (len(targets), 5, thread.dim))  # 25 worlds: at 2 a block the last is half padding
    if thread.n_morph:
        X[..., :2] = rng.uniform(0.08, 0.25, X.shape[:2] + (2,))
    return thread, lanes, X


@pytest.mark.parametrize("condition, protocol", POLICIES)
def test_lanes_rollout_gives_the_thread_rollout_losses_and_metrics(condition, protocol):
    thread, lanes, X = _pair(condition, protocol)
    assert lanes.rollout.options.forward_kernel == "lanes" and thread.rollout.options.forward_kernel == "thread"
    ref, got = thread.evaluate(X), lanes.evaluate(X)
    assert np.isfinite(ref).all()
    np.testing.assert_allclose(got, ref, rtol=RTOL)
    ref_m, got_m = thread.metrics(X), lanes.metrics(X)
    assert (ref_m["contact_steps"] > 0).any()  # layout e: the collision branch is exercised
    for key in ref_m:
        np.testing.assert_allclose(np.asarray(got_m[key], float), np.asarray(ref_m[key], float), rtol=RTOL,
                                   atol=1e-9, err_msg=key)


@pytest.mark.parametrize("kernel", ["thread", "lanes"])
def test_a_loss_alone_skips_the_distances_and_keeps_every_bit(kernel):
    # a loss alone runs its own kernel, compiled without the distance search (fused_rollout_loss,
    # lanes.rollout_kernel(w, loss_only=True)); layout e, where the arm touches obstacles: the
    # skipped distances would have counted contacts
    thread, lanes, X = _pair("codesign", "equal-width")
    batch = thread if kernel == "thread" else lanes
    worlds, _ = batch.world_batch(batch.check_designs(X))
    full = batch.rollout.evaluate(worlds)
    loss_only = batch.rollout.evaluate(worlds, metrics=False)
    assert (full.contact_steps > 0).any()
    for key in ("task", "coll", "final_error"):
        np.testing.assert_array_equal(getattr(loss_only, key), getattr(full, key), err_msg=key)
    assert loss_only.min_distance is None and loss_only.contact_steps is None
    # the solvers' evaluate is that loss alone, the metrics' loss the full rollout's: the same numbers
    np.testing.assert_array_equal(batch.evaluate(X), batch.metrics(X)["loss"])


def test_lanes_rollout_records_the_same_trajectories():
    thread, lanes, X = _pair("codesign", "equal-width", layout="b", n_targets=3)
    ref, got = thread.trajectories(X), lanes.trajectories(X)
    for key in ("ee", "q"):
        assert np.isfinite(ref[key]).all()
        np.testing.assert_allclose(got[key], ref[key], atol=1e-5, err_msg=key)


def test_worlds_per_block_changes_no_bit(monkeypatch):
    # 25 worlds: with 2 worlds a block the last block is half padding, which must write nothing
    from diffcodesign.kernels import lanes as lanes_kernels

    _, lanes, X = _pair("codesign", "equal-width")
    ref = lanes.metrics(X)
    other = 2 if lanes_kernels.ROLLOUT_WORLDS_PER_BLOCK == 1 else 1
    monkeypatch.setattr(lanes_kernels, "ROLLOUT_WORLDS_PER_BLOCK", other)
    got = lanes.metrics(X)
    for key in ref:
        np.testing.assert_array_equal(np.asarray(got[key]), np.asarray(ref[key]), err_msg=key)


def test_a_single_world_fills_one_block_of_padding():
    thread, lanes, X = _pair("codesign", "equal-width", n_targets=1)
    np.testing.assert_allclose(lanes.evaluate(X[:, :1]), thread.evaluate(X[:, :1]), rtol=RTOL)


def test_forward_kernel_is_checked_and_auto_keeps_the_thread_kernel_on_the_cpu():
    scene = dcd.layout("a")
    targets = [[0.1, 0.1]]
    rollout = dcd.ProblemBatch(scene, targets, device="cpu").rollout
    assert rollout.kernel_layout(rollout.options.forward_kernel, 1) == "thread"
    with pytest.raises(ValueError, match="forward_kernel is 'warp'; expected one of auto, thread, lanes"):
        dcd.ProblemBatch(scene, targets, device="cpu", forward_kernel="warp")
    wide = dcd.PolicySpec.for_condition("codesign", hidden=(48, 32))
    with pytest.raises(ValueError, match=r"hidden widths of at most 32; the policy's are \(48, 32\)"):
        dcd.ProblemBatch(scene, targets, policy=wide, device="cpu", forward_kernel="lanes")
    assert dcd.ProblemBatch(scene, targets, policy=wide, device="cpu").rollout.kernel_layout("auto", 1) == "thread"


def test_auto_picks_lanes_on_a_gpu_the_thread_kernel_cannot_fill():
    """The rule of "auto" (engine/layout.py), on a stand-in for an H100's 132 SMs:
    lanes below 256 worlds an SM (a reproduce launch of 5184 worlds, a gradient solver's 648),
    the thread kernel from there on (2^16), never lanes on the CPU or for a policy too wide for it;
    an explicit layout is kept."""
    def layout(choice, n_world, is_cuda=True, fits=True):
        stand_in = types.SimpleNamespace(is_cuda=is_cuda, sm_count=132 if is_cuda else 0)
        return kernel_layout(stand_in, choice, n_world, fits)

    assert THREAD_KERNEL_THREADS_PER_SM * 132 == 33792
    assert [layout("auto", n) for n in (1, 648, 5184, 33791)] == ["lanes"] * 4
    assert [layout("auto", n) for n in (33792, 2**16, 2**18)] == ["thread"] * 3
    assert layout("auto", 648, is_cuda=False) == "thread" and layout("auto", 648, fits=False) == "thread"
    assert layout("thread", 648) == "thread" and layout("lanes", 2**18) == "lanes"


@pytest.mark.parametrize("condition, protocol", POLICIES)
@pytest.mark.parametrize("checkpoint_every", [None, 32])  # 32: seven segments, the last of 8 steps
def test_lanes_gradient_gives_the_fused_gradient(condition, protocol, checkpoint_every):
    """The lanes gradient (the MLP's adjoint spread over the lanes, every gradient in registers)
    against fused_gradient, at the full 2 s horizon: every sum runs in the same order, so on
    Warp's CPU device the losses and gradients are expected bit-identical; the assertion allows
    float32 rounding (rtol 1e-6 of the largest entry)."""
    scene = dcd.layout("e")
    targets = dcd.target_grid(scene, spacing=0.1)[:5]
    thread, lanes = (dcd.ProblemBatch(scene, targets, condition, protocol=protocol, device="cpu",
                                      checkpoint_every=checkpoint_every, gradient_kernel=k) for k in ("thread", "lanes"))
    rng = np.random.default_rng(8)
    X = rng.normal(0.0, 0.5, (len(targets), 3, thread.dim))  # 15 worlds: the last block half padding
    if thread.n_morph:
        X[..., :2] = rng.uniform(0.08, 0.25, X.shape[:2] + (2,))
    loss_ref, grad_ref = thread.value_and_grad(X)
    loss, grad = lanes.value_and_grad(X)
    assert np.isfinite(grad_ref).all() and np.abs(grad_ref).max() > 0
    np.testing.assert_allclose(loss, loss_ref, rtol=1e-6)
    np.testing.assert_allclose(grad, grad_ref, rtol=0, atol=1e-6 * np.abs(grad_ref).max())


def test_gradient_kernel_is_checked():
    scene = dcd.layout("a")
    with pytest.raises(ValueError, match="gradient_kernel is 'fast'; expected one of auto, thread, lanes"):
        dcd.ProblemBatch(scene, [[0.1, 0.1]], device="cpu", gradient_kernel="fast")
    with pytest.raises(ValueError, match="gradient_kernel 'lanes' is a layout of the fused gradient"):
        dcd.ProblemBatch(scene, [[0.1, 0.1]], device="cpu", gradient_kernel="lanes", gradient_path="taped")
