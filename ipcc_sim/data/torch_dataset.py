"""A torch Dataset over ``Scene`` objects: scene-frame features, padded batches with masks.

Every tensor is in the scene frame of ``ipcc_sim.core.frames`` (origin at the mean t=0
position of valid agents, x along their circular-mean t=0 heading); ``SceneBatch.frame``
carries the transform back to the world frame.

Agents are the scene's agents in their stored order; an agent counts (``agent_valid``) when
it is present at t=0 — the ones a predictor is asked about (``Scene.agent_valid``). Agents
absent at t=0 are masked out entirely, like padding.

With ground-truth futures (``SceneDataset(scenes, futures=...)``, one ``SceneFutures`` or None
per scene, e.g. from ``DatasetReader.futures_of``) each batch also carries the K sampled
futures of every scene in the same frame, padded over K, agents and validity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import numpy as np
import torch

from ipcc_sim.core.frames import SceneFrame, points_to_frame, scene_frame, vectors_to_frame, yaw_to_frame
from ipcc_sim.core.futures import SceneFutures
from ipcc_sim.core.scene import Scene
from ipcc_sim.data.lane_paths import LANE_FEATURE_CHANNELS, lane_prior
from ipcc_sim.errors import UserError

#: Packed last axis of ``SceneBatch.history`` (trajdata-style named channels).
HISTORY_CHANNELS = ("x", "y", "dx", "dy", "vx", "vy", "sin_h", "cos_h", "length", "width", "valid")
#: Fixed per-channel divisor a model applies to ``history`` before its first layer (units above).
HISTORY_SCALE = (50.0, 50.0, 10.0, 10.0, 10.0, 10.0, 1.0, 1.0, 5.0, 2.0, 1.0)


@dataclass
class SceneBatch:
    """A padded batch of B scenes (scene frame, metres, radians, float32 unless noted).

    Attributes:
        history: (B, A, H, D) features, channels HISTORY_CHANNELS: x, y scene-frame position;
            dx, dy displacement from the agent's own t=0 position; vx, vy velocity [m/s];
            sin_h, cos_h of the scene-frame heading; length, width [m]; valid (0/1).
            Zero wherever ``history_valid`` is False.
        history_valid: (B, A, H) bool, observed steps of valid agents.
        agent_valid: (B, A) bool, agent present at t=0 (False for padding).
        current_position: (B, A, 2) t=0 position.
        current_velocity: (B, A, 2) t=0 velocity [m/s].
        current_heading: (B, A) t=0 heading [rad].
        future: (B, A, F, 2) ground-truth future positions (0 where invalid).
        future_valid: (B, A, F) bool, ground truth available (and agent valid).
        future_prior: (B, A, F, 2) constant-velocity extrapolation from t=0 (a model may use
            it as a residual base).
        lane_prior: (B, A, F, 2) the t=0 speed advanced along each agent's lane path, keeping
            its lateral offset (``data.lane_paths``; the straight line where it has no lane).
        lane_prior_heading: (B, A, F) direction of that path at each step [rad].
        lane_features: (B, A, 4) channels ``LANE_FEATURE_CHANNELS``: lateral offset from the
            path [m], sin/cos of the t=0 heading relative to it, 1.0 where on a lane.
        length, width: (B, A) [m] (1.0 for padding).
        lanes: (B, L, P, 2) lane centerline points (0 where invalid); L ≥ 1, P ≥ 1.
        lane_valid: (B, L, P) bool.
        frame_origin: (B, 2) float64, frame_angle: (B,) float64 — the scene frames (world).
        index: (B,) int64, position of each scene in the dataset.
        scenario_id: list of B str.
        dt: step length [s].
        futures: (B, K, A, F, 2) ground-truth future samples (0 where invalid), or None when
            the dataset was built without futures; K is the largest K in the batch.
        futures_valid: (B, K, A, F) bool (False for padding, scenes without futures and agents
            absent at t=0), or None.
    """

    history: torch.Tensor
    history_valid: torch.Tensor
    agent_valid: torch.Tensor
    current_position: torch.Tensor
    current_velocity: torch.Tensor
    current_heading: torch.Tensor
    future: torch.Tensor
    future_valid: torch.Tensor
    future_prior: torch.Tensor
    lane_prior: torch.Tensor
    lane_prior_heading: torch.Tensor
    lane_features: torch.Tensor
    length: torch.Tensor
    width: torch.Tensor
    lanes: torch.Tensor
    lane_valid: torch.Tensor
    frame_origin: torch.Tensor
    frame_angle: torch.Tensor
    index: torch.Tensor
    scenario_id: list[str]
    dt: float
    futures: torch.Tensor | None = None
    futures_valid: torch.Tensor | None = None

    @property
    def num_agents(self) -> int:
        return int(self.agent_valid.shape[1])

    def to(self, device: torch.device | str) -> SceneBatch:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.to(device) if isinstance(v, torch.Tensor) else v
        return SceneBatch(**out)

    def frame(self) -> SceneFrame:
        return SceneFrame(origin=self.frame_origin.double().numpy(), angle=self.frame_angle.double().numpy())


class SceneDataset(torch.utils.data.Dataset):
    """Scenes → per-scene dicts of scene-frame numpy arrays; batch them with ``collate_scenes``.

    Args:
        scenes: the scenes, all with the same protocol (H, F, dt).
        max_lanes: keep at most this many lanes, nearest to the frame origin first (None: all).
        max_lane_points: resample each kept lane to at most this many points (None: as stored).
        futures: None (batches carry no futures), or one ``SceneFutures`` (or None for a scene
            without) per scene, aligned with ``scenes``.
    """

    def __init__(
        self,
        scenes: Sequence[Scene],
        max_lanes: int | None = 32,
        max_lane_points: int | None = 20,
        futures: Sequence[SceneFutures | None] | None = None,
    ) -> None:
        self.scenes = list(scenes)
        if not self.scenes:
            raise UserError("SceneDataset needs at least one scene")
        self.futures = None if futures is None else list(futures)
        if self.futures is not None:
            if len(self.futures) != len(self.scenes):
                raise UserError(f"SceneDataset: {len(self.futures)} futures for {len(self.scenes)} scenes")
            for s, f in zip(self.scenes, self.futures):
                if f is not None and not f.belongs_to(s):
                    raise UserError(
                        f"SceneDataset: futures of {f.scenario_id!r} do not match scene {s.scenario_id!r}"
                    )
        protos = {s.protocol for s in self.scenes}
        if len(protos) != 1:
            raise UserError(f"SceneDataset: scenes mix protocols {sorted(map(str, protos))}")
        self.protocol = self.scenes[0].protocol
        self.max_lanes = max_lanes
        self.max_lane_points = max_lane_points

    def __len__(self) -> int:
        return len(self.scenes)

    def __getitem__(self, idx: int) -> dict[str, object]:
        item = scene_to_arrays(self.scenes[idx], idx, self.max_lanes, self.max_lane_points)
        if self.futures is not None:
            item.update(futures_to_arrays(self.scenes[idx], self.futures[idx]))
        return item


def scene_to_arrays(
    scene: Scene, index: int = 0, max_lanes: int | None = None, max_lane_points: int | None = None
) -> dict[str, object]:
    """One scene → dict of unpadded scene-frame numpy arrays (see SceneBatch for meanings)."""
    H = scene.protocol.history_steps
    c = scene.current_index
    dt = scene.protocol.dt
    valid = scene.valid.copy()
    agent_valid = valid[:, c]
    valid &= agent_valid[:, None]  # agents absent at t=0 are masked out entirely
    frame = scene_frame(scene.position[:, c], scene.heading[:, c], agent_valid)
    pos = points_to_frame(np.where(valid[..., None], scene.position, 0.0), frame)  # (A, T, 2)
    vel = vectors_to_frame(np.where(valid[..., None], scene.velocity, 0.0), frame)
    head = yaw_to_frame(np.where(valid, scene.heading, 0.0), frame)  # (A, T)
    p0 = pos[:, c]  # (A, 2)
    hv = valid[:, :H]
    A = scene.num_agents
    feats = np.concatenate(
        [
            pos[:, :H],
            pos[:, :H] - p0[:, None],
            vel[:, :H],
            np.sin(head[:, :H])[..., None],
            np.cos(head[:, :H])[..., None],
            np.broadcast_to(scene.length[:, None, None], (A, H, 1)),
            np.broadcast_to(scene.width[:, None, None], (A, H, 1)),
            np.ones((A, H, 1)),
        ],
        axis=-1,
    )  # (A, H, D)
    assert feats.shape[-1] == len(HISTORY_CHANNELS)
    feats = np.where(hv[..., None], feats, 0.0)
    fut_valid = valid[:, H:]
    fut = np.where(fut_valid[..., None], pos[:, H:], 0.0)
    F = fut.shape[1]
    steps = np.arange(1, F + 1) * dt  # [s]
    v0 = np.where(agent_valid[:, None], vel[:, c], 0.0)
    prior = p0[:, None, :] + v0[:, None, :] * steps[None, :, None]  # (A, F, 2)
    lanes, lane_valid = _lanes_in_frame(scene, frame, max_lanes, max_lane_points)
    lp_world, lp_heading, lane_feats = lane_prior(
        scene.position[:, c],
        scene.velocity[:, c],
        scene.heading[:, c],
        scene.lane[:, c],
        agent_valid,
        scene.lanes,
        steps,
    )
    lp = np.where(agent_valid[:, None, None], points_to_frame(lp_world, frame), 0.0)
    lp_heading = np.where(agent_valid[:, None], yaw_to_frame(lp_heading, frame), 0.0)
    return {
        "history": feats.astype(np.float32),
        "history_valid": hv,
        "agent_valid": agent_valid.copy(),
        "current_position": np.where(agent_valid[:, None], p0, 0.0).astype(np.float32),
        "current_velocity": v0.astype(np.float32),
        "current_heading": np.where(agent_valid, head[:, c], 0.0).astype(np.float32),
        "future": fut.astype(np.float32),
        "future_valid": fut_valid,
        "future_prior": np.where(agent_valid[:, None, None], prior, 0.0).astype(np.float32),
        "lane_prior": lp.astype(np.float32),
        "lane_prior_heading": lp_heading.astype(np.float32),
        "lane_features": lane_feats.astype(np.float32),
        "length": scene.length.astype(np.float32),
        "width": scene.width.astype(np.float32),
        "lanes": lanes.astype(np.float32),
        "lane_valid": lane_valid,
        "frame_origin": frame.origin,
        "frame_angle": np.asarray(frame.angle),
        "index": index,
        "scenario_id": scene.scenario_id,
        "dt": dt,
    }


def futures_to_arrays(scene: Scene, futures: SceneFutures | None) -> dict[str, np.ndarray]:
    """The scene's K futures in its scene frame: ``futures`` (K, A, F, 2), ``futures_valid`` (K, A, F).

    Agents absent at t=0 are masked out as in :func:`scene_to_arrays`; None gives K = 0.
    """
    c, A, F = scene.current_index, scene.num_agents, scene.protocol.future_steps
    if futures is None:
        return {"futures": np.zeros((0, A, F, 2), np.float32), "futures_valid": np.zeros((0, A, F), bool)}
    agent_valid = scene.valid[:, c]
    frame = scene_frame(scene.position[:, c], scene.heading[:, c], agent_valid)
    fv = futures.valid & agent_valid[None, :, None]
    pos = points_to_frame(np.where(fv[..., None], futures.position, 0.0), frame)
    return {"futures": np.where(fv[..., None], pos, 0.0).astype(np.float32), "futures_valid": fv}


def _lanes_in_frame(
    scene: Scene, frame: SceneFrame, max_lanes: int | None, max_points: int | None
) -> tuple[np.ndarray, np.ndarray]:
    lm = scene.lanes
    if lm.num_lanes == 0 or lm.points.shape[1] == 0:
        return np.zeros((0, 1, 2)), np.zeros((0, 1), dtype=bool)
    polys = [lm.polyline(k) for k in range(lm.num_lanes)]
    keep = [k for k, p in enumerate(polys) if len(p)]
    if max_lanes is not None and len(keep) > max_lanes:
        dist = [np.min(np.hypot(*(polys[k] - frame.origin).T)) for k in keep]
        keep = [keep[i] for i in np.argsort(dist, kind="stable")[:max_lanes]]
    out = []
    for k in keep:
        p = polys[k]
        if max_points is not None and len(p) > max_points:
            p = p[np.linspace(0, len(p) - 1, max_points).round().astype(int)]
        out.append(points_to_frame(p, frame))
    P = max((len(p) for p in out), default=1)
    pts = np.zeros((len(out), P, 2))
    pv = np.zeros((len(out), P), dtype=bool)
    for i, p in enumerate(out):
        pts[i, : len(p)] = p
        pv[i, : len(p)] = True
    return pts, pv


def collate_scenes(items: Sequence[dict[str, object]]) -> SceneBatch:
    """Pad per-scene dicts (from SceneDataset) to a SceneBatch: agents to max A, lanes to max L/P."""
    B = len(items)
    A = max(int(it["agent_valid"].shape[0]) for it in items)
    L = max(max(int(it["lanes"].shape[0]) for it in items), 1)
    P = max(max(int(it["lanes"].shape[1]) for it in items), 1)
    dts = {float(it["dt"]) for it in items}
    if len(dts) != 1:
        raise UserError(f"collate_scenes: scenes mix step lengths {sorted(dts)}")

    def pad(name: str, shape: tuple[int, ...], dtype: object, fill: float = 0.0) -> torch.Tensor:
        out = np.full((B, *shape), fill, dtype=dtype)
        for b, it in enumerate(items):
            arr = np.asarray(it[name])
            out[(b, *tuple(slice(0, s) for s in arr.shape))] = arr
        return torch.from_numpy(out)

    first = items[0]
    H, D = first["history"].shape[1:]
    F = first["future"].shape[1]
    futures = futures_valid = None
    if "futures" in first:
        K = max(int(it["futures"].shape[0]) for it in items)
        futures = pad("futures", (K, A, F, 2), np.float32)
        futures_valid = pad("futures_valid", (K, A, F), bool)
    return SceneBatch(
        history=pad("history", (A, H, D), np.float32),
        history_valid=pad("history_valid", (A, H), bool),
        agent_valid=pad("agent_valid", (A,), bool),
        current_position=pad("current_position", (A, 2), np.float32),
        current_velocity=pad("current_velocity", (A, 2), np.float32),
        current_heading=pad("current_heading", (A,), np.float32),
        future=pad("future", (A, F, 2), np.float32),
        future_valid=pad("future_valid", (A, F), bool),
        future_prior=pad("future_prior", (A, F, 2), np.float32),
        lane_prior=pad("lane_prior", (A, F, 2), np.float32),
        lane_prior_heading=pad("lane_prior_heading", (A, F), np.float32),
        lane_features=pad("lane_features", (A, len(LANE_FEATURE_CHANNELS)), np.float32),
        length=pad("length", (A,), np.float32, fill=1.0),
        width=pad("width", (A,), np.float32, fill=1.0),
        lanes=pad("lanes", (L, P, 2), np.float32),
        lane_valid=pad("lane_valid", (L, P), bool),
        frame_origin=torch.from_numpy(np.stack([np.asarray(it["frame_origin"]) for it in items])),
        frame_angle=torch.from_numpy(np.array([float(it["frame_angle"]) for it in items])),
        index=torch.tensor([int(it["index"]) for it in items], dtype=torch.int64),
        scenario_id=[str(it["scenario_id"]) for it in items],
        dt=dts.pop(),
        futures=futures,
        futures_valid=futures_valid,
    )
