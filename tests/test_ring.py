"""RingBuffer behaves like a bounded deque, and its windows are contiguous views."""

from collections import deque

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from svfdi_stream.errors import ConfigError, DataError
from svfdi_stream.engine.ring import RingBuffer


@settings(max_examples=150, deadline=None)
@given(
    channels=st.integers(1, 3),
    capacity=st.integers(1, 9),
    sizes=st.lists(st.integers(0, 25), min_size=1, max_size=12),
)
def test_matches_bounded_deque(channels, capacity, sizes):
    ring = RingBuffer(channels=channels, capacity=capacity)
    ref: deque = deque(maxlen=capacity)
    k = 0
    for n in sizes:
        block = np.arange(k, k + n, dtype=float)[:, None] * np.arange(1, channels + 1)
        t_ns = np.arange(k, k + n, dtype=np.int64) * 1_000_000 + 7
        ring.push(block, t_ns=t_ns)
        ref.extend(zip(block.tolist(), t_ns.tolist(), strict=True))
        k += n
        assert len(ring) == len(ref)
        assert ring.total == k
        for m in {0, len(ref) // 2, len(ref)}:
            want = list(ref)[len(ref) - m :]
            v = ring.view(m)
            assert v.shape == (m, channels)
            assert v.tolist() == [row for row, _ in want]
            assert ring.times(m).tolist() == [t for _, t in want]
            if m:  # one contiguous block of the storage: a view, not a copy
                assert np.shares_memory(v, ring._data)
                assert v.flags.c_contiguous


def test_block_larger_than_capacity_keeps_last_samples():
    ring = RingBuffer(channels=2, capacity=4)
    ring.push(np.zeros((3, 2)))
    y = np.arange(22.0).reshape(11, 2)
    ring.push(y)
    np.testing.assert_array_equal(ring.view(4), y[-4:])
    assert ring.total == 14


def test_view_is_read_only_and_clear_forgets():
    ring = RingBuffer(channels=1, capacity=3)
    ring.push(np.ones(2))
    with pytest.raises(ValueError):
        ring.view()[0, 0] = 5.0
    ring.clear()
    assert len(ring) == 0 and ring.view().shape == (0, 1)


def test_validation():
    with pytest.raises(ConfigError):
        RingBuffer(channels=0, capacity=3)
    with pytest.raises(ConfigError):
        RingBuffer(channels=2, capacity=2.5)
    ring = RingBuffer(channels=2, capacity=3)
    with pytest.raises(DataError):
        ring.push(np.zeros((2, 3)))
    with pytest.raises(DataError):
        ring.push(np.zeros((2, 2)), t_ns=np.zeros(2))  # float time stamps
    with pytest.raises(DataError):
        ring.view(1)  # more than held
