"""Closed-loop runner: metric definitions, worker-count independence, the CLI."""

import json

import numpy as np
import pytest

from ipcc_sim.cli import main
from ipcc_sim.closed_loop import episode_metrics, mean_ci, run_sweep
from ipcc_sim.closed_loop.metrics import EPISODE_METRICS, RAW_METRICS
from ipcc_sim.closed_loop.runner import run_episode as _real_run_episode
from ipcc_sim.closed_loop.score import SCORE_METRICS, episode_score
from ipcc_sim.envs.fault import classify_collision


def test_jerk_and_ttc_metrics_closed_form():
    log = {
        "acc": [0.0, 1.0, 1.0, 0.0],
        "dt": 0.1,
        "crashed": False,
        "progress_m": 12.0,
        "route_completion": 1.0,
        "ttc": [5.0, 2.5, 3.0],
        "pred_latency": [0.001, 0.003],
        "plan_latency": [0.01],
        "npc_crashed": {4},
    }
    m = episode_metrics(log)
    assert m["rms_jerk"] == pytest.approx(np.sqrt(200 / 3))  # jerk 10, 0, -10 m/s3
    assert m["max_abs_jerk"] == pytest.approx(10.0)
    assert m["min_ttc_s"] == 2.5 and m["success"] == 1.0 and m["collision"] == 0.0
    assert m["prediction_latency_ms"] == pytest.approx(2.0) and m["npc_collisions"] == 1.0
    assert set(m) == set(RAW_METRICS) and set(EPISODE_METRICS) == set(RAW_METRICS) | set(SCORE_METRICS)


def _score_log(T=50, **over):
    """A clean episode: 10 m/s along the route, no acceleration, nothing ahead."""
    log = {
        "dt": 0.1,
        "acc": np.zeros(T),
        "speed": np.full(T, 10.0),
        "heading": np.zeros(T),
        "route_s": 1.0 * np.arange(T),
        "ttc_front": np.full(T, 5.0),
        "drivable_violation_m": np.zeros(T),
        "speed_limit": [None] * T,
        "collision_events": [],
        "reference_progress_m": 49.0,
    }
    log.update(over)
    return log


def test_closed_loop_score_closed_form():
    assert episode_score(_score_log())["score"] == pytest.approx(1.0)
    braking = _score_log(acc=np.r_[np.zeros(25), np.full(25, -5.0)])  # below -4.05 m/s2: not comfortable
    s = episode_score(braking)
    assert s["comfortable"] == 0.0 and s["score"] == pytest.approx(14 / 16)
    close = episode_score(_score_log(ttc_front=np.r_[np.full(49, 5.0), 0.5]))
    assert close["ttc_within_bound"] == 0.0 and close["score"] == pytest.approx(11 / 16)
    half = episode_score(_score_log(reference_progress_m=98.0))  # half the reference progress
    assert half["ego_progress"] == pytest.approx(0.5) and half["score"] == pytest.approx((11 + 2.5) / 16)
    assert episode_score(_score_log(reference_progress_m=1000.0))["score"] == 0.0  # EP < 0.2: not progressing
    fast = episode_score(_score_log(speed_limit=[8.0] * 50))  # 2 m/s over for the whole episode
    assert fast["speed_limit_compliance"] == pytest.approx(1 - 2.0 * 5.0 / (2.23 * 4.9))
    off = episode_score(_score_log(drivable_violation_m=np.r_[np.zeros(49), 0.5]))
    assert off["drivable_area_compliance"] == 0.0 and off["score"] == 0.0


def test_only_at_fault_collisions_zero_the_score():
    rear = {"track_id": 3, "type": "active_rear", "at_fault": False}
    front = {"track_id": 3, "type": "active_front", "at_fault": True}
    assert episode_score(_score_log(collision_events=[rear]))["score"] == pytest.approx(1.0)
    s = episode_score(_score_log(collision_events=[front]))
    assert s["score"] == 0.0 and s["at_fault_collision"] == 1.0


