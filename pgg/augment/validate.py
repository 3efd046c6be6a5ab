"""Check a rewritten description against the facts it must carry.

Three rules, each a cheap lexical test (no model):

* **missing** -- every confident fact is stated: building names (or
  addresses), the number of buildings with neither, path usage and surface
  words, person pseudonyms, person speeds (a number followed by km/h within
  :data:`SPEED_TOLERANCE_KMH`), counts (digits or number words followed, within
  two words, by the class noun).
* **foreign** -- no name or number appears that is neither in the facts nor in
  the baseline: ``Person_NN`` pseudonyms, numbers (plain, with km/h, and with a
  length unit: ``40 m``, ``40m``, ``40 metres``; a distance is backed only by a
  fact's distance rounded to whole metres, as the prompt carries it), and
  capitalised tokens that are not sentence-initial (a capitalised run such as
  "The Kunsthaus" is checked word by word; a lone sentence-initial word is not,
  since "Pedestrians" and "Nearby" start sentences too -- a known blind spot),
  and every word in a script without letter case ("新宿駅", "الكورنيش"): names
  on a map of Japan or Egypt have no capitals to tell them by. A speed in m/s,
  mph or knots is converted and checked as a speed in km/h, and a speed stated
  right after a pseudonym must be that person's (not another fact's speed, nor
  a number the baseline carries); a house number after a word of a fact's name
  must make a fact's address ("Äulestrasse 5" is foreign where the fact is
  "Äulestrasse 22", even if 5 is some speed); a surface material
  (:data:`SURFACE_MATERIALS`) must be a path fact's or the baseline's.
* **dropped_baseline** -- at least :data:`BASELINE_KEEP` of the baseline's
  content words (crudely stemmed) survive in the text.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from pgg.augment.facts import FactSheet, fact_sheet
from pgg.schemas import Fact

SPEED_TOLERANCE_KMH = 1.0
"""A stated speed may differ from the fact by this much (rounding to whole km/h, and a margin)."""
BASELINE_KEEP = 0.6
"""Least share of the baseline's content words the text must keep. A rewrite that
adds facts keeps nearly all (>= 0.8 in practice); one that replaces the baseline
keeps a few function-like nouns (<= 0.3); 0.6 sits between and tolerates rephrasing."""



def _wordlist(text: str) -> list[str]:
    return text.split()


NUMBER_WORDS: dict[str, int] = {w: i for i, w in enumerate(_wordlist(
    "zero one two three four five six seven eight nine ten eleven twelve thirteen fourteen "
    "fifteen sixteen seventeen eighteen nineteen twenty"))} | {
    "thirty": 30, "forty": 40, "fifty": 50, "sixty": 60, "seventy": 70, "eighty": 80,
    "ninety": 90, "hundred": 100}
STOPWORDS = frozenset(_wordlist(
    "the and with that this there their they them then than from into onto over under near "
    "along past while where when which who whom whose what are was were been being has have "
    "had its it's his her our your for not but nor yet also some any all each every other "
    "such very just only about around between behind front left right side next one two "
    "can could would should will may might must shall does did doing out off down upon "
    "scene view image frame"))
COMMON_CAPITALISED = frozenset(_wordlist(
    "a an the in on at near along next to there this these those it its he she they we "
    "behind beside further ahead on one two three several many some both and but while as "
    "meanwhile also nearby across around past from with by of for building person km"))

_WORD = re.compile(r"[^\W\d_][\w'\u2019-]*")
_DIGITS = r"\d{1,3}(?:,\d{3})+(?:\.\d+)?|\d+(?:[.,]\d+)?"
"""A number in digits: thousands grouped by commas ("5,000", "1,250.5"; English, as the
prompt asks) before a decimal comma or point ("1,5", "1.5")."""
_NUMBER = re.compile(rf"(?<![\w.,])({_DIGITS})(?![\w]|[.,]\d)")
_TENS = {"twenty": 20, "thirty": 30, "forty": 40, "fifty": 50, "sixty": 60, "seventy": 70,
         "eighty": 80, "ninety": 90}
_COMPOUND = re.compile(r"(?<![\w-])(" + "|".join(_TENS) + r")[-\s]+(one|two|three|four|five|"
                       r"six|seven|eight|nine)(?![\w-])", re.IGNORECASE)
_HUNDREDS = re.compile(r"(?<![\w-])(\d+)\s+hundred(?![\w-])", re.IGNORECASE)
_SPEED_UNIT = re.compile(
    r"\s*(?:km/h|kmh|kph|km per hour|kilomet(?:er|re)s? (?:per|an) hour)", re.IGNORECASE)
_OTHER_SPEED_UNITS: tuple[tuple[re.Pattern[str], float], ...] = (
    (re.compile(r"\s*(?:m/s|mps|met(?:er|re)s? (?:per|a) second)(?!\w)", re.IGNORECASE), 3.6),
    (re.compile(r"\s*(?:mph|miles? (?:per|an) hour)(?!\w)", re.IGNORECASE), 1.609344),
    (re.compile(r"\s*(?:knots?|kn|kts?)(?!\w)", re.IGNORECASE), 1.852),
)
"""Speed units other than km/h, with the factor to km/h: a speed stated in them is
read as a speed (and checked in km/h), not as a bare number the facts happen to hold
("5 km/h (5 m/s)" says 18 km/h)."""
SURFACE_MATERIALS: dict[str, tuple[str, ...]] = {
    "asphalt": ("asphalt",), "concrete": ("concrete",), "gravel": ("gravel",),
    "sand": ("sand",), "dirt": ("dirt",), "sett": ("sett", "cobblestone"),
    "cobblestone": ("cobblestone", "sett"), "paving stones": ("paving stones", "paving stone"),
}
"""Surface materials a text may not state unless a path fact (or the baseline) has them,
each with the fact surface words that back it ("cobblestone" for a ``sett`` path). Generic
"paved"/"unpaved" are left out: a rewrite may generalise."""
_CLAUSE_END = re.compile(r"[.!?;](?:\s|$)")
_LENGTH_UNIT = re.compile(r"\s*(?:m|metres?|meters?)(?!\w|/)", re.IGNORECASE)
_PSEUDONYM = re.compile(r"(?<!\w)Person[_ ]?\d+(?!\w)", re.IGNORECASE)
_SENTENCE_START = re.compile(r"(?:^|[.!?:;]\s+|\n\s*|[\"“(]\s*)$")
_LOOKBACK = 64
"""Characters before a word that :func:`_sentence_initial` reads (a longer run of
blanks before it reads as no sentence start)."""


@dataclass(frozen=True)
class Verdict:
    """The outcome of :func:`check`.

    Attributes:
        ok: no fact missing, nothing foreign, baseline kept.
        missing: facts not found, e.g. ``"building: Rathaus Vaduz"``.
        foreign: names or numbers backed by neither facts nor baseline,
            e.g. ``"name: Kunsthaus"``, ``"speed: 30 km/h"``, ``"distance: 120 m"``.
        dropped_baseline: the text keeps under :data:`BASELINE_KEEP` of the
            baseline's content words.
        baseline_overlap: the share it keeps (1.0 for an empty baseline).
    """

    ok: bool
    missing: list[str] = field(default_factory=list)
    foreign: list[str] = field(default_factory=list)
    dropped_baseline: bool = False
    baseline_overlap: float = 1.0


def _stem(word: str) -> str:
    w = word.lower().strip("'\u2019-")
    for _ in range(2):
        for suffix in ("ing", "ed", "es", "s"):
            if w.endswith(suffix) and len(w) - len(suffix) >= 3:
                w = w[: -len(suffix)]
                break
    return w


def _phrase(words: str, *, plural: bool = False, exact_case: bool = False) -> re.Pattern[str]:
    body = r"\s+".join(re.escape(w) for w in words.split())
    return re.compile(rf"(?<!\w){body}{'(?:s|es)?' if plural else ''}(?!\w)",
                      0 if exact_case else re.IGNORECASE)


def _has_name(text: str, name: str) -> bool:
    short = len(name) <= 3 and name.isupper()  # "A" or "B2": match the case, not every "a"
    return bool(_phrase(name, exact_case=short).search(text))


def _number_value(token: str) -> float | None:
    if token.lower() in NUMBER_WORDS:
        return float(NUMBER_WORDS[token.lower()])
    try:
        if re.fullmatch(r"\d{1,3}(?:,\d{3})+(?:\.\d+)?", token):
            return float(token.replace(",", ""))  # "5,000" is five thousand, not 5.0
        return float(token.replace(",", "."))
    except ValueError:
        return None


def _numbers_in_digits(text: str) -> str:
    """``text`` with compound number words in digits: "twenty-five" -> "25", "three
    hundred" -> "300". Read word by word, "twenty-five km/h" was five km/h and
    "twenty-three cars" three cars."""
    text = _COMPOUND.sub(lambda m: str(_TENS[m.group(1).lower()]
                                       + NUMBER_WORDS[m.group(2).lower()]), text)
    text = re.sub(r"(?<![\w-])(" + "|".join(w for w in NUMBER_WORDS if w != "hundred")
                  + r")(?=\s+hundred(?![\w-]))",
                  lambda m: str(NUMBER_WORDS[m.group(1).lower()]), text, flags=re.IGNORECASE)
    return _HUNDREDS.sub(lambda m: str(int(m.group(1)) * 100), text)


def _speeds(text: str) -> list[tuple[str, float]]:
    """Every ``<number> km/h`` in ``text``: (as written, value)."""
    found = []
    num = "|".join(NUMBER_WORDS)
    for m in re.finditer(rf"(?<![\w.,])({_DIGITS}|{num})(?={_SPEED_UNIT.pattern})", text,
                         re.IGNORECASE):
        value = _number_value(m.group(1))
        if value is not None:
            found.append((m.group(1), value))
    return found


def _has_count(text: str, noun: str, value: int) -> bool:
    num = "|".join(NUMBER_WORDS) + ("|a|an|single" if value == 1 else "")
    noun_re = r"[\s_]+".join(re.escape(w) for w in noun.split())  # "traffic_light(s)"
    pattern = rf"(?<![\w.,])(\d+|{num})\s+(?:[\w-]+\s+){{0,2}}?{noun_re}(?:s|es)?(?!\w)"
    for m in re.finditer(pattern, text, re.IGNORECASE):
        token = m.group(1).lower()
        if token in ("a", "an", "single") or _number_value(token) == value:
            return True
    return False


def _missing(text: str, sheet: FactSheet) -> list[str]:
    out = [f"building: {b}" for b in sheet.buildings if not _has_name(text, b)]
    for p in sheet.paths:
        if not _phrase(p.usage, plural=True).search(text):
            out.append(f"path usage: {p.usage}")
        if p.surface and not _phrase(p.surface).search(text):
            out.append(f"path surface: {p.surface}")
    stated = [v for _, v in _speeds(text)]
    for person in sheet.persons:
        if not _phrase(person.pseudonym).search(text):
            out.append(f"person: {person.pseudonym}")
        if person.speed_kmh is not None and not any(
                abs(v - person.speed_kmh) <= SPEED_TOLERANCE_KMH for v in stated):
            out.append(f"speed: {person.pseudonym} {round(person.speed_kmh)} km/h")
    out += [f"count: {v} {k}" for k, v in sorted(sheet.counts.items())
            if not _has_count(text, k.replace("_", " "), v)]
    if sheet.unnamed_buildings and not _has_count(_without_names(text, sheet), "building",
                                                  sheet.unnamed_buildings):
        out.append(f"unnamed buildings: {sheet.unnamed_buildings}")
    return out


def _names_of(sheet: FactSheet) -> list[str]:
    names = [*sheet.buildings, *(p.name for p in sheet.paths if p.name)]
    return sorted(names, key=len, reverse=True)


def _without_names(text: str, sheet: FactSheet) -> str:
    """``text`` with the sheet's names blanked out (names may hold digits: "Haus 12")."""
    for name in _names_of(sheet):
        text = _phrase(name).sub(" ", text)
    return text


