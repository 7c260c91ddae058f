"""The conditional sampling planner on a synthetic joint: a yielder that reacts to the ego's plan."""

import numpy as np
import pytest

from ipcc_sim.envs.view import EgoState, PlannerView
from policies.plans import EgoPlans
from policies.sampling import SamplingConfig, SamplingPlanner

F, DT, N = 30, 0.1, 2
T = DT * np.arange(1, F + 1)  # (F,) [s]
V_YIELDER = 8.0  # [m/s] the yielder's speed now


def _ego_x(acc):
    return 10.0 * T + 0.5 * acc * T**2


def _yielder_y(acc):
    return -30.0 + V_YIELDER * T + 0.5 * acc * T**2


def _obs(probs=(0.5, 0.5), rho=-0.6):
    """Two modes over [ego; yielder]: A 'ego goes first' (ego +1 m/s2, yielder -3 m/s2) and
    B 'yielder goes first' (ego -3 m/s2, yielder +0.5 m/s2); within each mode the ego's x and the
    yielder's y are correlated with ``rho`` (more ego progress, less yielder progress)."""
    M = 2
    ego = np.zeros((M, F, 2))
    ego[0, :, 0], ego[1, :, 0] = _ego_x(1.0), _ego_x(-3.0)
    nb = np.zeros((M, N, F, 2))
    nb[:, 0, :, 0] = 30.0
    nb[0, 0, :, 1], nb[1, 0, :, 1] = _yielder_y(-3.0), _yielder_y(0.5)
    s = 0.3 + 1.0 * T  # (F,) [m] every coordinate's std
    cov = np.broadcast_to(np.eye(2 * N), (M, F, 2 * N, 2 * N)).copy()
    cov[:, :, :2, :2] = (s**2)[:, None, None] * np.eye(2)
    ego_cov = np.broadcast_to((s**2)[:, None, None] * np.eye(2), (M, F, 2, 2)).copy()
    cross = np.zeros((M, F, 2, 2 * N))
    cross[:, :, 0, 1] = rho * s**2  # ego x vs yielder y
    neighbours = np.zeros((N, 8))
    neighbours[0] = [30.0, -30.0, np.pi / 2, V_YIELDER, 0.0, V_YIELDER, 4.5, 1.9]
    return {
        "neighbours": neighbours.astype(np.float32),
        "neighbour_mask": np.array([1, 0], np.int8),
        "pred_means": nb.astype(np.float32),
        "pred_yaw": np.full((M, N, F), np.pi / 2, np.float32),
        "pred_cov": cov.astype(np.float32),
        "pred_probs": np.asarray(probs, np.float32),
        "pred_ego_means": ego.astype(np.float32),
        "pred_ego_cov": ego_cov.astype(np.float32),
        "pred_ego_cross": cross.astype(np.float32),
    }


def _view():
    ego = EgoState(np.zeros(2), 0.0, 10.0, np.array([10.0, 0.0]), 4.5, 1.9, 0.0)
    return PlannerView(DT, 10.0, ego, lambda: (None, None), np.array([7]), lambda code, length: None)


def _plans(ego_accs):
    pos = np.zeros((len(ego_accs), F, 2))
    for c, a in enumerate(ego_accs):
        pos[c, :, 0] = _ego_x(a)
    C = len(ego_accs)
    a = np.asarray(ego_accs, float)
    return EgoPlans(a, a, np.repeat(a[:, None], F, 1), np.zeros(C, int), pos, np.zeros((C, F)), pos[:, -1, 0])


def _yielder_speed(planner, obs, plans):
    """Posterior-weighted mean speed of the yielder over the last second of each plan's conditional
    samples [m/s], and the mode posteriors (C, M)."""
    samples, _, post, _, _ = planner.conditional_futures(obs, _view(), plans)
    y = samples[:, :, :, 0, :, 1]  # (C, K, M, F)
    speed = (y[..., -1] - y[..., -11]) / 1.0  # (C, K, M) over the last second
    return (speed.mean(1) * post).sum(1), post


def _planner(source="joint", K=2000, **cfg):
    pl = SamplingPlanner(
        SamplingConfig(source=source, condition=True, num_samples=K, lane_changes=False, **cfg)
    )
    pl.reset(_view(), 0)
    return pl


