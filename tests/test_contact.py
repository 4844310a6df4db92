"""MuJoCo's soft contacts in the Warp arm (contact="mujoco"): the float64 kernels reproduce MuJoCo C
to rounding on contact-rich rollouts, float32 within the validation's tolerances; the pieces of the
law against MuJoCo's own numbers; bad input refused."""

import mujoco
import numpy as np
import pytest

import diffcodesign as dcd
from diffcodesign import validation
from diffcodesign.contact import ContactModel
from diffcodesign.mjcf import to_mjcf
from diffcodesign.mujoco_runs import mujoco_rollout


@pytest.fixture(scope="module")
def contact_rich():
    """8 trajectories in the six-post scene driven by strong held torques, and MuJoCo C's run."""
    scene = validation.CLUTTER
    morphs = validation.random_morphologies(8, 34)
    q0 = validation.free_start_poses(scene, morphs, np.random.default_rng(1034))
    tau = validation.contact_torques(morphs, 200, 0.01, 2034, "steps")
    ref = mujoco_rollout(morphs, tau, q0=q0, scene=scene, contact_model=ContactModel())
    assert (ref["contacts"] > 0).sum(1).min() > 0  # every one of them touches a post
    return scene, morphs, q0, tau, ref


@pytest.mark.parametrize("name", ["b", "e"])
def test_float64_kernels_reproduce_mujocos_capsule_box_contacts(name):
    # links against rotated and axis-aligned boxes: MuJoCo's own capsule-box routine, up to two
    # contacts a pair, its depth for a centreline deep inside
    scene = dcd.layout(name)
    morphs = validation.random_morphologies(6, 7)
    q0 = validation.free_start_poses(scene, morphs, np.random.default_rng(8))
    tau = validation.contact_torques(morphs, 200, 0.01, 9, "steps")
    ref = mujoco_rollout(morphs, tau, q0=q0, scene=scene, contact_model=ContactModel())
    ours = dcd.simulate(morphs, tau, q0=q0, scene=scene, contact="mujoco", precision="float64")
    assert (ref["contacts"] > 0).sum() > 20
    np.testing.assert_array_equal(ours.contacts, ref["contacts"])
    assert np.abs(ours.ee - ref["ee"]).max() < 1e-9


def test_float64_kernels_reproduce_mujoco_c_in_contact(contact_rich):
    scene, morphs, q0, tau, ref = contact_rich
    ours = dcd.simulate(morphs, tau, q0=q0, scene=scene, contact="mujoco", precision="float64")
    np.testing.assert_array_equal(ours.contacts, ref["contacts"])  # the same contacts at every step
    assert np.abs(ours.ee - ref["ee"]).max() < 1e-9  # 2 s, up to ~100 contact steps: ~1e-13 is seen
    assert np.abs(ours.q - ref["q"]).max() < 1e-8


def test_float32_kernels_stay_within_the_validation_tolerances(contact_rich):
    scene, morphs, q0, tau, ref = contact_rich
    ours = dcd.simulate(morphs, tau, q0=q0, scene=scene, contact="mujoco")
    err = np.abs(ours.ee - ref["ee"]).max(axis=(1, 2))
    assert err.max() < validation.CONTACT_EE_LIMIT
    assert np.mean(err <= validation.CONTACT_EE_TOLERANCE) >= 0.75  # float32 rounding, amplified by stiff contact
    free = dcd.simulate(morphs, tau, q0=q0)
    assert np.abs(free.ee - ref["ee"]).max() > 0.05  # the contacts matter: without them the arm goes elsewhere


def test_inverse_weights_are_mujocos_body_invweight0():
    import warp as wp

    from diffcodesign.kernels.contact import inverse_weights
    from diffcodesign.rows import COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RHO

    @wp.kernel
    def weights(morph: wp.array2d(dtype=wp.float64), out: wp.array2d(dtype=wp.float64)):
        i = wp.tid()
        w1, w2 = inverse_weights(morph[i, COL_L1], morph[i, COL_L2], morph[i, COL_RHO], morph[i, COL_M_ELBOW],
                                 morph[i, COL_M_TIP])
        out[i, 0] = w1
        out[i, 1] = w2

    morphs = validation.random_morphologies(5, 3)
    rows = wp.array(dcd.morphology.morphology_rows(morphs, np.float64), dtype=wp.float64)
    out = wp.zeros((5, 2), dtype=wp.float64)
    wp.launch(weights, dim=5, inputs=[rows], outputs=[out])
    expected = [mujoco.MjModel.from_xml_string(to_mjcf(m)).body_invweight0[1:, 0] for m in morphs]
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-12)


def test_the_mjcf_carries_exactly_the_contact_model():
    model_params = ContactModel(solref=(0.03, 0.8), solimp=(0.8, 0.9, 0.002, 0.4, 3.0))
    model = mujoco.MjModel.from_xml_string(to_mjcf(dcd.Morphology(), dcd.layout("c"), contact_model=model_params))
    assert list(model.geom_condim) == [1] * model.ngeom
    np.testing.assert_allclose(model.geom_solref, [model_params.solref] * model.ngeom)
    np.testing.assert_allclose(model.geom_solimp, [model_params.solimp] * model.ngeom)
    assert np.all(model.geom_margin == 0) and np.all(model.geom_gap == 0)
    circles = [g for g in range(model.ngeom) if model.geom(g).name.startswith("obstacle")]
    assert all(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE for g in circles)  # analytic against links


def test_other_contact_parameters_are_followed_too():
    scene = validation.CLUTTER
    morphs = validation.random_morphologies(3, 5)
    q0 = validation.free_start_poses(scene, morphs, np.random.default_rng(5))
    tau = validation.contact_torques(morphs, 150, 0.01, 6, "steps")
    params = ContactModel(solref=(0.05, 0.5), solimp=(0.5, 0.99, 0.01, 0.3, 4.0))
    ref = mujoco_rollout(morphs, tau, q0=q0, scene=scene, contact_model=params)
    ours = dcd.simulate(morphs, tau, q0=q0, scene=scene, contact="mujoco", contact_model=params, precision="float64")
    assert (ref["contacts"] > 0).any()
    assert np.abs(ours.ee - ref["ee"]).max() < 1e-9


@pytest.mark.parametrize("kwargs, match", [
    ({"contact": "soft"}, r"contact='soft' is unknown; allowed: \['none', 'mujoco'\]"),
    ({"contact": "mujoco", "scene": None}, "needs the scene"),
    ({"contact": "mujoco", "precision": "float16"}, "precision='float16' is unknown"),
])
def test_bad_contact_input_is_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        dcd.simulate(dcd.Morphology(), np.zeros((1, 5, 2)), **{"scene": dcd.layout("c"), **kwargs})


@pytest.mark.parametrize("kwargs, match", [
    ({"solref": (0.0, 1.0)}, "solref"), ({"solref": (0.02,)}, "solref"),
    ({"solimp": (0.9, 1.0, 0.001, 0.5, 2)}, "0 < dmin <= dmax < 1"),
    ({"solimp": (0.9, 0.95, 0.0, 0.5, 2)}, "width must be > 0"),
    ({"solimp": (0.9, 0.95, 0.001, 0.5, float("nan"))}, "finite"),
])
def test_contact_parameters_out_of_range_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ContactModel(**kwargs)
