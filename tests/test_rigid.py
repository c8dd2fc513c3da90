"""The compiled rigid-update helpers (``trackagent.rigid``) shared by the agent kernel and the ICP."""

import numpy as np
import pytest

from trackagent.rigid import cholesky_solve6  # fill_rotation_zyx: tests/test_agent_actions.py, with its torch twin


def test_cholesky_solve6_matches_numpy_with_its_determinant():
    rng = np.random.default_rng(1)
    J = rng.normal(size=(40, 6))
    A, b = J.T @ J, rng.normal(size=6)
    x = np.zeros(6)
    det = cholesky_solve6(np.tril(A), b, x, 0.0)  # only the lower triangle is read
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-10)
    assert det == pytest.approx(np.linalg.det(A), rel=1e-10)


def test_cholesky_solve6_stops_or_floors_a_non_positive_pivot():
    A = np.diag([1.0, 2.0, -1.0, 1.0, 1.0, 1.0])
    x = np.full(6, 7.0)
    assert cholesky_solve6(A, np.ones(6), x, 0.0) == 0.0  # stopped: no solution claimed
    det = cholesky_solve6(A, np.ones(6), x, 1e-3)  # floored pivot: a finite, damped step
    assert det == pytest.approx(2e-3) and np.isfinite(x).all() and x[2] == pytest.approx(1e3)


def test_cholesky_solve6_writes_and_reads_back_in_the_output_dtype():
    """The agent's solve keeps its float32 solution (each component rounded before the next
    uses it): the same numbers as that back substitution written out in numpy."""
    rng = np.random.default_rng(2)
    J = rng.normal(size=(30, 6))
    A, b = J.T @ J + np.eye(6), rng.normal(size=6)
    x = np.zeros(6, dtype=np.float32)
    cholesky_solve6(A, b, x, 1e-30)
    L = np.linalg.cholesky(A)
    y = np.linalg.solve(L, b)
    ref = np.zeros(6, dtype=np.float32)
    for a in range(5, -1, -1):
        ref[a] = (y[a] - sum(L[k, a] * float(ref[k]) for k in range(a + 1, 6))) / L[a, a]
    np.testing.assert_allclose(x, ref, rtol=1e-6)
    assert x.dtype == np.float32


