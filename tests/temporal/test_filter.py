import numpy as np
import pytest

from usdibl.temporal.filter import filter_kernel, window_weights


def test_triangle_3_is_1_2_1_over_4():
    np.testing.assert_allclose(filter_kernel("triangle", 3), [0.25, 0.5, 0.25])
    np.testing.assert_allclose(filter_kernel("triangle", 5), np.array([1, 2, 3, 2, 1]) / 9)


def test_box_and_gaussian():
    np.testing.assert_allclose(filter_kernel("box", 5), np.full(5, 0.2))
    g = filter_kernel("gaussian", 5)   # sigma = 1
    np.testing.assert_allclose(g / g[2], np.exp(-0.5 * np.arange(-2, 3) ** 2))
    assert g.sum() == pytest.approx(1.0, abs=1e-15)
    assert list(filter_kernel("none", 7)) == [1.0]


def test_edges_are_renormalised():
    w = window_weights("triangle", 3, 0, 10)
    assert w == pytest.approx({0: 2 / 3, 1: 1 / 3})
    w = window_weights("gaussian", 5, 9, 10)
    assert set(w) == {7, 8, 9} and sum(w.values()) == pytest.approx(1.0, abs=1e-15)
    # one frame only: the frame itself
    assert window_weights("box", 5, 0, 1) == {0: 1.0}


def test_constant_sequence_stays_constant():
    values = np.full(12, 3.0)
    for kind in ("box", "triangle", "gaussian"):
        out = [sum(w * values[j] for j, w in window_weights(kind, 5, i, 12).items()) for i in range(12)]
        np.testing.assert_allclose(out, 3.0, rtol=1e-15)


@pytest.mark.parametrize("kind,width", [("gaussian", 4), ("box", 0), ("median", 3)])
def test_bad_filters(kind, width):
    with pytest.raises(ValueError):
        filter_kernel(kind, width)


def test_causal_kinds_are_valid_filters():
    from usdibl.temporal.filter import FILTER_KINDS, filter_lag

    for kind in ("box-causal", "triangle-causal", "gaussian-causal"):
        assert kind in FILTER_KINDS
        k = filter_kernel(kind, 5)
        assert list(k[3:]) == [0.0, 0.0] and k.sum() == pytest.approx(1.0, abs=1e-15)
        assert filter_lag(kind, 5) > 0
    np.testing.assert_allclose(filter_kernel("triangle-causal", 5)[:3], np.array([1, 2, 3]) / 6)
