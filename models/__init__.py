"""Torch models: FSQ (`fsq`), RoPE (`rope`), transformer blocks (`blocks`), the frame and IMU tokenizers
(`frame_tokenizer`, `conv_decoder`, `imu_tokenizer`), their losses (`losses`), optimizers and EMA (`optim`), and
the `tiny` / `paper` configurations (`presets`)."""
