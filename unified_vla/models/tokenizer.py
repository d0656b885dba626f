"""The project's own tokenizer for the tiny / small sizes (nothing may be downloaded).

A byte-level BPE trained with the ``tokenizers`` library over the project's own text: the
embodiment prompt template rendered for a fixed set of bodies with a vocabulary of task
instructions, plus the camera-view names. Byte-level means any text still encodes (unknown words fall back to bytes); the small
vocabulary keeps the LM head of a tiny model cheap. It is wrapped as a standard
``PreTrainedTokenizerFast`` so it saves and reloads with ``AutoTokenizer`` like any hub tokenizer.

Special tokens are the ones the VLM classes need (image placeholder, vision start / end, pad,
bos / eos) plus the camera-view tag markers of docs/design.md, "The prompt and the token stream". Full sizes use the tokenizer
that ships with the user's weights instead; the processor only relies on the names below.

The built tokenizer is shipped in ``assets/tokenizer`` (about 100 kB). Regenerate it with
``python -m unified_vla.models.tokenizer --rebuild`` (deterministic; a test checks that the
shipped file equals a fresh build).
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

from unified_vla.embodiment import CAMERA_VIEWS, TAG_END, TAG_START, Embodiment

ASSET_DIR = Path(__file__).resolve().parent / "assets" / "tokenizer"
VOCAB_SIZE = 2048

PAD_TOKEN = "<|pad|>"
BOS_TOKEN = "<|bos|>"
EOS_TOKEN = "<|endoftext|>"
IMAGE_PAD_TOKEN = "<|image_pad|>"  # one per visual token; the VLM scatters image features here
VISION_START_TOKEN = "<|vision_start|>"
VISION_END_TOKEN = "<|vision_end|>"
VIDEO_PAD_TOKEN = "<|video_pad|>"  # unused, but Qwen3.5's config needs an id for it
SPECIAL_TOKENS = (
    PAD_TOKEN, BOS_TOKEN, EOS_TOKEN, IMAGE_PAD_TOKEN, VISION_START_TOKEN, VISION_END_TOKEN,
    VIDEO_PAD_TOKEN, TAG_START, TAG_END,
)

_VERBS = ("pick up", "put", "place", "move", "push", "pull", "open", "close", "stack", "lift", "grasp",
          "drop", "slide", "rotate", "turn", "fold", "wipe", "pour", "insert", "hand over", "go to",
          "drive to", "follow", "stop at", "reach", "press", "carry", "sort", "clean", "flip")
_COLOURS = ("red", "green", "blue", "yellow", "white", "black", "orange", "purple", "pink", "brown", "grey")
_OBJECTS = ("block", "cube", "cup", "bowl", "plate", "spoon", "towel", "bottle", "can", "drawer", "door",
            "box", "ball", "sponge", "shirt", "cloth", "lid", "fridge", "kitchen", "table", "chair",
            "landmark", "lane", "exit", "intersection", "car", "sofa", "sink", "basket", "bin", "tray")
_PLACES = ("on the", "in the", "into the", "next to the", "left of the", "right of the", "behind the",
           "in front of the", "onto the", "under the", "near the", "at the")


# The bodies the corpus renders prompts for. Fixed here (not read from prompts/) so that adding a
# robot YAML never changes the vocabulary under existing checkpoints.
_CORPUS_BODIES = (
    ("widowx", "manipulation", "single", False, False, 5, 16),
    ("franka", "manipulation", "single", False, False, 15, 16),
    ("aloha", "manipulation", "dual", False, False, 50, 16),
    ("mobile_aloha", "manipulation", "dual", False, True, 50, 16),
    ("humanoid_upper", "manipulation", "dual", True, False, 30, 16),
    ("human_hands", "human", "dual", False, False, 30, 16),
    ("ground_robot", "navigation", "none", False, True, 2, 8),
    ("car", "navigation", "none", False, True, 10, 8),
)
_WAYPOINTS = "(dx, dy, dtheta) relative to the current pose in the robot's ground frame, x forward, y left, in metres and radians"


def _corpus_embodiments() -> list[Embodiment]:
    bodies = []
    for tag, kind, arms, waist, base, fps, chunk in _CORPUS_BODIES:
        family = "waypoint" if kind == "navigation" else "gripper"
        bodies.append(Embodiment.model_validate({
            "name": tag, "robot_tag": tag, "kind": kind, "arms": arms, "waist": waist, "mobile_base": base,
            "control_frequency_hz": float(fps), "chunk_size": chunk, "cameras": ["ego"],
            "action_channels": [{"name": "a", "unit": "m", "family": family}],
            "navigation": {"waypoint_convention": _WAYPOINTS} if kind == "navigation" else None,
        }))
    return bodies


def training_corpus() -> list[str]:
    """The deterministic text the BPE is trained on (prompts x instructions, views, VL-style text)."""
    instructions = [
        f"{verb} the {colour} {obj} {place} {target}"
        for verb, colour, obj, place, target in itertools.islice(
            itertools.product(_VERBS, _COLOURS, _OBJECTS, _PLACES, _OBJECTS[:8]), 0, None, 97
        )
    ]
    lines: list[str] = []
    for body in _corpus_embodiments():
        for instruction in instructions[:: max(1, len(instructions) // 300)]:
            lines.append(body.render_prompt(instruction))
    lines += [f"{TAG_START}{view}{TAG_END}" for view in CAMERA_VIEWS]
    lines += [f"What colour is the {obj}? The {obj} is {colour}." for obj in _OBJECTS for colour in _COLOURS]
    lines += instructions
    return lines


def build_tokenizer(special_tokens: tuple[str, ...] = SPECIAL_TOKENS):
    """Train the byte-level BPE and wrap it as a ``PreTrainedTokenizerFast``.

    ``special_tokens`` is for tests that need a tokenizer lacking some of ours (as a hub
    tokenizer lacks the camera-view tags); the shipped one has them all.
    """
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tokenizer = Tokenizer(models.BPE())
    tokenizer.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tokenizer.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=VOCAB_SIZE,
        special_tokens=list(special_tokens),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    tokenizer.train_from_iterator(training_corpus(), trainer=trainer)
    return PreTrainedTokenizerFast(
        tokenizer_object=tokenizer,
        pad_token=PAD_TOKEN,
        bos_token=BOS_TOKEN,
        eos_token=EOS_TOKEN,
        additional_special_tokens=[t for t in special_tokens if t not in (PAD_TOKEN, BOS_TOKEN, EOS_TOKEN)],
        model_max_length=4096,
        padding_side="right",
    )


def load_tokenizer(path: str | None = None):
    """The shipped project tokenizer, or the one saved in ``path`` (e.g. next to a checkpoint).

    A fresh object each call (no cache): callers may add tokens to it."""
    from transformers import AutoTokenizer

    folder = Path(path) if path is not None else ASSET_DIR
    tokenizer = AutoTokenizer.from_pretrained(str(folder), local_files_only=True)
    tokenizer.padding_side = "right"  # causal backbones: padding after the text leaves it untouched
    return tokenizer


def add_missing_special_tokens(tokenizer, image_token: str | None = None) -> list[str]:
    """Give a pretrained (hub) tokenizer the tokens our prompt layout uses; returns those added.

    The camera-view tags are new to any released VLM: they get fresh embedding rows (the caller
    resizes the model's embeddings). ``image_token`` is the placeholder the checkpoint's config
    names (``<|image_pad|>`` for Qwen, ``<image>`` for PaliGemma); it is reused, not added.
    A tokenizer without a pad token pads with its end-of-text token.
    """
    vocab = tokenizer.get_vocab()
    wanted = [t for t in SPECIAL_TOKENS if t not in (PAD_TOKEN, BOS_TOKEN, EOS_TOKEN)]
    if image_token is not None:
        wanted = [t for t in wanted if t not in (IMAGE_PAD_TOKEN, VIDEO_PAD_TOKEN)]
    missing = [t for t in wanted if t not in vocab]
    if missing:
        tokenizer.add_special_tokens({"additional_special_tokens": missing}, replace_extra_special_tokens=False)
    if tokenizer.pad_token is None:
        tokenizer.pad_token = tokenizer.eos_token
    tokenizer.padding_side = "right"
    return missing


def special_token_ids(tokenizer, tokens: tuple[str, ...] = SPECIAL_TOKENS) -> dict[str, int]:
    """Ids of the tokens the processor and the VLM configs rely on; a clear error if one is missing."""
    from unified_vla.errors import ConfigError

    ids = {}
    for token in tokens:
        token_id = tokenizer.convert_tokens_to_ids(token)
        if token_id is None or token_id == tokenizer.unk_token_id:
            raise ConfigError("tokenizer", token, "this special token is missing from the tokenizer")
        ids[token] = int(token_id)
    return ids


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rebuild", action="store_true", help=f"train and write the tokenizer to {ASSET_DIR}")
    args = parser.parse_args()
    if args.rebuild:
        tokenizer = build_tokenizer()
        ASSET_DIR.mkdir(parents=True, exist_ok=True)
        tokenizer.save_pretrained(str(ASSET_DIR))
        print(f"wrote {ASSET_DIR} ({len(tokenizer)} tokens)")


if __name__ == "__main__":
    main()
