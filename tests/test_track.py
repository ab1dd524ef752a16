"""The sequence prior's bookkeeping (wirenet.track); its effect on runs is in test_detect.py."""

import pytest

from wirenet.track import TrackParams, WireTracks, frame_of


def test_frame_numbers_come_from_trailing_digits():
    assert frame_of("a/b/00042.jpg") == ("a/b", 42)
    assert frame_of("a/b/frame_7.png") == ("a/b", 7)
    assert frame_of("a/b/left.png") is None
    assert frame_of("a/b/7left.png") is None


def test_windows_follow_the_last_wire_of_the_same_folder_only():
    tracks = WireTracks(TrackParams(max_gap=3, gate=2.0, gate_per_frame=1.0))
    assert tracks.window("s/00001.jpg", width=4000) is None  # nothing seen yet
    tracks.update("s/00001.jpg", True, 1000.123456, width=4000)
    assert tracks.window("s/00002.jpg", width=4000) == pytest.approx((997.1235, 1003.1235))
    assert tracks.window("s/00004.jpg", width=4000) == pytest.approx((995.1235, 1005.1235))
    assert tracks.window("s/00005.jpg", width=4000) is None  # more than max_gap frames later
    assert tracks.window("s/00001.jpg", width=4000) is None  # not after the wire
    assert tracks.window("other/00002.jpg", width=4000) is None  # another sequence
    assert tracks.window("s/00002.jpg", width=1000) is None  # frames of another size: another sequence
    tracks.update("s/00001.jpg", True, 250.0, width=1000)
    assert tracks.window("s/00002.jpg", width=1000) == pytest.approx((249.25, 250.75))  # gate scaled to the width
    tracks.update("s/00002.jpg", False, None, width=4000)  # a frame without a wire leaves the track as it was
    assert tracks.window("s/00003.jpg", width=4000) == pytest.approx((996.1235, 1004.1235))
    tracks.update("s/00003.jpg", True, 1001.0, width=4000)
    assert tracks.window("s/00004.jpg", width=4000) == pytest.approx((998.0, 1004.0))
