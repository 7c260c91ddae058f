"""AutoBots-style multi-mode loss with the per-mode scene-level joint Gaussian log-likelihood.

For each scene b and mode m: ``ll[b, m] = Σ_t log N(F_t^valid; M_t^valid, Σ_t^valid)`` — the
joint density of the agents whose ground truth exists at step t (the exact marginal of Σ_t
over them; padded/missing agents never enter). Then

- posterior ``q(m) ∝ p(m)·exp(ll[m])``, computed without gradient; with the ``wta``
  assignment instead the one-hot of the mode with the smallest joint ADE + FDE (winner takes
  all: each scene trains one mode, so the modes cannot all sit on the mean), and with
  ``wta_posterior`` the one-hot for the NLL but the posterior for the KL term, so the mode
  probabilities stay calibrated to the likelihood;
- NLL term ``−Σ_m q(m)·ll[m] / n`` with n the scene's valid agent-steps;
- KL term ``KL(q ‖ p)`` (trains the mode probabilities towards the posterior);
- entropy term: posterior-weighted mean differential entropy of the predicted per-agent
  marginals (nats per agent-step) — AutoBots' penalty on large predictive entropy;
- ADE/FDE term: the min-mode (by joint ADE + FDE) displacement errors [m], FDE at the last
  future step for agents valid there.

``nll_mean_grad`` scales the NLL term's gradient on the means (its value is unchanged): 1 is
the plain likelihood; 0 decouples them — the means learn only from the ADE/FDE term, as a
regression head does, and the NLL trains σ, ρ, the cross-agent terms and the mode
probabilities around them. Why it can matter: the likelihood's mean gradient is
(x − μ)/σ², which outweighs the displacement term once σ is small (docs/model.md measures it).

Scenes without any valid future agent-step get weight 0 (they have no evidence).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch

from ipcc_sim.gaussian import masked_log_prob
from ipcc_sim.models.heads.base import JointGaussian

#: Ways to assign a scene to modes: the soft posterior (AutoBots), winner takes all, or winner
#: takes the NLL while the mode probabilities still learn the posterior (``wta_posterior``).
MODE_ASSIGNMENTS = ("posterior", "wta", "wta_posterior")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms (NLL has weight 1), the mode assignment (MODE_ASSIGNMENTS) and
    ``nll_mean_grad``, the dimensionless scale in [0, 1] of the NLL's gradient on the means."""

    kl: float = 1.0
    entropy: float = 0.0
    ade_fde: float = 1.0
    assignment: str = "posterior"
    nll_mean_grad: float = 1.0


@dataclass
class LossOutput:
    """Loss and its parts (scalars averaged over scenes with evidence; log_lik (B, M))."""

    total: torch.Tensor
    nll: torch.Tensor
    kl: torch.Tensor
    entropy: torch.Tensor
    ade_fde: torch.Tensor
    log_lik: torch.Tensor
    num_not_pd: int
    num_cov: int

    @property
    def not_pd_share(self) -> float:
        return self.num_not_pd / max(self.num_cov, 1)

    def scalars(self) -> dict[str, float]:
        return {
            "loss": float(self.total.detach()),
            "nll": float(self.nll.detach()),
            "kl": float(self.kl.detach()),
            "entropy": float(self.entropy.detach()),
            "ade_fde": float(self.ade_fde.detach()),
            "not_pd_share": self.not_pd_share,
        }


