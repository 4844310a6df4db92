"""The "auto" choice of a kernel layout: a rule of the device and the world count alone, never of
a timing, so the same launch always runs the same kernel."""

from __future__ import annotations

KERNEL_LAYOUTS = ("auto", "thread", "lanes")  # forward_kernel, gradient_kernel: one thread or LANES a world
# fused_rollout and fused_gradient use 255 registers a thread on an H100 (Nsight Compute): 256
# threads fit an SM. Fewer worlds than that leave SMs idle and the lanes layout is faster there
# (1.9x the forward at 5184 distinct designs, 3.8x the gradient at 648); with more, the thread
# layout is faster (1.6x the forward at 2^16 distinct designs, 6x the gradient at 2^16 worlds).
# docs/performance.md has the numbers.
THREAD_KERNEL_THREADS_PER_SM = 256


def kernel_layout(device, choice: str, n_world: int, lanes_fit: bool) -> str:
    """The layout ("thread" or "lanes") a launch over n_world worlds runs for the option `choice`.
    "auto" is "lanes" on a CUDA device while the thread kernel cannot fill it, that is for fewer
    worlds than THREAD_KERNEL_THREADS_PER_SM x its SMs (and the policy fits the lanes), and
    "thread" otherwise and on the CPU (where the two give the same bits)."""
    if choice != "auto":
        return choice
    fills = n_world >= THREAD_KERNEL_THREADS_PER_SM * max(1, device.sm_count)
    return "lanes" if device.is_cuda and lanes_fit and not fills else "thread"
