"""Pictures, called by the pipeline (and the training preview) only; never by encoder or selection:

  render       headless PNGs of meshes (pyvista off-screen)
  pictures     the artifact's pictures: basis shapes, α PCA / t-SNE, diffusion map
  diagnostics  singular-value spectrum, Eckart–Young L2 / L∞ error vs d (CSV + PNG)
"""
