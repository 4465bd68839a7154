"""One pedestrian, one id across cameras (mcaptools.track.identity)."""

from __future__ import annotations

import numpy as np
import pytest

from mcaptools.errors import UsageError
from mcaptools.track.camera import TrackPlace
from mcaptools.track.identity import FORGET_AFTER_S, CrossCameraConfig, PedestrianIds
from mcaptools.types import Boxes

S = 1_000_000_000
FRONT, LEFT = "/camera/front/image", "/camera/front_left/image"


def frame(*tracks: tuple[int, tuple[float, float] | None]) -> tuple[Boxes, list[TrackPlace]]:
    """Tracks (camera track id, world x, y or None: not located) of one camera frame."""
    boxes = Boxes.create(
        np.array([[10.0 * i, 0, 10.0 * i + 5, 10] for i, _ in tracks]).reshape(-1, 4),
        score=[0.9] * len(tracks),
        track_id=[i for i, _ in tracks],
    )
    places = [
        TrackPlace(i, np.zeros(3), 10.0, None, np.array([xy[0], xy[1], 0.0]))
        for i, xy in tracks
        if xy is not None
    ]
    return boxes, places


def ids(
    run: PedestrianIds, camera: str, stamp_ns: int, *tracks: tuple[int, tuple[float, float] | None]
) -> list[int]:
    boxes, places = run.assign(camera, stamp_ns, *frame(*tracks))
    assert sorted(p.track_id for p in places) == sorted(
        int(t) for t, (_, xy) in zip(boxes.track_id, tracks, strict=True) if xy is not None
    )
    return [int(t) for t in boxes.track_id]


def test_a_pedestrian_walking_into_the_next_camera_keeps_his_id() -> None:
    run = PedestrianIds([FRONT, LEFT])
    assert ids(run, FRONT, 0, (1, (10.0, 2.0)), (2, (12.0, -3.0))) == [1, 2]
    # the left camera's track 1 is 0.5 m from the front's first pedestrian: the same one
    assert ids(run, LEFT, S // 2, (1, (10.3, 2.4))) == [1]
    # its track 2, 1.5 m from anyone: another pedestrian
    assert ids(run, LEFT, S // 2, (1, (10.3, 2.4)), (2, (13.5, -3.0))) == [1, 3]
    # and the mapping stays once made, wherever the tracks go
    assert ids(run, LEFT, S, (1, (20.0, 2.0))) == [1]


@pytest.mark.parametrize(
    ("left", "stamp_ns", "why"),
    [
        ((10.9, 2.0), S // 2, "0.9 m from him: another person"),
        ((10.3, 2.0), 2 * S, "1.5 s after the front camera last placed him"),
        (None, S // 2, "not located by the LiDAR: nothing tells"),
    ],
)
def test_what_is_not_the_same_pedestrian_gets_a_new_id(
    left: tuple[float, float] | None, stamp_ns: int, why: str
) -> None:
    run = PedestrianIds([FRONT, LEFT], CrossCameraConfig(max_distance_m=0.8, max_gap_s=1.0))
    ids(run, FRONT, S // 2 if stamp_ns > S else 0, (1, (10.0, 2.0)))
    assert ids(run, LEFT, stamp_ns, (1, left)) == [2], why


def test_two_tracks_of_one_camera_never_share_an_id() -> None:
    run = PedestrianIds([FRONT, LEFT])
    ids(run, FRONT, 0, (1, (10.0, 2.0)))
    assert ids(run, LEFT, 0, (4, (10.1, 2.0)), (5, (10.2, 2.0))) == [1, 2]


def test_one_camera_writes_its_trackers_ids() -> None:
    run = PedestrianIds([FRONT])
    assert ids(run, FRONT, 0, (7, (1.0, 1.0)), (9, None)) == [7, 9]


def test_gone_tracks_are_forgotten() -> None:
    run = PedestrianIds([FRONT, LEFT])
    ids(run, FRONT, 0, (1, (10.0, 2.0)))
    later = int((FORGET_AFTER_S + 1) * S)
    ids(run, LEFT, later, (3, (50.0, 0.0)))
    assert run._ids[FRONT] == {} and list(run._seen) == [2]


def test_bad_bounds_are_refused() -> None:
    with pytest.raises(UsageError, match="max_distance_m >= 0"):
        CrossCameraConfig(max_distance_m=-1.0)
