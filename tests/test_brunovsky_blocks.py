"""Block Brunovsky targets for several inputs and the controllability indices of a pair."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from flinn.brunovsky import (
    block_brunovsky,
    block_brunovsky_zoh,
    brunovsky,
    brunovsky_zoh,
    controllability_indices,
)
from flinn.errors import ArgumentError


@pytest.mark.parametrize("n", [1, 2, 3, 4, 6])
def test_one_chain_is_the_single_input_form_exactly(n: int) -> None:
    a, b = block_brunovsky((n,))
    a1, b1 = brunovsky(n)
    assert np.array_equal(a, a1) and np.array_equal(b, b1)
    assert a.dtype == b.dtype == np.float64
    for dt in (1e-3, 5e-3, 0.1, 1.0):
        ad, bd = block_brunovsky_zoh([n], dt)
        ad1, bd1 = brunovsky_zoh(n, dt)
        assert np.array_equal(ad, ad1) and np.array_equal(bd, bd1)  # bit for bit


def test_two_one_by_hand() -> None:
    a, b = block_brunovsky((2, 1), n=3)
    assert a.tolist() == [[0, 1, 0], [0, 0, 0], [0, 0, 0]]
    assert b.tolist() == [[0, 0], [1, 0], [0, 1]]
    a, b = block_brunovsky((1, 3))
    expected_a = np.zeros((4, 4))
    expected_a[1, 2] = expected_a[2, 3] = 1.0
    expected_b = np.zeros((4, 2))
    expected_b[0, 0] = expected_b[3, 1] = 1.0
    assert np.array_equal(a, expected_a) and np.array_equal(b, expected_b)


@pytest.mark.parametrize("indices", [(2, 1), (1, 2), (3, 1, 2), (2, 2), (1, 1, 1)])
@pytest.mark.parametrize("dt", [1e-3, 0.05, 0.7])
def test_zoh_closed_form(indices: tuple[int, ...], dt: float) -> None:
    # Chain of length k: A_d[i, j] = dt^(j-i) / (j-i)!, B_d[i] = dt^(k-i) / (k-i)! (0-based).
    ad, bd = block_brunovsky_zoh(indices, dt)
    n, m = sum(indices), len(indices)
    ref_a, ref_b = np.zeros((n, n)), np.zeros((n, m))
    start = 0
    for c, k in enumerate(indices):
        for i in range(k):
            for j in range(i, k):
                ref_a[start + i, start + j] = dt ** (j - i) / math.factorial(j - i)
            ref_b[start + i, c] = dt ** (k - i) / math.factorial(k - i)
        start += k
    assert np.allclose(ad, ref_a, rtol=1e-13, atol=1e-15)
    assert np.allclose(bd, ref_b, rtol=1e-13, atol=1e-18)
    # and it is the block diagonal of the single chains, each exactly
    blocks = [brunovsky_zoh(k, dt) for k in indices]
    assert np.array_equal(ad, scipy.linalg.block_diag(*[blk[0] for blk in blocks]))


@pytest.mark.parametrize(
    "indices",
    [(), (0,), (2, -1), (2.0,), (True, 1), "21", 3, (2, None), (np.int64(2), 1.5)],
)
def test_bad_indices(indices: object) -> None:
    with pytest.raises(ArgumentError):
        block_brunovsky(indices)  # type: ignore[arg-type]


def test_indices_must_sum_to_n() -> None:
    with pytest.raises(ArgumentError, match="sum to 3, not to n = 4"):
        block_brunovsky((2, 1), n=4)
    with pytest.raises(ArgumentError):
        block_brunovsky_zoh((2, 1), 0.1, n=2)
    a, _ = block_brunovsky(np.array([2, 2]), n=4)  # numpy integers are fine
    assert a.shape == (4, 4)


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf, True, "0.1"])
def test_bad_period(dt: object) -> None:
    with pytest.raises(ArgumentError):
        block_brunovsky_zoh((2, 1), dt)  # type: ignore[arg-type]


# -- controllability indices -----------------------------------------------------------------


@pytest.mark.parametrize("indices", [(1,), (4,), (2, 1), (1, 2), (2, 2), (3, 1, 2), (1, 1, 1)])
def test_indices_of_the_block_form(indices: tuple[int, ...]) -> None:
    a, b = block_brunovsky(indices)
    assert controllability_indices(a, b) == indices


def test_indices_survive_a_change_of_state_coordinates() -> None:
    rng = np.random.default_rng(0)
    a, b = block_brunovsky((3, 1, 2))
    t = rng.normal(size=(6, 6)) + 3 * np.eye(6)
    a_t = t @ a @ np.linalg.inv(t)
    b_t = t @ b
    assert controllability_indices(a_t, b_t) == (3, 1, 2)
    # inputs reordered: the indices follow their inputs
    assert controllability_indices(a_t, b_t[:, [2, 0, 1]]) == (2, 3, 1)


def test_greedy_scan_by_hand() -> None:
    # A shifts e3 -> e2 -> e1; b1 = e3, b2 = e2. Scan: b1 = e3 kept, b2 = e2 kept,
    # A b1 = e2 depends on b2 (drop input 1: kappa_1 = 1), A b2 = e1 kept, A^2 b2 = 0.
    a = np.eye(3, k=1)
    b = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    assert controllability_indices(a, b) == (1, 2)
    # a scaled copy of an input adds nothing: its index is 0
    b2 = np.column_stack([b[:, 0], 5.0 * b[:, 0]])
    assert controllability_indices(a, b2) == (3, 0)


def test_a_generic_pair_has_indices_as_equal_as_possible() -> None:
    # For a generic (A, B) the rank grows by m per power until n: indices (2, 2, 1) for n = 5.
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(5, 5)), rng.normal(size=(5, 3))
    assert controllability_indices(a, b) == (2, 2, 1)


def test_rank_increments_count_the_indices() -> None:
    rng = np.random.default_rng(2)
    for indices in [(3, 1, 2), (4, 1), (2, 2, 2)]:
        a, b = block_brunovsky(indices)
        n = a.shape[0]
        t = rng.normal(size=(n, n)) + 3 * np.eye(n)
        a, b = t @ a @ np.linalg.inv(t), t @ b
        kappa = controllability_indices(a, b)
        blocks = [np.linalg.matrix_power(a, k) @ b for k in range(n)]
        ranks = [0] + [np.linalg.matrix_rank(np.hstack(blocks[:k])) for k in range(1, n + 1)]
        for k in range(1, n + 1):
            assert sum(1 for x in kappa if x >= k) == ranks[k] - ranks[k - 1]


def test_an_uncontrollable_pair() -> None:
    # x3 is neither driven nor coupled: rank 2 of 3
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    b = np.array([[0.0], [1.0], [0.0]])
    assert controllability_indices(a, b) == (2,)
    assert controllability_indices(a, b.ravel()) == (2,)  # a 1-D b is one input


def test_tolerance_decides_near_dependence() -> None:
    a = np.zeros((2, 2))
    b = np.array([[1.0, 1.0], [0.0, 1e-7]])  # the second input is 1e-7 off the first
    assert controllability_indices(a, b, tol=1e-9) == (1, 1)
    assert controllability_indices(a, b, tol=1e-6) == (1, 0)


@pytest.mark.parametrize(
    ("a", "b", "tol"),
    [
        (np.zeros((2, 3)), np.zeros((2, 1)), 1e-9),
        (np.zeros((2, 2)), np.zeros((3, 1)), 1e-9),
        (np.zeros((2, 2)), np.zeros((2, 0)), 1e-9),
        (np.full((2, 2), np.nan), np.ones((2, 1)), 1e-9),
        (np.zeros((2, 2)), np.ones((2, 1)), 0.0),
        (np.zeros((2, 2)), np.ones((2, 1)), 1.0),
    ],
)
def test_bad_pairs(a: np.ndarray, b: np.ndarray, tol: float) -> None:
    with pytest.raises(ArgumentError):
        controllability_indices(a, b, tol)
