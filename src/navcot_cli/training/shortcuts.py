"""The direction shortcut: how much of an SFT file's letters the options' direction words name alone.

A rule that reads no landmark, only the tuple of direction phrases on offer (stop first, e.g. ("stop",
"go back", "turn left", "go forward")), and names the place most often right for that tuple. On the
synthetic world it names the expert's letter on ~71% of the moves. That is the level where the mini
backbone's letter stops (docs/results/synthetic-world.md). A backbone that scores what this rule scores has
learnt the world's geometry, not to read the options. `build-sft --tasks vif_all` asks the filter step of
every option, so on its records the rule falls to chance.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable

OPTION_DIRECTION = re.compile(r"([A-Z])\. ([a-z ]+?) to <")
TARGET_LETTER = re.compile(r"(?:Filtered observation|Action): ([A-Z])\b")


def option_directions(prompt: str) -> tuple[str, ...]:
    """The direction phrases of the prompt's (last) Observation list, stop first (a prompt without one: none)."""
    observation = prompt[prompt.rfind("Observation: [") :].split("]", 1)[0]
    return ("stop",) + tuple(d for _, d in OPTION_DIRECTION.findall(observation))


def target_place(sample) -> int:
    """The index in `letters` of the letter a sample's completion names (its filter step's, or its action)."""
    found = TARGET_LETTER.search(sample.completion)
    return sample.letters.index(found.group(1) if found else sample.action)


def direction_key(sample) -> tuple[tuple[str, ...], int, int]:
    """What the rule sees of a sample: (its direction phrases, the target's place, how many letters)."""
    return option_directions(sample.prompt), target_place(sample), len(sample.letters)


def direction_rule_accuracy(train: Iterable[tuple], held: Iterable[tuple]) -> tuple[float, float, int]:
    """(rule accuracy, chance, moves) on `held`'s moves (targets other than stop), the rule fitted on `train`'s.

    Both are `direction_key`s of `records.SFTSample`s; chance is the mean of 1 / (moves offered). Fit and
    score on the same keys for the in-sample figure build-sft reports."""
    places: dict[tuple[str, ...], Counter] = {}
    for directions, place, _ in train:
        if place:  # the moves only: stopping is not a direction
            places.setdefault(directions, Counter())[place] += 1
    right, chance, moves = 0, 0.0, 0
    for directions, place, n_letters in held:
        if place == 0:
            continue
        seen = places.get(directions)
        right += bool(seen) and seen.most_common(1)[0][0] == place
        chance += 1 / max(1, n_letters - 1)
        moves += 1
    return (right / moves, chance / moves, moves) if moves else (0.0, 0.0, 0)
