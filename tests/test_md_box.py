"""md.core.box: minimum image and wrap (with the Lees-Edwards velocity jump) against NumPy references."""

import numpy as np
import pytest

from md.core.box import Box, wrap_offset
from md.scene import MDScene
from powdershear import ParameterError


def ref_minimum_image(dr, L, delta, boundary):
    """Brute force: the nearest of the 5^3 lattice images {(i L, j L + k delta, k L)}."""
    best = None
    bestn = None
    ks = [0] if boundary == "walls" else range(-2, 3)
    for k in ks:
        dlt = delta if boundary == "lees-edwards" else 0.0
        for j in range(-2, 3):
            for i in range(-2, 3):
                img = dr - np.array([i * L, j * L + k * dlt, k * L])
                d = np.linalg.norm(img, axis=-1)
                if best is None:
                    best, bestd, bestn = img.copy(), d, np.full(len(dr), k, float)
                else:
                    m = d < bestd
                    best[m], bestd[m], bestn[m] = img[m], d[m], k
    if boundary != "lees-edwards":  # the z image only matters for Lees-Edwards
        bestn[:] = 0.0
    return best, bestn


@pytest.mark.parametrize("boundary", ["periodic", "lees-edwards", "walls"])
def test_minimum_image_matches_brute_force(boundary):
    rng = np.random.default_rng(1)
    L = 7.3
    for delta in (0.0, 1.234, -3.6, 3.64):
        box = Box(L, 0.3, delta, boundary)
        dr = rng.uniform(-L, L, size=(400, 3))
        if boundary == "walls":
            dr[:, 2] = rng.uniform(-L, L, 400) * 0.5
        got, n = box.minimum_image(dr)
        ref, nref = ref_minimum_image(dr, L, box.offset, boundary)
        # unique nearest image only when it is closer than L/2 (the engine's regime)
        close = np.linalg.norm(ref, axis=1) < 0.5 * L
        assert close.sum() > 50
        np.testing.assert_allclose(got[close], ref[close], atol=1e-12)
        np.testing.assert_array_equal(n[close], nref[close])


def test_wrap_lees_edwards_jump():
    L, g, delta = 10.0, 0.7, 2.5
    box = Box(L, g, delta, "lees-edwards")
    r = np.array([[0.0, 1.0, 5.2], [0.0, -4.0, -5.3], [5.5, -5.1, 0.0], [0.0, 0.0, 4.99]])
    v = np.array([[0.0, 0.3, 1.0], [0.0, 0.1, -1.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    r2, v2, n = box.wrap(r, v)
    assert n == 2
    # crossing the top: z - L, y - delta, v_y - gamma-dot L; the bottom the opposite
    np.testing.assert_allclose(r2[0], [0.0, 1.0 - 2.5, 5.2 - 10.0])
    np.testing.assert_allclose(v2[0], [0.0, 0.3 - 7.0, 1.0])
    np.testing.assert_allclose(r2[1], [0.0, -4.0 + 2.5, -5.3 + 10.0])
    np.testing.assert_allclose(v2[1], [0.0, 0.1 + 7.0, -1.0])
    np.testing.assert_allclose(r2[2], [-4.5, 4.9, 0.0])
    np.testing.assert_allclose(v2[2], v[2])
    np.testing.assert_allclose(r2[3], r[3])
    assert np.all(r2 >= -L / 2) and np.all(r2 < L / 2)


def test_wrap_preserves_separations_and_streaming_frame():
    """Wrapping is a relabelling: minimum-image separations, and velocities relative to the
    streaming profile gamma-dot z e_y of the image, are unchanged."""
    rng = np.random.default_rng(2)
    L, g = 9.0, 0.4
    box = Box(L, g, -1.7, "lees-edwards")
    r = rng.uniform(-L / 2, L / 2, size=(200, 3))
    r[:, 2] += rng.choice([-L, 0.0, L], size=200) * 0.999
    v = rng.normal(size=(200, 3))
    r2, v2, _ = box.wrap(r, v)
    d_before, _ = box.minimum_image(r[:, None, :] - r[None, :, :])
    d_after, _ = box.minimum_image(r2[:, None, :] - r2[None, :, :])
    np.testing.assert_allclose(d_after, d_before, atol=1e-10)
    np.testing.assert_allclose(v2[:, 1] - g * r2[:, 2], v[:, 1] - g * r[:, 2], atol=1e-12)


def test_wrap_walls_reflects_in_the_wall_frame():
    L, g = 10.0, 0.5
    box = Box(L, g, 0.0, "walls")
    r = np.array([[0.0, 0.0, 5.1], [0.0, 0.0, -5.2]])
    v = np.array([[0.1, 1.0, 2.0], [0.1, 1.0, -2.0]])
    r2, v2, n = box.wrap(r, v)
    assert n == 2
    np.testing.assert_allclose(r2[:, 2], [4.9, -4.8])
    # v_y - U_wall reverses, U_wall = +-gamma-dot L / 2 = +-2.5; v_z reverses
    np.testing.assert_allclose(v2[0], [0.1, 2 * 2.5 - 1.0, -2.0])
    np.testing.assert_allclose(v2[1], [0.1, -2 * 2.5 - 1.0, 2.0])


def test_offset_advances_and_wraps():
    box = Box(10.0, 0.5, 4.0, "lees-edwards")
    b2 = box.advanced(0.4)  # + gamma-dot L dt = 2.0
    assert b2.offset == pytest.approx(-4.0)
    assert -5.0 <= wrap_offset(5.0, 10.0) < 5.0
    assert Box(10.0, 0.5, 3.0, "periodic").offset == 0.0


def test_box_too_small_is_refused():
    with pytest.raises(ParameterError) as e:
        Box(6.0, 0.1, 0.0, "lees-edwards", interaction_range=3.3)
    assert "box_length" in str(e.value) and "6.6" in str(e.value)
    with pytest.raises(ParameterError) as e:
        MDScene(N=80, density=0.305)  # L = 6.4 < 2 (3 + 0.3)
    assert "minimum-image" in str(e.value)
