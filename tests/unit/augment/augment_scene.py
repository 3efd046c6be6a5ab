"""One hand-made window shared by the augmentation tests: its facts, counts and baseline."""

from __future__ import annotations

import json

from pgg.schemas import Fact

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
