"""A baseline one-sentence scene description, as a VLM would write it from one image.

It knows only what is in view: persons walking or standing, the surface class
and kind of the way under the robot, how many buildings and cars it sees and
on which side the cars are. It never knows OSM names.
"""

from __future__ import annotations

PAVED = frozenset({"asphalt", "paved", "paving_stones", "concrete", "sett", "cobblestone",
                   "concrete:plates", "concrete:lanes", "metal", "wood", "bricks",
                   "unhewn_cobblestone", "stone", "chipseal"})
UNPAVED = frozenset({"unpaved", "gravel", "fine_gravel", "compacted", "dirt", "earth",
                     "ground", "grass", "mud", "sand", "pebblestone", "rock", "woodchips",
                     "grass_paver"})
_NUMBERS = {2: "two", 3: "three"}


def way_phrase(usage: str | None, surface: str | None) -> str:
    """``"a paved path"``, ``"an unpaved path"``, ``"a street"``... from OSM classes."""
    if usage in ("footway", "path", "cycleway", "bridleway", "steps", "track"):
        noun = "path"
    elif usage == "pedestrian":
        noun = "pedestrian street"
    elif usage in ("service", "living_street"):
        noun = "street"
    else:
        noun = "road"
    if surface in PAVED:
        return f"a paved {noun}"
    if surface in UNPAVED:
        return f"an unpaved {noun}"
    return f"a {noun}"


def describe(*, walking: int, standing: int, usage: str | None, surface: str | None,
             buildings: int, cars: int, cars_right: int) -> str:
    """The sentence for one keyframe's content (counts of what is in view)."""
    people = walking + standing
    verb = "walking" if walking >= standing else "standing"
    if people == 0:
        subject = "The robot is moving along"
    elif people == 1:
        subject = f"A person is {verb} {'along' if verb == 'walking' else 'on'}"
    else:
        count = _NUMBERS.get(people, "several").capitalize()
        subject = f"{count} people are {verb} {'along' if verb == 'walking' else 'on'}"
    text = f"{subject} {way_phrase(usage, surface)}"
    if buildings == 1:
        text += " near a building"
    elif 2 <= buildings <= 3:
        text += " near some buildings"
    elif buildings > 3:
        text += " between several buildings"
    if cars:
        side = "on the right" if 2 * cars_right > cars else "on the left"
        if 2 * cars_right == cars:
            side = "on both sides"
        what = ("a car" if cars == 1 else "two cars" if cars == 2 else
                "a few cars" if cars <= 5 else "many cars")
        verb_car = "is" if cars == 1 else "are"
        text += f", with {what} parked {side}" if cars <= 2 else \
            f", and {what} {verb_car} parked {side}"
    return text + "."
