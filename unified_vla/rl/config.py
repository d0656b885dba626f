"""The RL stage config: ``stages/configs/<size>/rl.yaml``, resolved and validated like the supervised ones.

RL has its own fields (rollouts, PPO, the SDE noise) instead of a data mixture and batch size;
the freeze rules (VLM frozen, DiT + value head train) are the stage's definition, in its script.
CLI overrides: ``--set key=value`` (re-validated, so a typo names the field and the value).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from unified_vla.errors import ConfigError
from unified_vla.training.config import (
    MAX_THREADS,
    apply_overrides,
    known_preset,
    load_config,
    shipped_config,
    validate_config,
)

# Upper bounds, so a typo is refused here naming the field, not at the start of the run (see MAX_THREADS).
MAX_ENVS = 1024  # an async vector env spawns one process per env (envs/vector.py): 1024 is far past any CPU count
MAX_HIDDEN = 65536  # an MLP head's width; 2**40 would fail allocating its weights (torch's "can't allocate memory")


class RLConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)  # inf / NaN: refused, naming the field

    stage: Literal["rl"]
    preset: str = Field(strict=True)
    env: str = Field(strict=True)  # the suite env id to fine-tune on (--env overrides)
    split: Literal["train", "heldout"] = "train"  # instruction split of rollouts and evaluation
    dataset: str | None = None  # which of the parent's datasets' stats un-normalise (None: the env's embodiment)
    num_envs: int = Field(default=8, ge=1, le=MAX_ENVS, strict=True)
    iterations: int = Field(ge=1, strict=True)  # PPO iterations (rollout + update)
    # Chunks per env per iteration; None: one whole episode's worth (max_episode_steps / execute_steps,
    # rounded up), so every env's first episode ends inside the iteration, in success or at its time limit.
    rollout_chunks: int | None = Field(default=None, ge=1, strict=True)
    execute_steps: int | None = Field(default=None, ge=1, strict=True)  # None: the env's replan_every
    num_inference_steps: int | None = Field(default=None, ge=1, strict=True)  # None: the preset's
    # flow: the DiT expert is the actor, its chunk's log-probability from the Flow-SDE steps (flow_sde); noise: the
    # expert stays frozen too and a small MLP on the VLM's mean state draws each chunk's initial flow noise, PPO on
    # that Gaussian (DSRL; unified_vla/rl/noise_actor.py). noise_level / sde_kind / sde_steps apply to flow only.
    actor: Literal["flow", "noise"] = "flow"
    noise_actor_hidden: int = Field(default=256, ge=1, le=MAX_HIDDEN, strict=True)
    noise_actor_init_std: float = Field(default=1.0, gt=0)  # 1: iteration 0 is the SFT policy's N(0, I)
    # > 0: each chunk's reward also gets progress_reward x (d - gamma d'), d the distance to the named goal before and
    # d' after (potential-based, so it telescopes under the discount), the sparse success reward kept
    # (envs.vector.ProgressReward; the env must report info["distance"]). 0: sparse only.
    progress_reward: float = Field(default=0.0, ge=0)
    # sde: a in sigma_t = a sqrt(t / (1 - t)), at most flow_sde.MAX_SDE_NOISE_LEVEL (past it the first steps draw off
    # the flow's marginal); cps: Flow-CPS's eta in (0, 1], on the marginal at any level (flow_sde's docstring)
    noise_level: float = Field(default=0.5, gt=0)
    sde_kind: Literal["sde", "cps"] = "sde"
    sde_steps: Literal["one", "first", "all"] = "one"  # which denoising steps are stochastic (flow_sde)
    epochs: int = Field(default=4, ge=1, strict=True)
    minibatch_size: int = Field(default=32, ge=1, strict=True)
    lr: float = Field(gt=0, le=1.0)  # the actor's; the critic's is critic_lr_mult x this
    critic_lr_mult: float = Field(default=20.0, gt=0)
    weight_decay: float = Field(default=0.0, ge=0)
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, ge=0, le=1)
    clip_eps: float = Field(default=0.2, gt=0, lt=1)
    # None: the plain squared error. A clip is in return units: 0.2 against returns of 2-3 (the progress term) keeps V
    # within 0.2 of its rollout value for a whole update, so the critic lags by iterations (CleanRL's clip comes with
    # normalised rewards, which this stage does not have).
    value_clip_eps: float | None = Field(default=None, gt=0)
    value_coef: float = Field(default=0.5, ge=0)
    grad_clip: float = Field(default=1.0, gt=0)
    target_kl: float | None = Field(default=None, gt=0)  # stop an iteration's epochs past this KL
    normalize_advantages: bool = Field(default=True, strict=True)
    # > 1: group-relative advantages (GRPO): envs in groups of this size share each iteration's layout
    # seed; every chunk of an env's first episode gets (its return - the group's mean); later
    # episodes of the iteration are not trained on. 1: GAE with the critic.
    group_size: int = Field(default=1, ge=1, strict=True)
    # group_size > 1: the envs of a group also share each decision's initial flow noise (common random
    # numbers), so the outcomes inside a group differ through the SDE draws the log-probability
    # credits, not through the initial noise it never sees (which picks most of a chunk's mode).
    shared_noise: bool = Field(default=False, strict=True)
    value_warmup_iterations: int = Field(default=0, ge=0, strict=True)  # actor frozen while the critic fits
    value_hidden: int = Field(default=256, ge=1, le=MAX_HIDDEN, strict=True)
    eval_every: int = Field(default=5, ge=1, strict=True)  # iterations between closed-loop evaluations
    eval_episodes: int = Field(default=50, ge=1, strict=True)
    eval_num_envs: int = Field(default=2, ge=1, le=MAX_ENVS, strict=True)
    seed: int = Field(default=0, ge=0, lt=2**31, strict=True)  # every seed derived from it stays inside numpy / torch range
    save_every: int = Field(default=5, ge=1, strict=True)  # iterations
    keep_last: int = Field(default=2, ge=1, strict=True)
    threads: int | None = Field(default=1, ge=1, le=MAX_THREADS, strict=True)

    _known_preset = field_validator("preset")(known_preset)

    @field_validator("env")
    @classmethod
    def _known_env(cls, env: str) -> str:
        from unified_vla.envs.registration import suite_spec

        suite_spec(env)
        return env

    @model_validator(mode="after")
    def _rules(self) -> RLConfig:
        from unified_vla.rl.flow_sde import MAX_SDE_NOISE_LEVEL

        if self.actor == "flow" and self.sde_kind == "sde" and self.noise_level > MAX_SDE_NOISE_LEVEL:
            raise ConfigError("noise_level", self.noise_level, f"sde_kind: sde takes at most {MAX_SDE_NOISE_LEVEL} (past "
                              "it the stochastic first steps draw off the flow's marginal); for more noise use "
                              "sde_kind: cps, whose eta in (0, 1] keeps it")
        if self.actor == "flow" and self.sde_kind == "cps" and self.noise_level > 1:
            raise ConfigError("noise_level", self.noise_level, "sde_kind: cps takes eta in (0, 1] (1: the step's noise "
                              "part all fresh)")
        if self.actor == "flow" and self.sde_kind == "cps" and self.num_inference_steps == 1:
            raise ConfigError("num_inference_steps", 1, "sde_kind: cps needs at least 2 (its last step is deterministic)")
        if self.num_envs % self.group_size:
            raise ConfigError("group_size", self.group_size, f"must divide num_envs = {self.num_envs}")
        if self.shared_noise and self.actor == "noise":
            raise ConfigError("shared_noise", self.shared_noise, "actor: noise draws the initial noise itself (the "
                              "action); sharing it would make a group's tries identical")
        if self.shared_noise and self.group_size < 2:
            raise ConfigError("shared_noise", self.shared_noise, "needs group_size > 1 (the noise is shared inside a group)")
        if self.progress_reward:
            from unified_vla.envs.registration import check_progress_reward

            check_progress_reward(self.env, self.progress_reward)
        if self.value_warmup_iterations >= self.iterations:
            raise ConfigError("value_warmup_iterations", self.value_warmup_iterations,
                              f"must be below iterations = {self.iterations} (the actor would never train)")
        return self

    def with_overrides(self, overrides: dict[str, Any], source: str) -> RLConfig:
        return apply_overrides(self, overrides, source, validate_rl_config, "rl-config")


def validate_rl_config(data: Any, source: str) -> RLConfig:
    return validate_config(RLConfig, data, source, "an RL config")


def load_rl_config(path: str | Path, overrides: dict[str, Any] | None = None, preset: str | None = None) -> RLConfig:
    """An RL config file (``--config``); ``preset`` fills a file that names none and must match one that does."""
    return load_config(path, validate_rl_config, "an RL config", overrides, preset)


def shipped_rl_config(preset: str, overrides: dict[str, Any] | None = None) -> RLConfig:
    """The shipped RL config for ``preset`` (``stages/configs/<size>/rl.yaml``)."""
    return shipped_config("rl", preset, validate_rl_config, "an RL config", overrides)
