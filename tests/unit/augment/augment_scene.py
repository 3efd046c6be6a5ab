"""One hand-made window shared by the augmentation tests: its facts, counts and baseline."""

from __future__ import annotations

import json
from collections.abc import Sequence

from pgg.schemas import Fact, Window

FACTS = [
    Fact(kind="person", track_id="Person_01", speed_kmh=5.04, speed_sigma_kmh=0.3),
    Fact(kind="path", track_id="robot", osm_id="way/3", usage="footway", surface="sand",
         name="Städtle"),
    Fact(kind="building", track_id="b1", osm_id="way/7", name="Rathaus Vaduz", probability=0.9),
    Fact(kind="building", track_id="b2", osm_id="way/8", name="Post", probability=0.2),  # unsure
]
COUNTS = {"car": 3, "person": 1}
BASELINE = "A person in a red jacket walks along a sandy path past a large white building."
GOOD = ("A person in a red jacket, Person_01, walks at 5 km/h along the sand footway Städtle "
        "past a large white building, the Rathaus Vaduz; three cars are parked nearby.")
NO_BUILDING = GOOD.replace(", the Rathaus Vaduz", "")
INVENTED = GOOD.replace("the Rathaus Vaduz", "the Rathaus Vaduz next to the Kunstmuseum")
DROPPED = "Person_01 walks at 5 km/h on the sand footway Städtle near Rathaus Vaduz. 3 cars."


def answer(text: str) -> str:
    """The structured answer a model gives."""
    return json.dumps({"description": text})


JPEG = b"\xff\xd8\xff\xe0" + bytes(16)
"""Enough of a JPEG file for the mime sniffing (the scripted server decodes nothing)."""
PNG = b"\x89PNG\r\n\x1a\n" + bytes(16)
VLM_SAYS = "A person is walking along a paved path near a building, with cars parked on the left."


def window(times: Sequence[float], images: Sequence[bytes | None] | None = None, *,
           t_start_s: float | None = None, t_end_s: float | None = None,
           description: str | None = None) -> Window:
    """A window with one frame per time, each with its left image (None: no images)."""
    images = list(images) if images is not None else [JPEG] * len(times)
    frames = [{"t_s": t, "pose": {"lat_deg": 47.14, "lon_deg": 9.52}}
              | ({"images": {"left": {"data": img}}} if img is not None else {})
              for t, img in zip(times, images, strict=True)]
    return Window.model_validate({
        "robot_id": "r", "recording_id": "rec", "window_id": "rec/0", "seq": 0,
        "t_start_s": times[0] if t_start_s is None else t_start_s,
        "t_end_s": times[-1] if t_end_s is None else t_end_s,
        "camera": {"width_px": 100, "height_px": 100, "fx_px": 50.0, "fy_px": 50.0,
                   "cx_px": 50.0, "cy_px": 50.0},
        "frames": frames, "description": description})
