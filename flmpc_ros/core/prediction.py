"""Discretization and the incremental prediction matrices (paper eq. 16-22)."""

from flmpc_ros.core.compiled import shared
import numpy as np
from scipy.linalg import block_diag, expm


def target_system(gains):
    """Continuous target system z' = A z + B v for z = (phi, phi', theta, theta', psi, psi')."""
    blocks_a = [np.array([[0.0, 1.0], [-1.0, -k]]) for k in gains]
    blocks_b = [np.array([[0.0], [1.0]]) for _ in gains]
    return block_diag(*blocks_a), block_diag(*blocks_b)


def hover_linearization(inertia):
    """Return the plant linearized at hover: x = (Omega, omega), x' = A x + B U."""
    a = np.zeros((6, 6))
    a[0:3, 3:6] = np.eye(3)
    b = np.zeros((6, 3))
    b[3:6, :] = np.diag(1.0 / np.asarray(inertia, dtype=float))
    return a, b


def zoh(a, b, ts: float):
    """Zero-order-hold discretization via the matrix exponential of [[A, B], [0, 0]]."""
    if not (np.isfinite(ts) and ts > 0):
        raise ValueError(f'ts must be > 0 s, got {ts!r}')
    n, m = b.shape
    augmented = np.zeros((n + m, n + m))
    augmented[:n, :n] = a
    augmented[:n, n:] = b
    phi = expm(augmented * ts)
    return phi[:n, :n], phi[:n, n:]


def incremental_prediction(ad, bd, np_: int, nc: int):
    """
    P, I_bar, H of Z = P dz + I_bar z + H dV (eq. 22), time-major stacking.

    Z = (z[k+1], ..., z[k+Np]); dV = (dv[k], ..., dv[k+Nc-1]); dv = 0 after Nc.
    """
    if not (isinstance(np_, (int, np.integer)) and isinstance(nc, (int, np.integer))):
        raise ValueError(f'horizons must be integers, got Np={np_!r}, Nc={nc!r}')
    if nc < 1 or np_ < nc:
        raise ValueError(f'need Np >= Nc >= 1, got Np={np_}, Nc={nc}')
    n, m = bd.shape
    powers = [np.eye(n)]
    for _ in range(np_):
        powers.append(powers[-1] @ ad)
    # S_i = sum_{l=0}^{i} Ad^l, the step response of the velocity form.
    partial = np.cumsum(np.stack(powers), axis=0)
    p = np.vstack([partial[i] - np.eye(n) for i in range(1, np_ + 1)])
    i_bar = np.tile(np.eye(n), (np_, 1))
    return p, i_bar, input_response(partial[:np_] @ bd, nc)


def input_response(step_responses, nc: int):
    """
    H from the step responses S_l B_d = sum_{t<=l} Ad^t B_d, l = 0..Np-1.

    Block (i, j) of H (0-based rows i = step k+i+1, columns j < Nc) is
    S_{i-j} B_d for j <= i, else 0: the effect of dv[k+j] on z[k+i+1].
    """
    np_, n, m = step_responses.shape
    h = np.zeros((np_ * n, nc * m))
    write_input_response(step_responses, h)
    return h


@shared
def write_input_response(step_responses, h):
    """Write the blocks j <= i of H (``input_response``) into h; the others stay as they are."""
    np_, n, m = step_responses.shape
    for i in range(np_):
        for j in range(min(i + 1, h.shape[1] // m)):
            h[i * n:(i + 1) * n, j * m:(j + 1) * m] = step_responses[i - j]
