"""Agent-relative input features (``ModelConfig.agent_features``): what the scene frame hides.

Per history token: displacement from the t=0 position and velocity, rotated into the agent's
t=0 heading frame (longitudinal, lateral). Per agent (the same for all its tokens): the lane
features of ``SceneBatch.lane_features`` and the prior path (``ModelConfig.prior``) 1/3, 2/3
and 3/3 of the horizon ahead, as a point and a direction in that frame — a turn ahead, the end
of a ramp, a curve.
"""

from __future__ import annotations

import torch
from torch import nn

from ipcc_sim.data.lane_paths import LANE_FEATURE_CHANNELS
from ipcc_sim.data.torch_dataset import HISTORY_CHANNELS

#: Per-token channels, then per-agent ones (3 path points × (lon, lat, sin, cos) + lane features).
TOKEN_CHANNELS = ("dlon", "dlat", "vlon", "vlat")
PATH_CHANNELS = tuple(f"{c}{k}" for k in (1, 2, 3) for c in ("path_lon", "path_lat", "path_sin", "path_cos"))
AGENT_CHANNELS = PATH_CHANNELS + LANE_FEATURE_CHANNELS
#: Divisors of the channels above (units: m, m, m/s, m/s; m, m, 1, 1 per path point; m, 1, 1, 1).
TOKEN_SCALE = (10.0, 10.0, 10.0, 10.0)
AGENT_SCALE = (50.0, 5.0, 1.0, 1.0) * 3 + (2.0, 1.0, 1.0, 1.0)

_DX = HISTORY_CHANNELS.index("dx")
_VX = HISTORY_CHANNELS.index("vx")


def _rotate(xy: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Rotate (..., 2) vectors by −θ given cos θ, sin θ broadcastable to (...)."""
    return torch.stack([c * xy[..., 0] + s * xy[..., 1], -s * xy[..., 0] + c * xy[..., 1]], -1)


def agent_features(batch: object, prior: str) -> tuple[torch.Tensor, torch.Tensor]:
    """``(token (B, A, H, 4), agent (B, A, 16))`` unscaled features, channels as named above."""
    h0 = batch.current_heading  # (B, A)
    c, s = torch.cos(h0), torch.sin(h0)
    hist = batch.history
    tok = torch.cat(
        [
            _rotate(hist[..., _DX : _DX + 2], c[..., None], s[..., None]),
            _rotate(hist[..., _VX : _VX + 2], c[..., None], s[..., None]),
        ],
        -1,
    )  # (B, A, H, 4)
    path = batch.lane_prior if prior == "lane" else batch.future_prior  # (B, A, F, 2)
    F = path.shape[2]
    idx = [F // 3 - 1, 2 * F // 3 - 1, F - 1]
    pts = _rotate(
        path[:, :, idx] - batch.current_position[:, :, None], c[..., None], s[..., None]
    )  # (B, A, 3, 2)
    if prior == "lane":
        dh = batch.lane_prior_heading[:, :, idx] - h0[..., None]  # (B, A, 3)
    else:
        dh = torch.zeros_like(pts[..., 0])
    per_point = torch.cat([pts, torch.sin(dh)[..., None], torch.cos(dh)[..., None]], -1)  # (B, A, 3, 4)
    agent = torch.cat([per_point.flatten(2), batch.lane_features], -1)  # (B, A, 16)
    return tok, agent


class AgentFeatureEmbedding(nn.Module):
    """Agent-relative features → an addition (B, A, H, d) to the history token embeddings."""

    def __init__(self, d_model: int, prior: str) -> None:
        super().__init__()
        self.prior = prior
        self.lin = nn.Linear(len(TOKEN_CHANNELS) + len(AGENT_CHANNELS), d_model)
        self.register_buffer("inv_scale", 1.0 / torch.tensor(TOKEN_SCALE + AGENT_SCALE), persistent=False)

    def forward(self, batch: object) -> torch.Tensor:
        tok, agent = agent_features(batch, self.prior)
        H = tok.shape[2]
        x = torch.cat([tok, agent[:, :, None].expand(-1, -1, H, -1)], -1)  # (B, A, H, 20)
        return self.lin(x * self.inv_scale)
