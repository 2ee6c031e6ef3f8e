"""``benchmarks/offline_td_screen.py`` at a tiny budget: its data, its variants and its printed rows."""

import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.append(str(ROOT / "benchmarks"))  # appended: first, benchmarks/envs.py shadows tests/envs.py

import offline_td_screen  # noqa: E402

from sb3_pointcloud.drq import DrQ  # noqa: E402
from sb3_pointcloud.envs.dmc import make_dmc  # noqa: E402


@pytest.fixture(scope="module")
def state_run(tmp_path_factory):
    """A stand-in for a finished DrQ-state run of cartpole-swingup: an untrained state agent's model.zip."""
    folder = tmp_path_factory.mktemp("offline-td")
    run = folder / "cartpole-swingup-drq-state-3-frames" / "seed_0"
    run.mkdir(parents=True)
    DrQ("MlpPolicy", make_dmc("cartpole", "swingup", obs_mode="state"), seed=0).save(run / "model.zip")
    return folder


def test_the_data_pair_each_cloud_with_the_state_the_state_agent_saw(state_run):
    policies = offline_td_screen.behaviour_policies(
        offline_td_screen.state_run("cartpole-swingup", state_run, 1)
    )
    data, groups, point_space, state_space = offline_td_screen.collect("cartpole-swingup", policies, 2, 0.5)
    assert [key for key, _ in groups] == ["position", "velocity"]
    assert len(data["points"]) == 250 and set(data["episode"]) == {0, 1}  # 125 agent steps per episode
    assert data["points"].shape[1:] == point_space.shape and data["state"].shape[1:] == state_space.shape
    # the stacked state as the state env stacks it: the newest frame last, the next state one step on
    raw = data["raw"].shape[1]
    np.testing.assert_array_equal(data["state"][:, -raw:], data["raw"])
    np.testing.assert_array_equal(
        data["next_state"][:-1][data["episode"][:-1] == data["episode"][1:]][:, -raw:],
        data["raw"][1:][data["episode"][:-1] == data["episode"][1:]],
    )
    reference = make_dmc("cartpole", "swingup", obs_mode="state")
    first, _ = reference.reset(seed=0)
    np.testing.assert_allclose(data["state"][0], first, rtol=1e-6)  # the state env's own observation


def test_variants_by_name_or_overrides_and_a_clear_error_otherwise():
    variants = offline_td_screen.parse_variants("as-built;lr={policy_kwargs: {encoder_lr_scale: 0.1}}")
    assert variants == {"as-built": {}, "lr": {"policy_kwargs": {"encoder_lr_scale": 0.1}}}
    with pytest.raises(ValueError, match="Unknown variant"):
        offline_td_screen.parse_variants("as-built,no-such-fix")
    with pytest.raises(ValueError, match="YAML mapping"):
        offline_td_screen.parse_variants("lr=0.1")


def _screen(state_run, capsys, *args: str) -> list[str]:
    """The screen's printout on the cartpole stand-in: 2 episodes, 5 updates per variant."""
    common = [
        "--task",
        "cartpole-swingup",
        "--state-run",
        str(state_run),
        "--episodes",
        "2",
        "--updates",
        "5",
    ]
    offline_td_screen.main([*common, *args])
    return capsys.readouterr().out.splitlines()


@pytest.mark.slow
def test_the_screen_prints_a_row_per_variant_and_the_state_reference(state_run, capsys):
    lines = _screen(state_run, capsys, "--variants", "as-built,frozen")
    assert lines[0].startswith("cartpole-swingup: 250 transitions of 2 episodes"), lines
    rows = {line.split()[0]: line for line in lines[1:]}
    assert set(rows) == {"as-built", "frozen", "state"}, lines
    for row in rows.values():
        td = [float(v) for v in row.split("TD ")[1].split("end:")[0].split()]
        assert len(td) == 5 and all(np.isfinite(td)), row
    # more variants on the saved transitions
    assert list(state_run.glob("cartpole-swingup-screen-data-2-*.npz"))
    again = _screen(state_run, capsys, "--variants", "orthogonal", "--no-state-reference", "--reuse-data")
    assert again[0].startswith("cartpole-swingup: 250 transitions") and again[1].split()[0] == "orthogonal"
