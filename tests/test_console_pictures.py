"""A trial's picture read back from its session: the stored frame with its mask tinted, shrunk for a
half-block view, and a caption that says what was measured and what the operator did about it."""

from __future__ import annotations

import numpy as np

from console.pictures import MAX_WIDTH_PX, caption, trial_picture
from core.params import ParamSpace
from core.protocols import FailureCode, Phase, TrialRecord, TrialStatus
from core.runner import SessionConfig
from sessions.store import Store


def test_a_stored_frame_and_mask_come_back_as_the_overlay_with_its_caption(tmp_path):
    frame = np.full((720, 1280, 3), 200, np.uint8)
    mask = np.zeros((720, 1280), np.uint8)
    mask[200:500, 300:900] = 255
    params = ParamSpace().centre()
    done = TrialRecord(0, Phase.MAB, params, arm=3, status=TrialStatus.DONE, coverage=0.632)
    failed = TrialRecord(1, Phase.MAB, params, arm=4, status=TrialStatus.FAILED,
                         failure=FailureCode.UNREACHABLE, message="ik")
    with Store(tmp_path / "lab.sqlite") as store:
        store.add_garment("towel", "towel")
        sid = store.create_session("towel", SessionConfig(), backend="synthetic")
        with store.open_log(sid) as log:
            for r in (done, failed):
                log.begin(TrialRecord(r.idx, r.phase, r.params, arm=r.arm))
                log.commit(r, {}, {"frame": frame, "mask": mask} if r is done else None)
            pic = trial_picture(done, log.image_paths(0))
            none = trial_picture(failed, log.image_paths(1))
    assert pic.image.shape == (180, MAX_WIDTH_PX, 3)
    garment, table = pic.image[90, 150].astype(int), pic.image[20, 20].astype(int)
    assert np.array_equal(table, [200, 200, 200]) and abs(garment - table).sum() > 100  # tinted
    assert pic.caption == "trial 0 · mab · coverage 63.2%"
    assert none.image is None and none.caption == "trial 1 · mab · failed (unreachable) · no frame stored"


def test_the_caption_says_what_the_operator_did():
    r = TrialRecord(7, Phase.CEM, {}, status=TrialStatus.DONE, coverage=0.5, invalid=True,
                    invalid_reason="garment slipped", note="mask missed a fold")
    assert caption(r) == ("trial 7 · cem · coverage 50.0% · INVALID: garment slipped · "
                          "note: mask missed a fold")