def test_conditioned_yielder_slows_when_the_ego_goes_first_and_not_when_it_waits():
    speed, post = _yielder_speed(_planner(), _obs(), _plans([1.0, -3.0]))
    go, wait = speed
    assert post[0, 0] > 0.95 and post[1, 1] > 0.95  # each plan picks out its mode
    assert go < V_YIELDER - 2.0  # the yielder brakes for an ego that goes first ...
    assert wait >= V_YIELDER  # ... and keeps going when the ego waits


def test_within_a_mode_only_the_joint_moves_the_yielder():
    # one mode: the plan runs 1.5 m/s2 ahead of the mode's ego mean; only the cross-covariance
    # can tell the yielder to slow further, the marginal version keeps the mode mean.
    obs = _obs(probs=(1.0, 0.0))
    plans = _plans([2.5])
    joint, _ = _yielder_speed(_planner("joint"), obs, plans)
    marg, _ = _yielder_speed(_planner("marginal"), obs, plans)
    mode_mean = V_YIELDER - 3.0 * (T[-1] - 0.5)  # the mode's own mean speed over the last second
    assert marg == pytest.approx(mode_mean, abs=0.15)
    assert joint < marg - 0.3


def test_conditional_risk_skips_only_negligible_modes():
    from policies.sampling import MODE_FLOOR

    obs = _obs(probs=(0.5, 0.5))
    obs["pred_means"][:, 0, :, 1] += 25.0  # the yielder enters the conflict zone at the ego's time
    plans = _plans([1.0, -3.0, 0.0])
    full = _planner(K=64, evidence_steps=None)  # every step as evidence: posteriors sharp enough to skip
    samples, yaw, post, mask, sizes = full.conditional_futures(obs, _view(), plans)
    want = full.risk(plans, samples, yaw, post, mask, sizes, _view())
    got = _planner(K=64, evidence_steps=None).conditional_risk(obs, _view(), plans)  # same seed: same draws
    assert want.max() > 0.05  # some plan meets the yielder
    np.testing.assert_allclose(got, want, atol=2 * MODE_FLOOR)
    assert (post < MODE_FLOOR).any()  # and some pairs were skipped


def test_conditional_risk_equals_scoring_the_conditioned_samples_when_no_mode_is_skipped(monkeypatch):
    import policies.sampling

    monkeypatch.setattr(policies.sampling, "MODE_FLOOR", 0.0)
    obs = _obs(probs=(0.3, 0.7))
    obs["pred_means"][:, 0, :, 1] += 25.0  # the yielder enters the conflict zone at the ego's time
    plans = _plans([1.0, -3.0, 0.0, 2.0])
    full = _planner(K=32)
    samples, yaw, post, mask, sizes = full.conditional_futures(obs, _view(), plans)
    want = full.risk(plans, samples, yaw, post, mask, sizes, _view())
    got = _planner(K=32).conditional_risk(obs, _view(), plans)  # same seed: same draws
    assert 0.05 < want.max() and want.min() < want.max()  # plans differ in risk
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def test_cross_scale_shrinks_how_far_the_plan_moves_the_yielder():
    obs, plans = _obs(probs=(1.0, 0.0)), _plans([2.5])
    speeds = {}
    for lam in (0.0, 0.5, 1.0):
        pl = SamplingPlanner(
            SamplingConfig(condition=True, num_samples=2000, lane_changes=False, cross_scale=lam)
        )
        pl.reset(_view(), 0)
        speeds[lam], _ = _yielder_speed(pl, obs, plans)
    marg, _ = _yielder_speed(_planner("marginal"), obs, plans)
    assert speeds[0.0] == pytest.approx(marg, abs=1e-9)  # no cross-covariance: the mode mean
    assert speeds[1.0] < speeds[0.5] - 0.1 < speeds[0.0] - 0.2