def _foreign(text: str, sheet: FactSheet, baseline: str) -> list[str]:
    out: list[str] = []
    known_people = {p.pseudonym.lower() for p in sheet.persons} | {
        m.group(0).lower() for m in _PSEUDONYM.finditer(baseline)}
    for m in _PSEUDONYM.finditer(text):
        if m.group(0).lower() not in known_people and f"person: {m.group(0)}" not in out:
            out.append(f"person: {m.group(0)}")
    # names may hold digits ("Haus 12"): blank them before reading numbers
    scrubbed = _without_names(_PSEUDONYM.sub(" ", text), sheet)
    base_numbers = {v for t in _NUMBER.findall(baseline) if (v := _number_value(t)) is not None}
    base_numbers |= {float(NUMBER_WORDS[w.lower()]) for w in _WORD.findall(baseline)
                     if w.lower() in NUMBER_WORDS}
    speeds = [p.speed_kmh for p in sheet.persons if p.speed_kmh is not None]
    distances = {float(d) for d in sheet.distances_m()}
    allowed = base_numbers | {float(v) for v in sheet.counts.values()} | {
        float(sheet.unnamed_buildings)} | {
        float(len(sheet.persons))} | {float(round(s)) for s in speeds} | distances
    speed_spans: set[int] = set()  # numbers read with a unit, not again as plain numbers
    for label, start in _foreign_addresses(scrubbed, sheet, baseline):
        out.append(label)
        speed_spans.add(start)
    number = rf"(?<![\w.,])({_DIGITS}|{'|'.join(NUMBER_WORDS)})"
    for m in re.finditer(rf"{number}(?={_SPEED_UNIT.pattern})", scrubbed, re.IGNORECASE):
        speed_spans.add(m.start(1))
        value = _number_value(m.group(1))
        if value is None or value in base_numbers:
            continue
        if not any(abs(value - s) <= SPEED_TOLERANCE_KMH for s in speeds):
            out.append(f"speed: {m.group(1)} km/h")
    for unit, to_kmh in _OTHER_SPEED_UNITS:
        for m in re.finditer(rf"{number}(?={unit.pattern})", scrubbed, re.IGNORECASE):
            speed_spans.add(m.start(1))
            value = _number_value(m.group(1))
            if value is None or value in base_numbers:
                continue
            if not any(abs(value * to_kmh - s) <= SPEED_TOLERANCE_KMH for s in speeds):
                said = m.group(1) + unit.match(scrubbed, m.end()).group(0)  # type: ignore[union-attr]
                out.append(f"speed: {said.strip()} ({value * to_kmh:.0f} km/h)")
    for m in re.finditer(rf"{number}(?={_LENGTH_UNIT.pattern})", scrubbed, re.IGNORECASE):
        if m.start(1) in speed_spans:
            continue
        speed_spans.add(m.start(1))
        value = _number_value(m.group(1))
        if value is not None and value not in base_numbers and value not in distances:
            out.append(f"distance: {m.group(1)} m")
    for m in _NUMBER.finditer(scrubbed):
        value = _number_value(m.group(1))
        if m.start(1) not in speed_spans and value is not None and value not in allowed:
            out.append(f"number: {m.group(1)}")
    for m in _WORD.finditer(scrubbed):
        word = m.group(0).lower()
        if (m.start() not in speed_spans and word in NUMBER_WORDS and word not in ("one", "zero")
                and float(NUMBER_WORDS[word]) not in allowed):
            out.append(f"number: {m.group(0)}")
    out += _foreign_surfaces(scrubbed, sheet, baseline)
    out += [f"name: {n}" for n in _foreign_names(scrubbed, sheet, baseline)]
    out += _misattributed_speeds(text, sheet, baseline)
    return out


