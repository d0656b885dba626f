"""``uvla transfer``: does multi-embodiment pretraining buy a robot it never saw success from fewer demonstrations?

For each demo count N, init and training seed, SFT on N expert demos of the held-out robot (default
``uvla/MobileNavDiffDrive-v0``, a differential-drive base whose prompt no pretraining embodiment shares) at the same
steps and batch, then evaluate on the same episodes. The inits:

* ``scratch``: SFT from a random init;
* ``pretrained``: the preset's T2A -> CPT chain on the budget's pretraining mixtures (written over
  ``pretrain_envs``' demos, or named: the shipped ``t2a`` / ``cpt``), none holding the held-out robot:
  ``check_held_out`` refuses a mixture that does;
* ``cpt-only``: CPT on the same mixture from scratch, with the T2A steps added to it (``stage_chain``'s rule for a
  chain without T2A: the same pre-SFT steps), so pretrained vs cpt-only isolates T2A's warm start.

A pretraining chain is trained once per seed and shared by every N, and its last checkpoint is scored on each of
its own envs (the stage ablations: ``ABLATION_BUDGETS``). The held-out demos of each N are collected
from the same first episode seed, so the N = 25 episodes are the first 25 of N = 100's (a nested curve); their
rooms (``demo_seed`` on) are neither the pretraining demos' (MobileNav's from 100000) nor the evaluation's
(``EVAL_SEED_BASE`` on).
Every cell is evaluated by ``recipes.chain.evaluate_checkpoint`` on the episode seeds ``EVAL_SEED_BASE + i``, whose
flow noise is seeded per (episode, decision): every init, N and seed meets the same rooms, starts and noise.

Layout under OUT (``transfer_layout``); every mark is written after its work, so a re-run with the same budget keeps
what is complete (a stage run resumes from its newest checkpoint) and may add demo counts or seeds::

    transfer.json                         the budget's fingerprint (demo counts, seeds and inits may grow)
    data/                                 pretraining datasets and mixtures, held-out demos <env>-n<N>, SFT mixtures
    runs/<init>/seed<k>/<stage>/          the pretraining chains (pretrained: t2a, cpt; cpt-only: cpt)
    runs/<init>/n<N>/seed<k>/sft/         one cell's SFT (+ sft.done.json once complete)
    logs/<init>-seed<k>.log               each (init, seed) chain's output under --jobs
    evals/<init>/n<N>-seed<k>.json        one cell's evaluation: success, every episode's seed and outcome
    evals/pretraining/<init>-seed<k>-<env>.json   a pretraining chain's last checkpoint on one of its own envs
    results.json, report.md, success_vs_demos.png
"""

from __future__ import annotations

import json
import statistics
import sys
from dataclasses import MISSING, asdict, dataclass, field, fields, replace
from datetime import UTC, datetime
from pathlib import Path

from unified_vla.errors import ConfigError
from unified_vla.recipes.budgets import RESULTS_BUDGET, RESULTS_DEMOS
from unified_vla.recipes.chain import (
    START_FRAMES,
    collect_demos,
    eval_file,
    evaluate_checkpoint,
    mean_and_std,
    schedule_overrides,
    short_env_name,
    stage_chain,
    train_stage,
)
from unified_vla.recipes.compare.common import write_json
from unified_vla.reporting import say
from unified_vla.run_folder_marker import Layout

SCHEMA = "uvla-transfer/1"
TARGET_ENV = "uvla/MobileNavDiffDrive-v0"
INITS = ("scratch", "pretrained", "cpt-only")
PRETRAIN_STAGES = ("t2a", "cpt")
FINGERPRINT_FILE = "transfer.json"
RESULTS_FILE = "results.json"  # written once every cell is trained and scored
PLOT_FILE = "success_vs_demos.png"
# what may change between runs into one OUT: more cells of the same experiment
GROWABLE = ("demo_counts", "seeds", "inits")


@dataclass(frozen=True)
class TransferBudget:
    """One transfer experiment: the curve's cells, the steps of every stage and the evaluation, as plain data."""

    name: str
    demo_counts: tuple[int, ...]  # N: held-out demonstrations per SFT
    seeds: int  # training seeds 0 .. seeds - 1 (pretraining and SFT)
    steps: dict  # t2a / cpt / sft: optimiser steps (cpt-only trains t2a + cpt steps of CPT)
    batch_size: int  # every stage's but those in stage_batch_size
    eval_episodes: int  # per cell and split, the same episode seeds for every cell
    save_every: int
    lr: dict = field(default_factory=dict)  # per stage; default: the preset's shipped config
    demo_noise: float = 0.3  # DART noise of the held-out demos (MobileNav's in make results)
    demo_seed: int = 200_000  # first episode seed of the held-out demos: rooms no other dataset holds
    # stage -> mixture the pretraining trains on; None: one mixture over ``pretrain_envs``' expert demos
    pretrain_mixtures: dict | None = None
    pretrain_envs: tuple[str, ...] = ()
    pretrain_episodes: int = 200  # expert demos per env the pretraining mixtures name
    # with pretrain_envs: env id -> its demos' collect options (noise, seed; default: collect's), and whether CPT
    # reads each episode's first frame only (make results' start-frame stage, where the instruction picks the
    # target) while T2A reads whole episodes
    pretrain_demos: dict = field(default_factory=dict)
    pretrain_start_frames: bool = False
    # with pretrain_envs: vision-language co-training in CPT, {"scenes": a VL_SCENES family, "samples": rows,
    # "share": the CPT batch's fraction of VL questions}; {}: none (the ablation "VL co-training on vs off")
    pretrain_vl: dict = field(default_factory=dict)
    min_lr_ratio: dict = field(default_factory=dict)  # per stage: the schedule's floor; default: the preset's config
    warmup_steps: int | None = None  # every stage's; None: schedule_overrides' min(20, steps // 4)
    stage_batch_size: dict = field(default_factory=dict)  # per stage: its batch instead of batch_size
    hands_episodes: int = 50
    vl_samples: int = 2000
    splits: tuple[str, ...] = ("train",)  # ("train", "heldout"): held-out instructions too
    inits: tuple[str, ...] = INITS


