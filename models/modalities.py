"""The MAE's modality table (4M's idea): one `ModalitySpec` per sensor drives the front-ends, the 4-D RoPE positions,
the tube masking, the layout of targets and predictions, and the tests.

Inputs: frames (RGB, events, LiDAR) (B, T, C, H, W) float; IMU (B, 6, samples) float (the tokenizers' conventions,
`models.presets`). The paper preset: RGB 3x192x192 patch 16 (12x12 = 144 tokens a frame), events 3x192x192 patch 12
(16x16 = 256), LiDAR 2x64x512 patch 8x16 (8x32 = 256; two channels as the LiDAR tokenizer: log range and validity),
IMU 6x640 in 16 chunks of 40 samples; T = 8 frames a window.

Token order. Within a modality time-major, then row-major over the patch grid: token n = t * tubes + u1 * gw + u2.
The IMU is one sequence: one step of n_chunks tokens. A window concatenates the modalities in table order (rgb,
events, lidar, imu): 1152 + 2048 + 2048 + 16 = 5264 tokens in the paper preset. Targets and predictions follow the
same order as (B, N_s, 5) per modality; frame targets may also be given as (B, T, gh, gw, 5).

Tubes. A tube is one patch location (u1, u2) of a frame modality across all T steps (T tokens), or one IMU chunk
(one token). Masking keeps or drops whole tubes (`models.masking`).

Positions (t, u1, u2, s) for the 4-D RoPE (`models.rope4d`): frames t = step 0..T-1, (u1, u2) = (row, col) of the
patch; IMU u1 = u2 = 0 and t = the chunk's centre on the frames' time axis. The IMU window (1.6 s) spans the T frame
periods (8 x 0.2 s) centred on the frames (`stages.windows`), so chunk k of n sits at t = (k + 0.5) * T / n - 0.5
(-0.25, 0.25, ..., 7.25 for T = 8, n = 16): an IMU chunk and a frame of the same moment get the same t, which a
relative position code can use (the chunk index itself would put simultaneous tokens up to 8 steps apart). s is the
modality's index in `MODALITIES` (0..3; the paper's 1..4, which a relative code cannot tell apart).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from models.presets import MODALITIES, Modality, PresetName
from models.presets import preset as tokenizer_preset

FSQ_DIM = 5  # bounded FSQ values per token (levels [8, 8, 8, 8, 5])


@dataclass(frozen=True)
class ModalitySpec:
    """Geometry of one modality in a window: input shape, patch, token grid, steps, tubes and RoPE positions."""

    name: Modality
    index: int  # s, the modality coordinate of the 4-D RoPE
    in_channels: int
    input_hw: tuple[int, int]  # frames: (H, W) pixels; IMU: (channels, samples)
    patch: tuple[int, int]  # frames: (ph, pw) pixels; IMU: (channels, chunk samples)
    frames: int  # T, the frame steps of the window (the IMU spreads its chunks over them)

    def __post_init__(self) -> None:
        (h, w), (ph, pw) = self.input_hw, self.patch
        if h % ph or w % pw:
            raise ValueError(f"{self.name}: input {h}x{w} is not divisible by the patch {ph}x{pw}")
        if self.frames < 1:
            raise ValueError(f"{self.name}: a window needs at least one frame, got {self.frames}")

    @property
    def is_sequence(self) -> bool:
        """True for the IMU: one sequence of chunk tokens, no spatial grid."""
        return self.name == "imu"

    @property
    def grid(self) -> tuple[int, int]:
        """Token grid (gh, gw) of one step; IMU (1, n_chunks)."""
        return self.input_hw[0] // self.patch[0], self.input_hw[1] // self.patch[1]

    @property
    def tubes(self) -> int:
        """Maskable units: patch locations (frames) or chunks (IMU)."""
        return self.grid[0] * self.grid[1]

    @property
    def steps(self) -> int:
        """Tokens per tube: T for frames, 1 for the IMU."""
        return 1 if self.is_sequence else self.frames

    @property
    def tokens(self) -> int:
        """Tokens per window, steps * tubes (paper: 1152, 2048, 2048, 16)."""
        return self.steps * self.tubes

    @property
    def input_shape(self) -> tuple[int, ...]:
        """Per-sample input shape: (T, C, H, W) for frames, (channels, samples) for the IMU."""
        return self.input_hw if self.is_sequence else (self.frames, self.in_channels, *self.input_hw)

    def positions(self) -> Tensor:
        """(tokens, 4) float32 (t, u1, u2, s) in token order (module docstring)."""
        gh, gw = self.grid
        if self.is_sequence:
            t = (torch.arange(self.tubes, dtype=torch.float32) + 0.5) * self.frames / self.tubes - 0.5
            u1 = u2 = torch.zeros(self.tubes)
        else:
            t, u1, u2 = (a.reshape(-1).float() for a in torch.meshgrid(
                torch.arange(self.frames), torch.arange(gh), torch.arange(gw), indexing="ij"))
        return torch.stack((t, u1, u2, torch.full_like(t, float(self.index))), dim=1)

    def flatten_tokens(self, x: Tensor) -> Tensor:
        """Per-token values (B, T, gh, gw, ...) or (B, N_s, ...) -> (B, N_s, ...) in token order."""
        if not self.is_sequence and x.ndim >= 4 and tuple(x.shape[1:4]) == (self.steps, *self.grid):
            x = x.flatten(1, 3)
        if x.shape[1] != self.tokens:
            raise ValueError(f"{self.name}: expected {self.tokens} tokens a window, got shape {tuple(x.shape)}")
        return x

    def unflatten_tokens(self, x: Tensor) -> Tensor:
        """(B, N_s, ...) -> (B, steps, gh, gw, ...); the IMU as (B, 1, 1, n_chunks, ...)."""
        return x.unflatten(1, (self.steps, *self.grid))


def modality_table(
    preset: PresetName, frames: int = 8, modalities: tuple[Modality, ...] = MODALITIES
) -> tuple[ModalitySpec, ...]:
    """The specs of `modalities` (in `MODALITIES` order) with the input sizes of the `preset` tokenizers."""
    unknown = set(modalities) - set(MODALITIES)
    if unknown or not modalities:
        raise ValueError(f"modalities must be a non-empty subset of {MODALITIES}, got {modalities}")
    specs = []
    for index, name in enumerate(MODALITIES):
        if name in modalities:
            config = tokenizer_preset(name, preset)
            specs.append(ModalitySpec(name, index, config.in_channels, config.input_hw, config.patch, frames))
    return tuple(specs)


def window_offsets(specs: tuple[ModalitySpec, ...]) -> dict[Modality, int]:
    """First window token of each modality (the window concatenates the modalities in table order)."""
    offsets, start = {}, 0
    for spec in specs:
        offsets[spec.name] = start
        start += spec.tokens
    return offsets


def window_positions(specs: tuple[ModalitySpec, ...]) -> Tensor:
    """(N_window, 4) float32 (t, u1, u2, s) of every window token, in window order."""
    return torch.cat([spec.positions() for spec in specs])


def split_window(x: Tensor, specs: tuple[ModalitySpec, ...]) -> dict[Modality, Tensor]:
    """(B, N_window, ...) -> {modality: (B, N_s, ...)} in window order."""
    return dict(zip((s.name for s in specs), x.split([s.tokens for s in specs], dim=1)))
