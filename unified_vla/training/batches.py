"""The one place data batches become model batches.

The data pipeline is model-agnostic (rendered prompt, tagged uint8 images, packed normalised
``[H, K]`` actions with masks); the model's processor tokenises and builds the tensors its
backbone expects. Keeping the hand-over here means neither package imports the other.
"""

from __future__ import annotations

from collections.abc import Callable

from unified_vla.models.processing import VLAProcessor, VLASample


def data_to_samples(batch: dict) -> list[VLASample]:
    """A collated data batch -> one ``VLASample`` per row (VL rows carry question + answer)."""
    samples = []
    for i in range(len(batch["prompt"])):
        is_vl = bool(batch["is_vl"][i])
        samples.append(VLASample(
            embodiment=None if is_vl else batch["embodiment"][i],
            instruction=batch["vl_question"][i] if is_vl else batch["task"][i],
            prompt=None if is_vl else batch["prompt"][i],
            images=batch["images"][i],
            actions=batch["actions"][i].numpy(),
            action_mask=batch["action_mask"][i].numpy(),
            state=batch["state"][i].numpy(),
            state_mask=batch["state_mask"][i].numpy(),
            answer=batch["vl_answer"][i] if is_vl else None,
        ))
    return samples


def batch_converter(processor: VLAProcessor) -> Callable[[dict], dict]:
    def convert(batch: dict) -> dict:
        return processor(data_to_samples(batch))

    return convert
