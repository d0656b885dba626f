"""The lean data path is exact: cached prompts equal parsed ones and follow edits; converting in
the DataLoader's workers gives the same model batches (noise and tau included) as converting in the
trainer's process, and resuming continues them bit for bit. Equivalence only; timings live in
``bench/data_path.py``."""

from __future__ import annotations

import os
import pickle
import textwrap

import pytest
import torch
import yaml
from pydantic import ValidationError

from unified_vla.embodiment import (
    SHIPPED_PROMPTS_DIR,
    embodiment_cache_disabled,
    embodiment_files,
    list_embodiments,
    load_embodiment,
    load_embodiment_file,
)
from unified_vla.errors import ConfigError

# ---- the prompt cache ----------------------------------------------------------------------------


def _rewrite(path, data) -> None:
    """Write new content and move the mtime on, as an editor saving the file would."""
    before = path.stat().st_mtime_ns if path.exists() else 0
    path.write_text(yaml.safe_dump(data))
    os.utime(path, ns=(before + 10**9, before + 10**9))


@pytest.fixture
def user_prompts(tmp_path, monkeypatch):
    folder = tmp_path / "prompts_here"
    folder.mkdir()
    monkeypatch.setenv("UVLA_PROMPTS_PATH", str(folder))
    return folder


def _widowx() -> dict:
    return yaml.safe_load((SHIPPED_PROMPTS_DIR / "widowx.yaml").read_text())


def test_cached_embodiments_equal_freshly_parsed_ones_and_are_shared_immutably():
    files = embodiment_files()
    assert files and all(path.parent.resolve() == SHIPPED_PROMPTS_DIR for path in files.values())
    with embodiment_cache_disabled():
        uncached = {name: load_embodiment(name) for name in files}
        assert embodiment_files() == files
    for name, path in files.items():
        body = load_embodiment(name)
        assert body == uncached[name] == load_embodiment_file(path)
        assert body.model_dump() == uncached[name].model_dump()
        assert load_embodiment(name) is body and load_embodiment(str(path)) is body  # parsed once
    assert [b.name for b in list_embodiments()] == list(files)
    # one shared object, so nothing a caller can do may change it
    body = load_embodiment("widowx")
    with pytest.raises(ValidationError, match="frozen"):
        body.robot_tag = "changed"
    with pytest.raises(ValidationError, match="frozen"):
        body.action_channels[0].name = "changed"
    assert isinstance(body.cameras, tuple) and isinstance(body.action_channels, tuple)
    listing = embodiment_files()
    listing.pop("widowx")
    assert "widowx" in embodiment_files()  # callers get a copy of the cached listing


def test_an_edited_prompt_takes_effect_at_the_next_call(user_prompts):
    path = user_prompts / "widowx.yaml"
    data = _widowx()
    data["robot_tag"] = "first_tag"
    _rewrite(path, data)
    assert load_embodiment("widowx").robot_tag == "first_tag"
    assert load_embodiment("widowx") is load_embodiment("widowx")
    data["robot_tag"] = "second_tag"  # another size and another mtime
    _rewrite(path, data)
    assert load_embodiment("widowx").robot_tag == "second_tag"
    assert load_embodiment(path).robot_tag == "second_tag"
    data["robot_tag"] = "third_tag_"  # the same size: the mtime alone tells
    _rewrite(path, data)
    assert load_embodiment("widowx").robot_tag == "third_tag_"
    assert load_embodiment("widowx") == load_embodiment_file(path)
    path.unlink()  # the user's override removed: the shipped file is found again
    assert load_embodiment("widowx") == load_embodiment_file(SHIPPED_PROMPTS_DIR / "widowx.yaml")