def test_collision_classes_follow_nuplan():
    ego, h, L = np.zeros(2), 0.0, 4.5
    assert classify_collision(ego, h, 0.0, L, np.array([5.0, 0.0]), 3.0, True) == ("stopped_ego", False)
    assert classify_collision(ego, h, 5.0, L, np.array([5.0, 0.0]), 0.0, True) == ("stopped_track", True)
    assert classify_collision(ego, h, 5.0, L, np.array([4.0, 0.5]), 3.0, True) == ("active_front", True)
    assert classify_collision(ego, h, 5.0, L, np.array([-4.0, 0.0]), 8.0, True) == ("active_rear", False)
    assert classify_collision(ego, h, 5.0, L, np.array([1.0, 2.0]), 8.0, True) == ("active_lateral", False)
    assert classify_collision(ego, h, 5.0, L, np.array([1.0, 2.0]), 8.0, False) == ("active_lateral", True)
    # the frame turns with the ego: heading +90 deg, other at +y is ahead
    assert classify_collision(ego, np.pi / 2, 5.0, L, np.array([0.0, 4.0]), 3.0, True)[0] == "active_front"


def test_binary_metrics_get_a_wilson_interval():
    ci = mean_ci([0] * 45 + [1] * 5)
    assert ci["mean"] == 0.1 and 0.03 < ci["lo"] < 0.05 and 0.2 < ci["hi"] < 0.23
    zero = mean_ci([0] * 10)
    assert zero["lo"] == 0.0 and zero["hi"] > 0.2  # no collisions in 10 is not "rate 0 ± 0"


def test_sweep_results_do_not_depend_on_worker_count():
    kw = dict(families=["follow"], planners=["idm"], seeds=[0, 1], episodes=1, max_steps=15)
    one = run_sweep(workers=1, **kw)
    two = run_sweep(workers=2, **kw)
    strip = lambda r: [{k: v for k, v in e.items()} for e in r["episodes"]]  # noqa: E731
    for a, b in zip(strip(one), strip(two)):
        lat = ("prediction_latency_ms", "planner_latency_ms")
        assert {k: v for k, v in a["metrics"].items() if k not in lat} == {
            k: v for k, v in b["metrics"].items() if k not in lat
        }
    assert one["episodes"][0]["env_seed"] != one["episodes"][1]["env_seed"]


def _metrics_without_latency(result: dict) -> list[dict]:
    lat = ("prediction_latency_ms", "planner_latency_ms")
    return [{k: v for k, v in e["metrics"].items() if k not in lat} for e in result["episodes"]]


def test_ray_backend_matches_local(ray_local):
    kw = dict(families=["follow"], planners=["idm"], seeds=[0, 1], episodes=1, max_steps=15)
    local = run_sweep(workers=1, **kw)
    remote = run_sweep(backend="ray", workers=2, **kw)
    assert _metrics_without_latency(remote) == _metrics_without_latency(local)
    assert [e["env_seed"] for e in remote["episodes"]] == [e["env_seed"] for e in local["episodes"]]


def test_cli_writes_results_and_a_gif(tmp_path):
    out, gif = tmp_path / "results.json", tmp_path / "ep.gif"
    rc = main(["closed-loop", "--scenario", "merge", "--policy", "idm", "--episodes", "2", "--seed", "3",
               "--out", str(out), "--video", str(gif), "--max-steps", "12"])  # fmt: skip
    assert rc == 0
    res = json.loads(out.read_text())
    row = res["summary"]["merge/idm"]
    assert row["collision"]["n"] == 2 and row["steps"]["mean"] == 12.0
    assert len(res["episodes"]) == 2
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 13