def test_planner_overrides_reach_the_config_and_unknown_fields_are_refused():
    from ipcc_sim.errors import UserError
    from policies import make_planner

    pl = make_planner("sampling-conditional", {"cross_scale": 0.25, "accelerations": [-2.0, 0.0]})
    assert pl.config.cross_scale == 0.25 and pl.config.accelerations == (-2.0, 0.0) and pl.config.condition
    assert make_planner("oracle", {"cross_scale": 0.25}).config.num_samples == 1
    with pytest.raises(UserError, match="unknown field.*cross_scal"):
        make_planner("sampling-conditional", {"cross_scal": 0.5})
    with pytest.raises(UserError, match=r"cross_scale must be in \[0, 1\]"):
        make_planner("sampling-conditional", {"cross_scale": 2.0})


def _straight_path(length=120.0):
    from ipcc_sim.envs.lanes import LanePath

    x = np.arange(0.0, length + 1e-9, 1.0)
    return LanePath(np.stack([x, np.zeros_like(x)], -1), np.zeros_like(x), x.copy(), 0.0)


def test_leaders_are_the_neighbours_ahead_along_a_lane_the_ego_may_drive():
    from policies.leaders import leader_mask

    pos = np.array([[20.0, 0.5], [-15.0, 0.0], [20.0, 4.0], [30.0, 0.0], [300.0, 0.0]])
    heading = np.array([0.0, 0.0, 0.0, np.pi / 2, 0.0])  # ahead, behind, next lane, crossing, far
    np.testing.assert_array_equal(leader_mask(pos, heading, [_straight_path()]), [1, 0, 0, 0, 0])
    assert not leader_mask(pos, heading, []).any()  # no lanes known: nobody is a leader


def _leader_obs(rho=0.8):
    """One mode over [ego; a leader 20 m ahead in the ego's lane] whose x correlates with the
    ego's x by ``rho`` (the follower's reaction that logged data carries)."""
    M = 1
    s = 0.3 + 1.0 * T
    nb = np.zeros((M, N, F, 2))
    nb[0, 0, :, 0] = 20.0 + 10.0 * T
    ego = np.zeros((M, F, 2))
    ego[0, :, 0] = _ego_x(0.0)
    cov = np.broadcast_to(np.eye(2 * N), (M, F, 2 * N, 2 * N)).copy()
    cov[:, :, :2, :2] = (s**2)[:, None, None] * np.eye(2)
    cross = np.zeros((M, F, 2, 2 * N))
    cross[:, :, 0, 0] = rho * s**2  # ego x vs leader x
    neighbours = np.zeros((N, 8))
    neighbours[0] = [20.0, 0.0, 0.0, 10.0, 10.0, 0.0, 4.5, 1.9]
    return {
        "neighbours": neighbours.astype(np.float32),
        "neighbour_mask": np.array([1, 0], np.int8),
        "pred_means": nb.astype(np.float32),
        "pred_yaw": np.zeros((M, N, F), np.float32),
        "pred_cov": cov.astype(np.float32),
        "pred_probs": np.ones(M, np.float32),
        "pred_ego_means": ego.astype(np.float32),
        "pred_ego_cov": np.broadcast_to((s**2)[:, None, None] * np.eye(2), (M, F, 2, 2)).astype(np.float32),
        "pred_ego_cross": cross.astype(np.float32),
    }


def test_an_accelerating_plan_does_not_push_the_leader_away_unless_leaders_are_conditioned():
    from dataclasses import replace

    obs = _leader_obs()
    plans = replace(_plans([2.0]), paths=(_straight_path(),))
    prior_end = 20.0 + 10.0 * T[-1]
    ends = {}
    for cond in (False, True):
        samples, _, _, _, _ = _planner(condition_leaders=cond).conditional_futures(obs, _view(), plans)
        ends[cond] = samples[0, :, 0, 0, -1, 0].mean()  # the leader's mean x at the horizon
    assert ends[False] == pytest.approx(prior_end, abs=0.1)  # do(plan): the leader drives on as predicted
    assert ends[True] > prior_end + 2.0  # conditioning: "the ego speeds up, so the leader must have"
    # without lanes in the plans nobody is a leader: the old behaviour
    samples, _, _, _, _ = _planner().conditional_futures(obs, _view(), _plans([2.0]))
    assert samples[0, :, 0, 0, -1, 0].mean() == pytest.approx(ends[True], abs=1e-9)