def _foreign_surfaces(scrubbed: str, sheet: FactSheet, baseline: str) -> list[str]:
    """Surface materials (:data:`SURFACE_MATERIALS`) no path fact has: "a sand footway
    paved with asphalt" states a second, wrong surface and still carries the right one."""
    backing = " ".join([baseline, *(p.surface or "" for p in sheet.paths)])
    return [f"surface: {word}" for word, backed_by in SURFACE_MATERIALS.items()
            if _phrase(word, plural=True).search(scrubbed)
            and not any(_phrase(b, plural=True).search(backing) for b in backed_by)]


_NAMED_NUMBER = re.compile(r"([^\W\d_][\w'\u2019-]*)[ \t]+(\d+[^\W\d_]?)(?![\w]|[.,]\d)")


def _foreign_addresses(scrubbed: str, sheet: FactSheet,
                       baseline: str) -> list[tuple[str, int]]:
    """A word of a fact's name followed by a house number, left after the facts' names
    were blanked (``scrubbed``): "Äulestrasse 5" where the fact is "Äulestrasse 22".
    The number alone may be some other fact's (a speed of 5 km/h), so the plain number
    rule passes it; as part of an address it names a building that is not in the facts.
    Returns (item, where its number starts) pairs."""
    name_words = {_stem(w) for w in _WORD.findall(" ".join(_names_of(sheet)))}
    out = []
    for m in _NAMED_NUMBER.finditer(scrubbed):
        word, number = m.group(1), m.group(2)
        if (word[0].isupper() and word.lower() not in COMMON_CAPITALISED
                and _stem(word) in name_words
                and not _phrase(f"{word} {number}").search(baseline)):
            out.append((f"address: {word} {number}", m.start(2)))
    return out


