"""What the architecture promises: one source per law, no hidden imports, registries that reach the
CLI, and gradients that Warp's own array-access checker finds clean."""

import re
import subprocess
import sys

import numpy as np
import pytest
import warp as wp

import diffcodesign as dcd
import solvers
from diffcodesign.kernels import dynamics
from experiments.cli import build_parser


@wp.kernel
def _friction_kernel(level: wp.array(dtype=float), qd: wp.array(dtype=float), vs: float, out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = dynamics.coulomb_friction(level[i], qd[i], vs)


def test_friction_law_and_its_numpy_twin_agree():
    rng = np.random.default_rng(0)
    level, qd = rng.uniform(0, 0.01, 50), rng.uniform(-3, 3, 50)
    out = wp.zeros(50, dtype=float)
    wp.launch(_friction_kernel, dim=50, inputs=[wp.array(level, dtype=float), wp.array(qd, dtype=float), 0.05],
              outputs=[out])
    np.testing.assert_allclose(out.numpy(), dynamics.coulomb_friction_numpy(level, qd, 0.05), rtol=1e-5, atol=1e-9)


def test_the_mass_law_serves_numpy_and_the_shoulder_inertia():
    m = dcd.Morphology(link_lengths=(0.2, 0.11))
    lengths = np.array([[0.2, 0.11], [0.08, 0.25]])
    (m1, r1, i1), _ = m.link_inertials()
    assert m1 == pytest.approx(0.6 * 0.2 + 0.02) and r1 == pytest.approx((0.12 * 0.1 + 0.02 * 0.2) / 0.14)
    from diffcodesign.objective import shoulder_inertia

    j, dj = shoulder_inertia(lengths, m)
    s = lengths.sum(1)  # closed form of the straight arm: rho s^3/3 + m_e l1^2 + m_t s^2
    np.testing.assert_allclose(j, 0.6 * s**3 / 3 + 0.02 * lengths[:, 0] ** 2 + 0.01 * s**2, rtol=1e-12)
    np.testing.assert_allclose(dj[:, 0], 0.6 * s**2 + 0.04 * lengths[:, 0] + 0.02 * s, rtol=1e-7)
    np.testing.assert_allclose(dj[:, 1], 0.6 * s**2 + 0.02 * s, rtol=1e-7)


def test_importing_solvers_does_not_import_warp():
    code = "import sys, solvers; assert 'warp' not in sys.modules and 'diffcodesign' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_command_imports_only_its_own_modules():
    # reproduce draws in worker interpreters: its parser must not pay for matplotlib (optimize's)
    code = ("import sys; from experiments.cli import build_parser; "
            "ns = build_parser(['reproduce', '--quick']).parse_args(['reproduce', '--quick']); "
            "assert ns.command == 'reproduce' and 'matplotlib' not in sys.modules, sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_help_without_a_command_imports_neither_warp_nor_the_toolkit():
    # `codesign --help` does no work, so it must start in a fraction of a second: the toolkit,
    # Warp and the simulators are imported only by the command that runs
    code = ("import sys; from experiments.cli import main\n"
            "try: main(['--help'])\nexcept SystemExit: pass\n"
            "assert not {'warp', 'diffcodesign', 'mujoco', 'torch'} & set(sys.modules), sorted(sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "compare-solvers" in done.stdout


def test_stdout_holds_no_warp_banner():
    code = "import diffcodesign, warp as wp; wp.init(); wp.zeros(3, device='cpu'); print('result')"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout == "result\n"


def test_a_registered_solver_and_layout_reach_the_cli():
    class Lazy(solvers.GA):
        name = "lazy_ga"

    solvers.register("lazy_ga", Lazy)
    dcd.register_layout("corridor", dcd.Scene((dcd.Circle((0.0, 0.2), 0.02),), name="corridor"))
    try:
        ns = build_parser().parse_args(["optimize", "--solver", "lazy_ga", "--layout", "corridor"])
        assert (ns.solver, ns.layout) == ("lazy_ga", "corridor")
        assert dcd.layout("corridor").obstacles[0].radius == 0.02
    finally:
        solvers.SOLVERS.pop("lazy_ga")
        from diffcodesign import scene

        scene._LAYOUTS.pop("corridor")


def _flagged(text: str) -> set:
    return set(re.findall(r"argument (\w+) in kernel (\w+)", text))


# The states are stored time-major in one array per quantity, (T+1, nworld): step reads row t and
# writes row t+1, which Warp's per-array checker cannot tell from an overwrite. Nothing else may be
# flagged (the FD tests prove the row discipline of these two).
TIME_MAJOR_STATE = {("q_io", "step"), ("qd_io", "step")}


_VERIFIED_RUN = """
import numpy as np, warp as wp
wp.config.verify_autograd_array_access = True  # before any module is built: codegen tracks accesses
import diffcodesign as dcd

@wp.kernel
def square(x: wp.array(dtype=float), y: wp.array(dtype=float)):
    i = wp.tid()
    y[i] = x[i] * x[i]

obj = dcd.Objective(dcd.layout("b"), target=(-0.15, 0.10), condition="codesign", horizon=0.1)
loss, grad = obj.value_and_grad(np.stack([obj.x0(s) for s in range(3)]))
np.save("{out}", grad)
# a deliberate overwrite on a tape, recorded as the gradient path records: the check must flag it
a, b = wp.ones(3, requires_grad=True), wp.zeros(3, requires_grad=True)
tape = wp.Tape()
for inputs, outputs in (([a], [b]), ([b], [a])):
    wp.launch(square, 3, inputs=inputs, outputs=outputs, record_tape=False)
    tape.record_launch(square, 3, 0, inputs, outputs, a.device)
    tape._check_kernel_array_access(square, [*inputs, *outputs])
"""


def test_gradient_path_is_clean_under_warps_array_access_verification(tmp_path):
    """Warp's verify_autograd_array_access flags an array written after the tape read it (the
    classic silently-wrong gradient). Only the documented time-major state may appear."""
    out, script = tmp_path / "grad.npy", tmp_path / "verified_run.py"  # a file: Warp reads kernel sources
    script.write_text(_VERIFIED_RUN.format(out=out))
    run = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr[-2000:]
    flagged = _flagged(run.stdout + run.stderr)
    assert ("y", "square") in flagged  # the check works
    assert flagged - {("y", "square")} <= TIME_MAJOR_STATE, flagged
    obj = dcd.Objective(dcd.layout("b"), target=(-0.15, 0.10), condition="codesign", horizon=0.1)
    _, grad = obj.value_and_grad(np.stack([obj.x0(s) for s in range(3)]))
    np.testing.assert_array_equal(np.load(out), grad)  # the tracking build computes the same gradients