PRETRAIN_DEMO_OPTIONS = ("episodes", "noise", "seed")  # a pretrain_demos entry's keys (episodes: over pretrain_episodes)


# The default pretrains on the held-out robot's room driven by another robot (MobileNav's holonomic sim_base): its
# demos as make results collects them (3000 rooms, RESULTS_DEMOS), T2A on whole episodes, then make results'
# start-frame stage as the CPT (2000 steps at its global batch of 32 — make results runs 16 on each of 2 processes —
# on each episode's first frame at a constant 3e-3: where MobileNav learns to read the instruction; at batch 16 the
# loss had not begun to fall by step 2000); every cell's SFT is make results' MobileNav SFT schedule (500 steps, cosine
# 1e-3 -> 1e-4) at batch 16. A pilot by hand (2026-12-25, docs/results.md) from make results' start-frame checkpoint
# of seed 0: 73 / 86 / 95% at N = 25 / 100 / 400 where scratch scored 29 / 31 / 24%.
# "shipped-mixtures" pretrains on the shipped t2a / cpt mixtures (every suite env but the held-out one, 200 demos
# each, synthetic hands, VL scenes): too few rooms of any one env to learn reading (make results needs 3000).
DEFAULT_BUDGET = TransferBudget("default", demo_counts=(25, 100, 400), seeds=3,
                                steps={"t2a": 200, "cpt": 2000, "sft": 500}, batch_size=16, eval_episodes=100,
                                save_every=500, lr={"cpt": 3e-3, "sft": 1e-3}, min_lr_ratio={"cpt": 1.0, "sft": 0.1},
                                warmup_steps=50, stage_batch_size={"cpt": 32}, pretrain_envs=("uvla/MobileNav-v0",),
                                pretrain_episodes=RESULTS_BUDGET.episodes["uvla/MobileNav-v0"],
                                pretrain_demos={"uvla/MobileNav-v0": RESULTS_DEMOS["uvla/MobileNav-v0"]},
                                pretrain_start_frames=True)
# The stage ablations (issue 34, docs/results.md): the default's cpt-only pretraining with one thing changed, each
# pretraining checkpoint scored on its own envs and, through N = 25 demos, on the held-out robot. cpt-mixture: the CPT
# mixture holds the tabletop's make results demos beside MobileNav's (each episode's first frame, equal weights, the
# same steps: half the MobileNav samples); cpt-vl: a tenth of each CPT batch is VL questions about MobileNav's own
# views (which landmark is where), the L_vl co-training of the shipped CPT mixture.
TABLETOP = "uvla/TabletopPickPlace-v0"
ABLATION_BUDGETS = {
    "cpt-mixture": replace(DEFAULT_BUDGET, name="cpt-mixture", demo_counts=(25,), inits=("cpt-only",),
                           pretrain_envs=("uvla/MobileNav-v0", TABLETOP),
                           pretrain_demos={**DEFAULT_BUDGET.pretrain_demos,
                                           TABLETOP: {**RESULTS_DEMOS[TABLETOP],
                                                      "episodes": RESULTS_BUDGET.episodes[TABLETOP]}}),
    "cpt-vl": replace(DEFAULT_BUDGET, name="cpt-vl", demo_counts=(25,), inits=("cpt-only",),
                      pretrain_vl={"scenes": "mobile_nav", "samples": 2000, "share": 0.1}),
}
TRANSFER_BUDGETS = {
    "default": DEFAULT_BUDGET,
    "shipped-mixtures": TransferBudget("shipped-mixtures", demo_counts=(25, 100, 400), seeds=3,
                                       steps={"t2a": 1000, "cpt": 2000, "sft": 2000}, batch_size=32, eval_episodes=100,
                                       save_every=500, pretrain_mixtures={"t2a": "data_mixtures/t2a.yaml",
                                                                          "cpt": "data_mixtures/cpt.yaml"}),
    # every step runs in well under a minute: 2 demo counts, 1 seed, a few steps, 2 episodes per cell, and a
    # pretraining mixture of MobileNav's demos only (collecting every shipped env would take longer than the whole)
    "quick": TransferBudget("quick", demo_counts=(2, 4), seeds=1, steps={"t2a": 2, "cpt": 2, "sft": 2}, batch_size=2,
                            eval_episodes=2, save_every=2, pretrain_envs=("uvla/MobileNav-v0",), pretrain_episodes=2,
                            pretrain_start_frames=True, stage_batch_size={"sft": 3}),
    **ABLATION_BUDGETS,
}


def transfer_layout() -> Layout:
    """Every top-level entry ``uvla transfer`` writes in --out (``--fresh`` clears a folder holding only these)."""
    return Layout("transfer", "uvla transfer",
                  files=(r"transfer\.json", r"results\.json", r"report\.md", r"success_vs_demos\.png",
                         r"\.(transfer|results)\.json\.\d+\.tmp"),
                  folders=("data", "runs", "evals", "logs"))


