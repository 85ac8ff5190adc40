"""prgcn_modules.ops: pure tensor functions without parameters.

Batched and points-last (``(B, N, D)``), on any device, float32 and float64, differentiable where
it makes sense, with ``lengths`` for padded clouds where noted (padding never changes a result).
Every op has a slow ``*_naive`` twin that the tests use as oracle.

- kNN: :func:`knn_points`, :func:`knn_graph`, :func:`knn_gather`, :func:`knn_max`,
  :func:`gather_points`
- sampling: :func:`farthest_point_sample`
- PointNet++ neighbourhoods: :func:`ball_query`, :func:`group_points`, :func:`three_nn`,
  :func:`three_interpolate`
- Chamfer: :func:`chamfer_distance` (the paper's d_C)
- geometry: :func:`quaternion_to_matrix`, :func:`matrix_to_quaternion`,
  :func:`transform_points`, :func:`backproject`, :func:`project_points`, :func:`rigid_fit`
"""

from .chamfer import chamfer_distance, chamfer_distance_naive
from .geometry import (
    backproject,
    backproject_naive,
    matrix_to_quaternion,
    matrix_to_quaternion_naive,
    project_points,
    project_points_naive,
    quaternion_to_matrix,
    quaternion_to_matrix_naive,
    rigid_fit,
    rigid_fit_naive,
    transform_points,
    transform_points_naive,
)
from .knn import (
    BRUTE_CHUNK_ELEMENTS,
    BRUTE_EXTRA_CANDIDATES,
    KDTREE_MAX_DIM,
    KDTREE_MIN_POINTS,
    KNN,
    KNN_BACKENDS,
    gather_points,
    gather_points_naive,
    knn_gather,
    knn_gather_naive,
    knn_graph,
    knn_graph_naive,
    knn_max,
    knn_max_naive,
    knn_points,
    knn_points_naive,
)
from .sampling import farthest_point_sample, farthest_point_sample_naive

__all__ = [
    "KNN",
    "KNN_BACKENDS",
    "KDTREE_MAX_DIM",
    "KDTREE_MIN_POINTS",
    "BRUTE_CHUNK_ELEMENTS",
    "BRUTE_EXTRA_CANDIDATES",
    "knn_points",
    "knn_points_naive",
    "knn_graph",
    "knn_graph_naive",
    "knn_gather",
    "knn_gather_naive",
    "knn_max",
    "knn_max_naive",
    "gather_points",
    "gather_points_naive",
    "farthest_point_sample",
    "farthest_point_sample_naive",
    "chamfer_distance",
    "chamfer_distance_naive",
    "quaternion_to_matrix",
    "quaternion_to_matrix_naive",
    "matrix_to_quaternion",
    "matrix_to_quaternion_naive",
    "transform_points",
    "transform_points_naive",
    "backproject",
    "backproject_naive",
    "project_points",
    "project_points_naive",
    "rigid_fit",
    "rigid_fit_naive",
]

from .grouping import (  # noqa: E402 - appended: PointNet++ neighbourhoods (PVN3D host)
    BALL_CHUNK_ELEMENTS,
    THREE_NN_EPS,
    BallQuery,
    ThreeNN,
    ball_query,
    ball_query_naive,
    group_points,
    group_points_naive,
    three_interpolate,
    three_interpolate_naive,
    three_nn,
    three_nn_naive,
)

__all__ += [
    "BallQuery",
    "ThreeNN",
    "BALL_CHUNK_ELEMENTS",
    "THREE_NN_EPS",
    "ball_query",
    "ball_query_naive",
    "group_points",
    "group_points_naive",
    "three_nn",
    "three_nn_naive",
    "three_interpolate",
    "three_interpolate_naive",
]
