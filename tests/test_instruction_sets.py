"""The instruction splits: many train wordings, held-out wordings and pairs never in training data.

What a held-out score means rests on these: a held-out template is a paraphrase the policy never trained
on (no train template shares its distinctive words), a held-out pair a combination never named in training,
and every attribute word (each colour, each kind) still occurs in the train split, so held-out success
measures composition and paraphrase rather than unseen vocabulary.
"""

from __future__ import annotations

import itertools
import re

import pytest

from unified_vla.envs.base import INSTRUCTION_CHARSET, INSTRUCTION_MAX_LENGTH, compose_templates
from unified_vla.envs.mobile_nav import COLOURS, INSTRUCTIONS as NAV, KINDS, MobileNavEnv
from unified_vla.envs.tabletop import CUBE_COLOURS, INSTRUCTIONS as TABLETOP, PAD_COLOURS, TabletopPickPlaceEnv

# Each env's held-out templates, by the words that make them a paraphrase: none may occur in a train template.
HELDOUT_WORDS = {"nav": ("head over", "navigate", "reach", "and stop there"),
                 "tabletop": ("pick up", "drop", "belongs")}
SETS = {"nav": (NAV, {"colour": list(COLOURS), "kind": list(KINDS)}),
        "tabletop": (TABLETOP, {"cube": list(CUBE_COLOURS), "pad": list(PAD_COLOURS)})}


def _fields(template: str) -> set[str]:
    return set(re.findall(r"{(\w+)}", template))


@pytest.mark.parametrize("name", list(SETS))
def test_train_split_has_many_wordings_and_no_heldout_one(name):
    instructions, _ = SETS[name]
    train, heldout = instructions.train_templates, instructions.heldout_templates
    assert len(train) >= 100 and len(set(train)) == len(train)
    assert not set(train) & set(heldout)
    for template in train:
        for words in HELDOUT_WORDS[name]:
            assert words not in template, (template, words)
    for template in heldout:  # the words that make them held-out are really in them
        assert any(words in template for words in HELDOUT_WORDS[name]), template


@pytest.mark.parametrize("name", list(SETS))
def test_every_template_renders_every_value_in_the_instruction_charset(name):
    instructions, values = SETS[name]
    allowed = set(INSTRUCTION_CHARSET)
    for template in (*instructions.train_templates, *instructions.heldout_templates):
        names = {f.removesuffix("_alt") for f in _fields(template)}
        assert names <= set(values), template
        for combo in itertools.product(*(values[n] for n in sorted(names))):
            text = instructions.format(template, **dict(zip(sorted(names), combo)))
            assert set(text) <= allowed and len(text) <= INSTRUCTION_MAX_LENGTH, text


@pytest.mark.parametrize("name", list(SETS))
def test_every_attribute_word_occurs_plainly_in_the_train_split(name):
    instructions, values = SETS[name]
    plain = {f for t in instructions.train_templates for f in _fields(t)}
    assert plain >= set(values)  # each attribute written by its own word somewhere, not only its synonym


def test_synonyms_fill_the_alt_fields_and_the_canonical_word_stays():
    assert NAV.format("go to the {colour} {kind_alt}", colour="red", kind="door") == "go to the red doorway"
    assert NAV.format("go to the {colour} {kind}", colour="red", kind="door") == "go to the red door"
    assert TABLETOP.format("put the {cube} cube on the {pad} square", cube="red", pad="green") == \
        "put the red cube on the green square"


def test_compose_templates_wraps_each_phrase_once_in_order():
    assert compose_templates("go to {x}", "find {x}", wrappers=("{}", "please {}")) == \
        ("go to {x}", "please go to {x}", "find {x}", "please find {x}")
    assert compose_templates("a {x}", "a {x}", wrappers=("{}",)) == ("a {x}",)


@pytest.mark.parametrize("env_class, pair_of", [
    (MobileNavEnv, lambda env: (env.landmarks[env.target]["colour"], env.landmarks[env.target]["kind"])),
    (TabletopPickPlaceEnv, lambda env: (env.colours[env.target_cube], env.colours[env.target_pad])),
], ids=["nav", "tabletop"])
def test_generated_train_episodes_never_name_a_heldout_pair_or_wording(env_class, pair_of):
    """Over the generator itself: 300 train resets (each target of the room, as paired collection runs them)
    never name a held-out pair or use a held-out wording; the wordings seen are many."""
    env = env_class()
    instructions = env.instructions
    seen = set()
    try:
        for seed in range(150):
            _, info = env.reset(seed=seed)
            for target in range(int(info["targets"])):
                obs, _ = env.reset(seed=seed, options={"target": target})
                assert pair_of(env) not in instructions.heldout_pairs
                for words in HELDOUT_WORDS["nav" if env_class is MobileNavEnv else "tabletop"]:
                    assert words not in obs["instruction"], obs["instruction"]
                seen.add(obs["instruction"])
    finally:
        env.close()
    assert len(seen) >= 100


def test_a_heldout_nav_pair_never_stands_in_a_train_room():
    """Held out of the images too, as CLEVR-CoGenT holds its combinations out: were a held-out landmark a train room's
    distractor, never its target, the image alone would teach the policy to avoid it, and held-out pairs would
    measure that aversion rather than composition. Every colour and every kind still appears in train rooms, and
    the held-out split's target is always a held-out pair."""
    train, heldout = MobileNavEnv(), MobileNavEnv(split="heldout")
    colours, kinds = set(), set()
    try:
        for seed in range(200):
            train.reset(seed=seed)
            pairs = [(landmark["colour"], landmark["kind"]) for landmark in train.landmarks]
            assert not set(pairs) & NAV.heldout_pairs, (seed, pairs)
            assert len(train.targets) == len(pairs)  # every landmark of a train room may be named
            colours |= {c for c, _ in pairs}
            kinds |= {k for _, k in pairs}
            heldout.reset(seed=seed)
            goal = heldout.landmarks[heldout.target]
            assert (goal["colour"], goal["kind"]) in NAV.heldout_pairs
    finally:
        train.close()
        heldout.close()
    assert colours == set(COLOURS) and kinds == set(KINDS)


def test_a_heldout_tabletop_pair_never_stands_in_a_train_room():
    """The tabletop's counterpart: no (cube, square) combination of a train room is a held-out pair, even one
    the instruction does not name, so all four combinations of a train room may be named, every colour still
    appears, and the held-out split's named pair is always a held-out one."""
    train, heldout = TabletopPickPlaceEnv(resolution=64), TabletopPickPlaceEnv(resolution=64, split="heldout")
    cubes, pads = set(), set()
    try:
        for seed in range(200):
            train.reset(seed=seed)
            colours = train.colours
            combinations = {(colours[c], colours[p]) for c in ("cube_a", "cube_b") for p in ("pad_a", "pad_b")}
            assert not combinations & TABLETOP.heldout_pairs, (seed, colours)
            assert len(train.targets) == 4
            cubes |= {colours["cube_a"], colours["cube_b"]}
            pads |= {colours["pad_a"], colours["pad_b"]}
            heldout.reset(seed=seed)
            assert (heldout.colours[heldout.target_cube], heldout.colours[heldout.target_pad]) in TABLETOP.heldout_pairs
    finally:
        train.close()
        heldout.close()
    assert cubes == set(CUBE_COLOURS) and pads == set(PAD_COLOURS)
