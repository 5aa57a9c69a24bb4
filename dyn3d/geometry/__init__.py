"""dyn3d.geometry: SE(3) poses, kinematic statistics, keyframe samplers, trajectories, cameras.

Poses are camera-to-world ``[..., 4, 4]`` matrices in OpenCV camera axes (x right, y down, z forward)
in the metric, z-up world frame unless a function says otherwise. Statistics and keyframe selection
run in float64. See ``docs/geometry.md``.
"""

from .camera import (
    DIRECTIONS_4,
    DIRECTIONS_8,
    EgocentricDirection,
    box_corners,
    box_visible,
    centroid_distance,
    direction_from_azimuth,
    egocentric_direction,
    horizontal_distance,
    intrinsics_matrix,
    obb_rotation,
    pairwise_distances,
    point_box_distance,
    project_points,
    sector_margin_deg,
    world_to_camera,
)
from .kinematics import (
    TrajectoryStats,
    motion_type,
    trajectory_shape,
    trajectory_stats,
)
from .sampling import (
    FlowFPSConfig,
    FlowSampler,
    FrameSampler,
    SE3FPSSampler,
    UniformSampler,
    flow_fps,
    pairwise_distance_percentile,
    se3_fps,
    uniform_frames,
)
from .se3 import (
    compose,
    geodesic_angle,
    inverse,
    make_pose,
    opencv_to_opengl,
    opengl_to_opencv,
    relative_pose,
    se3_exp,
    se3_log,
    so3_exp,
    so3_log,
    transform_points,
    validate_poses,
)

__all__ = [
    # se3
    "compose",
    "inverse",
    "relative_pose",
    "transform_points",
    "make_pose",
    "se3_log",
    "se3_exp",
    "so3_log",
    "so3_exp",
    "geodesic_angle",
    "opencv_to_opengl",
    "opengl_to_opencv",
    "validate_poses",
    # kinematics
    "TrajectoryStats",
    "trajectory_stats",
    "motion_type",
    "trajectory_shape",
    # sampling
    "FrameSampler",
    "SE3FPSSampler",
    "UniformSampler",
    "FlowSampler",
    "FlowFPSConfig",
    "se3_fps",
    "uniform_frames",
    "flow_fps",
    "pairwise_distance_percentile",
    # camera
    "DIRECTIONS_8",
    "DIRECTIONS_4",
    "EgocentricDirection",
    "intrinsics_matrix",
    "project_points",
    "world_to_camera",
    "obb_rotation",
    "box_corners",
    "box_visible",
    "egocentric_direction",
    "direction_from_azimuth",
    "sector_margin_deg",
    "horizontal_distance",
    "point_box_distance",
    "centroid_distance",
    "pairwise_distances",
]
