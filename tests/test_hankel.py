"""The reference block Hankel and its singular values, checked against the definition entry by entry."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from svfdi_stream.errors import ConfigError, DataError
from svfdi_stream.engine.hankel import block_hankel, hankel_singular_values


@settings(max_examples=60, deadline=None)
@given(p=st.integers(1, 4), L=st.integers(1, 6), K=st.integers(1, 9), seed=st.integers(0, 2**16))
def test_entries_follow_definition(p, L, K, seed):
    y = np.random.default_rng(seed).standard_normal((L + K - 1, p))
    H = block_hankel(y, rows=L, cols=K)
    assert H.shape == (p * L, K)
    for i in range(L):
        for j in range(K):
            for c in range(p):
                assert H[i * p + c, j] == y[i + j, c]


def test_scalar_hankel_is_symmetric_in_rows_and_cols():
    y = np.arange(7.0)
    np.testing.assert_array_equal(block_hankel(y, rows=3, cols=5), block_hankel(y, rows=5, cols=3).T)


@settings(max_examples=30, deadline=None)
@given(scale=st.sampled_from([1e-4, 1.0, 1e4]), seed=st.integers(0, 2**16))
def test_singular_values_scale_with_input(scale, seed):
    y = np.random.default_rng(seed).standard_normal((20, 2))
    s1 = hankel_singular_values(y, rows=4, cols=17)
    s2 = hankel_singular_values(scale * y, rows=4, cols=17)
    np.testing.assert_allclose(s2, scale * s1, rtol=1e-12)
    assert np.all(np.diff(s1) <= 0)


def test_rank_and_errors():
    y = np.random.default_rng(0).standard_normal((12, 2))
    assert hankel_singular_values(y, rows=3, cols=10, rank=2).shape == (2,)
    with pytest.raises(ConfigError):
        hankel_singular_values(y, rows=3, cols=10, rank=7)
    with pytest.raises(DataError):
        block_hankel(y, rows=3, cols=11)
    with pytest.raises(ConfigError):
        block_hankel(y, rows=0, cols=3)
