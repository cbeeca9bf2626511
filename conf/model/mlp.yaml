# Residual MLP denoiser F(c_in x, c_noise) (spodify.diffusion.denoiser.MLPDenoiser) at
# spodify.config.ModelConfig's values (one place): width 768, depth 2, emb_dim 256, fourier embedding.
# 4.07M parameters at d = 512: the smallest of the 4–8M range, since a CPU training step
# costs time in proportion to the parameters (GEMMs at the batch, AdamW, EMA); see benchmarks/train.py.
