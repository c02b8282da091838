"""One Meta-World task instance, observed in this project's terms.

Needs Meta-World's own environment (``suites/metaworld``: ``metaworld`` 3.1.1 requires
``mujoco==3.3.0``; docs/ARCHITECTURE.md, "The Meta-World suite"). ``metaworld`` is imported
when an episode is built, never when this module is.

Frames and units. Meta-World's world frame is the Sawyer's base frame (its ``base`` body sits
at the origin, unrotated): x to the robot's right, y forward over the table, z up, metres. The
observation's cameras are MuJoCo cameras of Meta-World's own model, rendered headless by
``rvaf_sim.rendering`` at the project's image size, with intrinsics from each camera's field
of view and extrinsics read from the model at that instant (``gripperPOV`` moves with the
hand, so its extrinsics change from frame to frame). The tool point is Meta-World's
``tcp_center`` (between the finger pads); the tool orientation is that of the ``hand`` body,
which Meta-World's mocap keeps fixed.

Instances. Meta-World draws an instance (object and goal positions) when it resets; here the
draw comes from the environment's own generator seeded with the episode's seed
(``seeded_rand_vec``), so a seed is one instance, whatever ran before it in the process.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from rvaf_core.geometry import quat_wxyz_to_xyzw
from rvaf_core.types import Observation
from rvaf_sim.metaworld.suite import metaworld_task
from rvaf_sim.rendering import MultiCameraRenderer

# Three fixed views of the table from different sides, and the camera on the hand.
DEFAULT_CAMERAS: tuple[str, ...] = ("corner", "corner2", "corner3", "gripperPOV")
IMAGE_SIZE = 128  # pixels, square, as the rvaf suite
EPISODE_STEPS = 500  # Meta-World's max_path_length: environment steps per episode
# The base-frame cube the model sees (x_min, y_min, z_min, x_max, y_max, z_max), metres: the
# whole table top and everything above it up to the hand's reach (Meta-World's mocap stays in
# x [-0.5, 0.5], y [0.4, 1.0], z [0.05, 0.5]).
SCENE_BOUNDS: tuple[float, ...] = (-0.55, 0.25, -0.05, 0.55, 1.35, 1.05)
ARM_JOINTS = tuple(f"right_j{i}" for i in range(7))


class MetaWorldUnavailableError(ImportError):
    """``metaworld`` is not installed here: the Meta-World suite runs in its own environment."""


def import_metaworld() -> Any:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # gymnasium's deprecation chatter on import
            import metaworld.env_dict
    except ImportError as err:
        raise MetaWorldUnavailableError(
            "the Meta-World suite runs in its own environment (metaworld 3.1.1 needs "
            "mujoco==3.3.0): `uv run --project suites/metaworld ...` from the repository, or "
            f"let `rvaf ... --suite metaworld` start it ({err})"
        ) from None
    return metaworld.env_dict


class MetaWorldEpisode:
    """One seeded instance of one Meta-World task: step it with Meta-World actions, observe it
    as an ``rvaf_core.types.Observation``. Close it (or use ``with``) to free its renderer."""

    def __init__(
        self,
        task: str,
        seed: int,
        *,
        cameras: Sequence[str] = DEFAULT_CAMERAS,
        image_size: int = IMAGE_SIZE,
    ) -> None:
        self.task = metaworld_task(task)
        self.seed = int(seed)
        env_dict = import_metaworld()
        env_class = env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[
            self.task.env_id + "-goal-observable"
        ]
        env = env_class(seed=self.seed)
        env._freeze_rand_vec = False  # draw a new instance at the next reset …
        env.seeded_rand_vec = True  # … from the environment's own generator, seeded below
        env.seed(self.seed)
        self.last_obs, _ = env.reset()
        # Meta-World's reset runs the simulation for a while: its clock does not start at 0.
        self.start_time = float(env.data.time)
        env._freeze_rand_vec = True  # the instance stays put until this episode ends
        self.env = env
        self.model: mujoco.MjModel = env.model
        self.data: mujoco.MjData = env.data
        self.steps = 0
        self.success = False
        self._joint_qpos = np.array([self.model.joint(name).qposadr[0] for name in ARM_JOINTS])
        self._joint_dof = np.array([self.model.joint(name).dofadr[0] for name in ARM_JOINTS])
        self.renderer = MultiCameraRenderer(self.model, cameras, image_size, image_size)

    # -- state --------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.steps >= EPISODE_STEPS

    def tool_position(self) -> np.ndarray:
        return np.asarray(self.env.tcp_center, dtype=np.float64).copy()

    def tool_quaternion(self) -> np.ndarray:
        """x, y, z, w of the hand body in the base frame."""
        return quat_wxyz_to_xyzw(self.data.body("hand").xquat.copy())

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self._joint_dof].copy()

    def gripper_opening(self) -> float:
        """Distance between the two finger pads, metres."""
        return float(
            np.linalg.norm(self.data.body("rightpad").xpos - self.data.body("leftpad").xpos)
        )

    def body_position(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    # -- acting -------------------------------------------------------------------------
    def step(self, action: np.ndarray) -> dict[str, Any]:
        """One Meta-World step (xyz displacement in [-1, 1] × 1 cm, gripper effort in [-1, 1]:
        positive closes); success is remembered once seen. ``RuntimeError`` past the limit."""
        if self.done:
            raise RuntimeError(f"{self.task.name}: the episode's {EPISODE_STEPS} steps are used up")
        self.last_obs, _, _, _, info = self.env.step(np.asarray(action, dtype=np.float64))
        self.steps += 1
        self.success = self.success or bool(info["success"])
        return info

    # -- observing ----------------------------------------------------------------------
    def observe(self, *, segmentation: bool = True) -> Observation:
        self._place_goal_markers()
        frames = self.renderer.render(self.data, segmentation=segmentation)
        return Observation(
            cameras=frames,
            joint_positions=self.data.qpos[self._joint_qpos].copy(),
            gripper_opening=self.gripper_opening(),
            gripper_pose=np.concatenate([self.tool_position(), self.tool_quaternion()]),
            # the simulated clock from the episode's first frame (docs/ARCHITECTURE.md, time)
            timestamp=float(self.data.time) - self.start_time,
        )

    def _place_goal_markers(self) -> None:
        """Draw the instance's goal markers where its goals are. Meta-World moves its target
        sites (reach's goal, the plates' and the doors' targets) in ``data`` after each step;
        its reset and any ``mj_forward`` (a restored state) leave them where the model put
        them, so a frame rendered then would show the marker of another instance."""
        for name, position in self.env._target_site_config:
            self.env._set_pos_site(name, position)

    def close(self) -> None:
        self.renderer.close()
        self.env.close()

    def __enter__(self) -> MetaWorldEpisode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
