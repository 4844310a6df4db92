"""Compile (or load from the Warp cache) every kernel module of the toolkit, and say how long it took."""

import time

import warp as wp


def main() -> None:
    from .kernels import batch_ops, contact, fused, lanes, taped_steps

    start = time.perf_counter()
    # contact: the open-loop contact count (the steps with contacts compile into fused and taped_steps)
    for module in (batch_ops, fused, taped_steps, lanes, contact):
        wp.load_module(module, device=wp.get_device())
    for kernel in (fused.fused_rollout, fused.fused_rollout_loss):  # each its own module
        kernel.module.load(wp.get_device())
    print(f"diffcodesign kernels ready on {wp.get_device()} in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
