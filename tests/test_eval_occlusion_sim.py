"""s3-occlusion on the real sim, a few frames: the mask hides the mouth in the frame the estimator
sees, and the face plane and the registered head models still put the mouth near the sim's true
mouth."""

from __future__ import annotations

import numpy as np
import pytest

from feedd.eval.evaluations.s3_occlusion import ESTIMATORS, mask_mouth, run

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_mask_blacks_out_colour_and_depth_around_the_pixel_only() -> None:
    rgb = np.full((40, 60, 3), 200, dtype=np.uint8)
    depth = np.full((40, 60), 0.6, dtype=np.float32)
    mask_mouth(rgb, depth, np.array([30.2, 20.0]), (5, 3))
    assert (rgb[17:24, 25:36] == 0).all() and (depth[17:24, 25:36] == 0).all()
    assert rgb[16, 30].max() == 200 and rgb[20, 24].max() == 200 and depth[24, 30] == pytest.approx(0.6)


def test_a_masked_mouth_is_found_by_each_estimator_in_the_sim() -> None:
    result = run(seed=3, motion="drift", frames=4)
    assert result["calibrated"]
    assert result["frames"] == 4
    assert set(result["estimators"]) == set(ESTIMATORS) >= {"plane", "icp", "do"}
    for name, score in result["estimators"].items():
        assert score["errors_m"], f"{name}: no mouth in any masked frame"
        assert score["missed"] + len(score["errors_m"]) == 4 and len(score["ms"]) == 4
        times = score["times_s"]  # s after the calibration frame, one per error, at the 4 Hz frames
        assert len(times) == len(score["errors_m"]) and times == sorted(times) and times[0] > 0
        # The feeding paper's tracking figure; Table I's is < 1 cm.
        assert max(score["errors_m"]) < 0.03, f"{name}: {max(score['errors_m']):.3f} m off"
