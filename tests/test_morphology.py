import math

import numpy as np
import pytest

import diffcodesign as dcd

CASE_TARGETS = [(0.10, 0.05), (-0.15, 0.10), (0.05, 0.05), (0.00, 0.20), (0.10, -0.05),
                (-0.10, -0.15), (-0.25, -0.05), (-0.05, 0.25), (0.00, 0.25)]


def test_baseline_workspace_holds_case_study_targets():
    m = dcd.Morphology()
    for x, y in CASE_TARGETS:
        r = math.hypot(x, y)
        assert m.inner_radius < r < m.reach, (x, y)


def test_longer_links_weigh_more_and_have_more_inertia():
    short, long = dcd.Morphology(link_lengths=(0.1, 0.1)), dcd.Morphology(link_lengths=(0.2, 0.2))
    for (ms, _, is_), (ml, _, il) in zip(short.link_inertials(), long.link_inertials()):
        assert ml > ms and il > is_


def test_vector_roundtrip_and_projection():
    m = dcd.Morphology(design_damping=True)
    v = m.to_vector()
    assert v.shape == (4,)
    assert m.from_vector(v) == m
    projected = m.project([1.0, -1.0, 0.5, 0.0])
    np.testing.assert_allclose(projected, [0.30, 0.05, 0.1, 0.001])
    assert dcd.Morphology().lower.shape == (2,)


@pytest.mark.parametrize("kwargs, fragment", [
    ({"link_lengths": (0.0, 0.1)}, "link_lengths"),
    ({"link_lengths": (-0.1, 0.1)}, "link_lengths"),
    ({"link_lengths": (0.5, 0.1)}, "[0.05, 0.3]"),
    ({"link_lengths": (float("nan"), 0.1)}, "NaN"),
    ({"damping": (float("nan"), 0.1)}, "NaN"),
    ({"torque_limits": (0.0, 0.1)}, "torque_limits"),
    ({"linear_density": -1.0}, "linear_density"),
    ({"length_bounds": ((0.3, 0.1), (0.05, 0.3))}, "length_bounds"),
])
def test_bad_morphology_raises_naming_value(kwargs, fragment):
    with pytest.raises(ValueError, match=None) as err:
        dcd.Morphology(**kwargs)
    assert fragment in str(err.value)


def test_from_vector_rejects_out_of_bounds():
    with pytest.raises(ValueError, match="outside its allowed range"):
        dcd.Morphology().from_vector([0.4, 0.1])
