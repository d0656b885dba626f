"""How a camera frame of any shape becomes the preset's square image.

A non-square frame keeps its aspect ratio: it is resized so its longer side fits, then centred
on a black square (openpi's ``resize_with_pad``). Stretching it instead would change the
geometry the policy sees between a 4:3 dataset and a square simulator camera. The data pipeline
(``data.dataset.to_uint8_image``) and the processor (``VLAProcessor.image_tensor``, frames a
policy is handed at inference) both place the frame with this one function.
"""

from __future__ import annotations


def letterbox_geometry(height: int, width: int, size: int) -> tuple[int, int, int, int]:
    """``(resized_height, resized_width, top, left)`` of an ``height x width`` frame fitted into ``size x size``."""
    scale = size / max(height, width)
    resized_height = max(1, min(size, round(height * scale)))
    resized_width = max(1, min(size, round(width * scale)))
    return resized_height, resized_width, (size - resized_height) // 2, (size - resized_width) // 2
