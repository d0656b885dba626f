"""SYNTHETIC two-hand demonstrations for the 32-channel ``human_hands`` embodiment.

There is no egocentric human video here, so this generator exists to exercise the 32-channel
path end to end (dataset -> sample -> loss); it is labelled synthetic in the dataset metadata
(``uvla_synthetic: true``) and must never be mistaken for human data.

Per hand and frame: 6 wrist dims, the SE(3) pose relative to the episode's first frame
(translation ``R0^T (p_t - p0)`` + axis-angle of ``R0^T R_t``), and 10 PCA eigengrasp
coefficients of the 45-dim finger pose (15 joints x axis-angle, MANO-style). The PCA basis is
fitted on a generated corpus of finger poses drawn from a few hidden "synergies" plus noise
(which is how real grasps are known to behave), and saved with the dataset as
``meta/eigengrasp_pca.safetensors`` so coefficients can be decoded back to finger poses.
Channel order: left wrist (6), left eigengrasps (10), right wrist (6), right eigengrasps (10).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from unified_vla.errors import ConfigError

FINGER_DOF = 45  # 15 finger joints x 3 (axis-angle)
NUM_EIGENGRASPS = 10
SYNERGY_STD = np.array([1.0, 0.6, 0.4, 0.25, 0.15, 0.1])  # hidden grasp synergies, decreasing
FINGER_NOISE = 0.02  # rad, isotropic jitter on top of the synergies
PCA_FILE = "meta/eigengrasp_pca.safetensors"
GENERATOR_INFO_KEY = "uvla_generator"  # written last: a dataset without it was interrupted
TASKS = (
    "open and close both hands",
    "reach forward and grasp the cup",
    "wave the left hand",
    "move both hands to the right",
)


@dataclass(frozen=True)
class EigengraspBasis:
    """PCA of 45-dim finger poses: ``pose ~ mean + coeffs @ components``."""

    mean: np.ndarray  # [45]
    components: np.ndarray  # [10, 45], orthonormal rows
    explained_variance_ratio: np.ndarray  # [10]

    def encode(self, poses: np.ndarray) -> np.ndarray:
        return (np.asarray(poses) - self.mean) @ self.components.T  # [..., 10]

    def decode(self, coefficients: np.ndarray) -> np.ndarray:
        return np.asarray(coefficients) @ self.components + self.mean  # [..., 45]

    def save(self, path: str | os.PathLike) -> None:
        from safetensors.numpy import save_file

        save_file({k: np.ascontiguousarray(getattr(self, k), dtype=np.float64)
                   for k in ("mean", "components", "explained_variance_ratio")}, str(path))

    @classmethod
    def load(cls, path: str | os.PathLike) -> EigengraspBasis:
        from safetensors.numpy import load_file

        return cls(**load_file(str(path)))


def synergy_matrix(seed: int = 1234) -> np.ndarray:
    """Fixed orthonormal ``[6, 45]`` synergy directions (the "anatomy" of the synthetic hand)."""
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(FINGER_DOF, len(SYNERGY_STD))))
    return q.T


MEAN_POSE = np.tile([0.3, 0.0, 0.05], 15)  # slightly flexed fingers


def finger_poses_from_latent(latent: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``[N, 6]`` synergy activations -> ``[N, 45]`` finger poses (with noise)."""
    return MEAN_POSE + latent @ synergy_matrix() + rng.normal(scale=FINGER_NOISE, size=(len(latent), FINGER_DOF))


def finger_pose_corpus(samples: int, rng: np.random.Generator) -> np.ndarray:
    return finger_poses_from_latent(rng.normal(size=(samples, len(SYNERGY_STD))) * SYNERGY_STD, rng)


def fit_eigengrasps(corpus: np.ndarray, k: int = NUM_EIGENGRASPS) -> EigengraspBasis:
    corpus = np.asarray(corpus, dtype=np.float64)
    mean = corpus.mean(axis=0)
    _, singular, vt = np.linalg.svd(corpus - mean, full_matrices=False)
    variance = singular**2
    return EigengraspBasis(mean=mean, components=vt[:k], explained_variance_ratio=variance[:k] / variance.sum())


# ---- SO(3) helpers (numpy; no scipy here) -------------------------------------------------------


