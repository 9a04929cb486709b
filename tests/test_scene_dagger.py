"""DAgger in the task scenes (learning.bc.SceneDaggerConfig, experiments.scene_dagger): the
learner's own task episodes, every step labelled by the WBC, joined to the aggregate from the
configured round on."""

import numpy as np
import pytest
import torch

from wlm.experiments.bc_cli import expert_factory
from wlm.experiments.scene_dagger import TaskSceneRollouts
from wlm.learning.action_scaling import ActionScaling
from wlm.learning.bc import (BCConfig, BehaviorCloning, DaggerConfig, RolloutConfig,
                             SceneDaggerConfig, Transitions, run_dagger)
from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.policy import default_checkpoint, model_from_checkpoint
from wlm.sim.layout import ACTION_DIM, OBS_DIM


@pytest.fixture(scope="module")
def shipped_clone():
    model, configs = model_from_checkpoint(default_checkpoint().with_name("bc.pt"))
    return model, ActionScaling.from_saved(configs.get("action"))


def test_the_learners_fan_episode_is_labelled_by_the_wbc_and_seeded_by_round(shipped_clone):
    model, scaling = shipped_clone
    rollouts = TaskSceneRollouts(SceneDaggerConfig(tasks=("fan",), episodes_per_task=1, seed=2000),
                                 expert_factory("wbc"), echo=lambda _: None)
    data, figures = rollouts(model, scaling, 0)
    assert 50 < len(data) <= 500 and data.obs.shape == (len(data), OBS_DIM)
    assert np.isfinite(data.actions).all() and figures["scenes/fan_success"] in (0.0, 1.0)
    # the labels are the expert's, not the learner's own actions on those states
    with torch.no_grad():
        own = scaling.to_physical(model.act_inference(torch.as_tensor(data.obs)).double().numpy(),
                                  data.obs)
    assert np.abs(own - data.actions).max() > 1e-2
    again, _ = rollouts(model, scaling, 0)
    np.testing.assert_allclose(again.obs, data.obs, atol=1e-5)  # a round's scenes are seeded
    other, _ = rollouts(model, scaling, 1)
    assert len(other) != len(data) or np.abs(other.obs - data.obs).max() > 1e-3


def test_scene_steps_join_the_aggregate_from_the_configured_round():
    from wlm.sim import SimConfig, make_world
    from wlm.wbc.batched import BatchedWbc

    torch.manual_seed(0)
    model = ActorCritic(OBS_DIM, ACTION_DIM, 3, NetworkConfig(actor_hidden=(32,),
                                                              critic_hidden=(8,)))
    bc = BehaviorCloning(model, BCConfig(batch_size=16))
    calls = []

    def scenes(m, scaling, i):
        calls.append(i)
        rng = np.random.default_rng(i)
        return (Transitions(rng.normal(size=(7, OBS_DIM)).astype(np.float32),
                            np.zeros((7, ACTION_DIM), np.float32), np.zeros(7, np.int64)),
                {"scenes/fan_success": 0.5})

    roll = RolloutConfig(n_envs=2, steps=5, episode_steps=5)
    cfg = DaggerConfig(rounds=3, epochs=1, rollout=roll,
                       scenes=SceneDaggerConfig(tasks=("fan",), from_round=1))
    with make_world(SimConfig(n_envs=2, n_threads=1, seed=0)) as world:
        seed_data = Transitions(np.zeros((4, OBS_DIM), np.float32),
                                np.zeros((4, ACTION_DIM), np.float32), np.zeros(4, np.int64))
        bc.fit_normalizer(seed_data.obs, seed_data.actions)
        with pytest.raises(ValueError, match="wlm bc"):
            run_dagger(bc, world, BatchedWbc(2), cfg, seed_data)
        agg, hist = run_dagger(bc, world, BatchedWbc(2), cfg, seed_data, scene_rollouts=scenes)
    assert calls == [1, 2]
    assert len(agg) == 4 + 3 * 10 + 2 * 7
    assert "scenes/steps" not in hist[0] and hist[1]["scenes/steps"] == 7
    assert hist[2]["scenes/fan_success"] == 0.5


def test_scene_dagger_config_refuses_what_cannot_run():
    assert not SceneDaggerConfig().enabled
    with pytest.raises(ValueError, match="twice"):
        SceneDaggerConfig(tasks=("fan", "fan"))
    with pytest.raises(ValueError, match="episodes_per_task"):
        SceneDaggerConfig(tasks=("fan",), episodes_per_task=0)
    with pytest.raises(ValueError, match="no_such_task"):
        TaskSceneRollouts(SceneDaggerConfig(tasks=("no_such_task",)), expert_factory("wbc"))
    cfg = DaggerConfig.from_dict({"scenes": {"tasks": ["door", "fan"], "from_round": 2}})
    assert cfg.scenes.tasks == ("door", "fan") and not cfg.scenes.active(1)
    assert cfg.scenes.active(2)