def test_cli_interaction_preset_reaches_the_npc_drivers(tmp_path):
    runs = {}
    for preset in ("none", "contested"):
        out = tmp_path / f"{preset}.json"
        rc = main(["closed-loop", "--scenario", "intersection", "--policy", "idm", "--episodes", "1",
                   "--seed", "2", "--max-steps", "40", "--interaction", preset,
                   "--out", str(out)])  # fmt: skip
        assert rc == 0
        runs[preset] = json.loads(out.read_text())
        assert runs[preset]["config"]["interaction"] == preset
    # the same env seed under another preset is another episode (placement, gaps, noise)
    a, b = (runs[p]["episodes"][0] for p in ("none", "contested"))
    assert a["env_seed"] == b["env_seed"]
    assert a["metrics"]["progress_m"] != b["metrics"]["progress_m"]


def test_cli_rejects_unknown_scenario_and_policy(tmp_path, capsys):
    assert main(["closed-loop", "--scenario", "roundabout", "--policy", "idm", "--episodes", "1",
                 "--out", str(tmp_path / "r.json")]) == 2  # fmt: skip
    assert "roundabout" in capsys.readouterr().err
    assert main(["closed-loop", "--scenario", "merge", "--policy", "mpc", "--episodes", "1",
                 "--out", str(tmp_path / "r.json")]) == 2  # fmt: skip
    assert main(["closed-loop", "--scenario", "merge", "--policy", "idm", "--episodes", "1",
                 "--out", str(tmp_path / "r.json"), "--video", "x.avi"]) == 2  # fmt: skip


def test_mcnemar_exact_p_values():
    from ipcc_sim.closed_loop import mcnemar_p

    assert mcnemar_p(0, 0) == 1.0
    assert mcnemar_p(0, 5) == pytest.approx(2 / 32)  # 5 discordant, all one way
    assert mcnemar_p(3, 3) == 1.0
    assert mcnemar_p(1, 9) == pytest.approx(2 * 11 / 1024)


def test_planners_are_compared_episode_by_episode():
    from ipcc_sim.closed_loop import paired_planner_differences

    def rec(planner, seed, ep, crash, prog):
        m = {"collision": crash, "progress_m": prog, "route_completion": 1.0, "rms_jerk": 0.0}
        return {"family": "merge", "planner": planner, "seed": seed, "episode": ep, "metrics": m}

    records = [rec("a", 0, e, float(e < 4), 10.0) for e in range(10)]
    records += [rec("b", 0, e, float(e < 1), 12.0) for e in range(10)]
    records += [rec("b", 1, 0, 1.0, 0.0)]  # unmatched: a never ran seed 1
    out = paired_planner_differences(records, resamples=200)
    row = out["merge/a vs b"]
    assert row["n"] == 10
    assert row["collisions"] == {"only_a": 3, "only_b": 0, "both": 1, "mcnemar_p": pytest.approx(0.25)}
    assert row["collision"]["diff"] == pytest.approx(-0.3) and row["progress_m"]["diff"] == pytest.approx(2.0)


def test_mp4_video_round_trips_frame_count_and_size(tmp_path):
    av = pytest.importorskip("av", reason="MP4 needs the video extra (pip install 'ipcc-sim[video]')")
    from ipcc_sim.closed_loop import write_video

    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (45, 61, 3), dtype=np.uint8) for _ in range(7)]  # odd sides
    path = write_video(frames, tmp_path / "ep.mp4", fps=10)
    with av.open(str(path)) as c:
        decoded = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert len(decoded) == 7 and decoded[0].shape == (46, 62, 3)
    assert not list(tmp_path.glob(".*tmp"))


