"""Profiles, slab VDFs, rotated moments and the interface fit (md.analysis) on synthetic systems
with known answers."""

import math

import numpy as np
import pytest

from md.analysis import NotComputedError, Profiles, RotatedMoments, SlabVDF, fit_interface
from md.analysis._common import ratio_blocks, recentre, tanh_plate
from md.analysis.synthetic import plate_frame
from md.analysis.vdf import rotation_weights
from md.core.frame import Frame
from powdershear import ParameterError


def test_recentre_applies_lees_edwards_jump():
    L, delta, gd = 10.0, 3.0, 0.5
    r = np.array([[0.0, 1.0, 4.5], [0.0, 1.0, -4.5]])
    v = np.array([[0.0, 2.0, 0.0], [0.0, -2.0, 0.0]])
    f = Frame(r, v, L, shear_offset=delta, shear_rate=gd)
    r2, v2 = recentre(f, 1.0)  # the particle at z = -4.5 moves to z = -5.5 -> wraps to +4.5
    assert np.allclose(r2[0], [0.0, 1.0, 3.5])
    assert np.allclose(r2[1], [0.0, 1.0 + delta, 4.5])
    assert np.allclose(v2[1], [0.0, -2.0 + gd * L, 0.0])


def test_ratio_blocks_matches_numpy():
    rng = np.random.default_rng(0)
    S = rng.normal(size=(40, 3))
    N = np.full(40, 1.0)
    mean, err, cov, est = ratio_blocks(S, N, 8)
    blocks = S.reshape(8, 5, 3).mean(axis=1)
    assert np.allclose(mean, S.mean(axis=0))
    assert np.allclose(err, blocks.std(axis=0, ddof=1) / math.sqrt(8))
    assert np.allclose(cov, np.cov(blocks.T) / 8)


def _drifting_plates(frames=24, L=16.0, w=1.0, gd=0.4):
    rng = np.random.default_rng(7)
    out = []
    for s in range(frames):
        z0 = rng.uniform(-L / 2, L / 2)
        out.append(plate_frame(L=L, n_l=0.8, n_g=0.05, h=4.0, w=w, z0=z0, delta=rng.uniform(-8, 8),
                               seed=s, shear_rate=gd, plate_velocity=(0.3, -0.7, 0.2)))
    return out, gd


def test_profiles_follow_a_drifting_plate():
    frames, gd = _drifting_plates()
    p = Profiles(bin_width=0.5)
    with pytest.raises(NotComputedError):
        _ = p.density
    for f in frames:
        p.compute(f)
    fit = p.interface()
    # bins of width b and the jitter of the centre broaden the tanh: w_eff^2 = w^2 + b^2/pi^2 + ...
    assert abs(fit.n_liquid - 0.8) < 5 * fit.n_liquid_err
    assert abs(fit.n_gas - 0.05) < 5 * fit.n_gas_err
    assert abs(fit.half_thickness - 4.0) < 5 * fit.half_thickness_err + 0.05
    assert abs(fit.width - 1.0) < 5 * fit.width_err + 0.1
    # the velocity profile in the plate's rest frame: v_y = gd z, v_x = v_z = 0
    slope, err = p.local_shear_rate((-7.0, 7.0))
    assert abs(slope - gd) < 5 * err
    v = p.velocity
    ok = np.isfinite(p.velocity_stderr[:, 0])
    assert np.all(np.abs(v[ok, 0]) < 5 * p.velocity_stderr[ok, 0] + 1e-12)
    T, Te = p.temperature, p.temperature_stderr
    dense = np.abs(p.bin_centers) < 3
    # T within a bin includes the shear spread gd^2 b^2 / 12 / 3
    expect = 1.0 + gd**2 * 0.5**2 / 12 / 3
    assert np.all(np.abs(T[dense] - expect) < 5 * Te[dense])


def test_interface_fit_exact_profile_and_lambda():
    z = np.linspace(-8, 8, 65)
    n = tanh_plate(z, 0.8, 0.05, 3.0, 1.2)
    fit = fit_interface(z, n, np.full_like(z, 1e-3))
    assert abs(fit.width - 1.2) < 1e-6 and abs(fit.half_thickness - 3.0) < 1e-6
    assert abs(fit.lam - 1.2 * 0.85 / 0.75) < 1e-5  # slope definition n0 / |n'(z0)|
    # the slope definition is the midpoint density over the slope at the midpoint
    h = 1e-5
    slope = (tanh_plate(3.0 + h, 0.8, 0.05, 3.0, 1.2) - tanh_plate(3.0 - h, 0.8, 0.05, 3.0, 1.2)) / (2 * h)
    # (up to the tail of the other interface, exp(-4h/w) ~ 5e-5)
    assert abs(fit.lam - tanh_plate(3.0, 0.8, 0.05, 3.0, 1.2) / abs(slope)) < 1e-3
    assert abs(fit.eps - 1 / fit.lam) < 1e-12
    assert fit_interface(z, n, definition="tanh").lam == pytest.approx(1.2, rel=1e-6)
    # 10-90 width: where n goes from 10 % to 90 % of the way from n_g to n_l (a thick plate,
    # so that the two interfaces do not overlap)
    z = np.linspace(-20, 20, 161)
    lam = fit_interface(z, tanh_plate(z, 0.8, 0.05, 8.0, 1.2), definition="10-90").lam
    zz = np.linspace(0.0, 16.0, 1600001)
    frac = (tanh_plate(zz, 0.8, 0.05, 8.0, 1.2) - 0.05) / 0.75
    width = zz[np.argmin(np.abs(frac - 0.1))] - zz[np.argmin(np.abs(frac - 0.9))]
    assert abs(lam - width) < 1e-3


