"""The MuJoCo simulated arm behind the bridge: the same keys and messages as a real arm node.

``SimRobot`` runs one episode of a task in real time: an ``ArmServer`` (rvaf_robot) drives
``SimArmBackend`` at 200 Hz, a camera thread publishes the rig's cameras at 20 Hz, and a status
thread publishes ``sim/status`` (task, seed, instruction, success) at 10 Hz, the one thing a real
robot does not have. With ``serve_expert`` it also answers ``policy/predict`` with the task's
scripted expert, which reads the simulator's privileged state: it is labelled
``"scripted-expert (privileged simulator state)"`` and is not a learned policy.

Threads share the ``Simulation`` under one lock; the cameras render a copy of the state.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator

import mujoco
import numpy as np

from rvaf_core.types import KeyframeAction, Observation
from rvaf_robot.arm.server import ArmServer
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import CameraMessage, SimStatus
from rvaf_robot.bridge.policy_service import PolicyServer
from rvaf_robot.bridge.session import BridgeConfig, open_session
from rvaf_robot.safety import GripperRange, SafetyConfig
from rvaf_sim.rendering import MultiCameraRenderer
from rvaf_sim.simulation import GRIPPER_OPEN_WIDTH, SimConfig, Simulation

logger = logging.getLogger(__name__)

EXPERT_LABEL = "scripted-expert (privileged simulator state)"
GRIPPER_MOVING_SPEED = 0.005  # m/s of finger opening change below which the gripper is still


class SimArmBackend:
    """``rvaf_robot.arm.backend.ArmBackend`` over a ``Simulation`` (each ``apply`` advances the
    physics by one control period)."""

    def __init__(self, sim: Simulation, lock: threading.Lock) -> None:
        self.sim = sim
        self.lock = lock  # held by the caller of apply/read (ArmServer holds its own lock)
        self.control_rate_hz = sim.config.control_rate_hz
        self._last_opening = sim.gripper_opening()
        self._opening_speed = 0.0
        self._gripper_id = sim.model.actuator("gripper").id
        # The description's range, read once: set_gripper narrows the actuator's force range in
        # the model, so later commands must be clipped against this, not the model's current one.
        model = sim.model
        if not model.actuator_forcelimited[self._gripper_id]:
            raise ValueError("the gripper actuator of the robot description has no force limit")
        self.gripper_range = GripperRange(
            max_opening=min(
                GRIPPER_OPEN_WIDTH, float(model.actuator_ctrlrange[self._gripper_id][1])
            ),
            max_force=float(model.actuator_forcerange[self._gripper_id][1]),
        )

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            return self.sim.arm_joint_positions(), self.sim.arm_joint_velocities()

    def apply(self, positions: np.ndarray) -> None:
        with self.lock:
            self.sim.servo_tick(positions)
            opening = self.sim.gripper_opening()
            self._opening_speed = abs(opening - self._last_opening) * self.control_rate_hz
            self._last_opening = opening

    def brake(self) -> None:
        """Engage the brakes: the arm's joints stop where they are (velocities to zero)."""
        with self.lock:
            self.sim.brake_arm()

    def set_gripper(self, opening: float, force: float) -> None:
        """Move the fingers to ``opening`` m squeezing with at most ``force`` N (the server has
        refused values outside ``gripper_range``; the clip only guards direct callers)."""
        limits = self.gripper_range
        with self.lock:
            model, data = self.sim.model, self.sim.data
            data.ctrl[self._gripper_id] = float(np.clip(opening, 0.0, limits.max_opening))
            f = float(np.clip(force, 0.0, limits.max_force))
            model.actuator_forcerange[self._gripper_id] = (-f, f)
            self.sim.gripper_open = opening >= GRIPPER_OPEN_WIDTH / 2

    def read_gripper(self) -> tuple[float, float, bool, str, float]:
        with self.lock:
            force = abs(float(self.sim.data.actuator_force[self._gripper_id]))
            return (
                self.sim.gripper_opening(),
                force,
                self._opening_speed > GRIPPER_MOVING_SPEED,
                "",
                float(self.sim.data.ctrl[self._gripper_id]),
            )


