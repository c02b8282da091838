"""The Meta-World suite's table: 50 tasks in DP3's four difficulty groups, MT10, instructions,
and `rvaf tasks --suite metaworld` (none of it needs metaworld installed)."""

import json

import pytest
from cli_runner import rvaf, rvaf_ok

from rvaf_sim.metaworld.suite import (
    DIFFICULTIES,
    MT10,
    TASKS,
    UnknownMetaWorldTaskError,
    chosen_metaworld_tasks,
    metaworld_task,
    tasks_in,
)


def test_fifty_tasks_in_the_groups_dp3_reports_by():
    assert len(TASKS) == 50
    sizes = {group: len(tasks_in(group)) for group in DIFFICULTIES}
    assert sizes == {"easy": 28, "medium": 11, "hard": 6, "very_hard": 5}
    assert set().union(*(set(tasks_in(g)) for g in DIFFICULTIES)) == set(TASKS)


def test_mt10_are_suite_tasks_and_every_instruction_is_distinct():
    assert len(MT10) == 10
    assert set(MT10) <= set(TASKS)
    instructions = [task.instruction for task in TASKS.values()]
    assert len(set(instructions)) == len(instructions)  # the instruction names the task


def test_names_with_or_without_the_version_suffix_and_the_groups_as_selections():
    assert metaworld_task("door-open-v3").name == "door-open"
    assert metaworld_task("door-open").env_id == "door-open-v3"
    assert chosen_metaworld_tasks(["mt10"]) == MT10
    assert chosen_metaworld_tasks(["reach", "mt10"])[:2] == ("reach", "push")  # no repeats
    assert len(chosen_metaworld_tasks(["easy", "medium"])) == 39
    assert len(chosen_metaworld_tasks(["all"])) == 50
    with pytest.raises(UnknownMetaWorldTaskError, match="rvaf tasks --suite metaworld"):
        metaworld_task("open-the-fridge")


def test_rvaf_tasks_lists_the_metaworld_suite_as_json_and_as_a_table():
    rows = json.loads(rvaf_ok("tasks", "--suite", "metaworld", "--json").stdout)
    assert [r["name"] for r in rows if r["mt10"]] == sorted(
        MT10, key=lambda n: (DIFFICULTIES.index(TASKS[n].difficulty), n)
    )
    assert {r["difficulty"] for r in rows} == set(DIFFICULTIES)
    assert len(rows) == 50
    table = rvaf_ok("tasks", "--suite", "metaworld").stdout
    assert "peg-insert-side" in table
    assert "medium" in table
    refused = rvaf("tasks", "--suite", "libero")
    assert refused.returncode == 2
    assert "--suite must be one of rvaf, metaworld" in refused.stderr
