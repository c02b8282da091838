"""The table over training seeds of Meta-World results (needs nothing of Meta-World)."""

import json

import pytest

from rvaf_sim.metaworld.fixed_points import failure_counts, has_fixed_point
from rvaf_sim.metaworld.seed_table import SeedTableError, load_results, main, seed_table


def results(rates, split="test", episodes=20):
    groups = {}  # what evaluate_metaworld writes; the table recomputes groups from the tasks
    return {
        "config": {"split": split, "episodes": episodes},
        "summary": {
            "tasks": {t: {"success": r, "episodes": episodes} for t, r in rates.items()},
            "groups": groups,
        },
    }


SEEDS = [
    results({"reach": 1.0, "drawer-open": 0.5, "push": 0.0}),
    results({"reach": 0.5, "drawer-open": 0.5, "push": 0.5}),
]


def test_tasks_groups_and_the_mean_are_averaged_over_seeds():
    table = seed_table(SEEDS, ["seed0", "seed1"])
    assert "| reach | easy | 100 | 50 | 75.0 ± 25.0 |" in table
    assert "| drawer-open | easy | 50 | 50 | 50.0 ± 0.0 |" in table
    assert "| push | hard | 0 | 50 | 25.0 ± 25.0 |" in table
    # per seed: (1 + .5 + 0) / 3 = 50.0 and .5 → 50.0
    assert "| **mean over 3 tasks** | | 50.0 | 50.0 | **50.0 ± 0.0** |" in table
    # easy per seed: .75 and .5 → 62.5 ± 12.5, beside DP3's 90.9
    assert "| easy | 2 | 62.5 ± 12.5 | 90.9 | 83.6 |" in table
    assert "| hard | 1 | 25.0 ± 25.0 | 31.7 | 9.0 |" in table
    assert "medium" not in table


def test_results_over_other_tasks_or_splits_are_refused():
    with pytest.raises(SeedTableError, match="other tasks"):
        seed_table([SEEDS[0], results({"reach": 1.0})], ["a", "b"])
    with pytest.raises(SeedTableError, match="another split"):
        seed_table([SEEDS[0], results({"reach": 1, "drawer-open": 1, "push": 1}, "val")], "ab")


def test_the_command_reads_eval_directories_and_names_a_bad_one(tmp_path, capsys):
    for i, result in enumerate(SEEDS):
        (tmp_path / f"eval_seed{i}").mkdir()
        (tmp_path / f"eval_seed{i}" / "results.json").write_text(json.dumps(result))
    out = tmp_path / "table.md"
    assert (
        main([str(tmp_path / "eval_seed0"), str(tmp_path / "eval_seed1"), "--out", str(out)]) == 0
    )
    assert "| eval_seed0 | eval_seed1 |" in out.read_text()
    (tmp_path / "broken.json").write_text("{")
    assert main([str(tmp_path / "broken.json")]) == 2
    assert "broken.json: not a Meta-World results.json" in capsys.readouterr().err
    with pytest.raises(SeedTableError):
        load_results(tmp_path / "missing")


def episode(success, positions):
    return {"success": success, "keyframes": [{"position": p} for p in positions]}


def test_a_fixed_point_is_four_keyframes_within_a_centimetre_in_a_row():
    still = [[0.0, 0.6, 0.1]] * 3 + [[0.005, 0.6, 0.1]]
    assert has_fixed_point(still)
    assert not has_fixed_point(still[:3])  # three are not enough
    # 1 cm steps drift away from the run's first point: the third is 2 cm from it
    assert not has_fixed_point([[0.01 * i, 0.6, 0.1] for i in range(6)])
    assert has_fixed_point([[0.3, 0.6, 0.1], *still, [0.0, 0.7, 0.3]])  # anywhere in the episode
    assert not has_fixed_point([])
    with pytest.raises(ValueError, match="radius must be"):
        has_fixed_point(still, radius=0)


def test_the_table_counts_failures_and_fixed_points_per_seed_when_episodes_are_recorded():
    stuck = [[0.0, 0.6, 0.1]] * 5
    moving = [[0.1 * i, 0.6, 0.1] for i in range(5)]
    with_episodes = [
        {**SEEDS[0], "episodes": [episode(False, stuck), episode(False, moving)]},
        {**SEEDS[1], "episodes": [episode(True, stuck), episode(False, stuck)]},
    ]
    assert failure_counts(with_episodes[0]["episodes"]) == (2, 1)
    table = seed_table(with_episodes, ["seed0", "seed1"])
    assert "keyframes within 1 cm) | | 2 (1) | 1 (1) | 3 (2) |" in table
    assert "fixed point" not in seed_table(SEEDS, ["seed0", "seed1"])  # no episodes recorded