class ExpertPolicy:
    """The task's scripted expert as a ``Policy`` (privileged: reads the simulator's state)."""

    def __init__(self, sim: Simulation, lock: threading.Lock) -> None:
        self.sim = sim
        self.lock = lock
        self._plan: Iterator[KeyframeAction] | None = None
        self._last: KeyframeAction | None = None

    def reset(self) -> None:
        self._plan = None
        self._last = None

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        with self.lock:
            if self._plan is None:
                self._plan = iter(self.sim.task.expert(self.sim))
            try:
                self._last = next(self._plan)
            except StopIteration:
                if self._last is None:
                    raise RuntimeError("the expert has no action for this task") from None
        return self._last


class SimRobot:
    """One simulated episode served on the bridge as robot ``keys.robot``."""

    def __init__(
        self,
        task: str,
        seed: int,
        bridge: BridgeConfig,
        *,
        robot: str = "sim",
        controller: str = "controller",
        serve_expert: bool = False,
        camera_rate_hz: float = 20.0,
        sim_config: SimConfig | None = None,
        safety: SafetyConfig | None = None,
    ) -> None:
        self.keys = RobotKeys(robot)
        self.lock = threading.Lock()
        self.sim = Simulation(task, seed, config=sim_config)
        self.task_name = task
        self.seed = seed
        self.camera_rate_hz = camera_rate_hz
        self.frames_published = 0
        self.session = open_session(bridge)
        self.backend = SimArmBackend(self.sim, self.lock)
        self.arm = ArmServer(
            self.session,
            self.keys,
            self.backend,
            controller=controller,
            kinematics=self.sim.kinematics,
            safety=safety,
        )
        self.expert: PolicyServer | None = None
        if serve_expert:
            self.expert = PolicyServer(
                self.session,
                self.keys,
                ExpertPolicy(self.sim, self.lock),
                label=EXPERT_LABEL,
                node="expert",
                clients={controller},  # the expert moves the episode on: only the controller
            )
        self._stop = threading.Event()
        self._camera_ready = threading.Event()
        self._threads = [
            threading.Thread(target=self._publish_cameras, name="sim-cameras", daemon=True),
            threading.Thread(target=self._publish_status, name="sim-status", daemon=True),
        ]
        for thread in self._threads:
            thread.start()
        if not self._camera_ready.wait(30.0):
            self.close()
            raise RuntimeError("the simulated cameras did not start within 30 s")

    def _publish_cameras(self) -> None:
        rig = self.sim.config.rig
        model = self.sim.model
        render_data = mujoco.MjData(model)
        publishers = {
            name: self.session.declare_publisher(self.keys.camera_frame(name))
            for name in rig.cameras
        }
        renderer = MultiCameraRenderer(
            model, rig.cameras, rig.width, rig.height, shadows=rig.shadows
        )
        try:
            period = 1.0 / self.camera_rate_hz
            next_frame = time.monotonic()
            while not self._stop.is_set():
                with self.lock:
                    render_data.qpos[:] = self.sim.data.qpos
                    render_data.qvel[:] = self.sim.data.qvel
                capture = time.time()
                mujoco.mj_forward(model, render_data)
                for name, frame in renderer.render(render_data, segmentation=False).items():
                    publishers[name].put(CameraMessage(frame, capture).encode("sim-cameras"))
                self.frames_published += 1
                self._camera_ready.set()
                next_frame += period
                delay = next_frame - time.monotonic()
                if delay < -period:
                    next_frame = time.monotonic()
                self._stop.wait(max(0.0, delay))
        finally:
            renderer.close()
            for publisher in publishers.values():
                publisher.undeclare()

    def _publish_status(self) -> None:
        publisher = self.session.declare_publisher(self.keys.sim_status)
        instruction = self.sim.instruction()
        try:
            while not self._stop.is_set():
                with self.lock:
                    success = self.sim.is_success()
                status = SimStatus(
                    self.task_name,
                    self.seed,
                    instruction,
                    success,
                    time.time(),
                    self.sim.task.variation,
                )
                publisher.put(status.encode("sim-status"))
                self._stop.wait(0.1)
        finally:
            publisher.undeclare()

    def is_success(self) -> bool:
        with self.lock:
            return self.sim.is_success()

    def close(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=5.0)
        if self.expert is not None:
            self.expert.close()
        self.arm.close()
        self.session.close()
        self.sim.close()

    def __enter__(self) -> SimRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
