"""The viewer's layout for a dataset episode: the 3D scene framed on the scene cube, beside
every camera's images, the episode's metadata and the finger opening.

Without a layout rerun frames its 3D view on everything logged, and the fused cloud reaches
well past the workspace (the floor and walls each camera sees), so the table, the objects and
the keyframes end up a few pixels wide. rerun also draws a depth image under a pinhole as
points in 3D, coloured by depth, over the fused cloud's RGB. The 3D view here leaves the depth
images out (the fused cloud is the same points, in colour) and looks at the cube's centre from
``EYE_DIRECTION``, ``EYE_DISTANCE`` cube diagonals away; everything stays in the view and the
orbit controls are rerun's usual ones.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun.blueprint as rrb

# From the cube's centre towards the eye, base frame (x forward, y left, z up): in front of the
# robot, to its right, above the table.
EYE_DIRECTION = np.array([1.0, -0.8, 0.7])
EYE_DISTANCE = 0.9  # in cube diagonals


def scene_eye(scene_bounds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(eye position, look target) in metres for a cube ``scene_bounds`` (6,) =
    (x_min, y_min, z_min, x_max, y_max, z_max), as a dataset holds them (``rvaf_core``'s
    dataset format refuses bounds that are not 6 finite numbers with max > min)."""
    bounds = np.asarray(scene_bounds, dtype=np.float64)
    low, high = bounds[:3], bounds[3:]
    centre = (low + high) / 2.0
    direction = EYE_DIRECTION / np.linalg.norm(EYE_DIRECTION)
    return centre + direction * EYE_DISTANCE * float(np.linalg.norm(high - low)), centre


def dataset_blueprint(cameras: Sequence[str], scene_bounds: np.ndarray) -> rrb.Blueprint:
    """The layout for one dataset episode logged by ``dataset_logging`` (its entity paths)."""
    eye, target = scene_eye(scene_bounds)
    scene = rrb.Spatial3DView(
        origin="world",
        contents=["+ /world/**", *(f"- /world/cameras/{camera}/depth" for camera in cameras)],
        name="scene (base frame)",
        eye_controls=rrb.EyeControls3D(
            position=eye.tolist(), look_target=target.tolist(), eye_up=[0.0, 0.0, 1.0]
        ),
    )
    images = [
        rrb.Spatial2DView(origin=f"world/cameras/{camera}/{kind}", name=f"{camera} {kind}")
        for camera in cameras
        for kind in ("rgb", "depth")
    ]
    details = rrb.Vertical(
        rrb.TextDocumentView(origin="episode", name="episode"),
        rrb.TimeSeriesView(origin="plots", name="gripper opening (m)"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            scene, rrb.Vertical(rrb.Grid(*images), details, row_shares=[2, 1]), column_shares=[3, 2]
        ),
        collapse_panels=True,
    )
