"""Extreme but finite camera and box values: a clear error naming the detection.

Before, such a window failed deep in the association, at ``observations.cov_enu[i]``
or ``observations.point_enu[i]``: arrays of no request, with nothing that said which
detection or which camera setting was wrong. The windows here skip the schema's own
bounds (``model_copy`` does not validate), as a client of the core library may.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from pgg.demo import SAMPLE
from pgg.errors import InvalidInput
from pgg.grounding import window as win
from pgg.osm.load import BUNDLED_MAP, load_map
from pgg.schemas import Window
from pgg.sim import read_recording


def _camera(**update: float) -> Callable[[Window], Window]:
    return lambda w: w.model_copy(update={"camera": w.camera.model_copy(update=update)})


def _box_edge(x1: float) -> Callable[[Window], Window]:
    def edit(w: Window) -> Window:
        frames = list(w.frames)
        f = next(i for i, fr in enumerate(frames) if fr.detections)
        first = frames[f].detections[0]
        box = (*first.bbox_xyxy_px[:2], x1, first.bbox_xyxy_px[3])
        dets = [first.model_copy(update={"bbox_xyxy_px": box}), *frames[f].detections[1:]]
        frames[f] = frames[f].model_copy(update={"detections": dets})
        return w.model_copy(update={"frames": frames})
    return edit


@pytest.mark.parametrize("edit", [
    _camera(stereo_baseline_m=1e-300), _camera(stereo_baseline_m=1e-9), _camera(fx_px=1e-6),
    _camera(fx_px=1e-320), _camera(cx_px=1e300), _box_edge(1e308)],
    ids=["baseline-1e-300", "baseline-1e-9", "fx-1e-6", "fx-1e-320", "cx-1e300", "box-1e308"])
def test_a_detection_that_projects_to_no_position_is_named(
        edit: Callable[[Window], Window]) -> None:
    window = read_recording(SAMPLE).windows[0]
    with pytest.raises(InvalidInput) as info:
        win.ground_window(load_map(BUNDLED_MAP), edit(window), win.RecordingState())
    assert info.value.field.startswith("frames[") and ".detections[" in info.value.field
    assert "stereo_baseline_m" in info.value.reason and "bbox_xyxy_px" in info.value.reason
