"""Compile (or load from the Warp cache) every kernel module of the toolkit, and say how long it took."""

import time

import warp as wp


def main() -> None:
    from .kernels import launchable

    start = time.perf_counter()
    wp.load_module(launchable, device=wp.get_device())
    print(f"diffcodesign kernels ready on {wp.get_device()} in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