# ---------------------------------------------------------------- checks
def check_budget(budget: TransferBudget, env_id: str, preset) -> None:
    """Every field's rule, before anything is written."""
    from unified_vla.envs.registration import suite_spec

    suite_spec(env_id)
    if not budget.demo_counts or any(n < 1 for n in budget.demo_counts) or len(set(budget.demo_counts)) != len(budget.demo_counts):
        raise ConfigError("--demos", list(budget.demo_counts), "one or more distinct demo counts, each >= 1")
    if budget.seeds < 1:
        raise ConfigError("--seeds", budget.seeds, "at least 1")
    unknown = [i for i in budget.inits if i not in INITS]
    if not budget.inits or unknown or len(set(budget.inits)) != len(budget.inits):
        raise ConfigError("--inits", list(budget.inits), f"distinct names among {', '.join(INITS)}")
    if "pretrained" in budget.inits and not preset.chain.t2a:
        raise ConfigError("--preset", preset.name, "its chain has no T2A, so 'pretrained' (T2A + CPT) would be "
                          "'cpt-only'; choose a preset with T2A or drop pretrained from --inits")
    for stage in ("t2a", "cpt", "sft"):
        if budget.steps.get(stage, 0) < 1:
            raise ConfigError(f"steps.{stage}", budget.steps.get(stage), "at least 1 optimiser step")
    if budget.eval_episodes < 1:
        raise ConfigError("--eval-episodes", budget.eval_episodes, "at least 1")
    bad_splits = [s for s in budget.splits if s not in ("train", "heldout")]
    if not budget.splits or bad_splits:
        raise ConfigError("splits", list(budget.splits), "train and/or heldout")
    if budget.pretrain_mixtures is None and not budget.pretrain_envs:
        raise ConfigError("pretrain_envs", [], "name the envs to pretrain on, or the pretraining mixtures")
    if env_id in budget.pretrain_envs:
        raise ConfigError("pretrain_envs", list(budget.pretrain_envs), f"holds the held-out env {env_id}")
    for pretrain_env in budget.pretrain_envs:
        suite_spec(pretrain_env)
    stray = [env for env in budget.pretrain_demos if env not in budget.pretrain_envs]
    if stray:
        raise ConfigError("pretrain_demos", stray, f"collect options of envs not in pretrain_envs "
                          f"({', '.join(budget.pretrain_envs) or 'none'})")
    for pretrain_env, options in budget.pretrain_demos.items():
        unknown_options = [key for key in options if key not in PRETRAIN_DEMO_OPTIONS]
        if unknown_options:
            raise ConfigError(f"pretrain_demos.{pretrain_env}", unknown_options,
                              f"collect options among {', '.join(PRETRAIN_DEMO_OPTIONS)}")
        if "episodes" in options and not (isinstance(options["episodes"], int) and options["episodes"] >= 1):
            raise ConfigError(f"pretrain_demos.{pretrain_env}.episodes", options["episodes"], "at least 1 demo")
    check_pretrain_vl(budget)
    for name, per_stage in (("lr", budget.lr), ("min_lr_ratio", budget.min_lr_ratio),
                            ("stage_batch_size", budget.stage_batch_size)):
        for stage, value in per_stage.items():
            if stage not in ("t2a", "cpt", "sft") or not value > 0 or (name == "min_lr_ratio" and value > 1):
                raise ConfigError(f"{name}.{stage}", value, "a stage among t2a, cpt, sft and a value > 0"
                                  + (" and <= 1 (a fraction of lr)" if name == "min_lr_ratio" else ""))
    if budget.warmup_steps is not None and budget.warmup_steps < 0:
        raise ConfigError("warmup_steps", budget.warmup_steps, "0 or more steps (None: a quarter of each stage's, "
                          "at most 20)")


def check_pretrain_vl(budget: TransferBudget) -> None:
    """``pretrain_vl``: {} or a VL scene family, its rows and its share of CPT, over pretrain_envs' demos."""
    from unified_vla.data.vl_data import VL_SCENES

    vl = budget.pretrain_vl
    if not vl:
        return
    if budget.pretrain_mixtures is not None:
        raise ConfigError("pretrain_vl", vl, "adds VL questions to the mixture written over pretrain_envs; the "
                          "pretraining mixtures name their own VL data")
    unknown = [key for key in vl if key not in ("scenes", "samples", "share")]
    if unknown:
        raise ConfigError("pretrain_vl", unknown, "keys among scenes, samples, share")
    if vl.get("scenes") not in VL_SCENES:
        raise ConfigError("pretrain_vl.scenes", vl.get("scenes"), f"one of {', '.join(VL_SCENES)}")
    if not (isinstance(vl.get("samples"), int) and vl["samples"] >= 1):
        raise ConfigError("pretrain_vl.samples", vl.get("samples"), "at least 1 question")
    if not (isinstance(vl.get("share"), int | float) and 0 < vl["share"] < 1):
        raise ConfigError("pretrain_vl.share", vl.get("share"), "a fraction of the CPT batch, > 0 and < 1")


def mixture_embodiments(mixture: str, data_root: Path | None = None) -> list[tuple[str, str | None]]:
    """``(dataset, embodiment)`` of every action dataset a T2A or CPT stage of ``mixture`` reads: the entry's
    ``embodiment``, else its ``create`` env's, else (the dataset present under ``data_root``) its info.json's;
    None where none of these tells."""
    from unified_vla.data.mixture import load_mixture
    from unified_vla.data.writer import EMBODIMENT_INFO_KEY
    from unified_vla.envs.registration import suite_spec

    spec, _ = load_mixture(mixture)
    rows = []
    for entry in spec.datasets:
        if entry.loss != "action" or not set(entry.stages) & set(PRETRAIN_STAGES):
            continue
        embodiment = entry.embodiment
        if embodiment is None and entry.create is not None and entry.create.env is not None:
            embodiment = suite_spec(entry.create.env).embodiment
        if embodiment is None:
            path = Path(entry.path) if Path(entry.path).is_absolute() or data_root is None else data_root / entry.path
            try:
                embodiment = json.loads((path / "meta" / "info.json").read_text()).get(EMBODIMENT_INFO_KEY)
            except (OSError, ValueError):
                embodiment = None
        rows.append((entry.display_name, embodiment))
    return rows


