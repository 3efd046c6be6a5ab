"""Names in the operator's language: ``name:<code>`` where a feature is tagged with one.

A Tokyo or Brussels deployment reads ``name`` in the local language (Japanese; a
bilingual "Bourse - Beurs"); with ``GroundingConfig.name_languages`` the facts, and so
the descriptions and their check, carry ``name:en`` (or the first tagged of several
languages), the local name where none is tagged.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from pgg.augment.validate import check
from pgg.errors import InvalidInput
from pgg.grounding.window import GroundingConfig
from pgg.osm import load_map
from pgg.osm.features import display_name, keep_tags
from pgg.osm.load import BUNDLED_MAP
from pgg.pipeline import LocalGrounding, Pipeline
from pgg.schemas import GroundedResult
from pgg.sim import ScenarioConfig, simulate
from pgg.state import MemoryStore
from services.grounding.settings import GroundingSettings

LAT, LON = 35.6812, 139.7671  # Tokyo Station


def _map(path: Path) -> Path:
    """A 120 m footway between three buildings: one with name:en, one with name:fr
    only, one with no other name."""
    d_lat, d_lon = 1 / 110_950, 1 / 90_390  # degrees per metre here
    nodes = [f'<node id="1" lat="{LAT:.7f}" lon="{LON:.7f}"/>',
             f'<node id="2" lat="{LAT:.7f}" lon="{LON + 120 * d_lon:.7f}"/>']
    ways = ['<way id="100"><nd ref="1"/><nd ref="2"/><tag k="highway" v="footway"/>'
            '<tag k="name" v="丸の内通り"/><tag k="name:en" v="Marunouchi Street"/></way>']
    buildings = [("東京駅", {"name:en": "Tokyo Station", "name:etymology": "east capital"}),
                 ("丸ビル", {"name:fr": "Immeuble Maru"}),
                 ("郵便局", {})]
    for b, (name, extra) in enumerate(buildings):
        x0 = 10 + 40 * b
        corners = [(12, x0), (12, x0 + 25), (32, x0 + 25), (32, x0)]
        ids = [10 * (b + 1) + k for k in range(4)]
        nodes += [f'<node id="{i}" lat="{LAT + dy * d_lat:.7f}" lon="{LON + dx * d_lon:.7f}"/>'
                  for i, (dy, dx) in zip(ids, corners, strict=True)]
        refs = "".join(f'<nd ref="{i}"/>' for i in [*ids, ids[0]])
        tags = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in
                       {"building": "yes", "building:levels": "4", "name": name, **extra}.items())
        ways.append(f'<way id="{200 + b}">{refs}{tags}</way>')
    path.write_text('<?xml version="1.0"?>\n<osm version="0.6">\n' + "\n".join(nodes + ways)
                    + "\n</osm>\n", encoding="utf-8")
    return path


def test_display_name_prefers_the_first_tagged_language() -> None:
    tags = {"name": "Bourse - Beurs", "name:fr": "Bourse", "name:nl": "Beurs", "ref": "B1"}
    assert display_name(tags) == "Bourse - Beurs"
    assert display_name(tags, ("nl", "fr")) == "Beurs"
    assert display_name(tags, ("en", "fr")) == "Bourse"
    assert display_name(tags, ("en",)) == "Bourse - Beurs"
    assert display_name({"ref": "B1", "name:en": "Stock Exchange"}, ("en",)) == "Stock Exchange"
    assert display_name({"ref": "B1"}, ("en",)) == "B1"


def test_only_language_names_are_kept() -> None:
    kept = keep_tags("building", {"building": "yes", "name": "x", "name:en": "a",
                                  "name:zh-Hans": "b", "name:sr-Latn": "c",
                                  "name:etymology": "d", "name:etymology:wikidata": "Q1",
                                  "name:left": "e", "name:ja_rm": "f"})
    assert sorted(k for k in kept if k.startswith("name")) == [
        "name", "name:en", "name:ja_rm", "name:sr-Latn", "name:zh-Hans"]
    assert GroundingConfig(name_languages=("ja_rm", "en")).name_languages == ("ja_rm", "en")


@pytest.mark.parametrize("bad", [("EN",), ("en_GB!",), ("",), "en"])
def test_bad_language_codes_are_refused(bad: object) -> None:
    with pytest.raises(InvalidInput) as info:
        GroundingConfig(name_languages=bad)  # type: ignore[arg-type]
    assert info.value.field == "name_languages"


def test_the_setting_is_parsed_and_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PGG_NAME_LANGUAGES", " en, zh-Hans ")
    cfg = GroundingSettings().grounding_config(GroundingConfig().association)
    assert cfg.name_languages == ("en", "zh-Hans")
    monkeypatch.setenv("PGG_NAME_LANGUAGES", "en,Deutsch")
    with pytest.raises(ValueError, match="name_languages") as info:
        GroundingSettings()
    assert "'Deutsch' is not a language code" in str(info.value)


def test_the_bundled_map_names_its_museum_in_english() -> None:
    fs = load_map(BUNDLED_MAP).buildings
    names = dict(zip(fs.names, fs.names_in(("en",)), strict=True))
    assert names["Liechtensteinisches Landesmuseum Vaduz"] == "Liechtenstein National Museum"
    assert names["Schloss Vaduz"] == "Schloss Vaduz"  # tagged in de, uk, zh only
    assert fs.names_in(("zh",))[fs.names.index("Schloss Vaduz")] == "瓦杜茨城堡"


def _ground(osm_map_path: Path, languages: tuple[str, ...]) -> list[GroundedResult]:
    osm_map = load_map(osm_map_path)
    recording = simulate(osm_map, ScenarioConfig(), seed=4, minutes=1.0)
    stage = LocalGrounding(osm_map, GroundingConfig(name_languages=languages))
    pipe = Pipeline(MemoryStore(), stage, config=GroundingConfig(name_languages=languages))

    async def run() -> list[GroundedResult]:
        return [GroundedResult.model_validate_json((await pipe.submit(w)).body)
                for w in recording.windows]

    return asyncio.run(run())


def test_facts_and_descriptions_carry_the_chosen_language(tmp_path: Path) -> None:
    path = _map(tmp_path / "tokyo.osm")
    local = _ground(path, ())
    english = _ground(path, ("en",))
    to_en = {"東京駅": "Tokyo Station", "丸ビル": "丸ビル", "郵便局": "郵便局",
             "丸の内通り": "Marunouchi Street"}
    stated = set()
    for a, b in zip(local, english, strict=True):
        assert len(a.facts) == len(b.facts)
        for fa, fb in zip(a.facts, b.facts, strict=True):
            assert (fa.osm_id, fa.probability) == (fb.osm_id, fb.probability)
            assert fb.name == (None if fa.name is None else to_en[fa.name])
            for ea, eb in zip(fa.evidence, fb.evidence, strict=True):
                assert eb.name == (None if ea.name is None else to_en[ea.name])
            if fb.name:
                stated.add(fb.name)
        # the template states the English names, and the check accepts them
        assert not any(local_name in b.description for local_name in ("東京駅", "丸の内通り"))
        assert check(b.description, b.facts, b.counts).ok, b.description
    assert {"Tokyo Station", "Marunouchi Street"} <= stated
    assert "Marunouchi Street" in english[0].description
