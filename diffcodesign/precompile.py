"""Compile (or load from the Warp cache) every kernel module of the toolkit, and say how long it took."""

import time

import warp as wp


def main() -> None:
    from .kernels import contact, contact_taped, lanes, launchable

    start = time.perf_counter()
    # contact: the open-loop step with contacts; contact_taped: the contact step on Warp's tape
    for module in (launchable, lanes, contact, contact_taped):
        wp.load_module(module, device=wp.get_device())
    print(f"diffcodesign kernels ready on {wp.get_device()} in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
