import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dkpos.io.associate import associate


def tum_associate(first_list, second_list, offset, max_difference):
    """The TUM RGB-D benchmark's associate.py (rgbd_benchmark_tools), transcribed as the reference."""
    first_keys = list(first_list)
    second_keys = list(second_list)
    potential_matches = [
        (abs(a - (b + offset)), a, b) for a in first_keys for b in second_keys if abs(a - (b + offset)) < max_difference
    ]
    potential_matches.sort()
    matches = []
    for _diff, a, b in potential_matches:
        if a in first_keys and b in second_keys:
            first_keys.remove(a)
            second_keys.remove(b)
            matches.append((a, b))
    matches.sort()
    return matches


times = st.lists(st.floats(0, 2, allow_nan=False), min_size=0, max_size=40, unique=True)


@settings(max_examples=200, deadline=None)
@given(a=times, b=times, offset=st.floats(-0.05, 0.05), max_diff=st.floats(0.001, 0.2))
def test_matches_tum_associate_py(a, b, offset, max_diff):
    ours = associate(a, b, max_diff, offset)
    got = [(a[i], b[j]) for i, j in ours.tolist()]
    assert got == tum_associate(a, b, offset, max_diff)


def test_kinect_streams_with_jitter_pair_up(rng):
    depth = np.arange(100) / 30 + rng.normal(0, 0.002, 100)
    rgb = np.arange(100) / 30 + 0.011 + rng.normal(0, 0.002, 100)
    rgb = np.delete(rgb, [10, 50])  # two dropped colour frames
    pairs = associate(torch.from_numpy(depth), rgb, 0.02)
    assert pairs.dtype == torch.int64 and pairs.shape == (98, 2)
    assert np.abs(depth[pairs[:, 0]] - rgb[pairs[:, 1]]).max() < 0.02
    assert 10 not in pairs[:, 0].tolist() and 50 not in pairs[:, 0].tolist()


def test_edge_cases():
    assert associate([], [1.0]).shape == (0, 2)
    assert associate([0.0], [0.5], 0.1).shape == (0, 2)
    with pytest.raises(ValueError, match="max_difference"):
        associate([0.0], [0.0], 0)
    with pytest.raises(ValueError, match="finite"):
        associate([float("nan")], [0.0])