def test_a_new_or_removed_prompt_file_is_seen(user_prompts):
    with pytest.raises(ConfigError, match="unknown embodiment"):
        load_embodiment("brand_new")
    data = _widowx()
    data["name"] = "brand_new"
    _rewrite(user_prompts / "brand_new.yaml", data)
    assert load_embodiment("brand_new").name == "brand_new"
    assert "brand_new" in embodiment_files()
    (user_prompts / "brand_new.yaml").unlink()
    assert "brand_new" not in embodiment_files()
    with pytest.raises(ConfigError, match="unknown embodiment"):
        load_embodiment("brand_new")


def test_a_bad_file_raises_the_same_error_on_every_call(user_prompts):
    path = user_prompts / "widowx.yaml"
    good = _widowx()
    _rewrite(path, good)
    assert load_embodiment("widowx") == load_embodiment_file(SHIPPED_PROMPTS_DIR / "widowx.yaml")
    bad = {**good, "control_frequency_hz": -5}
    _rewrite(path, bad)
    errors = []
    for _ in range(3):
        with pytest.raises(ConfigError) as err:
            load_embodiment("widowx")
        errors.append((err.value.field, err.value.value, err.value.source, str(err.value)))
    with pytest.raises(ConfigError) as direct:
        load_embodiment_file(path)
    assert errors == [(direct.value.field, direct.value.value, direct.value.source, str(direct.value))] * 3
    assert errors[0][:3] == ("control_frequency_hz", -5, str(path))
    path.write_text("name: [unclosed\n")  # not YAML at all, same size class: still refused each call
    for _ in range(2):
        with pytest.raises(ConfigError, match="not valid YAML"):
            load_embodiment(path)
    _rewrite(path, good)
    assert load_embodiment("widowx").control_frequency_hz == good["control_frequency_hz"]


def test_a_file_read_under_another_name_is_still_checked(tmp_path):
    """The cache is keyed by the resolved path *and* the name read: a link named differently from
    the file's ``name`` is refused although the file it points to is cached."""
    target = tmp_path / "widowx.yaml"
    _rewrite(target, _widowx())
    assert load_embodiment(target).name == "widowx"
    link = tmp_path / "other.yaml"
    link.symlink_to(target)
    with pytest.raises(ConfigError, match="must equal the file name"):
        load_embodiment(link)


# ---- conversion in the workers ------------------------------------------------------------------


@pytest.fixture(scope="module")
def converter():
    from unified_vla.models.modeling import build_model
    from unified_vla.presets import get_preset
    from unified_vla.training.batches import batch_converter

    torch.manual_seed(0)
    model = build_model(get_preset("qwen-vla-tiny"))
    return batch_converter(model.processor(), seed=3)


@pytest.fixture(scope="module")
def opened(tmp_path_factory, converter):
    from unified_vla.data.fake import write_fake_dataset
    from unified_vla.data.loader import open_mixture_for_preset
    from unified_vla.data.vl_data import generate_vl_dataset

    root = tmp_path_factory.mktemp("data_path")
    write_fake_dataset(root / "arm", "sim_arm", [9, 7], image_size=16, seed=1)
    write_fake_dataset(root / "nav", "sim_base", [8], image_size=16, seed=2)
    generate_vl_dataset(root / "vl", samples=12, image_size=16)
    (root / "m.yaml").write_text(textwrap.dedent("""\
        name: m
        datasets:
          - {path: arm, weight: 1, stages: [cpt]}
          - {path: nav, weight: 1, stages: [cpt]}
          - {path: vl, weight: 0.5, loss: vl, stages: [cpt]}
        """))
    return open_mixture_for_preset(root / "m.yaml", converter.processor.preset, data_root=root)


def _take(stream, n):
    return [b for _, b in zip(range(n), stream)]


