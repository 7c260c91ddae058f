"""Pluggable predictors for the env: a history Scene in, a JointPrediction out.

The interface is one method, ``predict(history) -> JointPrediction`` (S=1); a trained
checkpoint implements it through :class:`CheckpointPredictor`. Pure numpy except that class,
which imports torch lazily.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from ipcc_sim.core.prediction import JointPrediction
from ipcc_sim.core.scene import Scene
from ipcc_sim.errors import UserError


@runtime_checkable
class Predictor(Protocol):
    """Anything that predicts the future of every agent of a history window.

    ``history`` is a Scene with T = H + F steps whose future steps are invalid (``valid`` is
    False there); the returned JointPrediction has S=1, A = history.num_agents and T = F, in the
    world frame.
    """

    name: str

    def predict(self, history: Scene) -> JointPrediction: ...


class ConstantVelocityPredictor:
    """Each agent keeps its t=0 velocity; one mode; block-diagonal (independent) covariance.

    The covariance of agent i at future step t (time τ = t·dt) is diagonal in the agent's
    heading frame with standard deviations σ_long = sigma0 + long_rate·τ and
    σ_lat = sigma0 + lat_rate·τ, rotated to the world frame. Agents with no velocity estimate
    (invalid at t=0) get their means at the origin and are marked invalid.
    """

    name = "cv"

    def __init__(self, sigma0: float = 0.3, long_rate: float = 1.0, lat_rate: float = 0.3) -> None:
        if sigma0 <= 0 or long_rate < 0 or lat_rate < 0:
            raise UserError("cv predictor: sigma0 must be > 0 and the growth rates >= 0")
        self.sigma0 = float(sigma0)  # [m]
        self.long_rate = float(long_rate)  # [m/s]
        self.lat_rate = float(lat_rate)  # [m/s]

    def predict(self, history: Scene) -> JointPrediction:
        proto = history.protocol
        A, F, t0 = history.num_agents, proto.future_steps, proto.current_index
        tau = proto.dt * np.arange(1, F + 1)  # (F,) [s]
        av = history.valid[:, t0].copy()  # (A,)
        p0 = np.where(av[:, None], history.position[:, t0], 0.0)  # (A, 2)
        v0 = np.where(av[:, None], history.velocity[:, t0], 0.0)  # (A, 2)
        yaw0 = np.where(av, history.heading[:, t0], 0.0)  # (A,)
        means = p0[:, None, :] + v0[:, None, :] * tau[None, :, None]  # (A, F, 2)
        s_long = self.sigma0 + self.long_rate * tau  # (F,)
        s_lat = self.sigma0 + self.lat_rate * tau
        c, s = np.cos(yaw0), np.sin(yaw0)  # (A,)
        R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (A, 2, 2)
        D = np.zeros((F, 2, 2))
        D[:, 0, 0], D[:, 1, 1] = s_long**2, s_lat**2
        blocks = np.einsum("aij,tjk,alk->atil", R, D, R)  # (A, F, 2, 2) R D Rᵀ
        cov = np.zeros((F, 2 * A, 2 * A))
        for a in range(A):
            cov[:, 2 * a : 2 * a + 2, 2 * a : 2 * a + 2] = blocks[a]
        fut = history.valid[:, proto.history_steps :] & av[:, None]  # (A, F)
        gt = np.where(fut[..., None], history.position[:, proto.history_steps :], 0.0)
        return JointPrediction(
            scenario_id=np.array([history.scenario_id]),
            means=means[None, None],  # (1, 1, A, F, 2)
            yaw=np.broadcast_to(yaw0[:, None], (A, F))[None, None].copy(),
            cov=cov[None, None],  # (1, 1, F, 2A, 2A)
            probs=np.ones((1, 1)),
            gt=gt[None],
            gt_valid=fut[None],
            agent_valid=av[None],
            length=history.length[None].copy(),
            width=history.width[None].copy(),
        )


class CheckpointPredictor:
    """A trained ipcc-sim checkpoint (``ipcc-sim train`` output) behind the Predictor interface.

    Runs ``ipcc_sim.evaluate.predict_scenes`` on the one history scene; the model must have been
    trained on the env's protocol (same H, F, dt).
    """

    def __init__(self, checkpoint: str | None = None, model: object | None = None, name: str = "") -> None:
        if (checkpoint is None) == (model is None):
            raise UserError("checkpoint predictor: give exactly one of checkpoint or model")
        if checkpoint is not None:
            from ipcc_sim.train.trainer import load_checkpoint, model_from_checkpoint

            model, _cfg = model_from_checkpoint(load_checkpoint(checkpoint))
        self.model = model
        self.name = name or (f"checkpoint:{checkpoint}" if checkpoint else "model")

    def predict(self, history: Scene) -> JointPrediction:
        import torch

        from ipcc_sim.evaluate import predict_scenes

        with torch.no_grad():
            return predict_scenes(self.model, [history], batch_size=1)


def make_predictor(spec: str | Predictor | None) -> Predictor:
    """A predictor from a spec: None or ``"cv"`` (constant velocity), ``"checkpoint:PATH"``, or an object."""
    if spec is None or spec == "cv":
        return ConstantVelocityPredictor()
    if isinstance(spec, str):
        if spec.startswith("checkpoint:"):
            return CheckpointPredictor(checkpoint=spec.split(":", 1)[1])
        raise UserError(f"unknown predictor {spec!r}; use 'cv' or 'checkpoint:PATH'")
    if not isinstance(spec, Predictor):
        raise UserError(f"predictor: {type(spec).__name__} has no predict(history) method")
    return spec