def check_held_out(mixture: str, env_id: str, data_root: Path | None = None) -> None:
    """Refuse a pretraining mixture that holds the held-out robot's data (or data whose robot it cannot tell, once
    the data is there): what the transfer measures is a robot the pretraining never saw."""
    from unified_vla.envs.registration import suite_spec

    held_out = suite_spec(env_id).embodiment
    for dataset, embodiment in mixture_embodiments(mixture, data_root):
        if embodiment == held_out:
            raise ConfigError("mixture", mixture, f"its dataset {dataset} is {held_out}'s, the held-out robot of "
                              f"{env_id}: pretraining must never see it")
        if embodiment is None and data_root is not None:
            raise ConfigError("mixture", mixture, f"its dataset {dataset} names no embodiment, so it cannot be shown "
                              f"not to be {held_out}'s; give the entry an embodiment")


def check_fingerprint(out: Path, wanted: dict) -> None:
    """Write OUT's fingerprint, or refuse a budget other than the one OUT's cells were made with (more demo counts,
    seeds or inits are the same experiment grown, and are recorded)."""
    path = out / FINGERPRINT_FILE
    if path.exists():
        held = json.loads(path.read_text())
        for key, value in wanted.items():
            if key not in held and value == _FIELD_DEFAULTS.get(key, object()):
                continue  # a field added since, at the value every earlier run had
            if key not in GROWABLE and held.get(key) != value:
                raise ConfigError(key, value, f"{out} holds a transfer made with {key} = {held.get(key)!r}; re-run with "
                                  "the same budget to continue it, pass --fresh to start over, or choose another --out")
    write_json(path, wanted)


_FIELD_DEFAULTS = json.loads(json.dumps({f.name: f.default_factory() if f.default_factory is not MISSING else f.default
                                          for f in fields(TransferBudget)
                                          if f.default is not MISSING or f.default_factory is not MISSING}))


def fingerprint(budget: TransferBudget, env_id: str, preset: str, num_envs: int) -> dict:
    return json.loads(json.dumps({**asdict(budget), "env": env_id, "preset": preset, "num_envs": num_envs}))


# ---------------------------------------------------------------- data
def prepare_pretraining(budget: TransferBudget, env_id: str, data_root: Path, num_envs: int) -> dict[str, str]:
    """The pretraining datasets under ``data_root`` and each pretraining stage's mixture, checked free of the
    held-out robot before and after its data is made."""
    import yaml

    from unified_vla.recipes.budgets import Budget
    from unified_vla.recipes.chain import prepare_data

    if budget.pretrain_mixtures is not None:
        mixtures = {stage: budget.pretrain_mixtures[stage] for stage in PRETRAIN_STAGES}
        for mixture in mixtures.values():
            check_held_out(mixture, env_id)
        sizes = Budget(budget.name, eval_env_episodes=budget.pretrain_episodes, other_episodes=budget.pretrain_episodes,
                       hands_episodes=budget.hands_episodes, vl_samples=budget.vl_samples, steps=budget.steps,
                       batch_size=budget.batch_size, eval_episodes=budget.eval_episodes, save_every=budget.save_every)
        prepare_data(sizes, data_root, num_envs, mixtures=list(dict.fromkeys(mixtures.values())), eval_envs=())
    else:
        paths = []
        for pretrain_env in budget.pretrain_envs:
            path = data_root / "pretrain" / short_env_name(pretrain_env).lower()
            options = dict(budget.pretrain_demos.get(pretrain_env, {}))
            collect_demos(pretrain_env, path, options.pop("episodes", budget.pretrain_episodes), num_envs, **options)
            paths.append(str(path.resolve()))
        vl_path = prepare_vl(budget.pretrain_vl, data_root) if budget.pretrain_vl else None
        mixtures = {}
        for stage in PRETRAIN_STAGES:
            start_frames = budget.pretrain_start_frames and stage == "cpt"
            with_vl = vl_path is not None and stage == "cpt"  # T2A sees no images
            stem = f"pretrain-{stage}"  # a mixture's name is its file's stem
            entries = [{"path": path, "weight": 1.0, "loss": "action", "stages": [stage],
                        **({"name": f"{Path(path).name}_start", "episode_frames": START_FRAMES} if start_frames else {}),
                        **({"group": "actions"} if with_vl else {})}
                       for path in paths]
            what = "each episode's first frame" if start_frames else "whole episodes"
            spec = {"name": stem, "description": f"expert demos of the pretraining envs (not the held-out robot's), "
                    f"{what}, {stage.upper()}"}
            if with_vl:
                share = budget.pretrain_vl["share"]
                spec["description"] += f"; {share:.0%} of each batch VL questions ({budget.pretrain_vl['scenes']})"
                spec["groups"] = {"actions": 1 - share, "vision_language": share}
                entries.append({"path": str(vl_path.resolve()), "group": "vision_language", "weight": 1.0, "loss": "vl",
                                "stages": [stage]})
            _write_text(data_root / f"{stem}.yaml", yaml.safe_dump({**spec, "datasets": entries}, sort_keys=False))
            mixtures[stage] = str(data_root / f"{stem}.yaml")
    for mixture in mixtures.values():
        check_held_out(mixture, env_id, data_root)
    return mixtures


