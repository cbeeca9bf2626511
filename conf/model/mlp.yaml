# Residual MLP denoiser F(c_in x, c_noise) (spodify.diffusion.denoiser.MLPDenoiser) at
# spodify.config.ModelConfig's values (one place; `python train.py --cfg job --package model` prints them).
# 4.07M parameters at d = 512: the smallest of the 4–8M range, since a CPU training step
# costs time in proportion to the parameters (GEMMs at the batch, AdamW, EMA); see benchmarks/train.py.
# model=mlp_small (0.24M parameters, the guide's default network) is spodify.config.small_model(),
# registered from Python by spodify.entry.register_configs.