def _misattributed_speeds(text: str, sheet: FactSheet, baseline: str) -> list[str]:
    """Speeds stated right after a person's pseudonym (up to the next pseudonym or the
    clause's end) of which none is that person's: "Person_01 walks at 12 km/h" where
    Person_01 walks at 5 and Person_02 at 12. Each number is some fact's speed, so the
    other rules pass it. A pairing the baseline itself makes is the robot's and kept."""
    speed_of = {p.pseudonym.lower(): p.speed_kmh for p in sheet.persons
                if p.speed_kmh is not None}
    if not speed_of:
        return []
    base_numbers = {v for t in _NUMBER.findall(baseline) if (v := _number_value(t)) is not None}

    def known(raw: float, kmh: float) -> bool:  # else the foreign rule names it already
        return raw in base_numbers or any(
            abs(kmh - s) <= SPEED_TOLERANCE_KMH for s in speed_of.values())

    mentions = list(_PSEUDONYM.finditer(text))
    base_lower = baseline.lower()
    out: list[str] = []
    for i, m in enumerate(mentions):
        speed = speed_of.get(m.group(0).lower().replace(" ", "_"))
        if speed is None:
            continue
        end = mentions[i + 1].start() if i + 1 < len(mentions) else len(text)
        if (stop := _CLAUSE_END.search(text, m.end(), end)) is not None:
            end = stop.start()
        clause = text[m.end():end]
        stated = [(f"{t} km/h", v, v) for t, v in _speeds(clause)] + _other_speeds(clause)
        if any(abs(kmh - speed) <= SPEED_TOLERANCE_KMH for _, _, kmh in stated):
            continue
        stated = [x for x in stated if known(x[1], x[2])]
        if not stated:
            continue
        if m.group(0).lower() in base_lower:
            continue
        out.append(f"speed: {m.group(0)} {stated[0][0]}")
    return out


