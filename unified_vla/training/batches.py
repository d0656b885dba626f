"""The one place data batches become model batches.

The data pipeline is model-agnostic (rendered prompt, tagged uint8 images, packed normalised
``[H, K]`` actions with masks); the model's processor tokenises and builds the tensors its
backbone expects. Keeping the hand-over here means neither package imports the other.
"""

from __future__ import annotations

import torch

from unified_vla.models.processing import VLAProcessor, VLASample
from unified_vla.models.sampling import sample_time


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


def draw_noise(draws: torch.Tensor, seed: int, processor: VLAProcessor) -> tuple[torch.Tensor, torch.Tensor]:
    """Flow noise ``[D * B, H, K]`` and times ``tau [D * B]`` as a pure function of ``(seed, draw)``.

    ``D = flow.noise_samples`` (noise, tau) pairs per sample, draw-major (row ``d * B + i``), as
    ``compute_loss`` expects. Seeding per global draw (not from the process RNG) makes a sample's
    training target the same whichever rank or resumed process sees it: 2 DDP ranks at B/2
    reproduce 1 process at B.
    """
    preset = processor.preset
    h, k, samples = preset.action.horizon, preset.action.action_dim, preset.flow.noise_samples
    b = len(draws)
    noise = torch.empty(samples * b, h, k)
    tau = torch.empty(samples * b)
    for i, draw in enumerate(draws.tolist()):
        generator = torch.Generator().manual_seed(seed * 1_000_003 + int(draw) + 1)
        for d in range(samples):
            noise[d * b + i] = torch.randn(h, k, generator=generator)
            tau[d * b + i] = sample_time(preset.flow, 1, generator=generator)[0]
    return noise, tau


class BatchConverter:
    """Data batch -> model batch: the processor's tensors plus the seeded flow noise and times.

    A picklable object (not a closure) so that ``MixtureLoader.stream(convert=...)`` can run it
    inside the DataLoader's worker processes, forked or spawned. It holds no state that changes
    while training: the result is a pure function of the data batch (its ``draw`` indices give the
    noise), whichever process computes it.
    """

    def __init__(self, processor: VLAProcessor, seed: int) -> None:
        self.processor = processor
        self.seed = seed

    def __call__(self, batch: dict) -> dict:
        model_batch = self.processor(data_to_samples(batch))
        model_batch["noise"], model_batch["tau"] = draw_noise(batch["draw"], self.seed, self.processor)
        return model_batch


def batch_converter(processor: VLAProcessor, seed: int) -> BatchConverter:
    """The training loop's data batch -> model batch function; give it to ``MixtureLoader.stream``."""
    return BatchConverter(processor, seed)