def test_report_tabulates_results_files_and_refuses_other_json(tmp_path, capsys):
    res = run_sweep(families=["follow"], planners=["idm", "sampling-cv"], seeds=[0], episodes=1, max_steps=10)
    (tmp_path / "r.json").write_text(json.dumps(res))
    assert main(["closed-loop-report", str(tmp_path / "r.json"), "--out", str(tmp_path / "t.md")]) == 0
    table = (tmp_path / "t.md").read_text()
    assert "| follow/idm | none | 1 |" in table and "| follow/sampling-cv | none | 1 |" in table
    assert "| follow/idm vs sampling-cv | none | 1 |" in table
    (tmp_path / "bad.json").write_text("{}")
    assert main(["closed-loop-report", str(tmp_path / "bad.json")]) == 2
    assert "bad.json: missing field 'summary'" in capsys.readouterr().err


def test_report_restricts_every_file_to_the_first_episodes(tmp_path, capsys):
    res = run_sweep(families=["follow"], planners=["idm", "sampling-cv"], seeds=[0], episodes=2, max_steps=10)
    (tmp_path / "r.json").write_text(json.dumps(res))
    assert main(["closed-loop-report", str(tmp_path / "r.json")]) == 0
    assert "| follow/idm | none | 2 |" in capsys.readouterr().out
    assert main(["closed-loop-report", str(tmp_path / "r.json"), "--episodes", "1"]) == 0
    table = capsys.readouterr().out
    assert "| follow/idm | none | 1 |" in table and "| follow/idm vs sampling-cv | none | 1 |" in table
    assert main(["closed-loop-report", str(tmp_path / "r.json"), "--episodes", "0"]) == 2
    assert "--episodes must be >= 1" in capsys.readouterr().err


class _Killed(Exception):
    """Raised by the patched episode runner to stop a sweep part-way, like a kill."""


def _count_episodes(monkeypatch, fail_at: int | None = None) -> list:
    """Wrap the runner's run_episode: returns the list of specs it ran; raises at call ``fail_at``."""
    from ipcc_sim.closed_loop import runner

    ran = []

    def counted(spec):
        if fail_at is not None and len(ran) == fail_at:
            raise _Killed  # the sweep killed mid-run
        ran.append(spec)
        return _real_run_episode(spec)

    monkeypatch.setattr(runner, "run_episode", counted)
    return ran


def test_sweep_resumes_from_its_results_file_and_equals_an_uninterrupted_run(tmp_path, monkeypatch):
    from ipcc_sim.closed_loop import results

    monkeypatch.setattr(results, "SAVE_EVERY_S", 0.0)  # save after every episode
    kw = dict(families=["follow"], planners=["idm"], seeds=[0], max_steps=10)
    out = tmp_path / "r.json"
    ran = _count_episodes(monkeypatch, fail_at=2)
    with pytest.raises(_Killed):
        run_sweep(episodes=3, out=out, **kw)
    partial = json.loads(out.read_text())
    assert len(ran) == 2 and [e["episode"] for e in partial["episodes"]] == [0, 1]
    assert partial["complete"] is False and "paired" not in partial
    ran = _count_episodes(monkeypatch)
    resumed = run_sweep(episodes=4, out=out, **kw)  # finishes the sweep and extends it
    assert [s.episode for s in ran] == [2, 3]
    whole = run_sweep(episodes=4, **kw)
    assert _metrics_without_latency(resumed) == _metrics_without_latency(whole)
    assert json.loads(out.read_text())["complete"] is True


def test_sweep_refuses_a_results_file_of_other_run_settings_and_leaves_it_alone(tmp_path):
    from ipcc_sim.errors import UserError

    out = tmp_path / "r.json"
    run_sweep(families=["follow"], planners=["idm"], seeds=[0], episodes=1, max_steps=10, out=out)
    before = out.read_bytes()
    with pytest.raises(UserError, match="max_steps=10, this run has max_steps=12"):
        run_sweep(families=["follow"], planners=["idm"], seeds=[0], episodes=1, max_steps=12, out=out)
    other = tmp_path / "other.json"
    other.write_text('{"a": 1}')
    with pytest.raises(UserError, match="not a closed-loop results file"):
        run_sweep(families=["follow"], planners=["idm"], seeds=[0], episodes=1, max_steps=10, out=other)
    assert out.read_bytes() == before and other.read_text() == '{"a": 1}'


