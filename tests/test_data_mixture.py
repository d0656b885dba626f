"""Mixture YAMLs validate; bad input names file, field and value; the sampler is exact and resumable."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from unified_vla.data.mixture import (
    BLOCK,
    SHIPPED_MIXTURES_DIR,
    MixtureSampler,
    block_counts,
    load_mixture,
)
from unified_vla.errors import ConfigError

SHIPPED = sorted(SHIPPED_MIXTURES_DIR.glob("*.yaml"))


def test_the_recipe_mixtures_are_shipped():
    assert {p.stem for p in SHIPPED} >= {"t2a", "cpt", "sft-multitask", "sft-teleop", "rl"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_mixture_validates(path):
    spec, source = load_mixture(path)
    assert spec.name == path.stem and source == str(path)
    assert spec.stages  # at least one stage uses it
    for entry in spec.datasets:
        assert entry.path.startswith("runs/data/")  # created by the recipe, never shipped
        assert entry.create is not None  # `uvla data prepare` knows how


def test_shipped_mixtures_match_the_recipe():
    cpt, _ = load_mixture("cpt")
    assert cpt.groups["manipulation"] == pytest.approx(0.74)
    assert {d.loss for d in cpt.datasets} == {"action", "vl"}
    t2a, _ = load_mixture("t2a")
    assert {d.loss for d in t2a.datasets} == {"action"} and t2a.stages == ("t2a",)
    teleop, _ = load_mixture("sft-teleop")
    rl, _ = load_mixture("rl")
    assert len(teleop.datasets) == 1 and len(rl.datasets) == 1
    multitask, _ = load_mixture("sft-multitask")
    assert len({d.weight for d in multitask.datasets}) == 1  # balanced


def write(tmp_path, name, body):
    path = tmp_path / f"{name}.yaml"
    path.write_text(textwrap.dedent(body))
    return path


GOOD = """\
name: {name}
datasets:
  - {{path: runs/data/a, weight: {weight}, stages: [cpt]}}
  - {{path: runs/data/b, weight: 2.0, stages: [cpt]}}
