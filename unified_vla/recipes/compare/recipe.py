"""What ``uvla compare`` runs: a recipe (data, steps per stage, batch, evaluation) and each preset's stage chain.

A recipe is plain, validated data. ``demo`` is ``uvla demo``'s default budget on the shipped mixtures
(``unified_vla.recipes.budgets``: same episode counts, steps, batch and evaluation episodes); ``quick`` is the
smallest budget that still runs every step (a few steps, a few episodes, one env: the test suite's). A
YAML file with the fields of ``Recipe`` is a recipe too (``docs/compare.md``).

The budget is equal *optimiser steps at equal batch*: every preset trains the same number of steps
before SFT and the same number of SFT steps, on the same batch size. Qwen-VLA spends its pre-SFT steps
in T2A then CPT (``--init`` chained); π0's own recipe (README, "Stage by stage") has no T2A: it spends
the same pre-SFT steps on CPT from scratch, then SFT. Or it is *equal wall-clock* (``--budget-seconds``):
each preset's seconds split over its chain in the same step proportions, the steps then an upper bound.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from unified_vla.errors import ConfigError
from unified_vla.recipes.chain import STAGES



class Steps(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    t2a: int = Field(ge=0, strict=True)  # 0: no T2A stage (every family's chain starts at CPT, from scratch)
    cpt: int = Field(ge=1, strict=True)
    sft: int = Field(ge=1, strict=True)


class Recipe(BaseModel):
    """One comparison's data, training budget and evaluation, the same for every preset."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    # mixtures: the shipped stage mixtures (``mixtures`` below), created under OUT/data like ``uvla demo`` does;
    # envs: one mixture over the evaluated envs' expert demos only, used by every stage (small, fast);
    # start-frame: ``uvla demo --results``' recipe, one evaluated env: CPT on each demo's first frame (where the
    # instruction picks the target), then SFT teleop on whole episodes (set steps.t2a: 0)
    data: Literal["mixtures", "envs", "start-frame"]
    mixtures: dict[str, str] = Field(default_factory=dict)  # stage -> mixture YAML (data: mixtures)
    envs: list[str] = Field(min_length=1)  # evaluated envs (--envs replaces them)
    episodes: int = Field(ge=1, strict=True)  # expert demos per evaluated env
    other_episodes: int = Field(default=10, ge=1, strict=True)  # demos of every other env the mixtures name
    hands_episodes: int = Field(default=8, ge=1, strict=True)
    vl_samples: int = Field(default=256, ge=1, strict=True)
    steps: Steps
    batch_size: int = Field(ge=1, strict=True)
    eval_episodes: int = Field(ge=1, strict=True)  # per env and split
    save_every: int = Field(ge=1, strict=True)
    latency_repeats: int = Field(default=20, ge=1, strict=True)  # timed predict calls per preset (after 2 warm-up)
    # the evaluated envs' demonstrations: DART noise of the expert and the first episode seed (None: collect's default)
    demo_noise: float = Field(default=0.0, ge=0)
    demo_seed: int | None = Field(default=None, ge=0, strict=True)
    lr: dict[Literal["t2a", "cpt", "sft"], float] = Field(default_factory=dict)  # per stage; default: each preset's config
    # per stage: the schedule's floor as a fraction of lr (StageConfig.min_lr_ratio); default: each preset's config
    min_lr_ratio: dict[Literal["t2a", "cpt", "sft"], Annotated[float, Field(ge=0, le=1)]] = Field(default_factory=dict)
    warmup_steps: int | None = Field(default=None, ge=0, strict=True)  # None: min(20, steps // 4) per stage

    @model_validator(mode="after")
    def _rules(self) -> Recipe:
        if self.data == "mixtures":
            missing = [stage for stage in STAGES if stage not in self.mixtures]
            if missing:
                raise ConfigError("mixtures", self.mixtures, f"data: mixtures needs a mixture for {', '.join(missing)}")
        if self.data == "start-frame":
            if len(self.envs) != 1:
                raise ConfigError("envs", self.envs, "data: start-frame trains one env's chain; run one comparison per env")
            if self.steps.t2a:
                raise ConfigError("steps.t2a", self.steps.t2a, "data: start-frame has no T2A stage (set it to 0)")
        return self

    def with_envs(self, envs: list[str]) -> Recipe:
        check_envs(envs, "--envs")
        return validate_recipe({**self.model_dump(), "envs": list(envs)}, "--envs")

    def with_total_steps(self, total: int) -> Recipe:
        """The recipe's steps scaled to ``total`` per preset, in its stage proportions (each stage >= 1)."""
        current = self.steps.model_dump()
        used = sum(1 for v in current.values() if v)
        if total < used:
            raise ConfigError("--budget-steps", total, f"at least {used} (one step per stage)")
        whole = sum(current.values())
        scaled = {stage: max(1, round(total * current[stage] / whole)) if current[stage] else 0 for stage in ("t2a", "cpt")}
        scaled["sft"] = total - scaled["t2a"] - scaled["cpt"]
        if scaled["sft"] < 1:
            scaled["cpt"] -= 1 - scaled["sft"]
            scaled["sft"] = 1
        return validate_recipe({**self.model_dump(), "steps": scaled}, "--budget-steps")


