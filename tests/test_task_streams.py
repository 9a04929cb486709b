"""Task-command streams (sim.rollout.TaskStreams, experiments.task_commands): harvested from
seeded WBC task episodes, reproducible, played by the cloning/DAgger rollouts and the training
env in the share asked, off by default; cloning on them lowers the arm error on task states."""

import dataclasses
from contextlib import closing

import numpy as np
import pytest
import torch

from wlm.experiments.task_commands import ensure, harvest, main, matches, save
from wlm.learning.bc import BCConfig, BehaviorCloning, RolloutConfig, collect
from wlm.learning.config import ConfigError
from wlm.learning.env import EnvConfig, LocoManipEnv
from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.sim import SimConfig, make_world
from wlm.sim.layout import (ACTION_DIM, CMD_DIM, CMD_GRIPPER_POS, CMD_GRIPPER_ROTVEC, OBS_DIM,
                            OBS_SLICES)
from wlm.sim.rollout import (CommandSchedule, CommandStreams, StreamLibraryError, StreamPlayer,
                             TargetGenerator, TaskStreams, stream_player)
from wlm.wbc.batched import BatchedWbc

CMD_OBS = slice(OBS_SLICES["cmd_vx"].start, OBS_SLICES["cmd_gripper_rotvec_yaw"].stop)
JUMP = dict(catch_up_speed=None, catch_up_rate=None)  # the stream's own values from step 0


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """One door and one fan episode of seed 0, saved."""
    streams = harvest(("door", "fan"), episodes=1, seed=0)
    return streams, save(streams, tmp_path_factory.mktemp("streams") / "tc.npz")


def synthetic(lengths=(50, 80, 120), tasks=("a", "b", "b"), seed=0, dt=0.02):
    rng = np.random.default_rng(seed)
    n = sum(lengths)
    cmd = np.zeros((n, CMD_DIM), np.float32)
    cmd[:, 0] = rng.uniform(-0.3, 0.3, n)
    cmd[:, 1] = rng.uniform(-0.4, 0.4, n)
    cmd[:, CMD_GRIPPER_POS] = rng.uniform([0.2, -0.1, 0.1], [0.5, 0.1, 0.35], (n, 3))
    cmd[:, CMD_GRIPPER_ROTVEC] = rng.uniform(-1, 1, (n, 3))
    starts = np.concatenate([[0], np.cumsum(lengths)])
    return CommandStreams(cmd, rng.uniform(0, 1, n).astype(np.float32), starts,
                          np.array(tasks), dt, {})


