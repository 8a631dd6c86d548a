"""Controllability of (A, B): the rank test of eq. (30), done in a numerically sound way.

The Kalman matrix [B AB ... A^6 B] of this model spans entries from 1e-3 to 1e9 (A32 reaches
-1e3), so its numerical rank depends on the threshold. The PBH test, rank [A - s I, B] = n for
every eigenvalue s of A, is equivalent and well conditioned; we report its smallest singular
value relative to ||[A B]||, and the Kalman rank of the diagonally scaled pair as a cross-check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Controllability", "controllability"]


@dataclass(frozen=True)
class Controllability:
    rank: int
    pbh_margin: float  # min over eigenvalues of sigma_min([A - sI, B]) / ||[A B]||
    kalman_rank: int

    @property
    def controllable(self) -> bool:
        return self.rank == self.kalman_rank == self._n

    _n: int = 0


def _balance(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A similarity D^-1 A D that equalizes row and column norms (as LAPACK's gebal)."""
    from scipy.linalg import matrix_balance

    _, (scale, _) = matrix_balance(A, permute=False, separate=True)
    return A * (1.0 / scale)[:, None] * scale[None, :], B / scale[:, None]


def controllability(A: np.ndarray, B: np.ndarray, tol: float = 1e-9) -> Controllability:
    """PBH rank and margin, and the Kalman rank of the balanced pair, of one (A, B)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float)
    n = A.shape[0]
    scale = np.linalg.norm(np.hstack([A, B]), 2)
    margins = []
    for s in np.linalg.eigvals(A):
        sv = np.linalg.svd(np.hstack([A - s * np.eye(n), B]), compute_uv=False)
        margins.append(sv[n - 1] / scale)
    margin = float(min(margins))
    pbh_rank = n if margin > tol else n - 1
    Ab, Bb = _balance(A, B)
    blocks = [Bb]
    for _ in range(n - 1):
        blocks.append(Ab @ blocks[-1])
    K = np.hstack([b / max(np.linalg.norm(b), 1e-300) for b in blocks])
    sv = np.linalg.svd(K, compute_uv=False)
    kalman_rank = int(np.sum(sv > tol * sv[0]))
    return Controllability(rank=pbh_rank, pbh_margin=margin, kalman_rank=kalman_rank, _n=n)