def validate_recipe(data, source: str) -> Recipe:
    from pydantic import ValidationError

    from unified_vla.errors import from_pydantic

    if not isinstance(data, dict):
        raise ConfigError("(root)", data, "a compare recipe must be a YAML mapping", source=source)
    try:
        return Recipe.model_validate(data)
    except ValidationError as err:
        raise from_pydantic(err, source=source) from None


def check_envs(envs, field: str, source: str | None = None) -> None:
    """Every env id is one of the suite's (an unknown one names the close ones)."""
    from unified_vla.envs.registration import SUITE
    from unified_vla.errors import unknown_name_error

    for env_id in envs:
        if env_id not in SUITE:
            err = unknown_name_error("env", env_id, SUITE, source=source)
            raise ConfigError(field, env_id, err.allowed, source=source, suggestions=err.suggestions)


def _demo_recipe() -> Recipe:
    from unified_vla.recipes.budgets import BUDGETS, EVAL_ENVS, STAGE_MIXTURES

    budget = BUDGETS["demo"]
    return Recipe(name="demo", data="mixtures", mixtures=dict(STAGE_MIXTURES), envs=list(EVAL_ENVS),
                  episodes=budget.eval_env_episodes, other_episodes=budget.other_episodes,
                  hands_episodes=budget.hands_episodes, vl_samples=budget.vl_samples, steps=Steps(**budget.steps),
                  batch_size=budget.batch_size, eval_episodes=budget.eval_episodes, save_every=budget.save_every)


def _results_recipe(envs: list[str] | None = None) -> Recipe:
    """``uvla demo --results``' recipe for one env (default navigation): its demos, noise and seed, steps, learning
    rates, batch and 200 + 200 evaluation episodes (unified_vla.recipes.budgets RESULTS_BUDGET / RESULTS_DEMOS)."""
    from unified_vla.recipes.budgets import RESULTS_BUDGET, RESULTS_DEMOS

    envs = list(envs or ["uvla/MobileNav-v0"])
    if len(envs) != 1 or envs[0] not in RESULTS_DEMOS:
        raise ConfigError("--envs", " ".join(envs), f"the results recipe runs one of {', '.join(RESULTS_DEMOS)} "
                          "per comparison")
    env_id, budget = envs[0], RESULTS_BUDGET
    return Recipe(name="results", data="start-frame", envs=envs, episodes=budget.episodes[env_id],
                  steps=Steps(t2a=0, cpt=budget.start_steps[env_id], sft=budget.steps[env_id]),
                  batch_size=budget.batch_size, eval_episodes=budget.eval_episodes, save_every=budget.save_every,
                  demo_noise=RESULTS_DEMOS[env_id]["noise"], demo_seed=RESULTS_DEMOS[env_id]["seed"],
                  lr={"cpt": budget.start_lr, "sft": budget.lr},
                  min_lr_ratio={"cpt": floor for floor in budget.start_floor(env_id).values()},
                  warmup_steps=budget.warmup_steps)


def _quick_recipe() -> Recipe:
    # 4 demos of the cheapest evaluated env, 4 + 4 + 4 steps at batch 4 (a checkpoint every 2, so a resume has one
    # to start from), 2 + 2 evaluation episodes: every step of the comparison runs, nothing is learnt.
    return Recipe(name="quick", data="envs", envs=["uvla/MobileNav-v0"], episodes=4, steps=Steps(t2a=4, cpt=4, sft=4),
                  batch_size=4, eval_episodes=2, save_every=2, latency_repeats=5)


RECIPES = {"demo": _demo_recipe, "quick": _quick_recipe, "results": _results_recipe}


def load_recipe(name_or_file: str, envs: list[str] | None = None) -> Recipe:
    """A named recipe (``demo``, ``quick``, ``results``) or a YAML file holding ``Recipe``'s fields; ``envs`` (--envs)
    replaces its evaluated envs (the results recipe takes its steps and demos from its one env)."""
    if name_or_file == "results":
        if envs:
            check_envs(envs, "--envs")
        return _results_recipe(envs)
    if name_or_file in RECIPES:
        recipe = RECIPES[name_or_file]()
        return recipe.with_envs(envs) if envs else recipe
    path = Path(name_or_file)
    if not path.exists():
        from unified_vla.errors import unknown_name_error

        if path.suffix in (".yaml", ".yml"):
            raise ConfigError("--recipe", name_or_file, "no such file")
        raise unknown_name_error("recipe", name_or_file, RECIPES)
    from unified_vla.yaml_files import read_yaml_mapping

    recipe = validate_recipe(read_yaml_mapping(path, "a compare recipe"), str(path))
    check_envs(recipe.envs, "envs", source=str(path))
    return recipe.with_envs(envs) if envs else recipe
