"""The detector's text side: BERT WordPiece tokenization and prompt phrases.

Tokenization is uncased BERT WordPiece, as Grounding DINO's text encoder expects,

The same two stages as BERT's reference ``BasicTokenizer`` + ``WordpieceTokenizer``:

1. basic: drop control characters, put spaces around CJK ideographs, split on
   whitespace, lowercase and strip accents (NFD, drop combining marks), split
   every punctuation character off as its own token;
2. wordpiece: greedy longest-match-first over the vocabulary, continuation
   pieces prefixed ``##``; a word with no full cover (or longer than
   ``max_chars_per_word``) becomes ``[UNK]``.

The vocabulary is ``vocab.txt`` of the model directory: one token per line,
id = line number (0-based).

:func:`prompt_phrases` picks what to prompt the detector with: default classes
plus cheap noun phrases of the window's baseline description (a stop-word
chunker, no tagger); :func:`phrase_label` maps a phrase to a detection label.
"""

from __future__ import annotations

import re
import unicodedata
from collections.abc import Sequence
from pathlib import Path

from pgg.errors import NotFound
from pgg.perception.runners import ModelError
from pgg.schemas import LABELS

SPECIAL_TOKENS = ("[CLS]", "[SEP]", "[UNK]")
DEFAULT_CLASSES = ("building", "path", "person", "car")
"""Phrases prompted in every window."""


def _is_punctuation(ch: str) -> bool:
    """BERT's punctuation test (ASCII symbols count too)."""
    cp = ord(ch)
    # BERT treats every non-alphanumeric ASCII symbol ("$", "^", "`") as punctuation.
    if 33 <= cp <= 47 or 58 <= cp <= 64 or 91 <= cp <= 96 or 123 <= cp <= 126:
        return True
    return unicodedata.category(ch).startswith("P")


def _is_cjk(cp: int) -> bool:
    """True for a CJK ideograph code point (BERT splits those one per token)."""
    return (0x4E00 <= cp <= 0x9FFF or 0x3400 <= cp <= 0x4DBF or 0x20000 <= cp <= 0x2A6DF
            or 0x2A700 <= cp <= 0x2CEAF or 0xF900 <= cp <= 0xFAFF or 0x2F800 <= cp <= 0x2FA1F)


def _clean(text: str) -> str:
    """Drop control characters, normalize whitespace, space out CJK ideographs."""
    out = []
    for ch in text:
        cp = ord(ch)
        if cp == 0 or cp == 0xFFFD:
            continue
        if ch in " \t\n\r" or unicodedata.category(ch) == "Zs":
            out.append(" ")
        elif unicodedata.category(ch).startswith("C"):
            continue
        elif _is_cjk(cp):
            out.append(f" {ch} ")
        else:
            out.append(ch)
    return "".join(out)


def basic_tokens(text: str) -> list[str]:
    """Lowercased, accent-stripped words and single punctuation characters of ``text``."""
    tokens: list[str] = []
    for word in _clean(text).split():
        word = unicodedata.normalize("NFD", word.lower())
        word = "".join(ch for ch in word if unicodedata.category(ch) != "Mn")
        current = ""
        for ch in word:
            if _is_punctuation(ch):
                if current:
                    tokens.append(current)
                tokens.append(ch)
                current = ""
            else:
                current += ch
        if current:
            tokens.append(current)
    return tokens


