"""The learning-free encoder, numpy only (torch only in `decode`, as a batched array library):

  normalize    bounding-box normalisation into the unit cube, the transform kept
  sdf          signed distance grids (negative inside); sdf_kernels: its compiled (numba) kernels
  limiter      g(f): tanh / clip / none, and the surface level g(0)
  wavelet      one-level 3D DWT, low-pass block only, and its inverses
  encode       one mesh → one coefficient row; the settings that key a row
  store        the per-mesh coefficient store (atomic, resumable, memory-mapped rows)
  basis        streaming SVD of the store (Gram route), projection, Eckart–Young tails
  artifact     the spectral artifact on disk (α, σ, V, ids, meta, content hash)
  decode       α V_dᵀ → inverse DWT → marching cubes → meshes
"""
