"""The masked autoencoders: late fusion (the paper's model), early fusion and the RGB-only baselines, one class.

`MaskedAutoencoder(config)` = `FusionEncoder` (front-ends + spatial / temporal / cross-modal transformers on the
visible tokens) + `MAEDecoder` (mask tokens, a transformer over the window, FSQ heads). A training step:
masks = model.sample_masks(B, generator, device); losses = model.loss(inputs, targets, masks);
losses["loss"].backward(). inputs {modality: (B, *spec.input_shape)} float, targets {modality: (B, N_s, 5) or
(B, T, gh, gw, 5)} frozen FSQ values in [-1, 1]; presets in `models.mae_presets`, cost helpers in `models.mae_cost`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from models.fusion_encoder import EncoderConfig, FusionEncoder
from models.mae_decoder import DecoderConfig, MAEDecoder
from models.mae_loss import mae_loss
from models.masking import MaskingConfig, Masks, sample_masks
from models.modalities import ModalitySpec
from models.presets import Modality


@dataclass(frozen=True)
class MAEConfig:
    """A whole MAE: its modality table, encoder, decoder and masking policy."""

    name: str
    modalities: tuple[ModalitySpec, ...]
    encoder: EncoderConfig
    decoder: DecoderConfig
    masking: MaskingConfig


class MaskedAutoencoder(nn.Module):
    """Encoder on visible tokens + decoder over the window, trained with L1 on frozen FSQ targets."""

    # Linears that go to AdamW rather than Muon (models.optim.split_parameters): the output heads.
    adamw_linears = ("decoder.heads",)

    def __init__(self, config: MAEConfig) -> None:
        super().__init__()
        self.config = config
        self.specs = config.modalities
        self.encoder = FusionEncoder(config.modalities, config.encoder)
        self.decoder = MAEDecoder(config.modalities, config.encoder.dim, config.decoder)

    def sample_masks(self, batch: int, generator: torch.Generator, device: torch.device | str = "cpu") -> Masks:
        """A batch of tube masks under the config's policy (`models.masking`)."""
        return sample_masks(self.specs, self.config.masking, batch, generator, device)

    def forward(self, inputs: dict[Modality, Tensor], masks: Masks) -> dict[Modality, Tensor]:
        """-> {modality: (B, N_s, 5)} predicted FSQ values for every token of the window."""
        return self.decoder(self.encoder(inputs, masks))

    def loss(
        self,
        inputs: dict[Modality, Tensor],
        targets: dict[Modality, Tensor],
        masks: Masks,
        weights: dict[Modality, float] | None = None,
    ) -> dict[str, Tensor]:
        """`models.mae_loss.mae_loss` of this model's predictions (weight 1 per modality by default)."""
        return mae_loss(self(inputs, masks), targets, masks, self.specs, weights)
