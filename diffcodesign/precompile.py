"""Compile (or load from the Warp cache) every kernel module of the toolkit, and say how long it took."""

import time

import warp as wp


def main() -> None:
    from .kernels import contact, launchable

    start = time.perf_counter()
    for module in (launchable, contact):  # contact: the open-loop step with contacts
        wp.load_module(module, device=wp.get_device())
    print(f"diffcodesign kernels ready on {wp.get_device()} in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
