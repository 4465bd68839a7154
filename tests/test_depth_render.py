"""The faster depth-image assembly and jet rendering give exactly what the plain versions give.

The references below are the straightforward implementations these replaced (fill with inf,
take the minimum, clear what is left; one 3-channel LUT); any difference is a bug.
"""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from mcaptools import depth

SPECIAL = [0.0, -1.0, np.nan, np.inf, -np.inf]


def nearest_wins_reference(
    index: np.ndarray, value: np.ndarray, shape: tuple[int, int]
) -> np.ndarray:
    image = np.full(shape[0] * shape[1], np.inf, dtype=np.float32)
    np.minimum.at(image, index, value.astype(np.float32))
    image[np.isinf(image)] = 0.0
    return image.reshape(shape)


def jet_reference(d: np.ndarray, max_range_m: float) -> np.ndarray:
    grey = depth.depth_to_grey(d, max_range_m)
    lut = depth._jet_palette().reshape(1, 256, 3)
    return np.asarray(cv2.LUT(cv2.merge([grey, grey, grey]), lut))


@st.composite
def sparse_values(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    shape = (draw(st.integers(1, 30)), draw(st.integers(1, 30)))
    n = draw(st.integers(0, 2 * shape[0] * shape[1]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    index = rng.integers(0, shape[0] * shape[1], n)
    value = rng.uniform(0.01, 150.0, n).astype(np.float32)
    special = rng.random(n) < draw(st.sampled_from([0.0, 0.1, 0.5]))
    value[special] = rng.choice(SPECIAL, int(special.sum()))
    return index, value, shape


@given(sparse_values())
def test_nearest_wins_is_the_plain_minimum(
    case: tuple[np.ndarray, np.ndarray, tuple[int, int]],
) -> None:
    index, value, shape = case
    with np.errstate(invalid="ignore"):  # NaN values (kept as NaN by both)
        got = depth._nearest_wins(index, value, shape)
        want = nearest_wins_reference(index, value, shape)
    np.testing.assert_array_equal(got, want)
    assert got.dtype == np.float32 and got.shape == shape


@given(sparse_values(), st.sampled_from([1.0, 40.0, 80.0, 120.0]))
def test_jet_is_the_three_channel_lut(
    case: tuple[np.ndarray, np.ndarray, tuple[int, int]], max_range_m: float
) -> None:
    index, value, shape = case
    d = np.zeros(shape[0] * shape[1], dtype=np.float32)
    d[index] = value
    d = d.reshape(shape)
    got = depth.depth_to_jet(d, max_range_m)
    np.testing.assert_array_equal(got, jet_reference(d, max_range_m))
    assert got.dtype == np.uint8 and got.shape == (*shape, 3)
