"""`glopro track`'s orientation filter (body.smoothing) reaches the tracker and the file's config,
and changes only the written root orientation: root, shape, posture and every variance stay."""

from __future__ import annotations

import numpy as np
from helpers import tracked_with


def test_track_records_the_filter_and_it_moves_only_the_orientation(clip, tmp_path):
    # the foot lock off: it reads the orientation, so with it on the legs would differ too
    on, cfg_on = tracked_with(clip, tmp_path / "on.h5", foot_lock=False, smooth_orientation=True)
    off, cfg_off = tracked_with(clip, tmp_path / "off.h5", foot_lock=False, smooth_orientation=False)
    assert cfg_on["tracker"]["orientation"]["enabled"] and not cfg_off["tracker"]["orientation"]["enabled"]
    assert cfg_on["track"]["smooth_orientation"] and not cfg_off["track"]["smooth_orientation"]
    assert on["tracks"].keys() == off["tracks"].keys()
    turns, moved = [], 0
    for tid, a in on["tracks"].items():
        b = off["tracks"][tid]
        for key in ("camera/root", "camera/transl_var", "camera/body_pose", "camera/body_pose_var", "camera/betas"):
            assert np.array_equal(a[key], b[key]), key
        moved += int((np.abs(a["world/global_orient"] - b["world/global_orient"]) > 1e-6).any(-1).sum())
        # the world orientation's turn (rad) from each row to the next
        turn = lambda q: 2 * np.arccos(np.clip(np.abs((q[1:] * q[:-1]).sum(-1)), 0, 1))  # noqa: E731
        turns.append((turn(a["world/global_orient"]).sum(), turn(b["world/global_orient"]).sum()))
    assert moved > 0
    # a one-pole filter adds no turning: the written path turns less in all (this clip's people
    # turn for real, so much of it stays; the noise's share is tests/body/test_smoothing.py's)
    on_turn, off_turn = np.array(turns).sum(0)
    assert on_turn < off_turn