def scene_log_likelihood(
    pred: JointGaussian, future: torch.Tensor, future_valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-mode scene log-likelihood.

    Args:
        pred: the head's JointGaussian (means (B, M, A, F, 2), cov (B, M, F, 2A, 2A)).
        future: (B, A, F, 2) ground truth; future_valid: (B, A, F) bool.

    Returns:
        ``(ll (B, M), not_pd (B, M, F) bool, step_has (B, F) bool)``: ll sums over steps and valid
        agents [nats]; not_pd marks repaired covariances; step_has marks steps with evidence.
    """
    valid = future_valid & pred.agent_valid[..., None]  # (B, A, F)
    x = future.transpose(1, 2)[:, None]  # (B, A, F, 2) -> (B, 1, F, A, 2)
    mean = pred.means.transpose(2, 3)  # (B, M, A, F, 2) -> (B, M, F, A, 2)
    v = valid.transpose(1, 2)[:, None].expand(mean.shape[:-1])  # (B, M, F, A)
    lp, not_pd = masked_log_prob(x.expand_as(mean), mean, pred.cov, v)  # (B, M, F)
    if pred.repaired is not None:  # the head repaired these itself (ipcc_repair = shrink)
        not_pd = not_pd | pred.repaired
    return lp.sum(-1), not_pd, valid.any(1)


def multimode_loss(
    pred: JointGaussian, future: torch.Tensor, future_valid: torch.Tensor, weights: LossWeights
) -> LossOutput:
    """The training loss (see module docstring); future (B, A, F, 2), future_valid (B, A, F)."""
    g = weights.nll_mean_grad
    nll_pred = pred
    if g != 1.0:  # same values, the means' gradient scaled by g
        m = pred.means  # (B, M, A, F, 2) [m]
        nll_pred = dataclasses.replace(pred, means=m.detach() + g * (m - m.detach()))
    ll, not_pd, step_has = scene_log_likelihood(nll_pred, future, future_valid)
    valid = future_valid & pred.agent_valid[..., None]  # (B, A, F)
    n_obs = valid.sum((1, 2)).to(ll.dtype)  # (B,)
    has = n_obs > 0
    w = has.to(ll.dtype) / has.sum().clamp_min(1)
    log_prior = pred.log_probs  # (B, M)
    vm = valid[:, None].to(ll.dtype)  # (B, 1, A, F)
    dist = (pred.means - future[:, None]).norm(dim=-1)  # (B, M, A, F)
    ade = (dist * vm).sum((2, 3)) / n_obs.clamp_min(1)[:, None]  # (B, M)
    vf = vm[..., -1]  # (B, 1, A)
    fde = (dist[..., -1] * vf).sum(-1) / vf.sum(-1).clamp_min(1)  # (B, M)
    best = (ade + fde).argmin(-1, keepdim=True)  # (B, 1)
    adefde = (ade + fde).gather(-1, best).squeeze(-1)
    with torch.no_grad():
        post = torch.softmax(log_prior + ll, dim=-1)  # (B, M)
        winner = torch.zeros_like(ll).scatter_(-1, best, 1.0)  # (B, M) one-hot
    assign = post if weights.assignment == "posterior" else winner  # who gets the NLL
    target = winner if weights.assignment == "wta" else post  # what the mode probabilities learn
    nll = -(assign * ll).sum(-1) / n_obs.clamp_min(1)
    kl = (target * (torch.log(target.clamp_min(1e-12)) - log_prior)).sum(-1)
    # mean marginal entropy per agent-step: log(2πe) + log σx σy sqrt(1 − ρ²)
    s, r = pred.marginal_scale, pred.marginal_corr
    ent = 1 + math.log(2 * math.pi) + s.log().sum(-1) + 0.5 * torch.log1p(-r * r)  # (B, M, A, F)
    ent = ((ent * vm).sum((2, 3)) / n_obs.clamp_min(1)[:, None] * assign).sum(-1)
    per_scene = nll + weights.kl * kl + weights.entropy * ent + weights.ade_fde * adefde
    scene_mask = step_has[:, None, :].expand_as(not_pd)
    return LossOutput(
        total=(per_scene * w).sum(),
        nll=(nll * w).sum(),
        kl=(kl * w).sum(),
        entropy=(ent * w).sum(),
        ade_fde=(adefde * w).sum(),
        log_lik=ll,
        num_not_pd=int((not_pd & scene_mask).sum()),
        num_cov=int(scene_mask.sum()),
    )
