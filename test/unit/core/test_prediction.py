"""
Tests of flmpc_ros.core.prediction against independent references.

Discretization is compared with scipy.signal.cont2discrete and with the
paper's closed form; the stacked prediction matrices with explicit step-by-step
rollouts of the incremental and of the plain discrete model.
"""

from flmpc_ros.core.prediction import (
    hover_linearization, incremental_prediction, target_system, zoh)
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.signal import cont2discrete

PAPER_GAINS = (1.414, 1.414, 1.414)
PAPER_INERTIA = (9.7e-3, 9.7e-3, 1.7e-2)
SAMPLE_TIMES = (1e-3, 0.01, 0.05, 0.2)
HORIZONS = [(10, 10), (5, 5), (1, 1), (6, 1), (15, 4), (20, 7), (3, 2)]


def _systems():
    """(name, A, B) for the systems the package discretizes."""
    rng = np.random.default_rng(31)
    return [
        ('target_paper', *target_system(PAPER_GAINS)),
        ('target_random', *target_system(rng.uniform(0.3, 4.0, 3))),
        ('hover_paper', *hover_linearization(PAPER_INERTIA)),
        ('hover_random', *hover_linearization(rng.uniform(1e-3, 5e-2, 3))),
    ]


def test_target_system_structure():
    """Each axis is z'' = -z - k z' + v, typed here from the paper (docs/controller.md)."""
    gains = (0.5, 1.414, 3.0)
    a, b = target_system(gains)
    expected_a = np.zeros((6, 6))
    expected_b = np.zeros((6, 3))
    for i, k in enumerate(gains):
        expected_a[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0.0, 1.0], [-1.0, -k]]
        expected_b[2 * i + 1, i] = 1.0
    np.testing.assert_array_equal(a, expected_a)
    np.testing.assert_array_equal(b, expected_b)
    eigenvalues = np.sort_complex(np.linalg.eigvals(a[2:4, 2:4]))
    k = gains[1]
    expected = np.sort_complex(np.array([(-k + np.sqrt(complex(k * k - 4))) / 2,
                                         (-k - np.sqrt(complex(k * k - 4))) / 2]))
    np.testing.assert_allclose(eigenvalues, expected, atol=1e-12)


@pytest.mark.parametrize('ts', SAMPLE_TIMES)
def test_zoh_matches_scipy_cont2discrete(ts):
    """zoh(A, B, Ts) equals scipy.signal.cont2discrete(method='zoh')."""
    for name, a, b in _systems():
        ad, bd = zoh(a, b, ts)
        ad_ref, bd_ref, *_ = cont2discrete((a, b, np.eye(a.shape[0]), np.zeros(b.shape)), ts,
                                           method='zoh')
        np.testing.assert_allclose(ad, ad_ref, rtol=1e-12, atol=1e-14, err_msg=name)
        np.testing.assert_allclose(bd, bd_ref, rtol=1e-11, atol=1e-14, err_msg=name)


