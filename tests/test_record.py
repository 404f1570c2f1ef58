"""`record`: a policy's successes as a robomimic/MimicGen HDF5 file, verified, atomic and resumable (real robosuite, short)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from roboscribe_mcp.errors import NothingRecorded, RayNotInstalled, RecordingExists, RecordingWriteFailed, ResumeMismatch
from roboscribe_mcp.models.eval import PolicySource
from roboscribe_mcp.sim.record import RecordOptions, partial_path, record, subtask_signals
from roboscribe_mcp.sim.requests import build_request
from roboscribe_mcp.sim.worker.recording import ActionNoise, RecordSpec
from roboscribe_mcp.models.eval import PhaseSpan
from tests.conftest import policy_code

LIFT = PolicySource(code=policy_code("lift_basic.py"), filename="lift_basic.py")
SPEC = RecordSpec(cameras=("agentview",), size=32, depth=True)


def _lift(tmp: Path, name: str = "demos.hdf5", demos: int = 2, **kw) -> tuple[Path, object]:
    out = tmp / name
    on_progress = kw.pop("on_progress", None)
    options = RecordOptions(out=out, demos=demos, workers=kw.pop("workers", 1), spec=kw.pop("spec", SPEC), **kw)
    return out, record(LIFT, build_request("Lift", horizon=150, episodes=1), options, on_progress)


@pytest.fixture(scope="module")
def lift_file(tmp_path_factory) -> Path:
    out, summary = _lift(tmp_path_factory.mktemp("rec"), valid_fraction=0.5)
    assert (summary.kept, summary.tried) == (2, 2)
    return out


@pytest.mark.slow
def test_a_recording_has_the_keys_dtypes_and_shapes_robomimic_sequence_dataset_reads(lift_file):
    with h5py.File(lift_file) as f:
        data = f["data"]
        args = json.loads(data.attrs["env_args"])
        assert (args["env_name"], args["type"]) == ("Lift", 1)
        assert args["env_kwargs"]["camera_names"] == ["agentview"] and "env_name" not in args["env_kwargs"]
        demos = sorted(data)
        assert demos == ["demo_0", "demo_1"]
        assert data.attrs["total"] == sum(data[d].attrs["num_samples"] for d in demos)
        assert sorted(f["mask"]) == ["train", "valid"]
        assert sorted(f["mask/train"][:].tolist() + f["mask/valid"][:].tolist()) == [b"demo_0", b"demo_1"]
        for name in demos:
            demo = data[name]
            n = demo.attrs["num_samples"]
            assert demo.attrs["model_file"].startswith("<mujoco")
            assert demo["actions"].shape == (n, 7) and demo["actions"].dtype == np.float64
            assert np.abs(demo["actions"][:]).max() <= 1.0
            assert demo["states"].shape[0] == n and demo["rewards"].shape == (n,) and demo["dones"].shape == (n,)
            assert demo["dones"][-1] == 1
            assert demo["obs/agentview_image"].shape == (n, 32, 32, 3) and demo["obs/agentview_image"].dtype == np.uint8
            assert demo["obs/agentview_depth"].shape == (n, 32, 32, 1)
            assert demo["obs/robot0_eef_pos"].shape == (n, 3) and "object" in demo["obs"]
            assert sorted(demo["obs"]) == sorted(demo["next_obs"])
            assert np.array_equal(demo["obs/robot0_eef_pos"][1:], demo["next_obs/robot0_eef_pos"][:-1])
            assert demo["obs/robot0_eef_pos"].chunks is not None and demo["obs/robot0_eef_pos"].compression == "gzip"
            info = demo["datagen_info"]
            assert info["eef_pose"].shape == (n, 4, 4) and info["object_poses/cube"].shape == (n, 4, 4)
            assert info["target_pose"].shape == (n, 4, 4) and info["gripper_action"].shape == (n, 1)
            assert sorted(info["subtask_term_signals"]) == ["descend", "grasp", "reach"]
            phases = json.loads(demo.attrs["phases"])
            assert [p[0] for p in phases] == ["reach", "descend", "grasp", "lift"]
            grasp_end = phases[2][2]
            assert info["subtask_term_signals/grasp"][grasp_end - 1] == 0 and info["subtask_term_signals/grasp"][grasp_end] == 1
            assert demo.attrs["replay_max_state_error"] <= 1e-6 and demo.attrs["success"]
        assert [data[d].attrs["seed"] for d in demos] == [0, 1]


@pytest.mark.slow
def test_replaying_saved_states_reproduces_the_saved_observations(lift_file):
    import robosuite

    with h5py.File(lift_file) as f:
        args = json.loads(f["data"].attrs["env_args"])
        demo = f["data/demo_1"]
        states, eef, cube = demo["states"][:], demo["obs/robot0_eef_pos"][:], demo["obs/cube_pos"][:]
        images = demo["obs/agentview_image"][:]
    env = robosuite.make(args["env_name"], **args["env_kwargs"])
    env.reset()
    for t in (0, len(states) // 2, len(states) - 1):
        env.sim.set_state_from_flattened(states[t])
        env.sim.forward()
        obs = env._get_observations(force_update=True)
        assert np.allclose(obs["robot0_eef_pos"], eef[t], atol=1e-9)
        assert np.allclose(obs["cube_pos"], cube[t], atol=1e-9)
        # Stored upright, as robomimic expects: robosuite's own frame flipped in height.
        assert np.abs(obs["agentview_image"][::-1].astype(int) - images[t]).mean() < 1.0
    env.close()


@pytest.mark.slow
def test_an_interrupted_recording_leaves_no_file_under_the_target_and_resumes_to_the_right_count(tmp_path):
    def stop_after_first(progress) -> None:
        if progress.kept == 1:
            raise KeyboardInterrupt

    spec = RecordSpec(noise=ActionNoise("uniform", 0.02))
    with pytest.raises(KeyboardInterrupt):
        _lift(tmp_path, demos=2, spec=spec, on_progress=stop_after_first)
    out = tmp_path / "demos.hdf5"
    assert not out.exists() and partial_path(out).exists()
    with pytest.raises(RecordingExists, match="an interrupted recording into it exists at .*partial-demos.hdf5"):
        _lift(tmp_path, demos=2, spec=spec)
    _, summary = _lift(tmp_path, demos=2, spec=spec, resume=True)
    assert (summary.kept, summary.total_demos) == (1, 2)
    assert out.exists() and not partial_path(out).exists()
    with h5py.File(out) as f:
        assert [f[f"data/demo_{i}"].attrs["seed"] for i in range(2)] == [0, 1]
        assert json.loads(f["data/demo_0"].attrs["action_noise"])["kind"] == "uniform"


@pytest.mark.slow
def test_resume_refuses_a_file_recorded_in_another_env(lift_file, tmp_path):
    copy = tmp_path / "demos.hdf5"
    shutil.copyfile(lift_file, copy)
    options = RecordOptions(out=copy, demos=3, workers=1, resume=True)
    with pytest.raises(ResumeMismatch, match=f"cannot resume {copy}: it holds Lift demos and this recording is of Stack"):
        record(LIFT, build_request("Stack", horizon=20, episodes=1), options)
    with h5py.File(copy) as f:
        assert len(f["data"]) == 2
    assert not partial_path(copy).exists()


@pytest.mark.slow
def test_a_policy_that_fails_every_episode_stops_at_the_attempt_cap_and_writes_nothing(tmp_path):
    idle = PolicySource(code=policy_code("idle.py"), filename="idle.py")
    out = tmp_path / "idle.hdf5"
    options = RecordOptions(out=out, demos=2, max_attempts=3, workers=1)
    with pytest.raises(NothingRecorded) as caught:
        record(idle, build_request("Lift", horizon=20, episodes=1), options)
    message = caught.value.describe("cli")
    assert message.startswith("no demo recorded: all 3 attempts (the cap) failed, so no file was written. Why: ")
    assert "(seeds 0, 1, 2)" in message and message.endswith("Run `roboscribe-mcp test POLICY.py --env ENV` to see why its episodes fail.")
    assert not out.exists() and not partial_path(out).exists()


def test_subtask_signals_turn_on_where_the_named_phase_begins_or_by_default_where_each_phase_ends():
    spans = [PhaseSpan(name="reach", start=0, end=5), PhaseSpan(name="grasp", start=5, end=8),
             PhaseSpan(name="lift", start=8, end=10)]
    default = subtask_signals(spans, 10, None)
    assert sorted(default) == ["grasp", "reach"]
    assert default["reach"].tolist() == [0] * 5 + [1] * 5
    named = subtask_signals(spans, 10, [("grasp", "lift"), ("place", "release")])
    assert named["grasp"].tolist() == [0] * 8 + [1] * 2
    assert named["place"].tolist() == [0] * 10


def test_the_cli_refuses_to_overwrite_an_existing_file_without_resume(tmp_path):
    from typer.testing import CliRunner

    from roboscribe_mcp.cli import app

    out = tmp_path / "demos.hdf5"
    out.write_bytes(b"not a recording")
    policy = Path(__file__).parent / "policies" / "lift_basic.py"
    result = CliRunner().invoke(app, ["record", str(policy), "--env", "Lift", "-n", "2", "-o", str(out)])
    assert result.exit_code == 2
    assert f"the output file exists at {out}. Pass --resume to continue it, or choose another output file (or delete it)." in \
        " ".join(result.output.split())
    assert out.read_bytes() == b"not a recording"


@pytest.mark.slow
def test_a_disk_too_full_for_the_next_demo_leaves_no_file_under_the_target_and_says_so(tmp_path, monkeypatch):
    import shutil as real_shutil

    from roboscribe_mcp.sim import record as record_module

    out = tmp_path / "demos.hdf5"
    usage = real_shutil.disk_usage(tmp_path)

    def fill_the_disk(progress) -> None:
        # After the first demo the disk reports 1 MB free: less than the next demo's images need.
        full = type(usage)(usage.total, usage.total - 1_000_000, 1_000_000)
        monkeypatch.setattr(record_module.shutil, "disk_usage", lambda path: full)

    with pytest.raises(RecordingWriteFailed) as caught:
        _lift(tmp_path, demos=3, spec=RecordSpec(cameras=("agentview",), size=96), on_progress=fill_the_disk)
    message = caught.value.describe("cli")
    assert message.startswith(f"could not write {partial_path(out)} ([Errno 28] 1.0 MB free, and the next demo needs up to ")
    assert f"{out} was not written or changed" in message and message.endswith("pass --resume (or delete the partial file).")
    assert not out.exists()
    monkeypatch.undo()
    with h5py.File(partial_path(out)) as f:
        assert sorted(f["data"]) == ["demo_0"] and f["data/demo_0"].attrs["num_samples"] > 0


@pytest.mark.slow
def test_resume_appends_to_a_finished_file_from_the_seed_after_its_last(lift_file, tmp_path):
    copy = tmp_path / "demos.hdf5"
    shutil.copyfile(lift_file, copy)
    _, summary = _lift(tmp_path, demos=3, resume=True)
    assert (summary.kept, summary.total_demos, summary.tried) == (1, 3, 1)
    with h5py.File(copy) as f:
        assert [f[f"data/demo_{i}"].attrs["seed"] for i in range(3)] == [0, 1, 2]
        assert f["data"].attrs["total"] == sum(f[f"data/demo_{i}"].attrs["num_samples"] for i in range(3))
        assert len(f["mask/train"]) + len(f["mask/valid"]) == 3
    assert not partial_path(copy).exists()


@pytest.mark.slow
def test_with_keep_failures_a_failing_policy_still_gives_demos_marked_unsuccessful(tmp_path):
    idle = PolicySource(code=policy_code("idle.py"), filename="idle.py")
    out = tmp_path / "idle.hdf5"
    options = RecordOptions(out=out, demos=2, workers=1, spec=RecordSpec(keep_failures=True))
    summary = record(idle, build_request("Lift", horizon=20, episodes=1), options)
    assert (summary.kept, summary.tried) == (2, 2)
    with h5py.File(out) as f:
        assert [bool(f[f"data/demo_{i}"].attrs["success"]) for i in range(2)] == [False, False]
        assert f["data/demo_0/actions"].shape == (20, 7)


@pytest.mark.slow
def test_a_ray_recording_merges_its_shards_into_the_demos_a_local_recording_keeps(lift_file, tmp_path):
    out, summary = _lift(tmp_path, demos=2, workers=2, ray="local")
    assert (summary.kept, summary.tried) == (2, 2)
    _, resumed = _lift(tmp_path, demos=3, workers=2, ray="local", resume=True)
    assert (resumed.kept, resumed.total_demos) == (1, 3)
    with h5py.File(out) as f, h5py.File(lift_file) as local:
        data = f["data"]
        assert sorted(data) == ["demo_0", "demo_1", "demo_2"]
        assert [int(data[d].attrs["seed"]) for d in sorted(data)] == [0, 1, 2]
        assert data.attrs["env_args"] == local["data"].attrs["env_args"]
        for name in ("demo_0", "demo_1"):
            assert np.array_equal(data[name]["actions"][:], local["data"][name]["actions"][:])
            assert np.array_equal(data[name]["states"][:], local["data"][name]["states"][:])
            assert data[name].attrs["phases"] == local["data"][name].attrs["phases"]
            assert sorted(data[name]["obs"]) == sorted(local["data"][name]["obs"])
        assert data.attrs["total"] == sum(data[d].attrs["num_samples"] for d in data)
        assert sorted(f["mask/train"][:].tolist() + f["mask/valid"][:].tolist()) == [b"demo_0", b"demo_1", b"demo_2"]
        assert len(f["mask/valid"]) == 1
    assert not partial_path(out).exists() and [p.name for p in tmp_path.iterdir()] == ["demos.hdf5"]


def test_ray_without_the_package_says_how_to_install_it(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # what an environment without ray gives: ImportError
    with pytest.raises(RayNotInstalled) as caught:
        _lift(tmp_path, ray="local")
    assert caught.value.describe("cli") == ("--ray needs the ray package, an optional extra of roboscribe-mcp: "
                                            "pip install 'roboscribe-mcp[ray]'")
    assert list(tmp_path.iterdir()) == []


def _sim_pose(env, body: str) -> np.ndarray:
    i = env.sim.model.body_name2id(body)
    pose = np.eye(4)
    pose[:3, :3] = env.sim.data.body_xmat[i].reshape(3, 3)
    pose[:3, 3] = env.sim.data.body_xpos[i]
    return pose


@pytest.mark.slow
@pytest.mark.parametrize(("env_name", "bodies"), [("Door", {"Door": "Door_main", "door": "Door_door"}),
                                                  ("Lift", {"cube": "cube_main"})])
def test_object_poses_are_the_scene_objects_root_body_poses_as_4x4_matrices(tmp_path, env_name, bodies):
    import robosuite

    idle = PolicySource(code=policy_code("idle.py"), filename="idle.py")
    out = tmp_path / "demos.hdf5"
    record(idle, build_request(env_name, horizon=25, episodes=1),
           RecordOptions(out=out, demos=1, workers=1, spec=RecordSpec(keep_failures=True)))
    with h5py.File(out) as f:
        args = json.loads(f["data"].attrs["env_args"])
        demo = f["data/demo_0"]
        states, model_file = demo["states"][:], demo.attrs["model_file"]
        poses = {name: demo[f"datagen_info/object_poses/{name}"][:] for name in demo["datagen_info/object_poses"]}
    assert sorted(poses) == sorted(bodies) and all(p.shape == (len(states), 4, 4) for p in poses.values())
    env = robosuite.make(args["env_name"], **args["env_kwargs"])
    env.reset()
    # As robomimic restores a demo: its model (Door's frame is placed in the model, not in the state), then states.
    env.reset_from_xml_string(model_file)
    for t in (0, len(states) - 1):
        env.sim.set_state_from_flattened(states[t])
        env.sim.forward()
        for name, body in bodies.items():
            # The model file's XML keeps about 6 significant digits of the frame's placement.
            assert np.allclose(poses[name][t], _sim_pose(env, body), atol=1e-5), (name, t)
    env.close()


def _demos(path: Path) -> tuple[dict, list[dict]]:
    """The file's data attributes and each demo's arrays and attributes, in demo order."""

    def arrays(group) -> dict:
        return {k: arrays(v) if isinstance(v, h5py.Group) else v[:] for k, v in group.items()}

    with h5py.File(path) as f:
        data = f["data"]
        names = sorted(data, key=lambda n: int(n.split("_")[1]))
        return dict(data.attrs), [{**arrays(data[n]), "attrs": dict(data[n].attrs)} for n in names]


def _assert_same_arrays(single: dict, replayed: dict, skip: tuple[str, ...] = ()) -> None:
    for key in ("states", "actions", "rewards", "dones"):
        if key in replayed:
            assert np.allclose(single[key], replayed[key], atol=1e-6, rtol=0), key
    for part in ("obs", "next_obs"):
        keys = sorted(k for k in replayed[part] if k not in skip)
        assert sorted(single[part]) == keys
        for key in keys:
            assert np.allclose(single[part][key], replayed[part][key], atol=1e-6, rtol=0), (part, key)
    info, other = single["datagen_info"], replayed["datagen_info"]
    for key in ("eef_pose", "target_pose", "gripper_action"):
        assert np.allclose(info[key], other[key], atol=1e-6, rtol=0), key
    assert sorted(info["object_poses"]) == sorted(other["object_poses"])
    for name, poses in other["object_poses"].items():
        assert np.allclose(info["object_poses"][name], poses, atol=1e-6, rtol=0), name


@pytest.mark.slow
def test_a_single_pass_lift_demo_equals_the_replayed_one_and_the_policy_acted_as_in_any_episode(lift_file, tmp_path):
    # lift_file has cameras: its episodes collected nothing and its arrays come from the replay.
    out, summary = _lift(tmp_path, spec=RecordSpec())
    assert (summary.kept, summary.tried) == (2, 2)
    attrs, single = _demos(out)
    _, replayed = _demos(lift_file)
    assert attrs["verify"] == "every demo replayed from its initial state, its states compared (max abs <= 1e-06)"
    for one, other in zip(single, replayed):
        # The extra sim.forward of the single pass left the trajectory bit-identical, and the policy saw what it sees in test.
        assert one["attrs"]["verified"] and one["attrs"]["replay_max_state_error"] == 0.0
        assert np.array_equal(one["actions"], other["actions"]) and np.array_equal(one["states"], other["states"])
        assert one["attrs"]["phases"] == other["attrs"]["phases"]
        _assert_same_arrays(one, other, skip=("agentview_image", "agentview_depth"))


@pytest.mark.slow
def test_a_single_pass_door_demo_with_scene_facts_equals_a_replay_of_it_and_verify_none_marks_it_unverified(tmp_path):
    import importlib.util

    from roboscribe_mcp.sim import scene
    from roboscribe_mcp.sim.policy_files import load_policy_file
    from roboscribe_mcp.sim.registry import get_card
    from roboscribe_mcp.sim.worker import recording, robot_signals
    from roboscribe_mcp.sim.worker.envs import make_env

    path = Path(__file__).parent.parent / "resources" / "policies" / "door.py"
    module_spec = importlib.util.spec_from_file_location("door_policy", path)
    module = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(module)
    request = build_request("Door", horizon=40, episodes=1)
    out = tmp_path / "door.hdf5"
    record(load_policy_file(path), request,
           RecordOptions(out=out, demos=2, workers=1, spec=RecordSpec(keep_failures=True, verify="none")))
    attrs, single = _demos(out)
    assert attrs["verify"] == "not verified: no demo was replayed"
    assert [d["attrs"]["verified"] for d in single] == [False, False]
    assert all("replay_max_state_error" not in d["attrs"] for d in single)
    assert "door_hinge_pos" in single[0]["obs"] and sorted(single[0]["datagen_info"]["object_poses"]) == ["Door", "door"]
    env = make_env(request.config)
    facts = scene.resolve_extra_obs("Door", module.EXTRA_OBS)
    traced = [(o.name, o.pos_key) for o in get_card("Door").trace_objects]
    gripper_idx = robot_signals.build_tables(env).gripper_action_idx
    for demo in single:
        replayed = recording.replay(env, int(demo["attrs"]["seed"]), demo["states"][0], demo["actions"], demo["states"],
                                    facts, RecordSpec(), traced, gripper_idx)
        assert replayed["max_state_error"] == 0.0
        _assert_same_arrays(demo, replayed)
    env.close()


def test_the_cli_refuses_a_verify_mode_it_does_not_know(tmp_path):
    from typer.testing import CliRunner

    from roboscribe_mcp.cli import app

    policy = Path(__file__).parent / "policies" / "lift_basic.py"
    result = CliRunner().invoke(app, ["record", str(policy), "--env", "Lift", "-o", str(tmp_path / "d.hdf5"), "--verify", "some"])
    assert result.exit_code == 2
    assert "--verify is all or none; got 'some'" in " ".join(result.output.split())
    assert list(tmp_path.iterdir()) == []