class WordPieceTokenizer:
    """Uncased BERT WordPiece over a vocabulary.

    Args:
        vocab: token -> id.
        unk_token: what a word with no cover becomes.
        max_chars_per_word: longer words become ``unk_token`` (BERT: 100).
    """

    def __init__(self, vocab: dict[str, int], unk_token: str = "[UNK]",
                 max_chars_per_word: int = 100) -> None:
        self.vocab = vocab
        self.unk_token = unk_token
        self.max_chars_per_word = max_chars_per_word

    @classmethod
    def from_file(cls, path: str | Path) -> WordPieceTokenizer:
        """Read ``vocab.txt`` (one token a line, id = line number).

        Raises:
            NotFound: the file does not exist.
            ModelError: it lacks ``[CLS]``, ``[SEP]`` or ``[UNK]``.
        """
        path = Path(path)
        if not path.is_file():
            raise NotFound(f"{path}: vocabulary file not found (BERT vocab.txt, one token a "
                           f"line)")
        lines = path.read_text(encoding="utf-8").splitlines()
        vocab: dict[str, int] = {}
        for i, line in enumerate(lines):
            vocab.setdefault(line.rstrip("\r"), i)
        missing = [t for t in SPECIAL_TOKENS if t not in vocab]
        if missing:
            raise ModelError(f"{path}: vocabulary lacks {', '.join(missing)}")
        return cls(vocab)

    @property
    def cls_id(self) -> int:
        """Id of ``[CLS]`` (start of sequence)."""
        return self.vocab["[CLS]"]

    @property
    def sep_id(self) -> int:
        """Id of ``[SEP]`` (end of sequence)."""
        return self.vocab["[SEP]"]

    def wordpiece(self, word: str) -> list[str]:
        """Greedy longest-match-first pieces of one basic token (``##`` on continuations)."""
        if len(word) > self.max_chars_per_word:
            return [self.unk_token]
        pieces: list[str] = []
        start = 0
        while start < len(word):
            end = len(word)
            piece = None
            while start < end:
                candidate = word[start:end] if start == 0 else "##" + word[start:end]
                if candidate in self.vocab:
                    piece = candidate
                    break
                end -= 1
            if piece is None:
                return [self.unk_token]
            pieces.append(piece)
            start = end
        return pieces

    def tokenize(self, text: str) -> list[str]:
        """WordPiece tokens of ``text`` (no special tokens added)."""
        return [p for word in basic_tokens(text) for p in self.wordpiece(word)]

    def ids(self, tokens: list[str]) -> list[int]:
        """Vocabulary ids of ``tokens`` (unknown ones map to ``[UNK]``)."""
        unk = self.vocab[self.unk_token]
        return [self.vocab.get(t, unk) for t in tokens]


# --- prompt phrases ---------------------------------------------------------------

def _wordset(text: str) -> frozenset[str]:
    """The whitespace-separated words of ``text``."""
    return frozenset(text.split())


#: Words that end a noun phrase: articles, pronouns, prepositions, conjunctions,
#: auxiliaries, numerals and the verbs scene descriptions use most (their -ing/-ed
#: forms are left to the participle rule of :func:`_noun_chunks`).
STOP_WORDS = _wordset("""
a an the this that these those some any each every either neither both all many several few
other another such its their his her our my your it they he she we you i there here is are
was were be been being am has have had do does did will would can could may might shall
should must not no nor and or but so yet of in on at by for from to into onto over under
near next beside besides behind between among along across through around toward towards up
down off out away about above below against with without within upon via while as than then
when where which who whom whose what why how just also very quite rather one two three four
five six seven eight nine ten dozen walk walks stand stands stood sit sits sat ride rides
rode run runs ran move moves wait waits cross crosses go goes going went come comes came
pass passes stop stops turn turns drive drives drove park parks lead leads line lines appear
appears seen see sees shown show shows visible made
""")

#: Head nouns too vague to prompt a detector with.
VAGUE_NOUNS = _wordset("""
side sides setting scene view image picture photo area areas place space background
foreground distance front left right top bottom middle center centre edge part kind type
way direction day time weather light sky lot lots group row number
""")

#: Noun (singular) -> detection label, for nouns that are not a label themselves.
SYNONYMS: dict[str, str] = {
    **dict.fromkeys(("people", "pedestrian", "man", "men", "woman", "women", "child",
                     "children", "kid", "boy", "girl", "jogger", "runner", "walker",
                     "cyclist", "passerby", "passersby", "individual", "human"), "person"),
    **dict.fromkeys(("street", "road", "sidewalk", "footway", "footpath", "walkway", "trail",
                     "lane", "pavement", "alley", "cycleway", "pathway", "promenade",
                     "driveway", "crosswalk", "track"), "path"),
    **dict.fromkeys(("house", "home", "tower", "office", "apartment", "shop", "store",
                     "church", "school", "hall", "skyscraper", "warehouse", "facade",
                     "block", "hospital", "library", "museum", "station"), "building"),
    **dict.fromkeys(("vehicle", "automobile", "suv", "van", "taxi", "sedan", "jeep",
                     "hatchback", "minivan"), "car"),
    "bike": "bicycle", "motorbike": "motorcycle", "lorry": "truck", "coach": "bus",
    "puppy": "dog", "tram": "bus", "e-scooter": "scooter",
    "traffic signal": "traffic light", "stoplight": "traffic light",
}

_WORD = re.compile(r"[a-z]+(?:[-'][a-z]+)*")
#: Words ending in -ing/-ed that are nouns, not participles.
_NOT_VERBS = frozenset(("building", "buildings", "parking", "railing", "railings", "ceiling",
                        "setting", "crossing", "crossings", "evening", "morning", "clothing",
                        "something", "string", "spring", "hundred"))