def prepare_vl(vl: dict, data_root: Path) -> Path:
    """The VL questions of ``pretrain_vl`` under ``data_root`` (kept when a complete set of the same kind is there)."""
    import shutil

    from unified_vla.data.vl_data import VL_INFO_FILE, generate_vl_dataset

    path = data_root / "pretrain" / f"vl-{vl['scenes']}"
    info = path / VL_INFO_FILE
    if info.is_file():
        held = json.loads(info.read_text())
        if held.get("scenes") == vl["scenes"] and held.get("samples") == vl["samples"]:
            return path
    if path.exists():
        shutil.rmtree(path)  # an interrupted or other set, in the recipe's own data folder
    say(f"generating {vl['samples']} VL questions ({vl['scenes']}) in {path}")
    path.parent.mkdir(parents=True, exist_ok=True)
    return generate_vl_dataset(path, samples=vl["samples"], scenes=vl["scenes"], seed=0)


def prepare_held_out(budget: TransferBudget, env_id: str, data_root: Path, num_envs: int) -> dict[int, str]:
    """N held-out demos per demo count (nested: the same first episode seed), and the SFT mixture of each."""
    import yaml

    mixtures = {}
    name = short_env_name(env_id).lower()
    for n in sorted(budget.demo_counts):
        path = data_root / f"{name}-n{n}"
        collect_demos(env_id, path, n, num_envs, noise=budget.demo_noise, seed=budget.demo_seed)
        mixture = sft_mixture_path(data_root, n)
        _write_text(mixture, yaml.safe_dump({"name": f"sft-n{n}", "description": f"{n} expert demos of {env_id}, the "
                                             "held-out robot", "datasets": [{"path": str(path.resolve()), "weight": 1.0,
                                                                             "loss": "action", "stages": ["sft"]}]},
                                            sort_keys=False))
        mixtures[n] = str(mixture)
    return mixtures


def _write_text(path: Path, text: str) -> None:
    """Write a generated mixture only when it changed (a kept run's mixture file stays as it trained)."""
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