def test_results_record_the_simulator_version_and_refuse_another_versions_file(tmp_path, monkeypatch):
    from ipcc_sim.closed_loop import runner
    from ipcc_sim.errors import UserError
    from ipcc_sim.generation.dataset import SIMULATOR_VERSION

    kw = dict(families=["follow"], planners=["idm"], seeds=[0], episodes=1, max_steps=5)
    out = tmp_path / "r.json"
    run_sweep(out=out, **kw)
    res = json.loads(out.read_text())
    assert res["config"]["simulator_version"] == SIMULATOR_VERSION
    before = out.read_bytes()
    monkeypatch.setattr(runner, "SIMULATOR_VERSION", SIMULATOR_VERSION + 1)
    want = f"simulator_version={SIMULATOR_VERSION}, this run has simulator_version={SIMULATOR_VERSION + 1}"
    with pytest.raises(UserError, match=want):
        run_sweep(out=out, **kw)
    assert out.read_bytes() == before
    # a file from before the version was recorded (the v3 study) is refused too, saying so
    del res["config"]["simulator_version"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(res))
    with pytest.raises(UserError, match=r"simulator_version=None \(not recorded"):
        run_sweep(out=old, **kw)


def test_results_record_the_planners_version_and_refuse_another_versions_file(tmp_path, monkeypatch):
    import policies
    from ipcc_sim.errors import UserError

    kw = dict(families=["follow"], planners=["idm"], seeds=[0], episodes=1, max_steps=5)
    out = tmp_path / "r.json"
    run_sweep(out=out, **kw)
    res = json.loads(out.read_text())
    assert res["config"]["planners_version"] == policies.PLANNERS_VERSION
    monkeypatch.setattr(policies, "PLANNERS_VERSION", policies.PLANNERS_VERSION + 1)
    with pytest.raises(UserError, match=f"planners_version={policies.PLANNERS_VERSION - 1}, this run"):
        run_sweep(out=out, **kw)
    # a file from before planners had a version was written by version 1: refused by version 2 on
    monkeypatch.setattr(policies, "PLANNERS_VERSION", 2)
    del res["config"]["planners_version"]
    old = tmp_path / "old.json"
    old.write_text(json.dumps(res))
    with pytest.raises(UserError, match="planners_version=1, this run has planners_version=2"):
        run_sweep(out=old, **kw)


def test_results_record_the_checkpoints_sha256():
    import hashlib

    from ipcc_sim.closed_loop.results import predictor_sha256

    path = "ipcc_sim/assets/weights/ipcc.pt"
    with open(path, "rb") as fh:
        want = hashlib.sha256(fh.read()).hexdigest()
    assert predictor_sha256(f"checkpoint:{path}") == want
    assert predictor_sha256("cv") is None


def test_cli_planner_config_is_recorded_and_bad_ones_are_refused(tmp_path, capsys):
    out = tmp_path / "r.json"
    args = ["closed-loop", "--scenario", "follow", "--policy", "sampling-conditional", "--episodes", "1",
            "--max-steps", "3", "--out", str(out)]  # fmt: skip
    assert main([*args, "--planner-config", '{"cross_scale": 0.5}']) == 0
    assert json.loads(out.read_text())["config"]["planner_config"] == {"cross_scale": 0.5}
    # resuming under another planner config would mix two planners in one file
    assert main([*args, "--planner-config", '{"cross_scale": 0.25}']) == 2
    assert "planner_config" in capsys.readouterr().err
    assert main([*args[:-1], str(tmp_path / "x.json"), "--planner-config", '{"cross_scal": 1}']) == 2
    assert "unknown field" in capsys.readouterr().err
    assert main([*args[:-1], str(tmp_path / "y.json"), "--planner-config", "{not json"]) == 2
