"""Annotation messages: the hand-joined RawImage bytes are protobuf's own serialisation."""

from __future__ import annotations

import numpy as np
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from hypothesis import given
from hypothesis import strategies as st

from mcaptools.io.encode import foxglove as protos


def reference(pixels: np.ndarray, encoding: str, step: int, frame_id: str, stamp_ns: int) -> bytes:
    h, w = pixels.shape[:2]
    msg = RawImage(
        timestamp=protos.timestamp(stamp_ns),
        frame_id=frame_id,
        width=w,
        height=h,
        encoding=encoding,
        step=step,
        data=np.ascontiguousarray(pixels).tobytes(),
    )
    return msg.SerializeToString(deterministic=True)


@given(
    h=st.integers(0, 40),
    w=st.integers(0, 40),
    channels=st.sampled_from([None, 3]),
    frame_id=st.text(max_size=12),
    stamp_ns=st.integers(0, 2**62),
    seed=st.integers(0, 2**32 - 1),
)
def test_raw_image_bytes_are_protobufs_serialisation(
    h: int, w: int, channels: int | None, frame_id: str, stamp_ns: int, seed: int
) -> None:
    rng = np.random.default_rng(seed)
    if channels is None:
        pixels = rng.uniform(0, 80, (h, w)).astype(np.float32)
        got = protos.depth_image(pixels, frame_id, stamp_ns)
        want = reference(pixels.astype("<f4"), "32FC1", 4 * w, frame_id, stamp_ns)
    else:
        pixels = rng.integers(0, 256, (h, w, channels), dtype=np.uint8)
        got = protos.rgb_image(pixels, frame_id, stamp_ns)
        want = reference(pixels, "rgb8", 3 * w, frame_id, stamp_ns)
    assert got == want
    back = RawImage.FromString(got)
    assert (back.width, back.height, back.frame_id) == (w, h, frame_id)


def test_views_and_long_images_serialise_like_copies() -> None:
    """A strided view is made contiguous, and a payload past 2**21 bytes needs a 4-byte length."""
    big = np.arange(1100 * 700, dtype=np.float32).reshape(1100, 700)[:, ::-1]
    assert protos.depth_image(big, "cam", 1) == reference(big, "32FC1", 4 * 700, "cam", 1)
