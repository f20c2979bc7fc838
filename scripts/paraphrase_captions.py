#!/usr/bin/env python3
"""Paraphrases of a dataset's test captions in words the synthetic templates never use, for
`m2dm eval --paraphrases FILE` (how a text encoder carries wording it was not trained on).

Reads DATA/test.txt and DATA/texts/ID.txt (the HumanML3D layout) and writes a JSON object mapping every distinct
test caption, exactly as in its file, to its paraphrase. The rewriting is a fixed table of phrase substitutions
(verbs, nouns, adverbs and connectives of m2dm's synthetic captions → synonyms outside their lexicon); left/right,
body parts and counts keep their words or get synonyms that keep the meaning. The script checks that every
paraphrase differs from its caption, that none is a caption of any split, and reports how many of its words are
outside the vocabulary of the training captions.

    python3 scripts/paraphrase_captions.py --data DATA --out paraphrases.json
"""

import argparse
import json
import pathlib
import re

# Applied in order; each pattern matches whole words, case-insensitively.
SUBSTITUTIONS = [
    (r"a person|the person|a human", "an individual"),
    (r"someone", "somebody"),
    (r"a man", "a guy"),
    (r"a woman", "a lady"),
    (r"a figure", "a character"),
    (r"and then", "and afterwards"),
    (r", then", ", next"),
    (r", after that", ", subsequently"),
    (r"and finally", "and lastly"),
    (r"three times", "thrice"),
    (r"twice", "a couple of times"),
    (r"two times", "a couple of times"),
    (r"a few times", "several times"),
    (r"once", "one time"),
    (r"walks", "paces"),
    (r"strolls", "ambles"),
    (r"hurries", "rushes"),
    (r"moves", "advances"),
    (r"takes a few steps", "paces a bit"),
    (r"jogs", "trots"),
    (r"runs", "races"),
    (r"sprints", "bolts"),
    (r"dashes", "darts"),
    (r"jumps", "springs"),
    (r"leaps", "bounds"),
    (r"hops", "skips"),
    (r"turns around", "pivots around"),
    (r"turns", "pivots"),
    (r"rotates", "swivels"),
    (r"spins", "twirls"),
    (r"waves hello", "greets"),
    (r"waves with", "gestures with"),
    (r"waves", "waggles"),
    (r"raises", "hoists"),
    (r"lifts", "hoists"),
    (r"kicks", "punts"),
    (r"crouches", "hunkers"),
    (r"squats", "hunkers"),
    (r"sits down on a chair", "settles onto a stool"),
    (r"sits down", "settles"),
    (r"sits", "settles"),
    (r"stands back up", "gets upright again"),
    (r"stands still", "freezes"),
    (r"claps", "applauds with"),
    (r"bows down", "curtsies"),
    (r"bows forward", "curtsies"),
    (r"bows", "curtsies"),
    (r"bends forward in a bow", "curtsies deeply"),
    (r"bends", "leans"),
    (r"stretches", "extends"),
    (r"holds", "keeps"),
    (r"sidesteps", "shuffles sideways"),
    (r"steps sideways", "shuffles sideways"),
    (r"steps", "paces"),
    (r"remains standing|stays still|stays there|waits|remains still|stands idle", "lingers"),
    (r"forwards|forward|ahead|straight", "onward"),
    (r"backwards|backward", "in reverse"),
    (r"quickly|fast", "rapidly"),
    (r"slowly", "leisurely"),
    (r"briskly", "energetically"),
    (r"overhead|above their head|above his head|above her head", "skyward"),
    (r"their", "the"),
    (r"his|her", "the"),
]


def captions(data: pathlib.Path, split: str) -> list[str]:
    ids = (data / f"{split}.txt").read_text().split()
    out = []
    for i in ids:
        for line in (data / "texts" / f"{i}.txt").read_text().splitlines():
            if line.strip():
                out.append(line.split("#")[0])
    return out


def paraphrase(caption: str) -> str:
    text = caption
    for pattern, replacement in SUBSTITUTIONS:
        start = "" if pattern.startswith(",") else r"(?<![a-z])"
        text = re.sub(rf"{start}(?:{pattern})(?![a-z])", replacement, text, flags=re.IGNORECASE)
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=pathlib.Path, required=True)
    parser.add_argument("--out", type=pathlib.Path, required=True)
    args = parser.parse_args()
    test = sorted(set(captions(args.data, "test")))
    every = set(test)
    train_words = set()
    for split in ["train", "val"]:
        if (args.data / f"{split}.txt").is_file():
            found = captions(args.data, split)
            every.update(found)
            if split == "train":
                train_words.update(w for c in found for w in re.findall(r"[a-z]+", c.lower()))
    table = {c: paraphrase(c) for c in test}
    unchanged = [c for c, p in table.items() if p == c]
    if unchanged:
        raise SystemExit(f"{len(unchanged)} caption(s) are unchanged, e.g. {unchanged[0]!r}")
    seen = [p for p in table.values() if p in every]
    if seen:
        raise SystemExit(f"{len(seen)} paraphrase(s) are dataset captions, e.g. {seen[0]!r}")
    words = [w for p in table.values() for w in re.findall(r"[a-z]+", p.lower())]
    unknown = sum(w not in train_words for w in words)
    args.out.write_text(json.dumps(table, indent=1))
    print(
        f"{len(table)} test captions paraphrased -> {args.out}; "
        f"{unknown}/{len(words)} paraphrase words ({100 * unknown / len(words):.0f}%) are not in the training captions"
    )


if __name__ == "__main__":
    main()
