"""The environment registry: env cards shipped in resources/envs/, name resolution and detect_env."""

from __future__ import annotations

import difflib
import functools
import math
import re
from collections import Counter
from dataclasses import dataclass

from pydantic import ValidationError

from roboscribe_mcp.models.common import DEFAULT_ROBOT
from roboscribe_mcp.models.env import EnvCandidate, EnvCard, EnvSummary
from roboscribe_mcp.paths import resources_dir
from roboscribe_mcp.errors import UnknownEnv, EnvCardError
from roboscribe_mcp.sim import robot_text
from roboscribe_mcp.sim.robot_cards import resolve_robot


@functools.cache
def _cards(robot: str = DEFAULT_ROBOT) -> dict[str, EnvCard]:
    """Every shipped card, its robot wording filled in for `robot` (cards are read-only files: once per process)."""
    folder = resources_dir() / "envs"
    cards: dict[str, EnvCard] = {}
    for path in sorted(folder.glob("*.json")):
        try:
            card = EnvCard.model_validate_json(robot_text.fill_json(path.read_text(encoding="utf-8"), robot))
        except ValidationError as exc:
            raise EnvCardError(f"env card {path} is invalid; fix the file: {exc}") from exc
        if card.name != path.stem:
            raise EnvCardError(f"env card {path} names env {card.name!r}; rename the file or the card so they agree")
        arms = " on each arm" if card.two_arm else ""
        worded = (f"{robot}{arms} (its gripper's keys, command signs and timing, and its hand's figures); "
                  f"roboscribe://envs/{card.name}/<robot> words this card for another robot")
        cards[card.name] = robot_text.with_robot_shapes(card, robot).model_copy(update={"worded_for": worded})
    if not cards:
        raise EnvCardError(f"no env cards found in {folder}; is the resources/ tree installed?")
    return cards


def list_envs() -> list[EnvSummary]:
    """Every registered env, single-arm tasks first."""
    cards = sorted(_cards().values(), key=lambda c: (c.two_arm, c.name))
    return [EnvSummary(name=c.name, description=c.description, two_arm=c.two_arm) for c in cards]


def _squash(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", name.lower())


def resolve_env(name: str) -> str:
    """The registered spelling of `name`, matched ignoring case, spaces and punctuation."""
    cards = _cards()
    if name in cards:
        return name
    by_squashed = {_squash(n): n for n in cards}
    found = by_squashed.get(_squash(name))
    if found is not None:
        return found
    close = difflib.get_close_matches(_squash(name), list(by_squashed), n=1, cutoff=0.6)
    hint = f"; did you mean {by_squashed[close[0]]!r}?" if close else "."
    raise UnknownEnv(f"unknown env {name!r}{hint}")


def get_card(name: str, robot: str | None = None) -> EnvCard:
    """The env card for `name` (any case), worded for `robot` (default: the default robot; any case)."""
    return _cards(resolve_robot(robot) if robot else DEFAULT_ROBOT)[resolve_env(name)]


# --- detect_env: bag-of-words matching against each card's keywords, object names and phrasings ---

_SPLIT_CAMEL = re.compile(r"(?<=[a-z])(?=[A-Z])")
_WORD = re.compile(r"[a-z0-9]+")
_IRREGULAR = {"hung": "hang", "boxes": "box"}
# Bonuses: a whole task phrasing or the env's own name is stronger evidence than any single word.
_PHRASE_BONUS = 2.0
_NAME_BONUS = 10.0


def _stem(word: str) -> str:
    """A crude stem that maps wipe/wiping/wiped/wipes and cube/cubes to one form."""
    if word in _IRREGULAR:
        return _IRREGULAR[word]
    if len(word) > 4:
        for suffix in ("ing", "ed", "es", "s"):
            if word.endswith(suffix) and not word.endswith("ss"):
                word = word[: -len(suffix)]
                break
    elif len(word) == 4 and word.endswith("s") and not word.endswith("ss"):
        word = word[:-1]
    if len(word) > 3 and word.endswith("e"):
        word = word[:-1]
    return word


def _stems(text: str) -> tuple[str, ...]:
    return tuple(_stem(w) for w in _WORD.findall(_SPLIT_CAMEL.sub(" ", text).lower()))


def _contains(haystack: tuple[str, ...], needle: tuple[str, ...]) -> bool:
    n = len(needle)
    return n > 0 and any(haystack[i : i + n] == needle for i in range(len(haystack) - n + 1))


@dataclass(frozen=True)
class _Index:
    """Per-card stemmed terms, and how many cards share each term (rarer terms weigh more)."""

    keywords: dict[str, tuple[tuple[str, tuple[str, ...]], ...]]
    objects: dict[str, tuple[tuple[str, tuple[tuple[str, tuple[str, ...]], ...]], ...]]
    phrases: dict[str, tuple[tuple[str, tuple[str, ...]], ...]]
    names: dict[str, tuple[str, ...]]
    card_freq: Counter

    def weight(self, stems: tuple[str, ...]) -> float:
        n = len(self.names)
        return len(stems) * (1.0 + math.log(n / max(1, self.card_freq[stems])))


@functools.cache
def _index() -> _Index:
    keywords, objects, phrases, names = {}, {}, {}, {}
    freq: Counter = Counter()
    for card in _cards().values():
        # Keywords that stem alike (cube, cubes) would count twice: keep the first.
        unique: dict[tuple[str, ...], tuple[str, tuple[str, ...]]] = {}
        for k in card.keywords:
            unique.setdefault(_stems(k), (k, _stems(k)))
        kw = tuple(unique.values())
        objs = tuple(
            (o.name, tuple((a, _stems(a)) for a in (o.aliases or [o.name]))) for o in card.objects
        )
        keywords[card.name] = kw
        objects[card.name] = objs
        phrases[card.name] = tuple((s, _stems(s)) for s in card.synonyms)
        names[card.name] = _stems(card.name)
        terms = {s for _, s in kw} | {s for _, aliases in objs for _, s in aliases}
        freq.update(terms)
    return _Index(keywords, objects, phrases, names, freq)


def _score(index: _Index, name: str, words: tuple[str, ...]) -> tuple[float, list[str]]:
    score, reasons = 0.0, []
    for text, stems in index.keywords[name]:
        if _contains(words, stems):
            score += index.weight(stems)
            reasons.append(f"keyword {text!r}")
    # Objects count in proportion to how many of the card's objects the description names, so
    # "the can" favours PickPlaceCan over PickPlace (which needs all four objects).
    objects = index.objects[name]
    matched = []
    for obj_name, aliases in objects:
        hits = [(index.weight(stems), text) for text, stems in aliases if _contains(words, stems)]
        if hits:
            weight, text = max(hits)
            matched.append(weight)
            reasons.append(f"object {obj_name} ({text!r})")
    if matched:
        score += sum(matched) * len(matched) / len(objects)
    for text, stems in index.phrases[name]:
        if _contains(words, stems):
            score += _PHRASE_BONUS * len(stems)
            reasons.append(f"phrase {text!r}")
    if _contains(words, index.names[name]):
        score += _NAME_BONUS
        reasons.append("names the env")
    return score, reasons


def detect_env(description: str, top_k: int = 5) -> list[EnvCandidate]:
    """Envs ranked by how well their keywords, objects and phrasings match a plain-language task."""
    index = _index()
    words = _stems(description)
    ranked = []
    for name in index.names:
        score, reasons = _score(index, name, words)
        if score > 0:
            ranked.append(EnvCandidate(name=name, score=round(score, 3), reasons=reasons))
    ranked.sort(key=lambda c: (-c.score, c.name))
    return ranked[: max(0, top_k)]