@pytest.mark.parametrize('ts', SAMPLE_TIMES)
def test_zoh_matches_paper_closed_form(ts):
    """Ad = expm(A Ts) and Bd = A^-1 (expm(A Ts) - I) B for the invertible target A."""
    for gains in (PAPER_GAINS, (0.4, 2.0, 3.5)):
        a, b = target_system(gains)
        assert abs(np.linalg.det(a)) > 0.5
        ad, bd = zoh(a, b, ts)
        e = expm(a * ts)
        np.testing.assert_allclose(ad, e, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(bd, np.linalg.solve(a, (e - np.eye(6)) @ b),
                                   rtol=1e-9, atol=1e-13)


@pytest.mark.parametrize('ts', SAMPLE_TIMES)
def test_zoh_hover_closed_form(ts):
    """Hover linearization: double integrators, Ad = [[I, Ts I], [0, I]], Bd = [Ts^2/2, Ts]/I."""
    inertia = np.array(PAPER_INERTIA)
    ad, bd = zoh(*hover_linearization(inertia), ts)
    expected_ad = np.block([[np.eye(3), ts * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    expected_bd = np.vstack((np.diag(ts * ts / 2 / inertia), np.diag(ts / inertia)))
    np.testing.assert_allclose(ad, expected_ad, rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(bd, expected_bd, rtol=1e-12, atol=1e-15)


def _random_discrete(rng, n=6, m=3):
    """Return a generic (Ad, Bd) with spectral radius near 1, so powers stay moderate."""
    ad = rng.normal(size=(n, n))
    ad *= 0.98 / np.max(np.abs(np.linalg.eigvals(ad)))
    return ad, rng.normal(size=(n, m))


def _discrete_models(rng):
    """Return the paper's discrete target system plus a generic random model."""
    return [zoh(*target_system(PAPER_GAINS), 0.01), zoh(*target_system((0.7, 2.0, 1.1)), 0.05),
            _random_discrete(rng)]


@pytest.mark.parametrize('np_, nc', HORIZONS)
def test_incremental_prediction_matches_explicit_rollout(np_, nc):
    """Z = P dz + I_bar z + H dV equals stepping z[k+1] = Ad dz[k] + Bd dv[k] + z[k]."""
    rng = np.random.default_rng(32 + np_ * 100 + nc)
    for ad, bd in _discrete_models(rng):
        n, m = bd.shape
        p, i_bar, h = incremental_prediction(ad, bd, np_, nc)
        assert p.shape == (np_ * n, n)
        assert i_bar.shape == (np_ * n, n)
        assert h.shape == (np_ * n, nc * m)
        for _ in range(3):
            z_prev, z_now = rng.normal(size=n), rng.normal(size=n)
            d_v = rng.normal(size=nc * m)
            rollout = []
            previous, current = z_prev, z_now
            for i in range(np_):
                dv = d_v[i * m:(i + 1) * m] if i < nc else np.zeros(m)
                following = ad @ (current - previous) + bd @ dv + current
                rollout.append(following)
                previous, current = current, following
            predicted = p @ (z_now - z_prev) + i_bar @ z_now + h @ d_v
            scale = max(1.0, np.max(np.abs(rollout)))
            np.testing.assert_allclose(predicted, np.concatenate(rollout), rtol=0,
                                       atol=1e-11 * scale)


@pytest.mark.parametrize('np_, nc', HORIZONS)
def test_velocity_form_equals_plain_rollout_when_consistent(np_, nc):
    """With z[k] = Ad z[k-1] + Bd v[k-1], the prediction equals z[k+1] = Ad z[k] + Bd v[k]."""
    rng = np.random.default_rng(33 + np_ * 100 + nc)
    for ad, bd in _discrete_models(rng):
        n, m = bd.shape
        p, i_bar, h = incremental_prediction(ad, bd, np_, nc)
        z_prev, v_prev = rng.normal(size=n), rng.normal(size=m)
        z_now = ad @ z_prev + bd @ v_prev
        d_v = rng.normal(size=nc * m)
        rollout = []
        z, v = z_now, v_prev
        for i in range(np_):
            if i < nc:
                v = v + d_v[i * m:(i + 1) * m]
            z = ad @ z + bd @ v
            rollout.append(z)
        predicted = p @ (z_now - z_prev) + i_bar @ z_now + h @ d_v
        scale = max(1.0, np.max(np.abs(rollout)))
        np.testing.assert_allclose(predicted, np.concatenate(rollout), rtol=0,
                                   atol=1e-11 * scale)


def test_prediction_blocks_have_paper_structure():
    """I_bar stacks identities; H is block lower triangular with Bd on its diagonal."""
    ad, bd = zoh(*target_system(PAPER_GAINS), 0.01)
    p, i_bar, h = incremental_prediction(ad, bd, 8, 3)
    n, m = bd.shape
    np.testing.assert_array_equal(i_bar, np.tile(np.eye(n), (8, 1)))
    np.testing.assert_allclose(p[:n], ad, rtol=1e-15)
    for i in range(8):
        for j in range(3):
            block = h[i * n:(i + 1) * n, j * m:(j + 1) * m]
            if j > i:
                np.testing.assert_array_equal(block, 0.0)
            elif j == i:
                np.testing.assert_allclose(block, bd, rtol=1e-15)


def test_incremental_prediction_accepts_numpy_integers():
    """Horizons read from numpy arrays work like Python ints."""
    ad, bd = zoh(*target_system(PAPER_GAINS), 0.01)
    reference = incremental_prediction(ad, bd, 10, 4)
    result = incremental_prediction(ad, bd, np.int64(10), np.int32(4))
    for got, expected in zip(result, reference):
        np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize('np_, nc', [(3, 4), (1, 2), (10, 11)])
def test_np_below_nc_rejected(np_, nc):
    """Np < Nc is refused."""
    ad, bd = zoh(*target_system(PAPER_GAINS), 0.01)
    with pytest.raises(ValueError, match=r'need Np >= Nc >= 1'):
        incremental_prediction(ad, bd, np_, nc)


@pytest.mark.parametrize('np_, nc', [(5, 0), (5, -1), (0, 0)])
def test_nc_below_one_rejected(np_, nc):
    """Nc < 1 is refused."""
    ad, bd = zoh(*target_system(PAPER_GAINS), 0.01)
    with pytest.raises(ValueError, match=r'need Np >= Nc >= 1'):
        incremental_prediction(ad, bd, np_, nc)


@pytest.mark.parametrize('np_, nc', [(10.0, 5), (10, 5.0), ('10', 5)])
def test_non_integer_horizons_rejected(np_, nc):
    """Horizons that are not integers are refused."""
    ad, bd = zoh(*target_system(PAPER_GAINS), 0.01)
    with pytest.raises(ValueError, match='horizons must be integers'):
        incremental_prediction(ad, bd, np_, nc)


@pytest.mark.parametrize('ts', [0.0, -0.01, np.nan, np.inf])
def test_bad_ts_rejected(ts):
    """Refuse ts <= 0 or non-finite."""
    with pytest.raises(ValueError, match='ts must be > 0'):
        zoh(*target_system(PAPER_GAINS), ts)