def _other_speeds(text: str) -> list[tuple[str, float, float]]:
    """Every speed in a unit of :data:`_OTHER_SPEED_UNITS`: (as written, number, km/h)."""
    found = []
    for unit, to_kmh in _OTHER_SPEED_UNITS:
        for m in re.finditer(rf"(?<![\w.,])({_DIGITS})({unit.pattern})", text):
            value = _number_value(m.group(1))
            if value is not None:
                found.append((m.group(1) + " " + m.group(2).strip(), value, value * to_kmh))
    return found


def _foreign_names(text: str, sheet: FactSheet, baseline: str) -> list[str]:
    vocab = {_stem(w) for w in _WORD.findall(" ".join([
        baseline, *sheet.buildings, *(p.name or "" for p in sheet.paths),
        *(p.usage for p in sheet.paths), *(p.surface or "" for p in sheet.paths),
        *sheet.counts]))}
    words = list(_WORD.finditer(text))
    found: list[str] = []
    i = 0
    while i < len(words):
        if not _name_like(words[i].group(0)):
            i += 1
            continue
        run = [words[i]]
        while (i + len(run) < len(words) and _name_like(words[i + len(run)].group(0))
               and text[run[-1].end():words[i + len(run)].start()].strip() == ""):
            run.append(words[i + len(run)])
        initial = _sentence_initial(text, run[0].start())
        i += len(run)
        if initial and len(run) == 1 and not _caseless(run[0].group(0)):
            continue
        bad = [w.group(0) for w in run
               if _stem(w.group(0)) not in vocab and w.group(0).lower() not in COMMON_CAPITALISED]
        if bad and " ".join(bad) not in found:
            found.append(" ".join(bad))
    return found


