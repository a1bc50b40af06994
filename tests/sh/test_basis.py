import numpy as np
import pytest
import scipy.special

from usdibl.sh.basis import sh_basis, sh_count, sh_degree_of, sh_index


def _dirs(n=50):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_closed_form_order_2():
    d = _dirs()
    x, y, z = d.T
    expect = np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                       1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)], -1)
    np.testing.assert_allclose(sh_basis(d, 2), expect, atol=2e-6)


def test_index_convention():
    assert [sh_index(1, -1), sh_index(1, 0), sh_index(1, 1), sh_index(2, -2)] == [1, 2, 3, 4]
    assert sh_count(2) == 9 and sh_degree_of(25) == 4
    with pytest.raises(ValueError):
        sh_degree_of(10)


def _gauss_grid(order):
    # Gauss-Legendre in cos(theta) x uniform in phi integrates band-limited products exactly
    n = order + 2
    z, wz = np.polynomial.legendre.leggauss(n)
    phi = (np.arange(2 * n + 2) + 0.5) * 2 * np.pi / (2 * n + 2)
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    s = np.sqrt(1 - zz**2)
    d = np.stack([s * np.cos(pp), s * np.sin(pp), zz], -1).reshape(-1, 3)
    w = (wz[:, None] * np.full(phi.shape, 2 * np.pi / len(phi))).reshape(-1)
    return d, w


@pytest.mark.parametrize("order", [8, 32, 64])
def test_orthonormal_to_high_order(order):
    d, w = _gauss_grid(order)   # products of two band-`order` functions: degree 2 * order, integrated exactly
    b = sh_basis(d, order)
    assert np.all(np.isfinite(b))
    n = sh_count(order)
    # every column against the highest two bands and a seeded sample of the others (the full
    # Gram at order 64 is 4225^2 x 34060 multiply-adds, two minutes on the CI machine)
    top = np.arange((order - 1) ** 2, n)
    cols = np.union1d(top, np.random.default_rng(order).choice(n, size=min(n, 256), replace=False))
    gram = b.T @ (b[:, cols] * w[:, None])
    err = np.abs(gram - np.eye(n)[:, cols]).max()
    assert err < 1e-10, err


def test_no_overflow_at_order_200_near_poles():
    d = np.array([[0, 0, 1.0], [1e-9, 0, 1.0], [1, 0, 0], [0, 0, -1.0]])
    b = sh_basis(d, 200)
    assert np.all(np.isfinite(b))
    # at the +Z pole only m = 0 survives: Y_l0 = sqrt((2l+1)/(4 pi))
    l = np.arange(201)
    np.testing.assert_allclose(b[0, l * l + l], np.sqrt((2 * l + 1) / (4 * np.pi)), rtol=1e-10)


def test_agrees_with_scipy_after_convention_change():
    # scipy: complex Y_l^m with Condon-Shortley phase. Ours: real, no CS phase:
    #   m > 0: sqrt(2) (-1)^m Re Y_l^m,  m < 0: sqrt(2) (-1)^m Im Y_l^|m|,  m = 0: Y_l^0
    d = _dirs(40)
    theta = np.arccos(d[:, 2])
    phi = np.arctan2(d[:, 1], d[:, 0])
    order = 12
    ours = sh_basis(d, order)
    for l in range(order + 1):
        for m in range(-l, l + 1):
            y = scipy.special.sph_harm_y(l, abs(m), theta, phi)
            if m > 0:
                ref = np.sqrt(2) * (-1) ** m * y.real
            elif m < 0:
                ref = np.sqrt(2) * (-1) ** m * y.imag
            else:
                ref = y.real
            np.testing.assert_allclose(ours[:, l * l + l + m], ref, atol=1e-12)


def test_dtype_and_nd():
    d = _dirs(12).reshape(3, 4, 3).astype(np.float32)
    b = sh_basis(d, 3)
    assert b.shape == (3, 4, 16) and b.dtype == np.float32


def test_zero_direction_is_pole_not_nan():
    assert np.all(np.isfinite(sh_basis(np.zeros(3), 4)))
