"""End-to-end gradients at the default 2 s horizon against the float64 reference rollout.

The reference (diffcodesign/reference.py) is the documented model (README "The model in a few
lines", docs/simulator.md, docs/objective.md) in NumPy float64, running no kernel: its
gradients are central differences (h = 1e-6, float64), so they are exact to ~1e-8. The
toolkit's float32 tape gradients are compared per coordinate for the link lengths and along
random directions for the weights.
"""

import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign import reference
from diffcodesign.checks import INTEGRATORS

HORIZON = 2.0  # s, the default
CIRCLES = dcd.Scene((dcd.Circle((0.16, 0.06), 0.03), dcd.Circle((0.05, 0.16), 0.035)))
BOX = dcd.Scene((dcd.Circle((0.16, 0.06), 0.03), dcd.Box((0.05, 0.16), (0.03, 0.02), 0.4)))
TARGET = (0.0, 0.22)
FD_STEP = 1e-6


def reference_loss(obj: dcd.Objective, X: np.ndarray, integrator: str) -> np.ndarray:
    """The float64 reference (its integrator is the objective's; the argument names the case)."""
    assert obj.batch.rollout.config.integrator == INTEGRATORS[integrator]
    return reference.reference_loss(obj.batch, X[None])[0]


def _designs(obj, n=4):
    X = np.stack([obj.x0(s) for s in range(n)])
    X[:, obj.n_morph:] *= 3.0  # brisk motions: contacts within the 2 s
    if obj.n_morph:
        X[:, :2] += np.linspace(-0.02, 0.02, n)[:, None]
    return X


CASES = [("circles", "euler", "codesign"), ("circles", "euler", "control"), ("box", "euler", "codesign"),
         ("circles", "rk4", "codesign"), ("box", "rk4", "control")]
# measured over the cases (2-core CPU): loss <= 2.6e-7 relative; link lengths <= 1.0e-4 relative
# per coordinate; weight directions <= 6e-5 norm-wise over the designs, and <= 1e-3 per design
# where a design's derivative is small (float32 absolute noise ~3e-6 against derivatives ~0.05-0.3)
LOSS_TOLERANCE = 2e-6
LENGTH_TOLERANCE = 3e-4
DIRECTION_TOLERANCE = 2e-4
ROW_TOLERANCE = 3e-3


@pytest.mark.parametrize("scene_name, integrator, condition", CASES)
def test_gradients_at_the_default_horizon_match_a_float64_reference(scene_name, integrator, condition):
    scene = CIRCLES if scene_name == "circles" else BOX
    obj = dcd.Objective(scene, target=TARGET, condition=condition, horizon=HORIZON, integrator=integrator,
                        contact="none")
    X = _designs(obj)
    metrics = obj.metrics(X)
    assert metrics["collision"].max() > 0  # the penalty's gradient is part of what is checked
    loss, grad = obj.value_and_grad(X)
    ref = reference_loss(obj, X, integrator)
    np.testing.assert_allclose(loss, ref, rtol=LOSS_TOLERANCE)

    def fd(D):
        return (reference_loss(obj, X + FD_STEP * D, integrator) - reference_loss(obj, X - FD_STEP * D, integrator)) \
            / (2 * FD_STEP)

    for j in range(obj.n_morph):  # per coordinate: each link length
        D = np.zeros_like(X)
        D[:, j] = 1.0
        numeric = fd(D)
        err = np.abs(grad[:, j] - numeric) / np.maximum(np.abs(numeric), 1e-2)
        assert err.max() <= LENGTH_TOLERANCE, (j, grad[:, j], numeric, err)
    rng = np.random.default_rng(0)
    for _ in range(3):  # the weights along random directions (in the objective's coordinate scales)
        D = rng.standard_normal(X.shape) * obj.scale
        D[:, :obj.n_morph] = 0.0
        numeric = fd(D)
        analytic = (grad * D).sum(1)
        assert np.linalg.norm(analytic - numeric) <= DIRECTION_TOLERANCE * np.linalg.norm(numeric), (analytic, numeric)
        row = np.abs(analytic - numeric) / np.maximum(np.abs(numeric), 1e-2 * np.abs(numeric).max())
        assert row.max() <= ROW_TOLERANCE, (analytic, numeric, row)
