"""Orchestration behind the entry scripts: stages wired together, files and pictures written.

  prepare       data + encoder config → coefficient store → selection → SVD → artifact (+ reports, PNGs)
  dask_backend  the same encoding, SVD and projection as tasks on a Dask cluster
  generate      generate.py: a trained run → sampled α → meshes, interpolations; baselines
  reconstruct   generate.py mode=reconstruct: meshes through the basis, Chamfer and IoU
  evaluate      evaluate.py: the paper's metric tables for a run or a sweep
"""
