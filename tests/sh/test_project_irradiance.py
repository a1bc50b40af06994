import numpy as np

from usdibl.probe.latlong import latlong_directions, latlong_solid_angles
from usdibl.sh.basis import sh_basis
from usdibl.sh.irradiance import cosine_lobe_coefficients, irradiance
from usdibl.sh.project import project_latlong, reconstruct_latlong


def test_constant_radiance():
    c = project_latlong(np.ones((64, 128, 3), np.float32), 2)
    np.testing.assert_allclose(c[0], np.sqrt(4 * np.pi), rtol=1e-12)
    # odd and m != 0 terms vanish by symmetry; Y20 and Y22 carry the midpoint rule's
    # (pi / H)^2 quadrature error in latitude (4e-4 at H = 64, 6e-6 at H = 512)
    np.testing.assert_allclose(c[1:], 0, atol=1e-3)
    np.testing.assert_allclose(c[[1, 2, 3, 4, 5, 7]], 0, atol=1e-12)
    # irradiance of a uniform unit sky is pi everywhere
    np.testing.assert_allclose(irradiance(c, np.array([[0, 1, 0], [1, 0, 0]])), np.pi, rtol=2e-4)  # the Y20 quadrature error above


def test_projection_equals_brute_force_sum(hdri):
    img = np.array(hdri("studio"))[::4, ::4]
    h, w = img.shape[:2]
    c = project_latlong(img, 4)
    d = latlong_directions(w, h, np.float64).reshape(-1, 3)
    dw = np.broadcast_to(latlong_solid_angles(w, h), (h, w)).reshape(-1)
    brute = np.einsum("nk,n,nc->kc", sh_basis(d, 4), dw, img.reshape(-1, 3).astype(np.float64))
    np.testing.assert_allclose(c, brute, rtol=1e-10, atol=1e-9)


def test_round_trip_band_limited():
    rng = np.random.default_rng(3)
    c = rng.normal(size=(16, 3))
    img = reconstruct_latlong(c, 512)
    c2 = project_latlong(img, 3)
    # the lat-long midpoint rule is not exact for SH: error ~ (pi/H)^2
    np.testing.assert_allclose(c2, c, atol=5e-4)


def test_lobe_coefficients():
    a = cosine_lobe_coefficients(8)
    np.testing.assert_allclose(a[:3], [np.pi, 2 * np.pi / 3, np.pi / 4])
    assert a[3] == 0 and a[5] == 0
    np.testing.assert_allclose(a[4], -np.pi / 24)   # Ramamoorthi-Hanrahan: A_4 = -pi/24
    assert np.isfinite(cosine_lobe_coefficients(400)).all()


def test_sh_irradiance_converges_on_a_real_probe(hdri):
    # courtyard (overcast, bright sky over a dark ground): SH irradiance vs brute-force cosine
    # integration of the same texels, on 128 normals. Measured mean relative errors: order 2
    # 5.7% (27% worst, on downward normals where E is small), order 4 1.6%, order 8 0.38%.
    img = np.array(hdri("courtyard"))[::2, ::2].astype(np.float64)
    h, w = img.shape[:2]
    d = latlong_directions(w, h, np.float64).reshape(-1, 3)
    dw = np.broadcast_to(latlong_solid_angles(w, h), (h, w)).reshape(-1)
    normals = latlong_directions(16, 8, np.float64).reshape(-1, 3)
    cos = np.maximum(normals @ d.T, 0.0)
    lum = img.reshape(-1, 3) @ np.array([0.2126, 0.7152, 0.0722])
    e_true = cos @ (lum * dw)
    errs = []
    for order in (2, 4, 8):
        e_sh = irradiance(project_latlong(img, order), normals) @ np.array([0.2126, 0.7152, 0.0722])
        errs.append(float((np.abs(e_sh - e_true) / e_true).mean()))
    assert errs[0] < 0.065 and errs[1] < 0.02 and errs[2] < 0.005, errs