# ---------------------------------------------------------------- training
def _overrides(budget: TransferBudget, stage: str, steps: int, mixture: str, data_root: Path, seed: int) -> dict:
    overrides = {"mixture": mixture, "data_root": str(data_root),
                 "batch_size": budget.stage_batch_size.get(stage, budget.batch_size),
                 "save_every": budget.save_every, "seed": seed, **schedule_overrides(steps)}
    if stage in budget.lr:
        overrides["lr"] = budget.lr[stage]
    if stage in budget.min_lr_ratio:
        overrides["min_lr_ratio"] = budget.min_lr_ratio[stage]
    if budget.warmup_steps is not None:
        overrides["warmup_steps"] = min(budget.warmup_steps, steps // 4)
    return overrides


def pretrain(budget: TransferBudget, preset, init: str, seed: int, mixtures: dict[str, str], data_root: Path,
             out: Path) -> tuple[Path | None, list[dict]]:
    """The init's pretraining chain for one seed (kept when complete): its last run folder (None for scratch) and a
    row per stage."""
    if init == "scratch":
        return None, []
    steps = dict(budget.steps) if init == "pretrained" else {"t2a": 0, "cpt": budget.steps["t2a"] + budget.steps["cpt"],
                                                              "sft": budget.steps["sft"]}
    rows, last = [], None
    for plan in stage_chain(preset, steps):
        if plan.stage == "sft":
            break
        run_dir = out / "runs" / init / f"seed{seed}" / plan.stage
        parent = None if plan.init is None else str(out / "runs" / init / f"seed{seed}" / plan.init)
        result = train_stage(plan.stage, preset.name, _overrides(budget, plan.stage, plan.steps, mixtures[plan.stage],
                                                                 data_root, seed),
                             run_dir, parent, label=f"{init} seed {seed} {plan.stage}")
        rows.append({"init": init, "seed": seed, "stage": plan.stage, "steps": plan.steps,
                     "final_loss": float(result.final_loss), "run": str(run_dir.relative_to(out))})
        last = run_dir
    return last, rows


def data_dir(out: Path) -> Path:
    """Where a transfer keeps its demos and mixtures."""
    return out / "data"


def sft_mixture_path(data_root: Path, n: int) -> Path:
    """The SFT mixture of the held-out robot's first ``n`` demos."""
    return data_root / f"sft-n{n}.yaml"


def cell_dir(out: Path, init: str, n: int, seed: int) -> Path:
    return out / "runs" / init / f"n{n}" / f"seed{seed}" / "sft"


def train_cell(budget: TransferBudget, preset, init: str, n: int, seed: int, parent: Path | None, mixture: str,
               data_root: Path, out: Path) -> dict:
    """One cell's SFT (kept when its mark is there); its mark."""
    from unified_vla.recipes.compare.runner import done_mark

    run_dir = cell_dir(out, init, n, seed)
    mark = done_mark(run_dir)
    if mark.exists():
        say(f"{init} N={n} seed {seed} sft: complete in {run_dir}, kept")
        return json.loads(mark.read_text())
    overrides = {**_overrides(budget, "sft", budget.steps["sft"], mixture, data_root, seed), "branch": "teleop"}
    result = train_stage("sft", preset.name, overrides, run_dir, None if parent is None else str(parent),
                         label=f"{init} N={n} seed {seed} sft")
    row = {"init": init, "demos": n, "seed": seed, "steps": budget.steps["sft"], "final_loss": float(result.final_loss),
           "checkpoint": str(Path(result.checkpoint).resolve().relative_to(out.resolve())),
           "init_from": None if parent is None else str(parent.relative_to(out)),
           "completed_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    write_json(mark, row)
    return row


def evaluate_cell(budget: TransferBudget, env_id: str, init: str, n: int, seed: int, out: Path, num_envs: int) -> dict:
    """One cell's success on the shared episode seeds (kept when made for the cell's current training)."""
    from unified_vla.recipes.compare.runner import trained_stamp

    run_dir = cell_dir(out, init, n, seed)
    trained = trained_stamp(run_dir)
    path = out / "evals" / init / f"n{n}-seed{seed}.json"
    if path.exists() and json.loads(path.read_text()).get("trained") == trained:
        say(f"{init} N={n} seed {seed} eval: complete in {path}, kept")
        return json.loads(path.read_text())
    rows = evaluate_checkpoint(run_dir, [env_id], budget.eval_episodes, num_envs, splits=budget.splits)
    splits = {}
    for row in rows:
        records = json.loads(eval_file(run_dir, env_id, row["split"]).read_text())["records"]
        splits[row["split"]] = {**{k: row[k] for k in ("episodes", "successes", "success_rate", "ci95", "execute_steps")},
                                "episode_seeds": [r["seed"] for r in records],
                                "episode_successes": [bool(r["success"]) for r in records]}
    record = {"init": init, "demos": n, "seed": seed, "env": env_id, "splits": splits, "trained": trained}
    write_json(path, record)
    return record


def evaluate_pretraining(budget: TransferBudget, init: str, seed: int, run_dir: Path, pretrain_env: str, out: Path,
                         num_envs: int) -> dict:
    """One pretraining chain's last checkpoint on one of its own envs (kept when made for its current training): what
    each stage ablation does to the robots it pretrained on, beside what it does for the held-out one."""
    from unified_vla.training.checkpoint import list_checkpoints

    newest = list_checkpoints(run_dir)[-1]  # a pretraining run has no completion mark: its last checkpoint, as written
    trained = f"{newest.relative_to(out)} {newest.stat().st_mtime_ns}"
    path = out / "evals" / "pretraining" / f"{init}-seed{seed}-{short_env_name(pretrain_env).lower()}.json"
    if path.exists() and json.loads(path.read_text()).get("trained") == trained:
        say(f"{init} seed {seed} pretraining on {pretrain_env}: evaluation complete in {path}, kept")
        return json.loads(path.read_text())
    row = evaluate_checkpoint(run_dir, [pretrain_env], budget.eval_episodes, num_envs, splits=("train",))[0]
    records = json.loads(eval_file(run_dir, pretrain_env, "train").read_text())["records"]
    record = {"init": init, "seed": seed, "env": pretrain_env, "run": str(run_dir.relative_to(out)),
              **{k: row[k] for k in ("episodes", "successes", "success_rate", "ci95")},
              "episode_seeds": [r["seed"] for r in records], "trained": trained}
    write_json(path, record)
    return record


# ---------------------------------------------------------------- the whole curve
def init_seed_chain(budget: TransferBudget, env_id: str, preset: str, init: str, seed: int,
                    pretrain_mixtures: dict[str, str], sft_mixtures: dict[int, str], data_root: Path, out: Path,
                    num_envs: int) -> tuple[list[dict], list[dict], list[dict], list[dict]]:
    """One init and seed: its pretraining chain and its score on each pretraining env, then every N's SFT and
    evaluation (each kept when complete); the rows of each. The unit ``--jobs`` runs side by side (it reads nothing
    another one writes)."""
    from unified_vla.presets import get_preset

    spec = get_preset(preset)
    parent, pretraining = pretrain(budget, spec, init, seed, pretrain_mixtures, data_root, out)
    scored = [] if parent is None else [evaluate_pretraining(budget, init, seed, parent, pretrain_env, out, num_envs)
                                        for pretrain_env in budget.pretrain_envs]
    cells, evaluations = [], []
    for n in sorted(budget.demo_counts):
        cells.append(train_cell(budget, spec, init, n, seed, parent, sft_mixtures[n], data_root, out))
        evaluations.append(evaluate_cell(budget, env_id, init, n, seed, out, num_envs))
    return pretraining, scored, cells, evaluations


def run_transfer(budget: TransferBudget, out: Path, env_id: str = TARGET_ENV, preset: str = "qwen-vla-tiny",
                 num_envs: int = 2, command: list[str] | None = None, jobs: int = 1) -> dict:
    """Run (or continue) the transfer curve in ``out``; returns the results (also results.json, report.md, the plot).
    ``jobs`` > 1: that many (init, seed) chains at once, one process each (``recipes.workers``; their logs in
    OUT/logs); the loop below then finds them complete and only reads them."""
    from unified_vla.presets import get_preset
    from unified_vla.recipes.workers import run_in_workers
    from unified_vla.run_folder_marker import write_marker

    spec = get_preset(preset)
    check_budget(budget, env_id, spec)
    if jobs < 1:
        raise ConfigError("--jobs", jobs, "at least 1 (chains trained at once, one process each)")
    write_marker(out, transfer_layout())
    check_fingerprint(out, fingerprint(budget, env_id, preset, num_envs))
    data_root = data_dir(out)
    data_root.mkdir(parents=True, exist_ok=True)
    pretrain_mixtures = prepare_pretraining(budget, env_id, data_root, num_envs) if set(budget.inits) - {"scratch"} else {}
    sft_mixtures = prepare_held_out(budget, env_id, data_root, num_envs)
    chains = [(init, seed) for seed in range(budget.seeds) for init in budget.inits]
    arguments = (pretrain_mixtures, sft_mixtures, data_root, out, num_envs)
    if jobs > 1:
        run_in_workers([(f"{init}-seed{seed}", (budget, env_id, preset, init, seed, *arguments)) for init, seed in chains],
                       jobs, init_seed_chain, out / "logs", "(init, seed) chains")
    pretraining, scored, cells, evaluations = [], [], [], []
    for init, seed in chains:
        rows = init_seed_chain(budget, env_id, preset, init, seed, *arguments)
        pretraining, scored, cells, evaluations = (pretraining + rows[0], scored + rows[1], cells + rows[2],
                                                   evaluations + rows[3])
    results = build_results(budget, env_id, spec, pretraining, cells, evaluations, num_envs, command, scored)
    write_report(results, out)
    return results


def build_results(budget: TransferBudget, env_id: str, preset, pretraining: list[dict], cells: list[dict],
                  evaluations: list[dict], num_envs: int, command: list[str] | None,
                  pretraining_evaluations: list[dict] = ()) -> dict:
    """Everything measured, and per (init, N, split) the seeds' mean ± std and the pooled rate with its Wilson
    interval. Refuses results whose cells did not all meet the same episodes."""
    from unified_vla.envs.registration import suite_spec

    episode_seeds = {}
    for split in budget.splits:
        seen = {tuple(e["splits"][split]["episode_seeds"]) for e in evaluations}
        if len(seen) != 1:
            raise ConfigError("evaluations", f"{len(seen)} sets of episode seeds", f"every cell must be evaluated on "
                              f"the same {split} episodes; delete {'evals'} and re-run")
        episode_seeds[split] = list(next(iter(seen)))
    losses = {(c["init"], c["demos"], c["seed"]): c["final_loss"] for c in cells}
    curve = []
    for init in budget.inits:
        for n in sorted(budget.demo_counts):
            rows = sorted((e for e in evaluations if e["init"] == init and e["demos"] == n), key=lambda e: e["seed"])
            entry = {"init": init, "demos": n, "seeds": [e["seed"] for e in rows],
                     "sft_final_loss": [losses[(init, n, e["seed"])] for e in rows], "success": {}}
            for split in budget.splits:
                entry["success"][split] = over_seeds([e["splits"][split] for e in rows])
            curve.append(entry)
    return {"schema": SCHEMA, "command": command, "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
            "env": env_id, "embodiment": suite_spec(env_id).embodiment, "preset": preset.name,
            "budget": json.loads(json.dumps(asdict(budget))), "training_seeds": list(range(budget.seeds)),
            "evaluation": {"episodes": budget.eval_episodes, "splits": list(budget.splits), "num_envs": num_envs,
                           "episode_seeds": episode_seeds},
            "pretraining": pretraining, "pretraining_evaluations": list(pretraining_evaluations),
            "pretraining_success": pretraining_success(pretraining_evaluations, budget),
            "cells": cells, "evaluations": evaluations, "curve": curve, "gains": gains(curve, budget)}


def pretraining_success(scored, budget: TransferBudget) -> list[dict]:
    """Per (init, pretraining env): the seeds' success of the pretraining checkpoints on that env's train split,
    mean ± std and pooled with its Wilson interval. Refuses scores whose episodes differ between inits or seeds."""

    rows = []
    for pretrain_env in budget.pretrain_envs:
        of_env = [e for e in scored if e["env"] == pretrain_env]
        if len({tuple(e["episode_seeds"]) for e in of_env}) > 1:
            raise ConfigError("pretraining evaluations", pretrain_env, "were not all made on the same episodes; "
                              "delete evals/pretraining and re-run")
        for init in budget.inits:
            group = sorted((e for e in of_env if e["init"] == init), key=lambda e: e["seed"])
            if not group:
                continue
            rows.append({"init": init, "env": pretrain_env, "seeds": [e["seed"] for e in group], **over_seeds(group)})
    return rows


def over_seeds(scores: list[dict]) -> dict:
    """Seeds' evaluations (``success_rate``, ``successes``, ``episodes`` each): the mean ± std of their rates and the
    pooled rate with its Wilson interval."""
    from unified_vla.evaluation.stats import wilson_interval

    rates = [score["success_rate"] for score in scores]
    k, total = sum(score["successes"] for score in scores), sum(score["episodes"] for score in scores)
    mean, std = mean_and_std(rates)
    return {"mean": mean, "std": std, "seed_rates": rates, "successes": k, "episodes": total,
            "pooled_rate": k / total, "ci95": list(wilson_interval(k, total))}


def gains(curve: list[dict], budget: TransferBudget, split: str = "train") -> list[dict]:
    """Per pretrained init and N: its mean success minus scratch's (points), and the fewest demos at which scratch's
    mean reaches it (None: not within the curve): the issue's two questions, read off the means of the seeds."""
    by = {(c["init"], c["demos"]): c["success"][split]["mean"] for c in curve if split in c["success"]}
    counts = sorted(budget.demo_counts)
    rows = []
    if "scratch" not in budget.inits:
        return rows
    for init in (i for i in budget.inits if i != "scratch"):
        for n in counts:
            matched = next((m for m in counts if by[("scratch", m)] >= by[(init, n)]), None)
            rows.append({"init": init, "demos": n, "split": split, "points_over_scratch": 100 * (by[(init, n)] - by[("scratch", n)]),
                         "scratch_demos_to_match": matched,
                         "demo_ratio": None if matched is None else matched / n})
    return rows


# ---------------------------------------------------------------- report
def markdown(results: dict) -> str:
    budget, split_names = results["budget"], {"train": "train", "heldout": "held-out"}
    steps = budget["steps"]
    quick = " — **quick: a smoke test that every step runs, not a result**" if budget["name"] == "quick" else ""
    lines = [f"# uvla transfer: {results['env']} ({results['embodiment']}), {results['preset']}{quick}", "",
             (f"SFT {steps['sft']} steps at batch {_batch(budget, 'sft')} on N held-out demos (noise {budget['demo_noise']}), "
              f"from: scratch; pretrained = T2A {steps['t2a']} -> CPT {steps['cpt']} (batch {_batch(budget, 't2a')} -> "
              f"{_batch(budget, 'cpt')}); cpt-only = CPT "
              f"{steps['t2a'] + steps['cpt']} from scratch. Pretraining mixtures: "
              f"{budget['pretrain_mixtures'] or _pretraining_data(budget)}, none holding {results['embodiment']}. "
              f"{len(results['training_seeds'])} training seeds; every cell evaluated on the same "
              f"{results['evaluation']['episodes']} episodes per split (seeds {_seed_range(results)}, flow noise "
              "seeded per episode and decision)."), "",
             "| init | N | split | success, mean ± std over seeds | per seed | pooled [95% Wilson] | SFT loss |",
             "|---|---|---|---|---|---|---|"]
    for c in results["curve"]:
        for split, s in c["success"].items():
            per_seed = " / ".join(f"{r:.0%}" for r in s["seed_rates"])
            loss = statistics.fmean(c["sft_final_loss"])
            lines.append(f"| {c['init']} | {c['demos']} | {split_names[split]} | {s['mean']:.1%} ± {s['std']:.1%} | "
                         f"{per_seed} | {s['pooled_rate']:.1%} [{s['ci95'][0]:.0%}, {s['ci95'][1]:.0%}] | {loss:.4f} |")
    if results["gains"]:
        lines += ["", "Over scratch (train split, means of the seeds):", ""]
        for g in results["gains"]:
            match = ("scratch does not reach it within the curve" if g["scratch_demos_to_match"] is None else
                     f"scratch reaches it at N = {g['scratch_demos_to_match']} ({g['demo_ratio']:g}x the demos)")
            lines.append(f"- {g['init']} at N = {g['demos']}: {g['points_over_scratch']:+.1f} points; {match}")
    if results.get("pretraining_success"):
        lines += ["", "The pretraining checkpoints on their own envs (train split, the same episodes for every init "
                  "and seed):", "", "| init | env | success, mean ± std over seeds | per seed | pooled [95% Wilson] |",
                  "|---|---|---|---|---|"]
        for row in results["pretraining_success"]:
            per_seed = " / ".join(f"{r:.0%}" for r in row["seed_rates"])
            lines.append(f"| {row['init']} | {row['env']} | {row['mean']:.1%} ± {row['std']:.1%} | {per_seed} | "
                         f"{row['successes'] / row['episodes']:.1%} [{row['ci95'][0]:.0%}, {row['ci95'][1]:.0%}] |")
    lines += ["", f"![success vs demos]({PLOT_FILE})", "", f"Command: `{' '.join(results['command'] or ['(library call)'])}`", ""]
    return "\n".join(lines)


def _batch(budget: dict, stage: str) -> int:
    return budget.get("stage_batch_size", {}).get(stage, budget["batch_size"])


def _pretraining_data(budget: dict) -> str:
    demos = ", ".join(f"{budget.get('pretrain_demos', {}).get(env, {}).get('episodes', budget['pretrain_episodes'])} "
                      f"expert demos of {env}" for env in budget["pretrain_envs"])
    vl = budget.get("pretrain_vl")
    return (demos + (" (CPT on each episode's first frame, T2A on whole episodes)" if budget["pretrain_start_frames"] else "")
            + (f", and {vl['share']:.0%} of each CPT batch VL questions about {vl['scenes']} views" if vl else ""))


def _seed_range(results: dict) -> str:
    seeds = results["evaluation"]["episode_seeds"]
    first = next(iter(seeds.values()))
    return f"{first[0]}..{first[-1]}" if first else "none"


def plot_curve(results: dict, path: Path) -> None:
    """Success vs N (log axis) per init: the seeds' mean, the pooled Wilson interval as error bars, each seed a tick."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = results["evaluation"]["splits"]
    inits = results["budget"]["inits"]
    fig, axes = plt.subplots(1, len(splits), figsize=(5.5 * len(splits), 4), squeeze=False)
    for ax, split in zip(axes[0], splits, strict=True):
        for i, init in enumerate(inits):
            cells = [c for c in results["curve"] if c["init"] == init]
            shift = 1 + 0.04 * (i - (len(inits) - 1) / 2)  # side by side at each N (the axis is logarithmic)
            ns = [c["demos"] * shift for c in cells]
            means = [c["success"][split]["mean"] for c in cells]
            errors = [[m - c["success"][split]["ci95"][0] for m, c in zip(means, cells, strict=True)],
                      [c["success"][split]["ci95"][1] - m for m, c in zip(means, cells, strict=True)]]
            ax.errorbar(ns, means, yerr=errors, marker="os^D"[i % 4], capsize=4, color=f"C{i}", label=init)
            for n, c in zip(ns, cells, strict=True):
                rates = c["success"][split]["seed_rates"]
                ax.scatter([n] * len(rates), rates, color=f"C{i}", s=12, alpha=0.4, marker="_")
        ax.set_xscale("log")
        ax.minorticks_off()
        counts = sorted(results["budget"]["demo_counts"])
        ax.set_xticks(counts, [str(n) for n in counts])
        ax.set_xlim(counts[0] / 1.5, counts[-1] * 1.5)
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel(f"demos of the held-out robot ({results['embodiment']})")
        ax.set_ylabel(f"success, {split} split")
        ax.set_title("mean of seeds; bars: pooled 95% Wilson; ticks: seeds", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(results: dict, out: Path) -> None:
    write_json(out / RESULTS_FILE, results)
    (out / "report.md").write_text(markdown(results))
    plot_curve(results, out / PLOT_FILE)


def command_line() -> list[str] | None:
    return ["uvla", "transfer", *sys.argv[2:]] if len(sys.argv) > 1 and sys.argv[1] == "transfer" else None


def with_options(budget: TransferBudget, **options) -> TransferBudget:
    """``budget`` with the command line's options (None: keep the budget's)."""
    return replace(budget, **{k: v for k, v in options.items() if v is not None})