def _singular(word: str) -> str:
    """Cheap English singular of a noun (rules, no dictionary)."""
    if word.endswith("ies") and len(word) > 4:
        return word[:-3] + "y"
    if word.endswith(("ses", "xes", "ches", "shes")):
        return word[:-2]
    if word.endswith("s") and not word.endswith(("ss", "us")) and len(word) > 3:
        return word[:-1]
    return word


def _to_label(noun: str) -> str | None:
    """The label of one noun (singular or plural), via LABELS or SYNONYMS."""
    if noun in LABELS:
        return noun
    if noun in SYNONYMS:
        return SYNONYMS[noun]
    single = _singular(noun)
    return single if single in LABELS else SYNONYMS.get(single)


def phrase_label(phrase: str) -> str | None:
    """The detection label (:data:`pgg.schemas.LABELS`) of a noun phrase, or None.

    The head noun decides (the last word, or the last two for "traffic light",
    "stop sign"): a label itself, singular or plural, or a :data:`SYNONYMS`
    entry ("sidewalk" -> path, "women" -> person).
    """
    words = _WORD.findall(phrase.lower())
    if not words:
        return None
    if len(words) >= 2:
        two = _to_label(" ".join(words[-2:]))
        if two is None and words[-1] in ("light", "lights", "sign", "signs"):
            two = _to_label(" ".join((words[-2], _singular(words[-1]))))
        if two is not None:
            return two
    return _to_label(words[-1])


def _stops(word: str) -> bool:
    """True for a stop word or a number."""
    return word in STOP_WORDS or word.isdigit()


def _participle(word: str) -> bool:
    """True for an -ing (6+ letters) or -ed (5+, not -eed) word not listed as a noun."""
    if word in _NOT_VERBS:
        return False
    ing = len(word) >= 6 and word.endswith("ing")  # not "thing", "ring"
    return ing or (len(word) >= 5 and word.endswith("ed") and not word.endswith("eed"))


def _noun_chunks(text: str) -> list[list[str]]:
    """Maximal word runs between stop words; an -ing/-ed word is kept only as the
    opening adjective of a run ("paved path", "parked cars"), and ends the run
    when it follows a noun ("cars parked on"); -ly adverbs always end a run."""
    chunks: list[list[str]] = []
    for part in re.split(r"[^a-z\s'-]+", text.lower()):
        words = _WORD.findall(part)
        current: list[str] = []
        for i, word in enumerate(words):
            nxt = words[i + 1] if i + 1 < len(words) else None
            adjective = (_participle(word) and not current and nxt is not None
                         and not _stops(nxt) and not _participle(nxt))
            adverb = len(word) > 4 and word.endswith("ly")
            if _stops(word) or adverb or (_participle(word) and not adjective):
                if current:
                    chunks.append(current)
                current = []
            else:
                current.append(word)
        if current:
            chunks.append(current)
    return chunks


def prompt_phrases(description: str | None, defaults: Sequence[str] = DEFAULT_CLASSES,
                   max_phrases: int = 16) -> list[str]:
    """Detector prompt phrases: ``defaults`` then noun phrases of ``description``.

    Noun phrases are maximal runs of words between stop words, digits,
    punctuation, adverbs (-ly) and participles (-ing/-ed, except as a run's
    opening adjective): "A person is walking along a paved path, with cars
    parked" gives "person", "paved path", "cars". A phrase is dropped when
    its head noun is vague ("side", "setting"), when it repeats a phrase
    already taken, or when it is a single word whose label a default already
    covers ("cars" with "car").
    Labels come from :func:`phrase_label`. No tagger, so a verb missing from
    :data:`STOP_WORDS` can slip into a phrase; the detector then simply finds
    nothing for it.

    Args:
        description: the window's baseline description; None or "" gives
            ``defaults`` only.
        defaults: phrases always prompted, first.
        max_phrases: cap on the result (the text encoder takes 256 tokens).
    """
    phrases: list[str] = []
    for p in defaults:
        p = " ".join(_WORD.findall(p.lower()))
        if p and p not in phrases:
            phrases.append(p)
    covered = {phrase_label(p) for p in phrases} - {None}
    for words in _noun_chunks(description or ""):
        phrase = " ".join(words)
        vague = words[-1] in VAGUE_NOUNS or _singular(words[-1]) in VAGUE_NOUNS
        if vague and phrase_label(phrase) is None:
            continue
        if phrase in phrases:
            continue
        if len(words) == 1 and phrase_label(phrase) in covered:
            continue
        phrases.append(phrase)
    return phrases[:max_phrases]
