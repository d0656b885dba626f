"""What every simulated task shares: spaces, instruction splits, seeding and the step contract.

Each env is a ``gymnasium.Env`` whose observation is a dict ``{"images": {view: uint8[h, w, 3]},
"state": float32[s], "instruction": str}`` and whose action is the embodiment's native channels,
in the order its ``prompts/`` YAML declares them (so ``pack_actions`` packs them unchanged).
One ``step`` executes one low-level action; a policy's chunk of H actions is H steps
(``execute_chunk``). The reward is sparse: 1.0 on the step that succeeds, which terminates.
"""

from __future__ import annotations

import string
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from unified_vla.embodiment import Embodiment, load_embodiment
from unified_vla.errors import ConfigError
from unified_vla.resources import shipped_dir

ASSETS_DIR = shipped_dir("envs")
SPLITS = ("train", "heldout")
# Which targets a ``reset(options={"target": k, "scope": ...})`` may name in envs whose instruction picks one
# object of the room (MobileNav's landmark, the tabletop's cube and square): "split", the ones whose attribute
# pair the env's split admits (what a plain reset draws from); "all", every one, so a held-out split can also
# name train pairs in its held-out phrasing (counterfactual evaluation scores templates and pairs apart).
TARGET_SCOPES = ("split", "all")
# The suite envs whose reset takes those options, with the most targets a room holds (paired collection and
# counterfactual evaluation run each room once per target)
TARGETED_ENVS = {"uvla/MobileNav-v0": 3, "uvla/TabletopPickPlace-v0": 4, "uvla/MobileNavDiffDrive-v0": 3}
# Where an episode's final state is, relative to the objects its instruction could name (``info["at"]``).
AT_NAMED, AT_OTHER, AT_NOWHERE = "named target", "another object", "nowhere"
ENDINGS = (AT_NAMED, AT_OTHER, AT_NOWHERE)
INSTRUCTION_CHARSET = string.ascii_lowercase + string.digits + " ,.'-"
INSTRUCTION_MAX_LENGTH = 160


def asset_path(*parts: str) -> Path:
    """A file under the top-level ``envs/`` folder (MJCF scenes, SUMO nets, highway settings)."""
    path = ASSETS_DIR.joinpath(*parts)
    if not path.exists():
        raise ConfigError("asset", str(path), "missing simulation asset (is the checkout complete?)")
    return path


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise ConfigError("split", split, f"allowed: {', '.join(SPLITS)}")
    return split


# Ways to ask that leave the request unchanged: the train split's templates are every phrasing under every one
# of these, so the wording varies where the meaning does not (characters from INSTRUCTION_CHARSET only).
POLITE_WRAPPERS = ("{}", "please {}", "{} please", "{}, please", "now {}", "can you {}", "i want you to {}")


def compose_templates(*phrases: str, wrappers: tuple[str, ...] = POLITE_WRAPPERS) -> tuple[str, ...]:
    """Every phrasing under every wrapper, in a fixed order, each once (``compose_templates("go to the {x}")``)."""
    out: dict[str, None] = {}
    for phrase in phrases:
        for wrapper in wrappers:
            out[wrapper.replace("{}", phrase, 1)] = None
    return tuple(out)


@dataclass(frozen=True)
class InstructionSet:
    """Templates and attribute combinations of a task family, split into train / held-out.

    Held-out episodes use templates *and* attribute pairs never seen in training, so a
    generalisation test measures both paraphrase and compositional transfer. The train templates may
    be many (``compose_templates``): one room seen under many wordings makes the instruction's
    *meaning* what the policy must read, not one token sequence per target. ``synonyms`` name another word
    for an attribute value (``{"kind": {"door": "doorway"}}``), used where a template writes ``{kind_alt}``;
    every value also appears plainly in some train template, so every attribute word occurs in training.
    """

    train_templates: tuple[str, ...]
    heldout_templates: tuple[str, ...]
    heldout_pairs: frozenset[tuple[str, str]]
    synonyms: tuple[tuple[str, tuple[tuple[str, str], ...]], ...] = ()  # (attribute, ((value, other word), ...))

    def templates(self, split: str) -> tuple[str, ...]:
        return self.train_templates if check_split(split) == "train" else self.heldout_templates

    def format(self, template: str, **attributes: str) -> str:
        """``template`` with the attributes filled in, ``{name_alt}`` by the value's synonym (itself if none)."""
        alternates = {f"{name}_alt": dict(words).get(attributes[name], attributes[name])
                      for name, words in self.synonyms if name in attributes}
        return template.format(**attributes, **alternates)

    def allows(self, split: str, pair: tuple[str, str]) -> bool:
        return (pair in self.heldout_pairs) == (check_split(split) == "heldout")