def _sentence_initial(text: str, start: int) -> bool:
    """Whether the word at ``start`` begins a sentence (or a quote, a bracket, a line).

    Reads a bounded look-back (:data:`_LOOKBACK` characters) rather than the whole
    prefix: a search over ``text[:start]`` per capitalised word made the check
    quadratic, seconds of CPU on a 100 kB answer that no deadline can interrupt.
    """
    return start == 0 or bool(_SENTENCE_START.search(text, max(0, start - _LOOKBACK), start))


def _caseless(word: str) -> bool:
    """Whether ``word`` has letters of a script without letter case (Han, kana, Hangul,
    Arabic, Hebrew, Thai, Devanagari...): in an English description, a name."""
    return any(ch.isalpha() and not ch.isupper() and not ch.islower() for ch in word)


def _name_like(word: str) -> bool:
    """Capitalised, or in a script without case (:func:`_caseless`)."""
    return word[0].isupper() or _caseless(word)


def _content_stems(text: str) -> set[str]:
    return {_stem(w) for w in _WORD.findall(text)
            if len(w) >= 3 and w.lower() not in STOPWORDS}


def baseline_overlap(text: str, baseline: str) -> float:
    """Share of the baseline's content-word stems found in ``text`` (1.0 if it has none)."""
    base = _content_stems(baseline)
    if not base:
        return 1.0
    return len(base & _content_stems(text)) / len(base)


def check(text: str, facts: Sequence[Fact] | FactSheet, counts: Mapping[str, int] | None = None,
          baseline: str | None = None) -> Verdict:
    """Check ``text`` against the facts of its window and its baseline.

    Args:
        text: the rewritten description.
        facts: the window's grounded facts (or an already built :class:`FactSheet`;
            then ``counts`` is ignored).
        counts: unique tracks per counted class in the window.
        baseline: the description the rewrite started from (None when absent).

    Returns:
        The verdict with the missing and foreign items, in text order per rule.
    """
    sheet = facts if isinstance(facts, FactSheet) else fact_sheet(facts, counts)
    if not any(_numbers_in_digits(n) != n for n in _names_of(sheet)):  # "Forty Two Club"
        text, baseline = _numbers_in_digits(text), _numbers_in_digits(baseline or "")
    base = baseline or ""
    missing = _missing(text, sheet)
    foreign = _dedupe(_foreign(text, sheet, base))
    overlap = baseline_overlap(text, base)
    dropped = overlap < BASELINE_KEEP
    return Verdict(ok=not (missing or foreign or dropped), missing=missing, foreign=foreign,
                   dropped_baseline=dropped, baseline_overlap=round(overlap, 3))


def _dedupe(items: Iterable[str]) -> list[str]:
    return list(dict.fromkeys(items))