def rotation_from_axis_angle(r: np.ndarray) -> np.ndarray:
    """Rodrigues: axis-angle ``[3]`` -> rotation matrix ``[3, 3]``."""
    angle = float(np.linalg.norm(r))
    if angle < 1e-12:
        return np.eye(3)
    k = r / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def axis_angle_from_rotation(matrix: np.ndarray) -> np.ndarray:
    """Log map ``[3, 3]`` -> axis-angle ``[3]`` (angles below pi, as for these motions)."""
    cos = np.clip((np.trace(matrix) - 1) / 2, -1.0, 1.0)
    angle = float(np.arccos(cos))
    vee = np.array([matrix[2, 1] - matrix[1, 2], matrix[0, 2] - matrix[2, 0], matrix[1, 0] - matrix[0, 1]])
    if angle < 1e-9:
        return vee / 2
    return angle / (2 * np.sin(angle)) * vee


def relative_wrist(positions: np.ndarray, rotvecs: np.ndarray) -> np.ndarray:
    """World wrist poses ``[T, 3] + [T, 3]`` -> ``[T, 6]`` SE(3) relative to frame 0."""
    r0_t = rotation_from_axis_angle(rotvecs[0]).T
    out = np.empty((len(positions), 6))
    for t in range(len(positions)):
        out[t, :3] = r0_t @ (positions[t] - positions[0])
        out[t, 3:] = axis_angle_from_rotation(r0_t @ rotation_from_axis_angle(rotvecs[t]))
    return out


def _smooth(rng: np.random.Generator, frames: int, dims: int, amplitude: float) -> np.ndarray:
    """A sum of two random sinusoids per dimension: smooth, bounded motion ``[T, dims]``."""
    t = np.arange(frames)[:, None] / 10.0
    freq = rng.uniform(0.1, 0.6, size=(2, dims))
    phase = rng.uniform(0, 2 * np.pi, size=(2, dims))
    return amplitude * (np.sin(2 * np.pi * freq[0] * t + phase[0]) + 0.5 * np.sin(2 * np.pi * freq[1] * t + phase[1]))


def synthetic_episode(rng: np.random.Generator, basis: EigengraspBasis, frames: int, image_size: int) -> dict:
    actions, screen = [], []
    for side in (-1.0, 1.0):  # left, right
        start = np.array([0.35, 0.2 * side, -0.1])
        positions = start + _smooth(rng, frames, 3, 0.06)  # [T, 3] metres, camera frame
        rotvecs = np.array([0.0, 0.0, 0.3 * side]) + _smooth(rng, frames, 3, 0.25)  # [T, 3] rad
        latent = _smooth(rng, frames, len(SYNERGY_STD), 1.0) * SYNERGY_STD  # [T, 6]
        fingers = finger_poses_from_latent(latent, rng)  # [T, 45]
        actions += [relative_wrist(positions, rotvecs), basis.encode(fingers)]
        screen.append((positions, latent[:, 0]))
    action = np.concatenate(actions, axis=1).astype(np.float32)  # [T, 32]
    images = np.empty((frames, image_size, image_size, 3), np.uint8)
    yy, xx = np.mgrid[0:image_size, 0:image_size]
    for t in range(frames):
        images[t] = (70, 90, 110)
        for positions, grip in screen:
            cx = image_size * (0.5 + positions[t, 1])  # y (left) -> image x
            cy = image_size * (0.5 - positions[t, 2])
            radius = image_size * (0.12 + 0.03 * np.tanh(grip[t]))
            images[t][(yy - cy) ** 2 + (xx - cx) ** 2 <= radius**2] = (225, 180, 150)
    return {"action": action, "task": str(rng.choice(TASKS)), "images": {"ego": images}}


def generate_human_hands_dataset(
    out: str | os.PathLike, episodes: int = 8, frames: tuple[int, int] = (20, 40), image_size: int = 64,
    corpus_size: int = 5000, seed: int = 0,
) -> Path:
    """Fit the eigengrasp PCA on a generated corpus, then write a LeRobot dataset (32 channels)."""
    from unified_vla.data.writer import update_info, write_lerobot_dataset

    if episodes < 1:
        raise ConfigError("--episodes", episodes, "must be >= 1")
    rng = np.random.default_rng(seed)
    basis = fit_eigengrasps(finger_pose_corpus(corpus_size, rng))
    lengths = rng.integers(frames[0], frames[1] + 1, size=episodes)
    out = write_lerobot_dataset(
        out, "human_hands", (synthetic_episode(rng, basis, int(n), image_size) for n in lengths),
        fps=10, image_shape=(image_size, image_size), with_state=False,
    )
    basis.save(out / PCA_FILE)
    update_info(out, {"uvla_synthetic": True, GENERATOR_INFO_KEY: "unified_vla.data.human_hands",
                      "uvla_eigengrasp_basis": PCA_FILE, "uvla_seed": seed})
    return out
