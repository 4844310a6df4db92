"""The loss variant that weights the terminal error: L = (1/T) sum |e_t|^2 + w |e_T|^2 + lambda C."""

import numpy as np
import pytest

import diffcodesign as dcd
from gradcheck import relative_error, richardson_directional

SCENE = dcd.Scene((dcd.Circle((0.16, 0.06), 0.03), dcd.Circle((0.05, 0.16), 0.035)))
W = 4.0


def _designs(obj, n=5):
    X = np.stack([obj.x0(s) for s in range(n)])
    X[:, obj.n_morph:] *= 3.0
    return X


def test_the_terminal_term_is_the_weighted_final_squared_error():
    plain = dcd.Objective(SCENE, target=(0.0, 0.22), horizon=0.5, contact="mujoco")
    weighted = dcd.Objective(SCENE, target=(0.0, 0.22), horizon=0.5, contact="mujoco", terminal_weight=W)
    X = _designs(plain)
    m0, mw = plain.metrics(X), weighted.metrics(X)
    np.testing.assert_array_equal(m0["final_error"], mw["final_error"])  # the same rollout
    np.testing.assert_allclose(mw["loss"] - m0["loss"], W * m0["final_error"] ** 2, rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(mw["trajectory_error"], m0["trajectory_error"], rtol=1e-5, atol=1e-9)
    np.testing.assert_array_equal(weighted.evaluate(X), mw["loss"])


@pytest.mark.parametrize("options", [dict(), dict(gradient_kernel="lanes"), dict(checkpoint_every=17),
                                     dict(gradient_kernel="lanes", checkpoint_every=17)])
def test_the_fused_gradient_of_the_terminal_term_matches_the_taped_reference(options):
    kw = dict(target=(0.0, 0.22), horizon=0.5, contact="mujoco", terminal_weight=W)
    fused = dcd.Objective(SCENE, **kw, **options)
    taped = dcd.Objective(SCENE, **kw, gradient_path="taped", checkpoint_every=options.get("checkpoint_every"))
    X = _designs(fused)
    (lf, gf), (lt, gt) = fused.value_and_grad(X), taped.value_and_grad(X)
    np.testing.assert_allclose(lf, lt, rtol=1e-6)
    assert np.abs(gf - gt).max() <= 2e-5 * np.abs(gt).max()
    plain = dcd.Objective(SCENE, target=(0.0, 0.22), horizon=0.5, contact="mujoco", **options)
    assert np.abs(gf - plain.value_and_grad(X)[1]).max() > 1e-3 * np.abs(gt).max()  # the term is there


def test_the_terminal_gradient_matches_finite_differences():
    obj = dcd.Objective(dcd.layout("a"), target=(0.15, 0.12), horizon=0.5, contact="none", terminal_weight=W)
    X = _designs(obj, n=4)
    loss, grad = obj.value_and_grad(X)
    rng = np.random.default_rng(3)
    for _ in range(2):
        D = rng.standard_normal(X.shape) * obj.scale
        err = relative_error((grad * D).sum(1), richardson_directional(obj.evaluate, X, D, h=1e-2), floor=1e-4)
        assert err.max() <= 1e-2, err


@pytest.mark.parametrize("bad", [-1.0, np.inf, np.nan])
def test_a_negative_or_non_finite_weight_is_refused(bad):
    with pytest.raises(ValueError, match="terminal_weight"):
        dcd.Objective(SCENE, target=(0.0, 0.22), terminal_weight=bad)


def test_the_command_line_takes_the_weight_and_refuses_a_bad_one(tmp_path, capsys):
    from experiments.cli import main

    out = tmp_path / "run"
    assert main(["optimize", "--terminal-weight", "-1", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "terminal_weight" in err[0] and not out.exists()
