"""Run a comparison: shared data once, each preset's stage chain per training seed, the same evaluation for all.

Layout under OUT::

    comparison.json                      the arguments' fingerprint (a re-run with other arguments is refused)
    data/                                datasets (collected once, shared by every preset), the quick mixture,
                                         the fixed observation latency is timed on
    runs/<preset>/seed<k>/<stage>/       one stage run (``uvla stage`` layout); <stage>.done.json beside it
                                         marks it complete (steps, final loss, wall-clock, samples/s)
    evals/<preset>/seed<k>/<env>-<split>.json   one evaluation (``uvla eval``'s summary, every episode's seed)
    latency/<preset>.json                params and latency per chunk of the preset's seed-0 SFT checkpoint
    results.json, report.md, *.png       written by ``unified_vla.recipes.compare.report``
    logs/<preset>-seed<k>.log            each run's output under --jobs
    .uvla-compare                        the mark that ``uvla compare --fresh`` clears only what it wrote
                                         (``COMPARE_LAYOUT``, ``unified_vla.run_folder_marker``)

Every mark is written after its work, atomically (a temporary file renamed), so an interrupted comparison re-run
with the same arguments keeps what is complete and continues: a stage run resumes from its newest checkpoint.
Seeds differ only in the training seed (``seed=k`` in the stage config); every preset and seed is evaluated on the
same episode seeds (``EVAL_SEED_BASE + i``), splits and envs.

By default everything runs in this one process, one thing at a time (``run_comparison``'s loop: a preset's seeds,
each seed's stages, then its evaluations and latency, then the next preset): no two runs ever share the cores, which
an equal wall-clock budget (``--budget-seconds``, each stage's ``max_seconds``) needs to be equal. Nothing else
should run on the machine meanwhile; each stage records the load average it started at (``load_1min``). Under an
equal-steps budget ``--jobs N`` trains and evaluates N (preset, seed) runs at once, one process each (a tiny model
gains little from a second thread, much from a second process): the results are the same numbers, only the train
times then include the runs' contention.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from unified_vla.recipes.chain import STAGES, short_env_name, stage_chain
from unified_vla.recipes.compare.common import SPLITS, write_json
from unified_vla.recipes.compare.recipe import Recipe
from unified_vla.errors import ConfigError
from unified_vla.reporting import say
from unified_vla.run_folder_marker import Layout, write_marker

FINGERPRINT_FILE = "comparison.json"
LATENCY_WARMUP = 2
# the observation latency is timed on: arrays in an .npz read with allow_pickle=False, never a pickle
OBSERVATION_FILE = "latency_observation.npz"
OLD_OBSERVATION_FILE = "latency_observation.pkl"  # written before; never read (unpickling a file runs its code)

# Every top-level entry of OUT (the layout above), so that --fresh clears a folder holding only these. write_json's
# partial files (.<name>.<pid>.tmp) are the comparison's own too.
COMPARE_LAYOUT = Layout("compare", "uvla compare",
                        files=(r"comparison\.json", r"results\.json", r"report\.md", r"(losses|success|latency)\.png",
                               r"\.(comparison|results)\.json\.\d+\.tmp"),
                        folders=("data", "runs", "evals", "latency", "logs"))


def check_budget_seconds(seconds: float | None) -> None:
    import math

    if seconds is not None and not (math.isfinite(seconds) and seconds > 0):
        raise ConfigError("--budget-seconds", seconds, "must be a positive number of seconds of training per preset "
                          "and seed")


def check_presets(presets: list[str]) -> list[Any]:
    """The presets, validated: at least two, distinct, each known (close names suggested)."""
    from unified_vla.presets import get_preset

    if len(presets) < 2:
        raise ConfigError("PRESET", " ".join(presets) or None, "a comparison needs at least two presets "
                          "(uvla presets lists them), e.g. uvla compare qwen-vla-tiny pi0-tiny")
    repeated = sorted({p for p in presets if presets.count(p) > 1})
    if repeated:
        raise ConfigError("PRESET", repeated[0], "is named twice; name each preset once (--seeds repeats runs)")
    out = []
    for name in presets:
        try:
            out.append(get_preset(name))
        except ConfigError as err:
            raise ConfigError("PRESET", name, err.allowed, suggestions=err.suggestions) from None
    return out


def fingerprint(presets: list[str], recipe: Recipe, seeds: int, num_envs: int, seconds: float | None = None,
                first_seed: int = 0) -> dict:
    held = {"presets": list(presets), "seeds": seeds, "num_envs": num_envs, "recipe": recipe.model_dump(mode="json"),
            "budget_seconds": seconds}
    return {**held, "first_seed": first_seed} if first_seed else held  # 0: as written before --first-seed existed


# which argument a differing part of the fingerprint came from
_ARGUMENT_OF = {"presets": "PRESET", "seeds": "--seeds", "num_envs": "--num-envs", "budget_seconds": "--budget-seconds",
                "first_seed": "--first-seed"}
_RECIPE_ARGUMENT_OF = {"envs": "--envs", "steps": "--budget-steps"}


def check_fingerprint(out: Path, wanted: dict) -> None:
    """Write OUT's fingerprint, or refuse arguments other than those OUT's comparison was made with."""
    path = out / FINGERPRINT_FILE
    if not path.exists():
        write_json(path, wanted)
        return
    held = json.loads(path.read_text())
    held.setdefault("first_seed", 0)  # written before --first-seed existed, or with seeds from 0
    wanted = {**wanted, "first_seed": wanted.get("first_seed", 0)}
    for key in wanted:
        if held.get(key) == wanted[key]:
            continue
        if key == "recipe":
            parts = [k for k in wanted["recipe"] if held.get("recipe", {}).get(k) != wanted["recipe"][k]]
            argument = next((_RECIPE_ARGUMENT_OF[k] for k in parts if k in _RECIPE_ARGUMENT_OF), "--recipe/--quick")
            was, now = (f"recipe {held.get('recipe', {}).get('name')!r} ({', '.join(parts)} differ)",
                        f"recipe {wanted['recipe']['name']!r}")
        elif key == "budget_seconds":  # a fingerprint written before time budgets existed holds none
            argument, now = "--budget-seconds", wanted[key]
            was = "equal steps (no --budget-seconds)" if held.get(key) is None else f"--budget-seconds {held[key]:g}"
        else:
            argument, was, now = _ARGUMENT_OF[key], held.get(key), wanted[key]
        raise ConfigError(argument, now, f"{out} holds a comparison made with {was}; re-run with the same arguments "
                          "to continue it, pass --fresh to start over, or choose another --out")


# ---------------------------------------------------------------- data
def prepare_shared_data(recipe: Recipe, out: Path, num_envs: int) -> tuple[dict[str, str], Path]:
    """The datasets every preset trains on (collected once under OUT/data) and each stage's mixture.

    data: envs and start-frame collect the evaluated envs' demos in OUT/data/<env> (with the recipe's DART noise and
    first seed); start-frame's mixtures are ``uvla demo --results``' (each episode's first frame for CPT, whole
    episodes for SFT)."""
    from unified_vla.recipes.budgets import Budget
    from unified_vla.recipes.chain import collect_demos, prepare_data, results_mixtures

    data_root = out / "data"
    if recipe.data == "mixtures":
        budget = Budget(recipe.name, eval_env_episodes=recipe.episodes, other_episodes=recipe.other_episodes,
                             hands_episodes=recipe.hands_episodes, vl_samples=recipe.vl_samples,
                             steps=recipe.steps.model_dump(), batch_size=recipe.batch_size,
                             eval_episodes=recipe.eval_episodes, save_every=recipe.save_every)
        prepare_data(budget, data_root, num_envs, mixtures=[recipe.mixtures[s] for s in STAGES],
                          eval_envs=tuple(recipe.envs))
        return {stage: recipe.mixtures[stage] for stage in STAGES}, data_root
    import yaml

    entries = []
    for env_id in recipe.envs:
        path = data_root / short_env_name(env_id).lower()
        collect_demos(env_id, path, recipe.episodes, num_envs, noise=recipe.demo_noise, seed=recipe.demo_seed)
        if recipe.data == "start-frame":  # one env (Recipe's rule)
            start, whole = results_mixtures(data_root, short_env_name(env_id).lower(), path)
            return {"t2a": str(whole), "cpt": str(start), "sft": str(whole)}, data_root
        entries.append({"path": str(path.resolve()), "weight": 1.0, "loss": "action", "stages": list(STAGES)})
    mixture = data_root / "compare.yaml"  # a mixture's name is its file's stem
    text = yaml.safe_dump({"name": "compare", "description": "the evaluated envs' expert demos, every stage",
                           "datasets": entries}, sort_keys=False)
    if not mixture.exists() or mixture.read_text() != text:
        mixture.write_text(text)
    return {stage: str(mixture) for stage in STAGES}, data_root


# ---------------------------------------------------------------- training
def run_dir_of(out: Path, preset: str, seed: int, stage: str) -> Path:
    return out / "runs" / preset / f"seed{seed}" / stage


def done_mark(run_dir: Path) -> Path:
    return run_dir.with_name(f"{run_dir.name}.done.json")


def train_preset_seed(preset, seed: int, recipe: Recipe, mixtures: dict[str, str], data_root: Path,
                      out: Path, seconds: float | None = None) -> list[dict]:
    """Each stage of the preset's chain for one training seed: kept when marked complete, else run or resumed.

    With ``seconds`` (the time budget per preset and seed) each stage trains with ``max_seconds`` = its share
    (``stage_chain``) and ``steps`` = the recipe's as the bound; a resumed stage goes on toward the same share (the
    trainer counts a run's seconds over its resumes), so an interruption does not buy it more training."""
    from unified_vla.recipes.chain import train_stage
    from unified_vla.training.checkpoint import checkpoint_step, list_checkpoints
    from unified_vla.training.metrics import read_metrics

    rows = []
    for plan in stage_chain(preset, recipe.steps, seconds):
        run_dir = run_dir_of(out, preset.name, seed, plan.stage)
        label = f"{preset.name} seed {seed} {plan.stage}"
        mark = done_mark(run_dir)
        if mark.exists():
            say(f"{label}: complete in {run_dir}, kept")
            rows.append(json.loads(mark.read_text()))
            continue
        warmup = min(20, plan.steps // 4) if recipe.warmup_steps is None else min(recipe.warmup_steps, plan.steps)
        overrides = {"mixture": mixtures[plan.stage], "data_root": str(data_root),
                     "steps": plan.steps, "batch_size": recipe.batch_size, "save_every": recipe.save_every,
                     "warmup_steps": warmup, "log_every": max(1, min(10, plan.steps // 5)), "seed": seed}
        if plan.stage in recipe.lr:
            overrides["lr"] = recipe.lr[plan.stage]
        if plan.stage in recipe.min_lr_ratio:
            overrides["min_lr_ratio"] = recipe.min_lr_ratio[plan.stage]
        if plan.seconds is not None:
            overrides["max_seconds"] = plan.seconds
        if plan.stage == "sft" and recipe.data == "start-frame":
            overrides["branch"] = "teleop"  # one embodiment's whole episodes
        init = None if plan.init is None else str(run_dir_of(out, preset.name, seed, plan.init))
        before = list_checkpoints(run_dir)
        resumed_from = checkpoint_step(before[-1]) if before else 0
        budget = f"{plan.steps} steps" if plan.seconds is None else f"{plan.seconds:.4g} s, at most {plan.steps} steps"
        say(f"{label}: {budget}" + (f", resuming from step {resumed_from}" if resumed_from else ""))
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        started = time.perf_counter()
        result = train_stage(plan.stage, preset.name, overrides, run_dir, init, label=label)
        wall = time.perf_counter() - started
        ran_here = result.step > resumed_from  # False: the run was complete (steps or time) but its mark not written
        logged = [row["samples_per_s"] for row in dedupe_steps(read_metrics(run_dir)) if "samples_per_s" in row]
        row = {"stage": plan.stage, "steps": plan.steps, "reached_steps": result.step,
               "max_seconds": plan.seconds, "stopped_at_time_limit": result.stopped_at_time_limit,
               "loop_seconds": result.train_seconds, "init": plan.init, "seed": seed,
               "batch_size": recipe.batch_size, "final_loss": float(result.final_loss),
               "train_seconds": wall if ran_here else None, "resumed_from_step": resumed_from,
               "samples_per_s": statistics.median(logged) if logged else None, "load_1min": load,
               "checkpoint": os.path.relpath(result.checkpoint, out),
               "completed_utc": datetime.now(UTC).isoformat(timespec="seconds")}
        write_json(mark, row)
        rows.append(row)
    return rows


def dedupe_steps(rows: list[dict]) -> list[dict]:
    """Metric rows by step, the last one logged winning (a resumed run logs the steps after its checkpoint again)."""
    by_step = {row["step"]: row for row in rows}
    return [by_step[step] for step in sorted(by_step)]


def loss_curve(out: Path, preset: str, seed: int, stage: str) -> list[list[float]]:
    from unified_vla.training.metrics import read_metrics

    return [[row["step"], row["loss"]] for row in dedupe_steps(read_metrics(run_dir_of(out, preset, seed, stage)))
            if "loss" in row]


# ---------------------------------------------------------------- evaluation
def trained_stamp(run_dir: Path) -> str:
    """Which training an evaluation or measurement belongs to: its run's completion mark (a run trained again after
    it, e.g. its mark and folder deleted by hand, makes it stale, so it is made again)."""
    mark = json.loads(done_mark(run_dir).read_text())
    return f"{mark['checkpoint']} {mark['completed_utc']}"


def eval_path(out: Path, preset: str, seed: int, env_id: str, split: str) -> Path:
    return out / "evals" / preset / f"seed{seed}" / f"{short_env_name(env_id)}-{split}.json"


def evaluate_preset_seed(preset: str, seed: int, recipe: Recipe, out: Path, num_envs: int) -> list[dict]:
    """Train and held-out success of the seed's SFT checkpoint in every env, on the shared episode seeds."""
    from unified_vla.envs.registration import suite_spec
    from unified_vla.evaluation.runner import EVAL_SEED_BASE, evaluate
    from unified_vla.policy import dataset_for_embodiment, load_policy

    checkpoint = run_dir_of(out, preset, seed, "sft")
    trained = trained_stamp(checkpoint)
    policy = stats = None
    rows = []
    for env_id in recipe.envs:
        for split in SPLITS:
            path = eval_path(out, preset, seed, env_id, split)
            if path.exists() and json.loads(path.read_text()).get("trained") == trained:
                say(f"{preset} seed {seed} eval {short_env_name(env_id)} {split}: complete in {path}, kept")
            else:
                if policy is None:
                    import torch

                    torch.set_num_threads(1)  # the envs run in their own processes beside the policy
                    policy, _, stats = load_policy(checkpoint)
                dataset = dataset_for_embodiment(stats, suite_spec(env_id).embodiment, None)
                summary = evaluate(policy, env_id, recipe.eval_episodes, dataset=dataset, split=split,
                                   num_envs=num_envs, seed=EVAL_SEED_BASE)
                summary.update(checkpoint=str(checkpoint), trained=trained)
                write_json(path, summary)
            summary = json.loads(path.read_text())
            rows.append({"preset": preset, "seed": seed, "env": env_id, "split": split,
                         "episodes": summary["episodes"], "successes": summary["successes"],
                         "success_rate": summary["success_rate"], "ci95": summary["ci95"],
                         "execute_steps": summary["execute_steps"], "eval_seed_base": summary["seed"],
                         "episode_seeds": [r["seed"] for r in summary["records"]],
                         "episode_successes": [bool(r["success"]) for r in summary["records"]],
                         "file": str(path.relative_to(out))})
    return rows


# ---------------------------------------------------------------- params and latency
def fixed_observation(recipe: Recipe, out: Path) -> dict:
    """One observation of the first evaluated env (train split, the first evaluation seed), saved once and reused,
    so every preset's latency is timed on the very same input.

    Saved as arrays in ``OUT/data/latency_observation.npz`` (``save_observation``), read back with
    ``allow_pickle=False``: a comparison folder is the user's, and whatever a file there holds must never run as code.
    The ``.pkl`` that older versions wrote is never opened (unpickling a planted one ran its code); the observation it
    held is made again, the same one (the same env, split and seed)."""
    path = out / "data" / OBSERVATION_FILE
    if path.exists():
        return load_observation(path)
    old = path.with_name(OLD_OBSERVATION_FILE)
    if old.exists():
        say(f"{old}: written by an older uvla compare as a pickle; never loaded (a pickle can run code), the "
             f"observation is made again in {path.name}")
    from unified_vla.envs.registration import suite_spec
    from unified_vla.envs.vector import make_vector_env, policy_observation, reset_envs
    from unified_vla.evaluation.runner import EVAL_SEED_BASE

    import numpy as np

    env_id = recipe.envs[0]
    spec = suite_spec(env_id)
    envs = make_vector_env(env_id, 1, mode="async" if spec.vector_mode == "async" else "sync", split="train")
    try:
        obs, _ = reset_envs(envs, np.ones(1, dtype=bool), [EVAL_SEED_BASE])
    finally:
        envs.close()
    observation = policy_observation(obs, 0, spec.embodiment, dataset=None)
    observation = {**observation, "images": {k: np.array(v) for k, v in observation["images"].items()},
                   "state": np.array(observation["state"]), "instruction": str(observation["instruction"]),
                   "env": env_id}
    save_observation(observation, path)
    return load_observation(path)  # what every later run reads: the same types whether just made or kept


OBSERVATION_FORMAT = "uvla-observation/1"
_TEXT_KEYS = ("env", "embodiment", "instruction", "dataset")  # str, or None for dataset


def save_observation(observation: dict, path: Path) -> None:
    """Write ``observation`` (``images``: view -> array, ``state``: array, and the text keys) as one ``.npz``:
    numeric arrays plus a JSON string, nothing that needs pickle to read; atomically (a temporary file renamed)."""
    import numpy as np

    views = list(observation["images"])
    meta = {"format": OBSERVATION_FORMAT, "views": views, **{k: observation.get(k) for k in _TEXT_KEYS}}
    arrays = {"meta": np.array(json.dumps(meta)), "state": np.asarray(observation["state"]),
              **{f"image_{i}": np.asarray(observation["images"][view]) for i, view in enumerate(views)}}
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with partial.open("wb") as stream:  # a file object: np.savez would append ".npz" to a path's name
        np.savez(stream, **arrays)
    os.replace(partial, path)


def load_observation(path: Path) -> dict:
    """The observation ``save_observation`` wrote, read with ``allow_pickle=False``; anything else there (a file of
    object arrays, another format, a damaged file) is refused in one line naming the path, never unpickled."""
    import zipfile

    import numpy as np

    def refuse(why: str) -> ConfigError:
        return ConfigError("latency observation", why, "this is not an observation uvla compare wrote (it is never "
                           "unpickled); delete the file and re-run to make it again", source=str(path))

    try:
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"][()]))
            if not isinstance(meta, dict) or meta.get("format") != OBSERVATION_FORMAT:
                raise refuse(f"format {meta.get('format') if isinstance(meta, dict) else None!r}")
            images = {view: data[f"image_{i}"] for i, view in enumerate(meta["views"])}
            state = data["state"]
    except ConfigError:
        raise
    except ValueError as err:  # numpy: "Object arrays cannot be loaded when allow_pickle=False"; json errors
        raise refuse(str(err).splitlines()[0] if str(err) else type(err).__name__) from None
    except (OSError, EOFError, KeyError, TypeError, zipfile.BadZipFile) as err:
        raise refuse(f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else 'unreadable'}") from None
    for name, array in (("state", state), *((f"image {view}", image) for view, image in images.items())):
        if array.dtype.kind not in "biuf":
            raise refuse(f"{name} has dtype {array.dtype}")
    text = {k: meta.get(k) for k in _TEXT_KEYS}
    if not all(isinstance(text[k], str) for k in ("env", "embodiment", "instruction")):
        raise refuse("its env, embodiment and instruction must be text")
    return {**text, "images": images, "state": state}


def measure_preset(preset, recipe: Recipe, out: Path, seed: int = 0) -> dict:
    """Parameters (counted on the loaded model, and the component breakdown) and latency per chunk of the preset's
    first seed's SFT checkpoint: ``Policy.predict`` on the fixed observation, median of ``latency_repeats`` after
    warm-up."""
    path = out / "latency" / f"{preset.name}.json"
    trained = trained_stamp(run_dir_of(out, preset.name, seed, "sft"))
    if path.exists() and json.loads(path.read_text()).get("trained") == trained:
        say(f"{preset.name} params / latency: measured in {path}, kept")
        return json.loads(path.read_text())
    from unified_vla.models.param_report import count, parameter_breakdown
    from unified_vla.policy import Policy

    observation = fixed_observation(recipe, out)
    policy = Policy.from_checkpoint(run_dir_of(out, preset.name, seed, "sft"))
    latency, chunk = time_predict(policy, observation, recipe.latency_repeats)
    record = {"preset": preset.name, "family": preset.family, "size": preset.size,
              "params": count([policy.model]),
              "param_breakdown": [{"component": r.component, "params": r.ours} for r in parameter_breakdown(preset)],
              "latency_ms": latency, "chunk_shape": list(chunk.shape), "observation_env": observation["env"],
              "trained": trained}
    write_json(path, record)
    return record


SIZES = ("tiny", "small")


def measure_sizes(specs, recipe: Recipe, out: Path, seed: int = 0) -> list[dict]:
    """Parameters and latency per chunk of each compared family at every size in ``SIZES``, one after another in
    this process on the same observation and thread count, so the sizes compare with each other and with the table.
    The models are random-init (nothing trains a small preset here; a parameter count and a forward pass's time do
    not depend on the weights) behind the normalisation stats and prompts of the family's first compared preset's
    SFT checkpoint. Kept in ``latency/sizes.json`` once measured for these families."""
    import torch

    from unified_vla.models.modeling import build_model
    from unified_vla.models.param_report import count
    from unified_vla.policy import Policy
    from unified_vla.presets import get_preset

    path = out / "latency" / "sizes.json"
    names = [f"{family}-{size}" for family in dict.fromkeys(spec.family for spec in specs) for size in SIZES]
    if path.exists():
        kept = json.loads(path.read_text())
        if [row["preset"] for row in kept] == names:
            say(f"params / latency of {', '.join(names)}: measured in {path}, kept")
            return kept
    observation = fixed_observation(recipe, out)
    references = {}
    for spec in specs:
        if spec.family not in references:
            references[spec.family] = (spec.name, Policy.from_checkpoint(run_dir_of(out, spec.name, seed, "sft")))
    rows = []
    for name in names:
        preset = get_preset(name)
        reference_name, reference = references[preset.family]
        say(f"{name} params / latency (random init, the stats of {reference_name})")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            model = build_model(preset)
        policy = Policy(model, action_stats=reference.action_stats, state_stats=reference.state_stats,
                        fps=reference.fps, embodiments=reference.embodiments,
                        default_datasets=reference.default_datasets)
        latency, chunk = time_predict(policy, observation, recipe.latency_repeats)
        rows.append({"preset": name, "family": preset.family, "size": preset.size, "weights": "random init",
                     "stats_from": reference_name, "params": count([model]), "latency_ms": latency,
                     "chunk_shape": list(chunk.shape), "observation_env": observation["env"]})
    write_json(path, rows)
    return rows


def time_predict(policy, observation: dict, repeats: int) -> tuple[dict, Any]:
    """Latency per chunk: ``policy.predict`` on ``observation``, ``LATENCY_WARMUP`` calls then ``repeats`` timed ones,
    one torch thread (as evaluation runs it, and the same for every preset), the flow noise seeded."""
    import torch

    torch.set_num_threads(1)
    # no "dataset" key: the policy un-normalises with its one dataset of this embodiment, as evaluation does
    obs = {k: v for k, v in observation.items() if k not in ("env", "dataset")}
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        for _ in range(LATENCY_WARMUP):
            chunk = policy.predict(obs)
        times = []
        for _ in range(repeats):
            tick = time.perf_counter()
            chunk = policy.predict(obs)
            times.append((time.perf_counter() - tick) * 1000.0)
    times_sorted = sorted(times)
    return ({"median": statistics.median(times), "p10": _quantile(times_sorted, 0.1),
             "p90": _quantile(times_sorted, 0.9), "min": times_sorted[0], "repeats": len(times),
             "warmup": LATENCY_WARMUP, "threads": torch.get_num_threads(), "samples_ms": times}, chunk)


def _quantile(sorted_values: list[float], q: float) -> float:
    index = q * (len(sorted_values) - 1)
    low, high = int(index), min(int(index) + 1, len(sorted_values) - 1)
    return sorted_values[low] + (sorted_values[high] - sorted_values[low]) * (index - low)


# ---------------------------------------------------------------- the whole comparison
def check_arguments(presets: list[str], seeds: int, first_seed: int, seconds: float | None, jobs: int) -> list[Any]:
    """The presets' specs once every argument is valid; called before anything in OUT is written or deleted (the
    CLI checks them before --fresh clears OUT, so a refused command leaves OUT as it was)."""
    specs = check_presets(presets)
    if seeds < 1:
        raise ConfigError("--seeds", seeds, "at least 1")
    if first_seed < 0:
        raise ConfigError("--first-seed", first_seed, "a training seed is >= 0")
    check_budget_seconds(seconds)
    if jobs < 1:
        raise ConfigError("--jobs", jobs, "at least 1 (runs trained at once, one process each)")
    if jobs > 1 and seconds is not None:
        raise ConfigError("--jobs", jobs, "an equal wall-clock budget (--budget-seconds) trains one run at a time so "
                          "that no two runs share the cores; drop --jobs or the time budget")
    return specs


def run_comparison(presets: list[str], recipe: Recipe, seeds: int, out: Path, num_envs: int = 2,
                   budget: dict | None = None, command: list[str] | None = None, seconds: float | None = None,
                   first_seed: int = 0, jobs: int = 1) -> dict:
    """Run (or continue) the comparison in ``out``; returns the results (also written as results.json,
    report.md and the plots). ``seconds``: equal wall-clock, that many seconds of training per preset and seed
    (``train_preset_seed``); None: the recipe's equal steps. ``first_seed``: training seeds ``first_seed ..
    first_seed + seeds - 1``, so the seeds of one comparison can run on several machines (or sessions) and be pooled.
    ``jobs``: train and evaluate that many (preset, seed) runs at once, one process each (``train_in_parallel``);
    the loop below then finds them complete and only reads them."""
    from unified_vla.recipes.compare.report import build_results, write_report

    specs = check_arguments(presets, seeds, first_seed, seconds, jobs)
    write_marker(out, COMPARE_LAYOUT)  # before anything else lands in OUT (creates it)
    check_fingerprint(out, fingerprint(presets, recipe, seeds, num_envs, seconds, first_seed))
    training_seeds = list(range(first_seed, first_seed + seeds))
    mixtures, data_root = prepare_shared_data(recipe, out, num_envs)
    if jobs > 1:
        train_in_parallel([(preset.name, seed) for preset in specs for seed in training_seeds], jobs, recipe,
                          mixtures, data_root, out, num_envs)
    runs, evaluations, measured = [], [], []
    for preset in specs:
        for seed in training_seeds:
            stages = train_preset_seed(preset, seed, recipe, mixtures, data_root, out, seconds)
            for row in stages:
                row["curve"] = loss_curve(out, preset.name, seed, row["stage"])
            runs.append({"preset": preset.name, "seed": seed, "stages": stages})
            evaluations += evaluate_preset_seed(preset.name, seed, recipe, out, num_envs)
        measured.append(measure_preset(preset, recipe, out, training_seeds[0]))
    sizes = measure_sizes(specs, recipe, out, training_seeds[0])
    results = build_results(specs, recipe, training_seeds, runs, evaluations, measured,
                            budget={**(budget or {}), "seconds": seconds, "jobs": jobs}, command=command,
                            num_envs=num_envs, sizes=sizes)
    write_report(results, out)
    return results


# ---------------------------------------------------------------- several runs at once (--jobs)
def _train_and_evaluate(name: str, seed: int, recipe_json: dict, mixtures: dict[str, str], data_root: str, out: str,
                        num_envs: int) -> None:
    """One (preset, seed) task of ``train_in_parallel``, in its worker process."""
    from unified_vla.presets import get_preset

    recipe, root = Recipe.model_validate(recipe_json), Path(out)
    train_preset_seed(get_preset(name), seed, recipe, mixtures, Path(data_root), root)
    evaluate_preset_seed(name, seed, recipe, root, num_envs)


def train_in_parallel(tasks: list[tuple[str, int]], jobs: int, recipe: Recipe, mixtures: dict[str, str],
                      data_root: Path, out: Path, num_envs: int) -> None:
    """Train and evaluate every (preset, seed) in ``tasks`` with ``jobs`` processes (``recipes.workers``; each run
    keeps its config's one torch thread), in the order given (the longest chains first balance best: presets in the
    command's order). What is complete is kept, as in the one-process loop; a failed run stops the comparison
    naming its log (OUT/logs/<preset>-seed<k>.log)."""
    from unified_vla.recipes.workers import run_in_workers

    recipe_json = recipe.model_dump(mode="json")
    run_in_workers([(f"{name}-seed{seed}", (name, seed, recipe_json, mixtures, str(data_root), str(out), num_envs))
                    for name, seed in tasks], jobs, _train_and_evaluate, out / "logs", "(preset, seed) runs")
