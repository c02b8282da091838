"""How well do keyframes found in Meta-World's scripted demonstrations solve the task when
replayed? The ceiling that a keyframe policy trained on them cannot exceed; the measurement the
Meta-World recorder's design is chosen by (issue 20). Run in Meta-World's environment:

    uv run --project suites/metaworld python suites/metaworld/probes/keyframe_ceiling.py \
        --tasks reach,push,pick-place --episodes 6 --threshold 1.0 --servo mocap

Per task: run the scripted policy (``metaworld.policies``) on seeded instances, find keyframes
in the dense stream (80 Hz) with ``rvaf_core.keyframes`` (PerAct's rule: the arm stops, or the
gripper changes), then replay only those keyframes on the same instance: move to each in turn
(servoing the tool point, or the mocap body that drives the hand), switch the gripper there,
and count Meta-World's ``info["success"]`` at any step.

``--pause``: whenever the scripted policy's target point jumps by more than ``--jump`` metres
(a new sub-goal), hold the arm still until it stops (at most 40 steps), so that the stop rule
can see the sub-goal. The target point is read from the policy's response, which is linear in
the hand position (``move(hand, target, p)`` = p · (target − hand)): two evaluations a small
hand displacement apart give p and the target, for every policy, without its internals.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

from rvaf_core.keyframes import KeyframeConfig, extract_keyframes
from rvaf_sim.metaworld.environment import import_metaworld

EPISODE_STEPS = 500
HOLD_STEPS = 40  # longest pause at a sub-goal switch
STILL = 0.05  # rad/s: the pause ends once every arm joint is slower than this
GRIPPER_STEPS = 10  # steps given to the fingers at a gripper change
SERVO_GAIN = 25.0  # action per metre of error (Meta-World's door and drawer policies use 25)


def policy_target(policy, obs: np.ndarray, delta: float = 1e-4) -> np.ndarray:
    """The point the policy is steering the hand to, per axis (nan where it does not steer)."""
    first = np.asarray(policy.get_action(obs)[:3], dtype=float)
    shifted = obs.copy()
    shifted[:3] += delta
    second = np.asarray(policy.get_action(shifted)[:3], dtype=float)
    gain = (first - second) / delta
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(gain) > 1e-3, obs[:3] + first / gain, np.nan)


def run_expert(env, policy, seed: int, pause: bool, jump: float):
    """The dense stream of one demonstration: success step (or None), joint velocities, gripper
    open, tool and mocap positions per step."""
    env.seed(seed)
    obs, _ = env.reset()
    data = env.data
    velocities, gripper_open, tool, mocap = [], [], [], []
    success_step, previous, hold, effort = None, None, 0, -1.0
    for step in range(1, EPISODE_STEPS + 1):
        if hold > 0:
            action = np.array([0.0, 0.0, 0.0, effort])
            hold = 0 if np.abs(data.qvel[:7]).max() < STILL else hold - 1
        else:
            target = policy_target(policy, obs) if pause else None
            jumped = (
                previous is not None
                and target is not None
                and np.nanmax(np.abs(target - previous), initial=0.0) > jump
            )
            if jumped:
                hold, action = HOLD_STEPS, np.array([0.0, 0.0, 0.0, effort])
            else:
                action = policy.get_action(obs)
                effort = float(action[3])
            previous = target
        obs, _, _, _, info = env.step(action)
        velocities.append(data.qvel[:7].copy())
        gripper_open.append(action[3] <= 0)  # Meta-World: a positive effort closes
        tool.append(np.asarray(env.tcp_center).copy())
        mocap.append(data.mocap_pos[0].copy())
        if info["success"] and success_step is None:
            success_step = step
        if success_step is not None and step >= success_step + 10:
            break
    return success_step, *(np.array(x) for x in (velocities, gripper_open, tool, mocap))


def replay(env, seed: int, targets, servo: str, tolerance: float = 0.005) -> bool:
    env.seed(seed)
    env.reset()
    steps, success, is_open = 0, False, True

    def position() -> np.ndarray:
        return env.data.mocap_pos[0] if servo == "mocap" else np.asarray(env.tcp_center)

    def step(goal: np.ndarray) -> None:
        nonlocal steps, success
        move = np.clip((goal - position()) * SERVO_GAIN, -1.0, 1.0)
        _, _, _, _, info = env.step(np.r_[move, -1.0 if is_open else 1.0])
        steps += 1
        success |= bool(info["success"])

    for goal, goal_open in targets:
        for k in range(100):
            if steps >= EPISODE_STEPS or success:
                return success
            before = np.asarray(env.tcp_center).copy()
            step(goal)
            settled = np.linalg.norm(np.asarray(env.tcp_center) - before) < 5e-4
            if k > 2 and np.linalg.norm(goal - position()) < tolerance and settled:
                break
        if goal_open != is_open:
            is_open = goal_open
            for _ in range(GRIPPER_STEPS):
                if steps >= EPISODE_STEPS or success:
                    return success
                step(goal)
    for _ in range(30):  # let the last motion finish
        if steps >= EPISODE_STEPS or success:
            break
        step(targets[-1][0])
    return success


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", required=True, help="comma-separated, without -v3")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--threshold", type=float, default=0.1, help="stop rule, rad/s")
    parser.add_argument("--servo", choices=("tool", "mocap"), default="mocap")
    parser.add_argument("--pause", action="store_true")
    parser.add_argument("--jump", type=float, default=0.05, help="sub-goal jump, metres")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")  # the policies warn whenever a response is clipped
    env_dict = import_metaworld()
    from metaworld.policies import ENV_POLICY_MAP

    config = KeyframeConfig(velocity_threshold=args.threshold)
    total = 0
    for name in args.tasks.split(","):
        env = env_dict.ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{name}-v3-goal-observable"](seed=0)
        env._freeze_rand_vec, env.seeded_rand_vec = False, True
        policy = ENV_POLICY_MAP[f"{name}-v3"]()
        expert_ok = replay_ok = keyframe_count = 0
        for index in range(args.episodes):
            seed = 100 + index
            success_step, velocities, gripper, tool, mocap = run_expert(
                env, policy, seed, args.pause, args.jump
            )
            expert_ok += success_step is not None
            keyframes = extract_keyframes(velocities, gripper, config)
            keyframe_count += len(keyframes)
            points = mocap if args.servo == "mocap" else tool
            targets = [(points[k], bool(gripper[k])) for k in keyframes]
            replay_ok += replay(env, seed, targets, args.servo)
        total += replay_ok
        print(
            f"{name:26s} expert {expert_ok}/{args.episodes}  replayed keyframes "
            f"{replay_ok}/{args.episodes}  keyframes per episode "
            f"{keyframe_count / args.episodes:.1f}",
            flush=True,
        )
    print(f"total replayed successes: {total}")


if __name__ == "__main__":
    main()