def test_rotated_moments_numpy_reference_and_quarter_turn():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(4000, 2)) @ np.array([[1.0, 0.3], [0.0, 0.7]])
    rm = RotatedMoments(thetas=np.linspace(0, 2 * np.pi, 13), center=False).compute(p)
    for n in (2, 3, 4):
        for ax in ("y", "z"):
            th = rm.thetas
            c, s = np.cos(th)[:, None], np.sin(th)[:, None]
            u = p[:, 0] * c + p[:, 1] * s if ax == "y" else -p[:, 0] * s + p[:, 1] * c
            assert np.allclose(rm.moments[f"{ax}{n}"], np.mean(u**n, axis=1), rtol=1e-10, atol=1e-12)
    th = np.linspace(0, 3, 5)
    for n in (2, 3, 4):
        a = rotation_weights(n, th + np.pi / 2, "y")
        b = rotation_weights(n, th, "z")
        assert np.allclose(a, b)


def test_rotated_moments_of_gaussian_within_errors():
    # anisotropic Gaussian: <u'^2> = w.S.w, <u'^3> = 0, <u'^4> = 3 (w.S.w)^2
    S = np.array([[1.3, 0.4], [0.4, 0.8]])
    Lc = np.linalg.cholesky(S)
    rm = RotatedMoments(center=True)
    rng = np.random.default_rng(11)
    for _ in range(12):
        rm.compute(rng.normal(size=(20000, 2)) @ Lc.T)
    th = rm.thetas
    for ax, w in (("y", np.stack([np.cos(th), np.sin(th)], 1)), ("z", np.stack([-np.sin(th), np.cos(th)], 1))):
        var = np.einsum("ti,ij,tj->t", w, S, w)
        for n, exact in ((2, var), (3, 0 * var), (4, 3 * var**2)):
            est, err = rm.moments[f"{ax}{n}"], rm.stderr[f"{ax}{n}"]
            assert np.all(np.abs(est - exact) < 5 * err), (ax, n)
            assert np.all(err < 0.05 * (1 + np.abs(exact)))


def test_slab_vdf_histograms_and_slab_mean():
    frames, gd = _drifting_plates(frames=12)
    v = SlabVDF(width=1.0, bins=40, range=(-5, 5), reference="cluster")
    for f in frames:
        v.compute(f)
    pdf, err = v.pdf()
    du = v.bin_edges[1] - v.bin_edges[0]
    i = v.slab_of(0.5)
    # fluctuations about the slab mean: Gaussian T = 1 in x and z; y has the shear spread
    for ax, var in ((0, 1.0), (2, 1.0), (1, 1.0 + gd**2 / 12)):
        exact = np.exp(-v.bin_centers**2 / (2 * var)) / math.sqrt(2 * math.pi * var)
        ok = v.bin_counts[i, ax] >= 5
        chi2 = np.sum(((pdf[i, ax, ok] - exact[ok]) / err[i, ax, ok]) ** 2)
        dof = ok.sum()
        assert chi2 < dof + 5 * math.sqrt(2 * dof), (ax, chi2, dof)
        assert abs(np.sum(pdf[i, ax]) * du - 1.0) < 1e-3
    m2, e2 = v.rotated(2, 0.0, "y", slab=i)
    assert abs(m2 - (1 + gd**2 / 12)) < 5 * e2
    assert v.slab_counts.sum() == sum(f.N for f in frames)


def test_interface_reference_pools_both_sides():
    frames, gd = _drifting_plates(frames=8)
    rm = RotatedMoments(slab=(-0.5, 0.5), reference="interface")
    for f in frames:
        rm.compute(f)
    info = rm.frame_info
    assert all(abs(i["half_thickness"] - 4.0) < 0.6 for i in info)
    # both interfaces contribute: about 2 L^2 (width 1) n(h) particles per frame
    expect = 2 * 16.0**2 * 1.0 * tanh_plate(4.0, 0.8, 0.05, 4.0, 1.0)
    assert abs(rm.count / len(frames) - expect) < 0.25 * expect


def test_bad_inputs():
    with pytest.raises(ParameterError):
        SlabVDF(width=-1)
    with pytest.raises(ParameterError):
        RotatedMoments().compute(np.zeros((10, 4)))
    with pytest.raises(ParameterError):
        RotatedMoments(slab=(1.0, 0.0))
    with pytest.raises(ParameterError):
        Profiles().compute("not a frame")
    p = Profiles()
    p.compute(plate_frame(L=16.0, seed=0))
    with pytest.raises(ParameterError):
        p.compute(plate_frame(L=14.0, seed=0))


@pytest.mark.parametrize("shape,n,label", [("plate", 0.305, "plate+gas"),
                                           ("cylinder", 0.156, "cylinder+gas")])
def test_preformed_start_has_its_shape_and_no_overlaps(shape, n, label):
    from md.analysis.phases import classify
    from md.jobs.patterns import cylinder_start, plate_start

    start = {"plate": plate_start, "cylinder": cylinder_start}[shape]
    N = 1500
    L = (N / n) ** (1 / 3)
    r = start(N, L, seed=1)
    assert r.shape == (N, 3) and np.all(np.abs(r) <= L / 2)
    d = r[:, None, :] - r[None, :, :]
    d -= L * np.round(d / L)
    d2 = np.einsum("ijk,ijk->ij", d, d) + np.eye(N) * 1e9
    assert d2.min() > 0.9**2
    assert classify(Frame(r, np.zeros_like(r), L)).label == label
