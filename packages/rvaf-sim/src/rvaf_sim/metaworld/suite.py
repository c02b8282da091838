"""The Meta-World suite as data: its 50 tasks, their difficulty groups, MT10, and the
instruction that names each task to the multi-task policy.

Nothing here imports ``metaworld``: the table is what ``rvaf tasks --suite metaworld`` lists in
any environment, while the adapter that runs the tasks (``rvaf_sim.metaworld.environment``)
needs Meta-World's own environment (``suites/metaworld``, docs/ARCHITECTURE.md).

The difficulty groups are those of Seo et al., "Masked World Models for Visual Control" (2022),
which 3D Diffusion Policy (DP3, arXiv 2403.03954, Table I) reports its Meta-World results by:
easy 28 tasks, medium 11, hard 6, very hard 5. Names are Meta-World's without the ``-v3``
suffix of its environment ids.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Difficulty = Literal["easy", "medium", "hard", "very_hard"]
DIFFICULTIES: tuple[Difficulty, ...] = ("easy", "medium", "hard", "very_hard")
ENV_SUFFIX = "-v3"  # Meta-World 3.x environment ids: "<task>-v3"

# What the policy is told: one imperative sentence per task, written for this project (the
# task's goal as Meta-World's success check states it, in the words of the instruction
# templates of the rvaf suite).
_INSTRUCTIONS: dict[str, tuple[Difficulty, str]] = {
    "button-press": ("easy", "press the button from the front"),
    "button-press-topdown": ("easy", "press the button down from above"),
    "button-press-topdown-wall": ("easy", "press the button down from above, behind the wall"),
    "button-press-wall": ("easy", "press the button from the front, behind the wall"),
    "coffee-button": ("easy", "press the button of the coffee machine"),
    "dial-turn": ("easy", "turn the dial"),
    "door-close": ("easy", "close the door"),
    "door-lock": ("easy", "turn the door lock down"),
    "door-open": ("easy", "open the door"),
    "door-unlock": ("easy", "turn the door lock up"),
    "drawer-close": ("easy", "close the drawer"),
    "drawer-open": ("easy", "open the drawer"),
    "faucet-close": ("easy", "turn the faucet handle closed"),
    "faucet-open": ("easy", "turn the faucet handle open"),
    "handle-press": ("easy", "press the handle down"),
    "handle-press-side": ("easy", "press the handle down from the side"),
    "handle-pull": ("easy", "pull the handle up"),
    "handle-pull-side": ("easy", "pull the handle up from the side"),
    "lever-pull": ("easy", "pull the lever up"),
    "plate-slide": ("easy", "slide the plate into the cabinet"),
    "plate-slide-back": ("easy", "slide the plate out of the cabinet"),
    "plate-slide-back-side": ("easy", "slide the plate out of the cabinet sideways"),
    "plate-slide-side": ("easy", "slide the plate into the cabinet sideways"),
    "reach": ("easy", "reach the goal"),
    "reach-wall": ("easy", "reach the goal over the wall"),
    "window-close": ("easy", "slide the window closed"),
    "window-open": ("easy", "slide the window open"),
    "peg-unplug-side": ("easy", "pull the peg out sideways"),
    "basketball": ("medium", "put the ball into the basket"),
    "bin-picking": ("medium", "move the puck from one bin to the other"),
    "box-close": ("medium", "put the lid on the box"),
    "coffee-pull": ("medium", "pull the mug from under the coffee machine"),
    "coffee-push": ("medium", "push the mug under the coffee machine"),
    "hammer": ("medium", "hammer the nail in"),
    "peg-insert-side": ("medium", "insert the peg into the hole sideways"),
    "push-wall": ("medium", "push the puck to the goal around the wall"),
    "soccer": ("medium", "push the ball into the goal"),
    "sweep": ("medium", "sweep the puck off the table"),
    "sweep-into": ("medium", "sweep the puck into the hole"),
    "assembly": ("hard", "put the ring onto the peg"),
    "hand-insert": ("hard", "move the puck into the hole"),
    "pick-out-of-hole": ("hard", "pick the puck out of the hole"),
    "pick-place": ("hard", "pick up the puck and place it at the goal"),
    "push": ("hard", "push the puck to the goal"),
    "push-back": ("hard", "pull the puck back to the goal"),
    "shelf-place": ("very_hard", "place the puck on the shelf"),
    "disassemble": ("very_hard", "take the ring off the peg"),
    "stick-pull": ("very_hard", "pull the box with the stick"),
    "stick-push": ("very_hard", "push the box with the stick"),
    "pick-place-wall": ("very_hard", "pick up the puck and place it at the goal behind the wall"),
}

# Meta-World's MT10 benchmark (``metaworld.MT10``), in its order.
MT10: tuple[str, ...] = (
    "reach",
    "push",
    "pick-place",
    "door-open",
    "drawer-open",
    "drawer-close",
    "button-press-topdown",
    "peg-insert-side",
    "window-open",
    "window-close",
)


# DP3 (arXiv 2403.03954, Table I): success % by difficulty group, 10 demonstrations per task,
# 3 seeds, the mean of the top 5 of evaluations every 200 epochs on 20 episodes (an optimistic
# protocol); Diffusion Policy as DP3 ran it.
DP3_BY_GROUP = {"easy": 90.9, "medium": 61.6, "hard": 31.7, "very_hard": 49.0}
DIFFUSION_POLICY_BY_GROUP = {"easy": 83.6, "medium": 31.1, "hard": 9.0, "very_hard": 26.6}


@dataclass(frozen=True)
class MetaWorldTask:
    name: str  # Meta-World's name without "-v3"
    difficulty: Difficulty
    instruction: str

    @property
    def env_id(self) -> str:
        return self.name + ENV_SUFFIX


TASKS: dict[str, MetaWorldTask] = {
    name: MetaWorldTask(name, difficulty, instruction)
    for name, (difficulty, instruction) in sorted(_INSTRUCTIONS.items())
}


class UnknownMetaWorldTaskError(KeyError):
    def __str__(self) -> str:
        return str(self.args[0])


def metaworld_task(name: str) -> MetaWorldTask:
    """The task called ``name`` (with or without the ``-v3`` suffix)."""
    key = name.removesuffix(ENV_SUFFIX)
    try:
        return TASKS[key]
    except KeyError:
        raise UnknownMetaWorldTaskError(
            f"unknown Meta-World task {name!r}; `rvaf tasks --suite metaworld` lists the 50"
        ) from None


def tasks_in(group: Difficulty) -> tuple[str, ...]:
    """The tasks of one difficulty group, sorted."""
    if group not in DIFFICULTIES:
        raise ValueError(f"difficulty must be one of {', '.join(DIFFICULTIES)}, got {group!r}")
    return tuple(name for name, task in TASKS.items() if task.difficulty == group)


def chosen_metaworld_tasks(names: list[str]) -> tuple[str, ...]:
    """``all``, ``mt10``, a group name (``easy`` …) or task names, in the order given."""
    chosen: list[str] = []
    for name in names:
        if name == "all":
            chosen += TASKS
        elif name == "mt10":
            chosen += MT10
        elif name in DIFFICULTIES:
            chosen += tasks_in(name)
        else:
            chosen.append(metaworld_task(name).name)
    return tuple(dict.fromkeys(chosen))  # first occurrence wins, order kept