def target_options(options: dict[str, Any] | None) -> tuple[int | None, str]:
    """``(target, scope)`` from a reset's options: the index of the target to name (None: the env's own draw) among
    the scope's candidates, taken modulo their number (a room may hold fewer), and the scope."""
    options = options or {}
    scope = options.get("scope") or "split"
    if scope not in TARGET_SCOPES:
        raise ConfigError("scope", scope, f"allowed: {', '.join(TARGET_SCOPES)}")
    target = options.get("target")
    if target is None:
        return None, scope
    if isinstance(target, bool) or not isinstance(target, (int, np.integer)) or target < 0:
        raise ConfigError("target", target, "the index of a target of the room: a whole number >= 0")
    return int(target), scope


def observation_space(embodiment: Embodiment, resolution: tuple[int, int], state_low, state_high) -> spaces.Dict:
    height, width = resolution
    images = spaces.Dict(
        {view: spaces.Box(0, 255, (height, width, 3), dtype=np.uint8) for view in embodiment.cameras}
    )
    state = spaces.Box(
        np.asarray(state_low, np.float32), np.asarray(state_high, np.float32), dtype=np.float32
    )
    if state.shape != (embodiment.num_state_channels,):
        raise ConfigError("state_channels", state.shape, f"{embodiment.name} declares {embodiment.num_state_channels}")
    instruction = spaces.Text(INSTRUCTION_MAX_LENGTH, min_length=1, charset=INSTRUCTION_CHARSET)
    return spaces.Dict({"images": images, "state": state, "instruction": instruction})


def action_space(embodiment: Embodiment, low, high) -> spaces.Box:
    box = spaces.Box(np.asarray(low, np.float32), np.asarray(high, np.float32), dtype=np.float32)
    if box.shape != (embodiment.num_action_channels,):
        raise ConfigError("action_channels", box.shape, f"{embodiment.name} declares {embodiment.num_action_channels}")
    return box


class TaskEnv(gym.Env):
    """Base of the suite: holds the embodiment, the split and the episode's instruction."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    embodiment_name: str = ""
    instructions: InstructionSet  # the task family's templates and held-out split

    def __init__(self, split: str = "train", render_mode: str | None = None) -> None:
        self.split = check_split(split)
        if render_mode not in (None, "rgb_array"):
            raise ConfigError("render_mode", render_mode, "allowed: None, 'rgb_array'")
        self.render_mode = render_mode
        self.embodiment = load_embodiment(self.embodiment_name)
        self.instruction = ""

    # ---- helpers for subclasses -----------------------------------------------------------
    def _pick_instruction(self, **attributes: str) -> str:
        templates = self.instructions.templates(self.split)
        template = templates[int(self.np_random.integers(len(templates)))]
        return self.instructions.format(template, **attributes)

    def privileged(self) -> dict[str, Any]:
        """Simulator ground truth the scripted expert plans with (never part of the observation)."""
        raise NotImplementedError


def execute_chunk(env: gym.Env, chunk: np.ndarray) -> tuple[dict, float, bool, bool, dict, int]:
    """Run an action chunk ``[n, c]`` step by step, stopping early when the episode ends.

    Returns the last (obs, summed reward, terminated, truncated, info) and the steps executed.
    """
    chunk = np.asarray(chunk, dtype=np.float32)
    if chunk.ndim != 2:
        raise ConfigError("chunk", chunk.shape, "an action chunk is [n, channels]")
    total, steps = 0.0, 0
    obs, terminated, truncated, info = None, False, False, {}
    for action in chunk:
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        steps += 1
        if terminated or truncated:
            break
    return obs, total, terminated, truncated, info, steps
