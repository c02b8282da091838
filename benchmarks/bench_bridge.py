"""Latency, throughput and timing of the Zenoh bridge on loopback, on this machine.

Measures, in one run:

* ``round trip``: ``RemotePolicy.predict`` → ``PolicyServer`` → reply, with a real observation of
  the simulator's four 128×128 RGB-D cameras (about 0.5 MB a request) and a policy that answers
  at once, so the figure is the bridge's own cost (encode, TCP loopback, decode, both ways);
* ``camera frames``: one publisher sending 128×128 RGB-D frames as fast as it can for a few
  seconds, counted at a subscriber in another session (frames/s, MB/s);
* ``control loop``: the simulated arm node's 200 Hz tick periods (``ArmServer.tick_periods``)
  while it publishes its state and the cameras render at 20 Hz, idle and while executing a
  trajectory: median, p99, and the p99 of |period − 5 ms| (jitter);
* ``deploy step``: the compute of one step of ``rvaf deploy`` against the simulated arm over
  loopback (``rvaf_robot.deploy``), part by part: the observation from the bridge's latest
  frames and state, ``RVAFPolicy.predict`` (the quickstart preset, fresh weights), inverse
  kinematics to the keyframe (Placo, with restarts), the jerk-limited trajectory (ruckig), and
  the trajectory command's round trip (sent, checked, accepted; then stopped). The motion
  itself is physical time and not counted. A keyframe the fresh network puts out of reach is
  replaced by one 5 cm from the tool, so that every step times the same work.

Usage: ``uv run benchmarks/bench_bridge.py [--requests 200] [--seconds 3] [--steps 30]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from rvaf_core.geometry import pose_to_transform
from rvaf_core.types import KeyframeAction, Observation
from rvaf_robot.arm.zenoh_arm import ZenohArm
from rvaf_robot.bridge.keys import RobotKeys
from rvaf_robot.bridge.messages import CameraMessage, encode_observation
from rvaf_robot.bridge.observer import CameraObserver
from rvaf_robot.bridge.policy_service import PolicyServer, RemotePolicy
from rvaf_robot.bridge.session import BridgeConfig, free_loopback_endpoint, open_session
from rvaf_robot.deploy import DeployConfig, motion_limits
from rvaf_robot.errors import UnreachablePoseError
from rvaf_robot.kinematics import ArmKinematics
from rvaf_robot.trajectory import plan_joint_trajectory
from rvaf_sim.sim_robot import SimRobot
from rvaf_sim.simulation import Simulation

KEYS = RobotKeys("bench")


class _ImmediatePolicy:
    """Answers every observation with the same action (measures the bridge, not a model)."""

    def reset(self) -> None:
        pass

    def predict(self, observation: Observation, instruction: str) -> KeyframeAction:
        return KeyframeAction(
            observation.gripper_pose[:3], observation.gripper_pose[3:], True, True
        )


def _percentiles(values: list[float] | np.ndarray) -> tuple[float, float]:
    array = np.asarray(values)
    return float(np.median(array)), float(np.percentile(array, 99))


def bench_round_trip(observation: Observation, requests: int) -> None:
    endpoint = free_loopback_endpoint()
    server_session = open_session(BridgeConfig.server(endpoint))
    client_session = open_session(BridgeConfig.client(endpoint))
    server = PolicyServer(
        server_session, KEYS, _ImmediatePolicy(), label="immediate", clients={"bench"}
    )
    policy = RemotePolicy(client_session, KEYS, node="bench")
    time.sleep(0.3)
    size = len(encode_observation(observation, "reach the target", "bench"))
    samples = []
    for index in range(requests + 10):
        start = time.perf_counter()
        policy.predict(observation, "reach the target")
        if index >= 10:  # warm-up
            samples.append(time.perf_counter() - start)
    server.close()
    client_session.close()
    server_session.close()
    p50, p99 = _percentiles(samples)
    print(
        f"round trip  observation ({size / 1e6:.2f} MB, {len(observation.cameras)} cameras) → "
        f"action: p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms over {requests} requests"
    )


def bench_camera_throughput(observation: Observation, seconds: float) -> None:
    endpoint = free_loopback_endpoint()
    sender = open_session(BridgeConfig.server(endpoint))
    receiver = open_session(BridgeConfig.client(endpoint))
    frame = next(iter(observation.cameras.values()))
    payload = CameraMessage(frame, time.time()).encode("bench")
    received = [0]
    subscriber = receiver.declare_subscriber(
        KEYS.camera_frame(frame.camera.name), lambda _: received.__setitem__(0, received[0] + 1)
    )
    publisher = sender.declare_publisher(KEYS.camera_frame(frame.camera.name))
    time.sleep(0.3)
    sent = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        publisher.put(payload)
        sent += 1
    time.sleep(0.3)
    elapsed = time.perf_counter() - start
    subscriber.undeclare()
    publisher.undeclare()
    receiver.close()
    sender.close()
    rate = received[0] / elapsed
    print(
        f"camera frames  {frame.camera.width}×{frame.camera.height} RGB-D "
        f"({len(payload) / 1e3:.0f} kB): {rate:.0f} frames/s received "
        f"({rate * len(payload) / 1e6:.0f} MB/s), {sent} sent in {seconds:.0f} s"
    )


def bench_control_loop(seconds: float) -> None:
    endpoint = free_loopback_endpoint()
    with (
        SimRobot("reach_target", 1_000_000, BridgeConfig.server(endpoint), robot="bench") as robot,
        ZenohArm(KEYS, BridgeConfig.client(endpoint)) as arm,
    ):
        time.sleep(0.5)
        robot.arm.tick_periods.clear()
        time.sleep(seconds)
        idle = list(robot.arm.tick_periods)
        robot.arm.tick_periods.clear()
        start = arm.joint_state().positions
        offsets = np.array([0.6, -0.2, 0.2, 0.0, 0.0, 0.5])
        deadline, there = time.monotonic() + seconds, False
        while time.monotonic() < deadline:  # back and forth
            there = not there
            goal = start + offsets if there else start
            trajectory = plan_joint_trajectory(
                arm.joint_state().positions, goal, robot.sim.trajectory_limits
            )
            arm.wait_until_done(arm.send_trajectory(trajectory), trajectory.duration + 5)
        moving = list(robot.arm.tick_periods)
        period = 1.0 / robot.backend.control_rate_hz
    for name, periods in (("idle", idle), ("moving", moving)):
        p50, p99 = _percentiles(periods)
        jitter = np.abs(np.asarray(periods) - period)
        print(
            f"control loop ({name}, {len(periods)} ticks at 200 Hz): "
            f"period p50 {p50 * 1e3:.2f} ms, p99 {p99 * 1e3:.2f} ms; "
            f"jitter p99 {np.percentile(jitter, 99) * 1e3:.2f} ms"
        )


def _reachable_goal(kinematics: ArmKinematics, start: np.ndarray, action: KeyframeAction):
    """Joint goal of the action's pose, or (out of reach) of a pose 5 cm above the tool."""
    try:
        target = pose_to_transform(action.position, action.quaternion)
        return kinematics.solve_with_restarts(target, start)
    except (UnreachablePoseError, ValueError):
        tool = kinematics.forward(start)
        tool[2, 3] += 0.05
        return kinematics.solve_with_restarts(tool, start)