def test_harvested_streams_are_seeded_reproducible_and_saved_whole(library, tmp_path):
    streams, path = library
    again = harvest(("door", "fan"), episodes=1, seed=0)
    # a process's first WBC episode differs from later ones by ~1e-10 (the controller's state
    # is otherwise the same): equal to far below any command's resolution
    np.testing.assert_allclose(streams.commands, again.commands, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(streams.gripper, again.gripper)
    other = harvest(("fan",), episodes=1, seed=1)
    assert not np.array_equal(other.stream(0)[0][:50], streams.stream(1)[0][:50])
    assert streams.task.tolist() == ["door", "fan"] and streams.meta["outcomes"] == ["success"] * 2
    # the operator's phases are in them: the reach out, the fingers closed, backing up
    door, grip = streams.stream(0)
    assert door[:, CMD_GRIPPER_POS][:, 0].max() > 0.38 and grip.min() == 0.0 and grip.max() == 1.0
    assert door[:, 0].min() < -0.05
    loaded = CommandStreams.load(path)
    assert loaded.commands.dtype == np.float32
    np.testing.assert_array_equal(loaded.commands, streams.commands)
    assert loaded.meta == streams.meta and loaded.control_dt == pytest.approx(0.02)
    assert not list(path.parent.glob(".*.tmp"))


def test_bad_libraries_and_configs_are_refused_in_one_line(tmp_path, library):
    with pytest.raises(StreamLibraryError, match="no task-command library at .*python -m"):
        CommandStreams.load(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(StreamLibraryError, match="not a task-command library"):
        CommandStreams.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "half.npz", commands=np.zeros((3, 8)))
    with pytest.raises(StreamLibraryError, match="lacks control_dt"):
        CommandStreams.load(tmp_path / "half.npz")
    for bad in ({"share": 1.5}, {"catch_up_rate": 0.0}, {"episodes_per_task": 0},
                {"path": "x.h5"}):
        with pytest.raises(ConfigError, match="TaskStreams"):
            RolloutConfig.from_dict({"task_streams": bad})
    _, path = library
    with make_world(SimConfig(n_envs=2, n_threads=1)) as world:
        with pytest.raises(StreamLibraryError, match="no streams of baton; it has door, fan"):
            stream_player(TaskStreams(str(path), 0.5, ("baton",)), world,
                          np.random.default_rng(0), 100)
    with pytest.raises(StreamLibraryError, match="0.01 s steps"):
        StreamPlayer(TaskStreams(share=1.0), synthetic(dt=0.01), np.zeros(8), 2, 0.02, 10,
                     np.random.default_rng(0))
    # a library made otherwise than the config asks is not taken for it
    with pytest.raises(StreamLibraryError, match="seed 0 .the config: 1000"):
        ensure(TaskStreams(str(path), share=0.5))


def test_the_mix_respects_its_share_and_draws_tasks_evenly_and_reproducibly():
    lib = synthetic()
    counts = []
    for seed in (0, 0, 1):
        player = StreamPlayer(TaskStreams(share=0.3), lib, np.zeros(8), 4000, 0.02, 40,
                              np.random.default_rng(seed))
        player.start(np.zeros((4000, 8)), np.arange(4000))
        counts.append((player.playing.copy(), player.stream.copy(), player.offset.copy()))
        assert abs(player.playing.mean() - 0.3) < 0.03
        task = lib.task[player.stream[player.playing]]
        assert abs((task == "a").mean() - 0.5) < 0.05  # tasks equally likely, not by length
        room = lib.lengths[player.stream] - 40
        assert (player.offset[player.playing] <= room[player.playing]).all()
    for a, b in zip(counts[0], counts[1]):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(counts[0][0], counts[2][0])
    assert stream_player(TaskStreams(share=0.0), None, None, 10) is None  # off: nothing at all


def test_a_stream_entered_midway_is_caught_up_at_the_bounded_rates_then_followed():
    lib = synthetic(lengths=(300,), tasks=("a",))
    nominal = np.array([0, 0, 0.25, 0.0, 0.15, 0.0, 2.5, 0.0])
    cfg = TaskStreams(share=1.0, catch_up_speed=0.5, catch_up_rate=2.0)
    rng = np.random.default_rng(0)
    targets = TargetGenerator((0.25, 0, 0.15), (0.1, 0.1, 0.1), 0.002, 1, rng)
    player = StreamPlayer(cfg, lib, nominal, 1, 0.02, 10, rng)
    sched = CommandSchedule(targets, None, lambda ids: (np.zeros(len(ids)), np.zeros(len(ids))),
                            streams=player)
    cmd = np.tile(nominal, (1, 1))
    sched.start(cmd, np.arange(1))
    prev = nominal[CMD_GRIPPER_POS]
    followed = 0
    for k in range(300):
        sched.advance(cmd, np.array([k]))
        row = player.rows(np.arange(1), np.array([k]))[0]
        assert cmd[0, 0] == lib.commands[row, 0]  # speeds play at once
        # a step of 1 cm at most (the start and the first step each take one)
        assert np.linalg.norm(cmd[0, CMD_GRIPPER_POS] - prev) <= (1 + (k == 0)) * 0.01 + 1e-9
        prev = cmd[0, CMD_GRIPPER_POS].copy()
        followed += np.allclose(cmd[0, 2:], lib.commands[row, 2:], atol=1e-6)
    assert followed > 0  # random goals each step (faster than any operator) are hit at times
    jump = StreamPlayer(dataclasses.replace(cfg, **JUMP), lib, nominal, 1, 0.02, 10, rng)
    cmd = np.tile(nominal, (1, 1))
    jump.start(cmd, np.arange(1))
    np.testing.assert_allclose(cmd[0], lib.commands[jump.rows(np.arange(1), np.zeros(1, int))[0]])


def test_the_env_observes_the_stream_commands_and_its_gripper_opening(library):
    streams, path = library
    cfg = EnvConfig(n_envs=4, n_threads=1, task_streams=TaskStreams(str(path), 1.0, **JUMP))
    with closing(LocoManipEnv(cfg)) as env:
        obs, _ = env.reset(seed=3)
        player = env._streams
        w = np.arange(4)
        assert player.playing.all()
        np.testing.assert_array_equal(obs[:, CMD_OBS], streams.commands[player.rows(w, 0)])
        assert (env.world.gripper_opening == streams.gripper[player.rows(w, 0)]).all()
        for _ in range(5):
            obs, *_ = env.step(np.zeros((4, ACTION_DIM), np.float32))
            # the observation after a step shows the commands that step flew under
            rows = player.rows(w, env.episode_step - 1)
            np.testing.assert_array_equal(obs[:, CMD_OBS], streams.commands[rows])
        state = env.state_dict()  # a checkpoint carries what each world plays
        after = [env.step(np.zeros((4, ACTION_DIM), np.float32))[0] for _ in range(3)]
        first = (player.stream.copy(), player.offset.copy())
        player.offset[:] += 7
        env.load_state_dict(state)
        again = [env.step(np.zeros((4, ACTION_DIM), np.float32))[0] for _ in range(3)]
        assert all(np.array_equal(a[:, CMD_OBS], b[:, CMD_OBS]) for a, b in zip(after, again))
        env.reset(seed=3)
        np.testing.assert_array_equal(player.stream, first[0])
        np.testing.assert_array_equal(player.offset, first[1])


class ZeroExpert:
    def reset(self, ids, state):
        pass

    def act(self, obs, state, commands):
        return np.zeros((len(obs), ACTION_DIM))


def test_rollouts_label_stream_commands_and_are_unchanged_without_them(library):
    streams, path = library
    base = RolloutConfig(n_envs=3, steps=4, episode_steps=50, seed=2)
    runs = []
    for ts in (None, TaskStreams(str(path), 0.0), TaskStreams(str(path), 1.0, **JUMP)):
        with make_world(SimConfig(n_envs=3, n_threads=1, seed=5)) as world:
            runs.append(collect(world, ZeroExpert(), dataclasses.replace(base, task_streams=ts))[0])
    np.testing.assert_array_equal(runs[0].obs, runs[1].obs)  # share 0: exactly as before
    cmd = runs[2].obs[:, CMD_OBS].reshape(4, 3, CMD_DIM)
    assert not np.array_equal(runs[0].obs[:, CMD_OBS], runs[2].obs[:, CMD_OBS])
    # each world's commands are consecutive rows of one stream
    for i in range(3):
        hits = np.flatnonzero((streams.commands == cmd[0, i]).all(axis=1))
        assert any(np.array_equal(cmd[:, i], streams.commands[h:h + 4]) for h in hits)


def test_cloning_on_task_streams_lowers_the_arm_error_on_task_states(library):
    """Same data budget and training, with half of it from task-stream episodes or none: on
    held-out task-stream states (other worlds and draws) the clone's arm-target error falls."""
    _, path = library
    torch.manual_seed(0)
    torch.set_num_threads(1)

    def fly(n, share, seed):
        ts = TaskStreams(str(path), share) if share else None
        cfg = RolloutConfig(n_envs=n, steps=120, episode_steps=120, seed=seed,
                            target_box_scale=1.3, task_streams=ts)
        with make_world(SimConfig(n_envs=n, n_threads=1, seed=seed)) as world:
            return collect(world, BatchedWbc(n), cfg)[0]

    paper = fly(16, 0.0, 0)
    mixed = fly(8, 0.0, 1).concat(fly(8, 1.0, 1))
    task_states = fly(8, 1.0, 7)
    errors = []
    for data in (paper, mixed):
        torch.manual_seed(0)
        net = NetworkConfig(actor_hidden=(128, 64), critic_hidden=(16,), init_std=0.1)
        bc = BehaviorCloning(ActorCritic(OBS_DIM, ACTION_DIM, 3, net),
                             BCConfig(epochs=20, batch_size=256, learning_rate=2e-3))
        bc.fit_normalizer(paper.obs, paper.actions)  # the same statistics for both
        bc.train(data, 20)
        errors.append(bc.evaluate(task_states)["heldout_arm_rmse_rad"])
    assert len(paper) == len(mixed)
    assert errors[1] < 0.8 * errors[0], errors


def test_the_library_is_built_when_missing_and_by_the_module_entry(tmp_path, capsys):
    out = tmp_path / "lib.npz"
    assert main(["-o", str(out), "--episodes", "1", "--tasks", "fan", "--seed", "2"]) == 0
    built = CommandStreams.load(out)
    assert built.task.tolist() == ["fan"] and built.meta["seed"] == 2
    cfg = TaskStreams(str(tmp_path / "auto.npz"), 0.5, ("fan",), episodes_per_task=1, seed=2)
    ensure(cfg, echo=lambda s: None)
    auto = CommandStreams.load(cfg.path)
    np.testing.assert_array_equal(auto.commands, built.commands)
    assert matches(auto, cfg) is None
    ensure(TaskStreams(str(tmp_path / "never.npz"), 0.0))  # off: nothing built
    assert not (tmp_path / "never.npz").exists()
    with pytest.raises(SystemExit):
        main(["-o", str(tmp_path / "x.h5")])