def _identical(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for key in x:
            assert x[key].dtype == y[key].dtype and torch.equal(x[key], y[key]), key


def test_the_converter_pickles_into_a_worker_and_leaves_the_rng_alone(opened, converter):
    from unified_vla.data.loader import MixtureLoader

    batch = next(iter(MixtureLoader(opened, batch_size=6, seed=0)))
    state = torch.get_rng_state()
    reference = converter(batch)
    assert torch.equal(torch.get_rng_state(), state), "conversion must not draw from the trainer's RNG"
    assert {"noise", "tau", "input_ids", "pixel_values", "action_mask", "actions"} <= reference.keys()
    _identical([pickle.loads(pickle.dumps(converter))(batch)], [reference])  # what a spawned worker runs
    threads = torch.get_num_threads()
    try:  # workers run 1 intra-op thread; a trainer may run more: the tensors must not depend on it
        torch.set_num_threads(2)
        _identical([converter(batch)], [reference])
    finally:
        torch.set_num_threads(threads)


class _WhereConverted:
    """A converter that also records the process it ran in."""

    def __init__(self, convert) -> None:
        self.convert = convert

    def __call__(self, batch: dict) -> dict:
        return {**self.convert(batch), "pid": torch.tensor(os.getpid())}


def test_with_workers_the_trainer_process_does_not_convert(opened, converter):
    from unified_vla.data.loader import MixtureLoader

    def pids(workers: int) -> set[int]:
        stream = MixtureLoader(opened, batch_size=4, num_workers=workers, seed=0).stream(_WhereConverted(converter))
        return {int(b["pid"]) for b in _take(stream, 4)}

    assert pids(0) == {os.getpid()}
    assert os.getpid() not in pids(2)


@pytest.mark.parametrize("rank,world_size", [(0, 1), (1, 2)])
def test_workers_convert_to_the_same_model_batches_and_resume_exactly(opened, converter, rank, world_size):
    from unified_vla.data.loader import MixtureLoader

    def loader(workers: int) -> MixtureLoader:
        return MixtureLoader(opened, batch_size=4, num_workers=workers, seed=5, rank=rank, world_size=world_size)

    in_trainer = [converter(b) for b in _take(iter(loader(0)), 5)]  # what train_supervised did before
    _identical(_take(loader(0).stream(converter), 5), in_trainer)
    _identical(_take(loader(2).stream(converter), 5), in_trainer)
    assert any(b.get("labels") is not None for b in in_trainer), "a VL sample is among them"

    first = loader(2)
    _identical(_take(first.stream(converter), 2), in_trainer[:2])  # workers prefetched further
    state = first.state_dict()
    assert state["position"] == 2 * 4 * world_size  # only what the trainer consumed
    resumed = loader(2)
    resumed.load_state_dict(state)
    _identical(_take(resumed.stream(converter), 3), in_trainer[2:])


def test_training_with_converting_workers_matches_converting_in_the_trainer(opened, tmp_path):
    """A CPT run whose loader converts in 2 workers ends with the losses and weights of one with none."""
    from safetensors.torch import load_file

    from unified_vla.training.stage_scripts import load_stage_module
    from unified_vla.training.checkpoint import list_checkpoints
    from unified_vla.training.config import shipped_stage_config
    from unified_vla.training.metrics import read_metrics

    mixture = opened.source
    root = os.path.dirname(mixture)

    def train(num_workers: int, out):
        config = shipped_stage_config("cpt", "qwen-vla-tiny", {
            "batch_size": 4, "steps": 2, "warmup_steps": 1, "log_every": 1, "save_every": 2,
            "num_workers": num_workers, "mixture": mixture, "data_root": root})
        load_stage_module("cpt").main(config, out)
        weights = load_file(str(list_checkpoints(out)[-1] / "model.safetensors"))
        return [m["loss"] for m in read_metrics(out)], weights

    losses_0, weights_0 = train(0, tmp_path / "w0")
    losses_n, weights_n = train(2, tmp_path / "wn")
    assert losses_0 == losses_n and len(losses_0) == 2
    assert weights_0.keys() == weights_n.keys() and all(torch.equal(weights_0[k], weights_n[k]) for k in weights_0)
