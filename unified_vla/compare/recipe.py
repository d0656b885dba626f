"""What ``uvla compare`` runs: a recipe (data, steps per stage, batch, evaluation) and each preset's stage chain.

A recipe is plain, validated data. ``demo`` is ``uvla demo``'s default budget on the shipped mixtures
(``unified_vla.cli.demo``: same episode counts, steps, batch and evaluation episodes); ``quick`` is the
smallest budget that still runs every step (a few steps, a few episodes, one env: the test suite's). A
YAML file with the fields of ``Recipe`` is a recipe too (``docs/compare.md``).

The budget is equal *optimiser steps at equal batch*: every preset trains the same number of steps
before SFT and the same number of SFT steps, on the same batch size. Qwen-VLA spends its pre-SFT steps
in T2A then CPT (``--init`` chained); π0's own recipe (README, "Stage by stage") has no T2A: it spends
the same pre-SFT steps on CPT from scratch, then SFT.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from unified_vla.errors import ConfigError

STAGES = ("t2a", "cpt", "sft")


class Steps(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    t2a: int = Field(ge=1, strict=True)
    cpt: int = Field(ge=1, strict=True)
    sft: int = Field(ge=1, strict=True)


class Recipe(BaseModel):
    """One comparison's data, training budget and evaluation, the same for every preset."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str
    # mixtures: the shipped stage mixtures (``mixtures`` below), created under OUT/data like ``uvla demo`` does;
    # envs: one mixture over the evaluated envs' expert demos only, used by every stage (small, fast)
    data: Literal["mixtures", "envs"]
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

    @model_validator(mode="after")
    def _rules(self) -> Recipe:
        if self.data == "mixtures":
            missing = [stage for stage in STAGES if stage not in self.mixtures]
            if missing:
                raise ConfigError("mixtures", self.mixtures, f"data: mixtures needs a mixture for {', '.join(missing)}")
        return self

    def with_envs(self, envs: list[str]) -> Recipe:
        check_envs(envs, "--envs")
        return validate_recipe({**self.model_dump(), "envs": list(envs)}, "--envs")

    def with_total_steps(self, total: int) -> Recipe:
        """The recipe's steps scaled to ``total`` per preset, in its stage proportions (each stage >= 1)."""
        current = self.steps.model_dump()
        if total < len(STAGES):
            raise ConfigError("--budget-steps", total, f"at least {len(STAGES)} (one step per stage)")
        whole = sum(current.values())
        scaled = {stage: max(1, round(total * current[stage] / whole)) for stage in ("t2a", "cpt")}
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
    from unified_vla.cli.demo import BUDGETS, EVAL_ENVS, STAGE_MIXTURES

    budget = BUDGETS["demo"]
    return Recipe(name="demo", data="mixtures", mixtures=dict(STAGE_MIXTURES), envs=list(EVAL_ENVS),
                  episodes=budget.eval_env_episodes, other_episodes=budget.other_episodes,
                  hands_episodes=budget.hands_episodes, vl_samples=budget.vl_samples, steps=Steps(**budget.steps),
                  batch_size=budget.batch_size, eval_episodes=budget.eval_episodes, save_every=budget.save_every)


def _quick_recipe() -> Recipe:
    # 4 demos of the cheapest evaluated env, 4 + 4 + 4 steps at batch 4 (a checkpoint every 2, so a resume has one
    # to start from), 2 + 2 evaluation episodes: every step of the comparison runs, nothing is learnt.
    return Recipe(name="quick", data="envs", envs=["uvla/MobileNav-v0"], episodes=4, steps=Steps(t2a=4, cpt=4, sft=4),
                  batch_size=4, eval_episodes=2, save_every=2, latency_repeats=5)


RECIPES = {"demo": _demo_recipe, "quick": _quick_recipe}


def load_recipe(name_or_file: str) -> Recipe:
    """A named recipe (``demo``, ``quick``) or a YAML file holding ``Recipe``'s fields."""
    if name_or_file in RECIPES:
        return RECIPES[name_or_file]()
    path = Path(name_or_file)
    if not path.exists():
        from unified_vla.errors import unknown_name_error

        if path.suffix in (".yaml", ".yml"):
            raise ConfigError("--recipe", name_or_file, "no such file")
        raise unknown_name_error("recipe", name_or_file, RECIPES)
    from unified_vla.yaml_files import read_yaml_mapping

    recipe = validate_recipe(read_yaml_mapping(path, "a compare recipe"), str(path))
    check_envs(recipe.envs, "envs", source=str(path))
    return recipe


@dataclass(frozen=True)
class StagePlan:
    stage: str  # t2a | cpt | sft
    steps: int
    init: str | None  # the stage whose run initialises this one (None: from scratch)


def stage_chain(family: str, recipe: Recipe) -> list[StagePlan]:
    """A preset family's own chain at the recipe's budget (equal pre-SFT and SFT steps for every family)."""
    steps = recipe.steps
    if family == "pi0":
        return [StagePlan("cpt", steps.t2a + steps.cpt, None), StagePlan("sft", steps.sft, "cpt")]
    return [StagePlan("t2a", steps.t2a, None), StagePlan("cpt", steps.cpt, "t2a"), StagePlan("sft", steps.sft, "cpt")]


def config_path_for(stage: str, preset) -> Path:
    """The preset's shipped stage config; a preset without its own (an ablation) uses its family-and-size one."""
    from unified_vla.training.config import default_config_path

    for name in (preset.name, f"{preset.family}-{preset.size}"):
        path = default_config_path(stage, name)
        if path.exists():
            return path
    raise ConfigError("preset", preset.name, f"has no {stage} config ({default_config_path(stage, preset.name)})")