"""


@pytest.mark.parametrize("weight", ["n^beta", "heavy", "-1", "0", "true", "[1, 2]", "n^-0.5"])
def test_weights_that_do_not_parse_name_file_field_and_value(tmp_path, weight):
    path = write(tmp_path, "bad", GOOD.format(name="bad", weight=weight))
    with pytest.raises(ConfigError) as err:
        load_mixture(path)
    assert err.value.source == str(path)
    assert err.value.field == "datasets[0].weight"
    assert str(path) in str(err.value) and "datasets[0].weight" in str(err.value)


def test_pool_may_not_mix_explicit_weights_and_rules(tmp_path):
    path = write(tmp_path, "mixed", GOOD.format(name="mixed", weight="n^alpha"))
    with pytest.raises(ConfigError, match="may not mix") as err:
        load_mixture(path)
    assert err.value.field == "datasets[1].weight" and err.value.value == 2.0


@pytest.mark.parametrize("body, field", [
    ("name: g\ngroups: {x: 0.5, y: 0.4}\ndatasets:\n  - {path: a, weight: 1, group: x, stages: [cpt]}\n"
     "  - {path: b, weight: 1, group: y, stages: [cpt]}\n", "groups"),
    ("name: g\ngroups: {x: 1.0}\ndatasets:\n  - {path: a, weight: 1, group: z, stages: [cpt]}\n", "datasets[0].group"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, loss: vl, stages: [t2a]}\n", "datasets[0].stages"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [pretrain]}\n", "datasets[0].stages[0]"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt], instructions: [do it]}\n", "datasets[0].instructions[0]"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt], colour: red}\n", "datasets[0].colour"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt]}\n  - {path: x/a, weight: 1, stages: [cpt]}\n", "datasets"),
    ("name: g\ndatasets:\n  - {path: a, embodiment: frank, weight: 1, stages: [cpt]}\n", "datasets[0].embodiment"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt], create: {env: TabletopPickPlace}}\n", "datasets[0].create.env"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt], create: {}}\n", "datasets[0].create"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt], create: {generator: vl}}\n", "datasets[0].create"),
    ("name: other\ndatasets:\n  - {path: a, weight: 1, stages: [cpt]}\n", "name"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt], episode_frames: [4, 4]}\n", "datasets[0].episode_frames"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, stages: [cpt], episode_frames: [-1, 4]}\n", "datasets[0].episode_frames"),
    ("name: g\ndatasets:\n  - {path: a, weight: 1, loss: vl, stages: [cpt], episode_frames: [0, 4]}\n",
     "datasets[0].episode_frames"),
])
def test_schema_errors_name_the_field(tmp_path, body, field):
    path = write(tmp_path, "g", body)
    with pytest.raises(ConfigError) as err:
        load_mixture(path)
    assert err.value.field == field and err.value.source == str(path)


def test_unknown_mixture_name_suggests():
    with pytest.raises(ConfigError) as err:
        load_mixture("cpr")
    assert "cpt" in err.value.suggestions


def test_shares_follow_n_alpha_and_groups(tmp_path):
    spec, _ = load_mixture(write(tmp_path, "s", """\
        name: s
        alpha: 0.43
        groups: {manip: 0.75, nav: 0.25}
        datasets:
          - {path: a, weight: n^alpha, group: manip, stages: [cpt]}
          - {path: b, weight: n^alpha, group: manip, stages: [cpt]}
          - {path: c, weight: n^0.5, group: nav, stages: [cpt]}
          - {path: d, weight: n^0.5, group: nav, stages: [cpt]}
        """))
    shares = spec.shares([100, 1000, 16, 64])
    a, b = 100**0.43, 1000**0.43
    np.testing.assert_allclose(shares, [0.75 * a / (a + b), 0.75 * b / (a + b), 0.25 * 4 / 12, 0.25 * 8 / 12])
    # a stage that leaves a dataset out: the rest renormalise, the groups present keep their ratio
    np.testing.assert_allclose(spec.shares([100, 1000, None, None]), [a / (a + b), b / (a + b), 0, 0])


SHARES = np.array([0.5, 0.26, 0.12, 0.08, 0.04])
SIZES = [1000, 37, 5000, 3, 250]


def test_empirical_proportions_within_one_point_over_20k_draws():
    for seed in (0, 1, 2):
        draws = MixtureSampler(SHARES, SIZES, seed=seed).take(20_000)
        freq = np.bincount([d for d, _, _ in draws], minlength=len(SHARES)) / 20_000
        assert np.max(np.abs(freq - SHARES)) < 0.01, (seed, freq)
        assert all(0 <= f < SIZES[d] for d, f, _ in draws)


def test_same_seed_same_sequence_other_seed_other():
    a = MixtureSampler(SHARES, SIZES, seed=11).take(3000)
    b = MixtureSampler(SHARES, SIZES, seed=11).take(3000)
    c = MixtureSampler(SHARES, SIZES, seed=12).take(3000)
    assert a == b and a != c
    assert [d for _, _, d in a] == list(range(3000))


@pytest.mark.parametrize("cut", [1, 777, BLOCK - 1, BLOCK, BLOCK + 5, 2 * BLOCK + 100])
def test_resuming_from_saved_state_continues_the_same_sequence(cut):
    full = MixtureSampler(SHARES, SIZES, seed=5).take(cut + 2500)
    first = MixtureSampler(SHARES, SIZES, seed=5)
    assert first.take(cut) == full[:cut]
    state = first.state_dict()
    assert state["position"] == cut
    resumed = MixtureSampler(SHARES, SIZES, seed=0)
    resumed.load_state_dict(state)
    assert resumed.take(2500) == full[cut:]


def test_state_of_another_mixture_is_refused():
    state = MixtureSampler(SHARES, SIZES).state_dict()
    other = MixtureSampler(SHARES, [1000, 37, 5000, 3, 251])
    with pytest.raises(ConfigError, match="another mixture"):
        other.load_state_dict(state)


def test_every_frame_once_per_epoch():
    draws = MixtureSampler(np.array([0.5, 0.5]), [37, 1000], seed=3).take(37 * 2 * 3)
    small = [f for d, f, _ in draws if d == 0]
    for epoch in range(len(small) // 37):
        assert sorted(small[epoch * 37:(epoch + 1) * 37]) == list(range(37))


def test_ranks_split_one_global_sequence():
    full = MixtureSampler(SHARES, SIZES, seed=9).take(1000)
    r0 = MixtureSampler(SHARES, SIZES, seed=9, rank=0, world_size=2).take(500)
    r1 = MixtureSampler(SHARES, SIZES, seed=9, rank=1, world_size=2).take(500)
    assert r0 == full[0::2] and r1 == full[1::2]


def test_block_counts_are_largest_remainder():
    counts = block_counts(np.array([1 / 3, 1 / 3, 1 / 3]), 100)
    assert counts.sum() == 100 and sorted(counts.tolist()) == [33, 33, 34]


@given(st.lists(st.floats(min_value=0.01, max_value=1.0), min_size=1, max_size=12))
def test_block_counts_sum_to_the_block_and_stay_within_one_draw(weights):
    shares = np.array(weights) / sum(weights)
    counts = block_counts(shares)
    assert counts.sum() == BLOCK
    assert np.all(np.abs(counts - shares * BLOCK) < 1.0)


def test_a_share_too_small_to_ever_be_drawn_is_refused():
    with pytest.raises(ConfigError, match="never be drawn"):
        MixtureSampler(np.array([1 - 1e-6, 1e-6]), [10, 10])
