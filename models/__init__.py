"""Torch models: FSQ (`fsq`), RoPE (`rope`, the MAE's 4-D tables `rope4d`), transformer blocks (`blocks`, with
padding masks `masked_blocks`), the frame and IMU tokenizers (`frame_tokenizer`, `conv_decoder`, `imu_tokenizer`),
their losses (`losses`), optimizers and EMA (`optim`), the resumable training loop (`training`), the `tiny` /
`paper` tokenizer configurations (`presets`); the masked autoencoders: modality table (`modalities`), tube masking
(`masking`), front-ends, the late/early-fusion encoder (`fusion_encoder`), decoder, loss, presets and cost
(`mae`, `mae_decoder`, `mae_loss`, `mae_presets`, `mae_cost`)."""
