"""The state predicted over a measured sensing delay (hybrid.state_prediction) and the hybrid
handing it to the WBC."""

import numpy as np
import pytest
from support import ConstantController as Constant

from wlm.hybrid.state_prediction import DelayedStatePredictor, StatePredictionConfig


@pytest.fixture(scope="module")
def driven_states():
    """States of two worlds the WBC drives and turns (0.5 m/s, 0.5 rad/s) for 1.5 s."""
    from wlm.hybrid.controllers import make_wbc
    from wlm.sim import SimConfig, make_world

    with make_world(SimConfig(n_envs=2, n_threads=1, seed=3)) as world:
        world.reset()
        wbc = make_wbc(2)
        wbc.reset(np.arange(2), world.state())
        cmd = np.tile(world.nominal_commands(), (2, 1))
        cmd[:, 0], cmd[:, 1] = 0.5, 0.5
        world.set_commands(cmd)
        states = []
        for _ in range(75):
            state = world.state()
            states.append(state)
            world.step(wbc.act(world.observe(), state, cmd))
        return states, world.mapping


def test_a_prediction_over_the_delay_lands_nearer_the_present_than_the_late_reading(
        driven_states):
    states, mapping = driven_states
    predictor = DelayedStatePredictor()
    for delay in (1, 2, 3):
        stale_err, pred_err = [], []
        for k in range(40, 75):
            old, now = states[k - delay], states[k]
            pred = predictor(old, np.full(2, delay))
            stale_err.append(np.abs(old.qpos - now.qpos).max())
            pred_err.append(np.abs(pred.qpos - now.qpos).max())
            # both conventions of the predicted state agree
            np.testing.assert_allclose(mapping.q_mj_to_pin(pred.qpos), pred.q, atol=1e-9)
            np.testing.assert_allclose(mapping.v_mj_to_pin(pred.qpos, pred.qvel), pred.v,
                                       atol=1e-9)
            np.testing.assert_allclose(pred.time, old.time + delay * 0.02)
        assert np.mean(pred_err) < 0.3 * np.mean(stale_err), (delay, np.mean(pred_err),
                                                             np.mean(stale_err))


def test_no_measured_delay_predicts_nothing(driven_states):
    states, _ = driven_states
    predictor = DelayedStatePredictor()
    s = states[10]
    assert predictor(s, np.array([0, -1])) is s  # none, and unknown
    mixed = predictor(s, np.array([2, -1]))
    np.testing.assert_array_equal(mixed.qpos[1], s.qpos[1])
    assert not np.allclose(mixed.qpos[0], s.qpos[0])
    capped = DelayedStatePredictor(StatePredictionConfig(max_delay_steps=2))
    np.testing.assert_allclose(capped(s, np.array([9, 9])).qpos, predictor(s, np.full(2, 2)).qpos)
    with pytest.raises(ValueError, match="max_delay_steps"):
        StatePredictionConfig(max_delay_steps=-1)


class FixedDelay:
    """An estimate that reads the given delays [control steps] every step."""

    def __init__(self, delay):
        self.delay = np.asarray(delay)

    def reset(self, env_ids):
        pass

    def update(self, obs, action):
        return self.delay


class Recording(Constant):
    def __init__(self, value):
        super().__init__(value)
        self.seen = []

    def act(self, obs, state, commands):
        self.seen.append(state)
        return super().act(obs, state, commands)


def test_the_hybrid_hands_the_wbc_the_predicted_state_under_a_measured_delay(driven_states):
    """Where the policy balances on a measured delay of two steps (world 0), the fallback (the
    arm's IK) reads the state two steps ahead; where the WBC balances (world 1, the same delay
    read but not yet confirmed), and with the prediction off, as measured."""
    from wlm.hybrid.competence import CompetenceConfig
    from wlm.hybrid.supervisor import Supervisor, SupervisorConfig
    from wlm.sim.layout import OBS_DIM
    from wlm.sim.state_probe import ProbeReadings

    states, _ = driven_states
    state = states[50]
    readings = ProbeReadings(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 6, 3)),
                             np.zeros((2, 2)), np.full(2, 0.1))
    expected = DelayedStatePredictor()(state, np.array([2, 0]))
    for predict in (StatePredictionConfig(), None):
        fallback = Recording(-4.0)
        cfg = SupervisorConfig(arm_guard=None, track_inactive_fallback=False,
                               competence=CompetenceConfig(predict_fallback_state=predict))
        sup = Supervisor(Constant(4.0), fallback, [], cfg, n_envs=2, probe=lambda s: readings)
        sup.reset(np.arange(2), state)
        sup.arbiter.estimator = FixedDelay([2, 2])
        sup.arbiter.policy_base[:] = [True, False]
        sup.arbiter.decided[:] = True
        sup.act(np.zeros((2, OBS_DIM)), state, np.zeros((2, 8)))
        seen = fallback.seen[-1]
        if predict is None:
            assert seen is state
        else:
            np.testing.assert_allclose(seen.q, expected.q)
            np.testing.assert_array_equal(seen.q[1], state.q[1])