def bench_deploy_step(steps: int) -> None:
    from rvaf_model.config import quickstart
    from rvaf_model.encoders.text_encoder import make_text_encoder
    from rvaf_model.network.model import RVAFModel
    from rvaf_model.policy import RVAFPolicy

    config = quickstart()
    encoder = make_text_encoder(
        config.text_encoder, clip_weights=config.clip_weights, max_tokens=config.text_tokens
    )
    policy = RVAFPolicy(RVAFModel(config, encoder.dim), encoder)
    endpoint = free_loopback_endpoint()
    parts: dict[str, list[float]] = {
        k: [] for k in ("observation", "policy", "inverse kinematics", "trajectory", "command")
    }
    with (
        SimRobot("reach_target", 1_000_000, BridgeConfig.server(endpoint), robot="bench") as robot,
        ZenohArm(KEYS, BridgeConfig.client(endpoint)) as arm,
    ):
        observer = CameraObserver(arm.session, KEYS)
        kinematics = ArmKinematics()
        limits = motion_limits(kinematics, DeployConfig())
        instruction = robot.sim.instruction()
        observer.frames_after(time.time(), timeout=10.0)  # every camera has published
        for index in range(steps + 3):
            clock = time.perf_counter()
            state = arm.joint_state()
            observation = observer.observation(
                state, arm.gripper_state(), kinematics, after=0.0, timeout=1.0
            )
            lap = {"observation": time.perf_counter() - clock}
            clock = time.perf_counter()
            action = policy.predict(observation, instruction)
            lap["policy"] = time.perf_counter() - clock
            clock = time.perf_counter()
            goal = _reachable_goal(kinematics, state.positions, action)
            lap["inverse kinematics"] = time.perf_counter() - clock
            clock = time.perf_counter()
            trajectory = plan_joint_trajectory(state.positions, goal, limits)
            lap["trajectory"] = time.perf_counter() - clock
            clock = time.perf_counter()
            arm.send_trajectory(trajectory)
            lap["command"] = time.perf_counter() - clock
            arm.stop()
            time.sleep(0.05)
            if index >= 3:  # warm-up
                for name, seconds in lap.items():
                    parts[name].append(seconds)
        observer.close()
    medians = {name: float(np.median(values)) * 1e3 for name, values in parts.items()}
    print(
        f"deploy step ({steps} steps, quickstart policy, {len(observation.cameras)} cameras): "
        + ", ".join(f"{name} {ms:.1f} ms" for name, ms in medians.items())
        + f"; total {sum(medians.values()):.1f} ms (p50 of each part)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=200, help="policy round trips")
    parser.add_argument("--seconds", type=float, default=3.0, help="per throughput/loop phase")
    parser.add_argument("--steps", type=int, default=30, help="deploy steps timed")
    args = parser.parse_args()
    with Simulation("reach_target", 1_000_000) as sim:
        observation = sim.observe()
    bench_round_trip(observation, args.requests)
    bench_camera_throughput(observation, args.seconds)
    bench_control_loop(args.seconds)
    bench_deploy_step(args.steps)


if __name__ == "__main__":
    main()
