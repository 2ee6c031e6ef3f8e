"""The comparison of run folders (sb3_pointcloud.experiments.compare): table, figure, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sb3_pointcloud.experiments.compare import Row, differing_overrides, load_row, main, parse_assignment


def write_run(
    folder,
    seed,
    distance,
    label="DrQ PointNet",
    timesteps=100,
    overrides=None,
    wall_s=60.0,
    env_kwargs=None,
    hyperparams=None,
):
    run = folder / "drq-pointnet" / f"seed_{seed}"
    run.mkdir(parents=True)
    done = dict(label=label, seed=seed, timesteps=timesteps, wall_s=wall_s, eval_distance=distance)
    (run / "done.json").write_text(json.dumps(done))
    config: dict = dict(
        agent=dict(label=label, overrides=overrides or {"batch_size": 32}, env_kwargs=env_kwargs or {})
    )
    if hyperparams is not None:
        config["hyperparams"] = hyperparams
    (run / "config.json").write_text(json.dumps(config))


@pytest.fixture
def ablation(tmp_path):
    base, utd = tmp_path / "base", tmp_path / "utd2"
    for seed, d in enumerate([1.5, 1.2, 1.6]):
        write_run(base, seed, d)
    for seed, d in [(2, 1.0), (0, 1.2)]:  # out of order, a seed missing: per seed sorted by seed
        write_run(utd, seed, d, overrides={"batch_size": 32, "gradient_steps": 2}, wall_s=120.0)
    return base, utd


def test_table_and_figure(ablation, tmp_path, capsys):
    base, utd = ablation
    out, md = tmp_path / "figs" / "cmp.png", tmp_path / "cmp.md"
    result = main(
        [f"1 update={base}", f"2 updates={utd}", "--metric", "eval_distance", "--reference", "floor=0.17",
         "--out", str(out), "--table", str(md)]
    )  # fmt: skip
    printed = capsys.readouterr().out
    assert out.stat().st_size > 10_000  # a real PNG
    assert md.read_text() in printed
    lines = md.read_text().splitlines()
    assert len(lines) == 2 + 2 + 1  # header, rule, two rows, the reference
    first, second, reference = lines[2], lines[3], lines[4]
    assert f"{np.mean([1.5, 1.2, 1.6]):.2f} ± {np.std([1.5, 1.2, 1.6]):.2f}" in first
    assert "| 1.50, 1.20, 1.60 |" in first and "| 1.0-1.0 |" in first and "| - |" in first
    assert "| 2 | 1.10 ± 0.10 | 1.20, 1.00 | gradient_steps=2 | 2.0-2.0 |" in second
    assert "floor (reference)" in reference and "0.17" in reference
    assert [len(r.results) for r in result["rows"]] == [3, 2]


def test_overrides_that_differ():
    rows = [
        load_row_stub({"batch_size": 32, "policy_kwargs": {"net_arch": [256]}}),
        load_row_stub({"batch_size": 128, "policy_kwargs": {"net_arch": [256]}}),
        load_row_stub({"policy_kwargs": {"net_arch": [64]}}),
    ]
    assert differing_overrides(rows) == [
        "-",
        "batch_size=128",
        "batch_size=(default), policy_kwargs.net_arch=[64]",
    ]


def load_row_stub(overrides):
    return Row("x", Path("."), [{}], overrides)


def test_seeds_with_other_overrides_are_flagged(tmp_path):
    write_run(tmp_path, 0, 1.0, overrides={"gradient_steps": 2})
    write_run(tmp_path, 1, 1.0, overrides={"gradient_steps": 4})
    row = load_row("mixed", tmp_path)
    assert row.mixed_overrides
    assert "differ" in differing_overrides([row])[0]


def test_bad_input_is_refused(ablation, tmp_path, capsys):
    base, _ = ablation
    other = tmp_path / "other"
    write_run(other, 0, 1.0, label="DrQ PointNet")
    write_run(other / "more", 1, 1.0, label="DrQ PointPatch ST")  # two agents in one row
    cases = {
        f"a={tmp_path / 'missing'}": "no folder",
        f"a={other}": "different agents or budgets",
        "no-equals-sign": "expected NAME=VALUE",
    }
    (tmp_path / "empty").mkdir()
    cases[f"a={tmp_path / 'empty'}"] = "no finished run"
    for row, message in cases.items():
        with pytest.raises(SystemExit):
            main([row, "--metric", "eval_distance", "--out", str(tmp_path / "x.png")])
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([f"a={base}", "--metric", "eval_return", "--out", str(tmp_path / "x.png")])
    err = capsys.readouterr().err
    assert "no 'eval_return'" in err and "metrics: eval_distance, timesteps, wall_s" in err
    with pytest.raises(SystemExit):
        main([f"a={base}", "--reference", "floor=low", "--out", str(tmp_path / "x.png")])
    assert not (tmp_path / "x.png").exists()


def test_broken_done_file_names_its_path(tmp_path):
    write_run(tmp_path, 0, 1.0)
    done = tmp_path / "drq-pointnet" / "seed_0" / "done.json"
    done.write_text("{")
    with pytest.raises(ValueError, match=r"seed_0/done\.json is not valid JSON"):
        load_row("broken", tmp_path)


def test_duplicate_seed_is_refused(tmp_path):
    write_run(tmp_path / "a", 0, 1.0)
    write_run(tmp_path / "b", 0, 1.1)
    with pytest.raises(ValueError, match="seed appears twice"):
        load_row("dup", tmp_path)


def test_parse_assignment_splits_at_the_last_equals_sign():
    assert parse_assignment("lr=3e-3=runs/x") == ("lr=3e-3", "runs/x")
    with pytest.raises(ValueError):
        parse_assignment("=runs/x")


def test_env_kwargs_that_differ_are_overrides_too(tmp_path):
    write_run(tmp_path / "base", 0, 1.0, env_kwargs={"frame_stack": 3})
    write_run(tmp_path / "no_ground", 0, 2.0, env_kwargs={"frame_stack": 3, "ground_points": 0})
    rows = [load_row("as built", tmp_path / "base"), load_row("no ground", tmp_path / "no_ground")]
    assert differing_overrides(rows) == ["-", "env_kwargs.ground_points=0"]


def test_mean_of_the_last_evaluations(tmp_path, capsys):
    folder = tmp_path / "runs"
    for seed, returns in enumerate([[0.0, 100.0, 300.0, 200.0], [50.0, 0.0, 0.0, 400.0]]):
        write_run(folder, seed, 1.0)
        # 4 evaluations of 2 episodes each; the last 2 evaluations' means: (300+200)/2 and (0+400)/2
        results = np.array([[r, r] for r in returns])
        np.savez(folder / "drq-pointnet" / f"seed_{seed}" / "evaluations.npz", results=results)
    row = load_row("runs", folder)
    assert row.values("eval_return_last_2") == [250.0, 200.0]
    assert row.values("eval_return_last_1") == [200.0, 400.0]
    with pytest.raises(ValueError, match="holds 4 evaluations"):
        row.values("eval_return_last_5")
    main(["a=" + str(folder), "--metric", "eval_return_last_2", "--out", str(tmp_path / "last.png")])
    assert "225.00 ± 25.00" in capsys.readouterr().out
    (folder / "drq-pointnet" / "seed_1" / "evaluations.npz").unlink()
    with pytest.raises(FileNotFoundError, match=r"evaluations\.npz"):
        row.values("eval_return_last_2")


def test_where_every_config_holds_its_resolved_hyperparameters_those_are_compared(tmp_path):
    """A zoo default changed between two rows (same overrides, other resolved values), and one row's seeds
    reached the same values by ``--hp`` and by the zoo entry: what differs is what was resolved."""
    before = {"batch_size": 32, "policy_kwargs": {"net_arch": [256]}}
    after = {"batch_size": 32, "policy_kwargs": {"net_arch": [256], "self_predictive_coef": 1.0}}
    write_run(tmp_path / "before", 0, 1.0, hyperparams=before)
    write_run(
        tmp_path / "after", 0, 2.0, hyperparams=after, overrides={"policy_kwargs": after["policy_kwargs"]}
    )
    write_run(tmp_path / "after", 1, 2.0, hyperparams=after)  # the zoo entry's default, no override
    rows = [load_row("before", tmp_path / "before"), load_row("after", tmp_path / "after")]
    assert rows[1].mixed_overrides and not rows[1].mixed_hyperparams
    assert differing_overrides(rows) == ["-", "policy_kwargs.self_predictive_coef=1.0"]
    # a row whose config predates the stored hyperparameters: the overrides are compared, for every row
    write_run(tmp_path / "old", 0, 1.0)
    rows.append(load_row("old", tmp_path / "old"))
    assert rows[2].hyperparams is None
    cell = differing_overrides(rows)[1]
    assert "policy_kwargs.net_arch=[256]" in cell and cell.endswith("(the seeds' overrides differ)")
