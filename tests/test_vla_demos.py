"""`tarc-vla demos` (tarc_vla.base.demos): input errors, randomised starts, and the recorded LeRobotDataset."""

import argparse
import json

import numpy as np
import pytest

from tarc_vla.base.demos import add_demos_parser, run_demos


def _parse(argv):
    parser = argparse.ArgumentParser(prog="tarc-vla")
    add_demos_parser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["demos", *argv])


@pytest.mark.parametrize("argv", [["--task", "abc", "--out", "d"], ["--episodes", "-1", "--out", "d"],
                                  ["--random-starts", "x", "--out", "d"], ["--task", "57"]])  # last: no --out
def test_parser_rejects_malformed_options(argv, capsys):
    with pytest.raises(SystemExit):
        _parse(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("tarc-vla demos: error:")


@pytest.mark.parametrize("extra, message", [
    (["--suite", "libero_999"], "unknown LIBERO suite 'libero_999'"),
    (["--task", "90"], "task id 90 is not in libero_90"),
    (["--episodes", "51"], "--episodes 51 exceeds the 50 official init states"),
    (["--task", "0"], "scripted expert handles"),  # "close the top drawer": not a pick-and-place goal
    (["--episodes", "0"], "nothing to roll out"),
])
def test_bad_values_end_with_one_line(tmp_path, extra, message):
    args = _parse(["--out", str(tmp_path / "ds"), *extra])
    with pytest.raises(SystemExit) as exc:
        run_demos(args)
    text = str(exc.value)
    assert message in text and "\n" not in text
    assert not (tmp_path / "ds").exists()  # nothing written


def test_existing_out_folder_is_refused(tmp_path):
    (tmp_path / "ds").mkdir()
    with pytest.raises(SystemExit, match="already exists"):
        run_demos(_parse(["--out", str(tmp_path / "ds"), "--episodes", "1"]))


# ---------------------------------------------------------------- real LIBERO
@pytest.mark.slow
def test_random_starts_are_seeded_valid_and_solved(task57_privileged):
    from tarc_vla.base.demos import _free_joint_qpos, random_start, rollout_expert

    a = random_start(task57_privileged, np.random.default_rng(3))
    b = random_start(task57_privileged, np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)  # same seed, same start
    nq = task57_privileged.raw.sim.model.nq
    assert np.all(a[1 + nq:] == 0.0)  # at rest
    # the cheese lies off its position in every official init state by more than 5 mm
    sl = _free_joint_qpos(task57_privileged.raw, task57_privileged.spec.object_name)
    def xy(state):  # flattened MuJoCo state = (time, qpos, qvel)
        return state[1 + sl.start:1 + sl.start + 2]

    assert min(np.linalg.norm(xy(s) - xy(a)) for s in task57_privileged.task.init_states) > 0.005
    r = rollout_expert(task57_privileged, a, max_steps=400, source="random")
    assert r.success


@pytest.mark.slow
def test_demos_write_a_dataset_lerobot_reads_back_state_identical(tmp_path, task57_privileged):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from tarc_vla.base.demos import IMAGE_KEYS, rollout_expert

    out = tmp_path / "demos57"
    assert run_demos(_parse(["--task", "57", "--episodes", "2", "--out", str(out), "--no-progress"])) == 0
    summary = json.loads((out / "demos_summary.json").read_text())
    (t,) = summary["tasks"]
    assert t["success_rate"] == 1.0 and t["recorded"] == 2 and t["dropped_replays"] == []
    assert t["replay_max_state_diff"] == 0.0  # rendered replay == privileged rollout, every step
    assert summary["episodes"] == 2 and summary["frames"] == t["length_success"]["mean"] * 2

    ds = LeRobotDataset("local/tarc_libero_demos", root=out)
    assert ds.num_episodes == 2
    for key in IMAGE_KEYS:
        assert tuple(ds.features[key]["shape"]) == (256, 256, 3) and ds.features[key]["dtype"] == "video"
    assert tuple(ds.features["observation.state"]["shape"]) == (8,)
    assert tuple(ds.features["action"]["shape"]) == (7,)

    # each episode holds exactly the expert's actions from init states 0 and 1, up to the success step
    episodes = ds.hf_dataset.with_format("numpy")
    for ep, init in enumerate((0, 1)):
        r = rollout_expert(task57_privileged, task57_privileged.task.init_states[init], max_steps=400)
        rows = np.flatnonzero(np.asarray(episodes["episode_index"]) == ep)
        assert len(rows) == r.length
        np.testing.assert_array_equal(np.stack(episodes["action"][rows[0]:rows[-1] + 1]), r.actions)
        # first frame's 8-D state = the privileged env's observation after reset (before action 0)
        task57_privileged.reset(task57_privileged.task.init_states[init])
        item = ds[int(rows[0])]
        state = item["observation.state"].numpy()
        np.testing.assert_array_equal(state[:3], task57_privileged.obs["robot0_eef_pos"].astype(np.float32))
        np.testing.assert_array_equal(state[6:], task57_privileged.obs["robot0_gripper_qpos"].astype(np.float32))
        assert item["task"] == "pick up the cream cheese and put it in the tray"
        img = item[IMAGE_KEYS[0]]
        assert img.shape == (3, 256, 256) and 0.0 <= float(img.min()) and float(img.max()) <= 1.0
        assert float(img.std()) > 0.05  # a rendered scene, not a blank frame


@pytest.mark.slow
def test_rollouts_only_measures_the_expert_without_a_dataset(tmp_path):
    out = tmp_path / "measure"
    argv = ["--task", "57", "--episodes", "1", "--random-starts", "1", "--seed", "5", "--out", str(out),
            "--rollouts-only", "--no-progress"]
    assert run_demos(_parse(argv)) == 0
    summary = json.loads((out / "demos_summary.json").read_text())
    (t,) = summary["tasks"]
    assert summary["dataset"] is None and not (out / "meta").exists()
    assert t["by_source"] == {"init_state": {"attempted": 1, "succeeded": 1, "success_rate": 1.0},
                              "random": {"attempted": 1, "succeeded": 1, "success_rate": 1.0}}
    assert 80 <= t["length_success"]["min"] <= t["length_success"]["max"] <= 200
