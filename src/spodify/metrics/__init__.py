"""Evaluation of generated shapes, following PointFlow's ``metrics/evaluation_metrics.py``.

* :mod:`.chamfer`: Chamfer distance (squared NN distances, both directions summed):
  an exact nearest-neighbour engine on CPU (:mod:`.nn_kernels`, numba), a grid lower
  bound that lets nearest-neighbour searches skip most pairs, and batched
  brute force in torch for GPUs; exact / auction (numba, :mod:`.emd_kernels`) / Sinkhorn
  EMD.
* :mod:`.generation`: MMD (× 10³), COV (%), 1-NNA (%), JSD (bits) and shape novelty.
* :mod:`.pointclouds`: area-uniform surface sampling and unit-cube / unit-sphere
  normalisation.
* :mod:`.mesh_quality`: connected components, watertightness, floaters.
* :mod:`.memorization`: the novelty verdict (memorises / partly copies / does not copy).
"""

from .chamfer import (
    CloudGrid,
    CloudIndex,
    NearestStats,
    chamfer_distance,
    chamfer_lower_bound,
    cloud_grid,
    cloud_index,
    nearest_chamfer,
    pairwise_chamfer,
    pairwise_emd,
)
from .generation import (
    generation_metrics,
    jsd_between_point_cloud_sets,
    metrics_from_distances,
    mmd_cov,
    novelty,
    occupancy_counts,
    occupancy_grid,
    one_nn_accuracy,
)
from .memorization import novelty_verdict
from .mesh_quality import mesh_components, mesh_quality, mesh_quality_row, quality_summary
from .pointclouds import (
    has_surface,
    mesh_pointcloud,
    meshes_to_pointclouds,
    normalize_unit_cube,
    normalize_unit_sphere,
    sample_surface,
    usable_pointclouds,
)

__all__ = [
    "CloudGrid",
    "CloudIndex",
    "NearestStats",
    "chamfer_distance",
    "chamfer_lower_bound",
    "cloud_grid",
    "cloud_index",
    "nearest_chamfer",
    "pairwise_chamfer",
    "pairwise_emd",
    "generation_metrics",
    "jsd_between_point_cloud_sets",
    "metrics_from_distances",
    "mmd_cov",
    "novelty",
    "occupancy_counts",
    "occupancy_grid",
    "one_nn_accuracy",
    "mesh_components",
    "novelty_verdict",
    "mesh_quality",
    "mesh_quality_row",
    "quality_summary",
    "meshes_to_pointclouds",
    "mesh_pointcloud",
    "usable_pointclouds",
    "has_surface",
    "normalize_unit_cube",
    "normalize_unit_sphere",
    "sample_surface",
]
