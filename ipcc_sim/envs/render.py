"""rgb_array rendering of a closed-loop env with matplotlib (Agg, headless): road, boxes, predictions."""

from __future__ import annotations

import numpy as np

VIEW_HALF_WIDTH = 60.0  # [m] half width of the view around the ego
FRAME_SIZE = (640, 360)  # [px] width, height
DPI = 80


def render_frame(env) -> np.ndarray:
    """(H, W, 3) uint8 image of ``env`` now: lanes, vehicles (ego red, crashed black), each
    neighbour's predicted mean path per mode (alpha ~ probability) and 1-sigma ellipses at 1, 2, 3 s."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Ellipse, Polygon

    from ipcc_sim.collision.geometry import box_corners

    W, H = FRAME_SIZE
    fig = Figure(figsize=(W / DPI, H / DPI), dpi=DPI, facecolor="#9e9e9e")
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_facecolor("#9e9e9e")
    ego = env.ego
    cx, cy = ego.position
    half_h = VIEW_HALF_WIDTH * H / W
    ax.set_xlim(cx - VIEW_HALF_WIDTH, cx + VIEW_HALF_WIDTH)
    ax.set_ylim(cy + half_h, cy - half_h)  # y to the right of +x, as highway-env draws it
    ax.set_aspect("equal")
    ax.axis("off")
    lanes = env.lane_map
    for k in range(lanes.num_lanes):
        pts = lanes.polyline(k)
        ax.plot(
            pts[:, 0], pts[:, 1], color="#dddddd", lw=lanes.width[k] * 4.0, solid_capstyle="butt", zorder=1
        )
        ax.plot(pts[:, 0], pts[:, 1], color="white", lw=0.5, ls="--", zorder=2)
    for v in env.road.vehicles:
        corners = box_corners(
            np.asarray(v.position), np.asarray(v.heading), np.asarray(v.LENGTH), np.asarray(v.WIDTH)
        )
        color = "black" if v.crashed else ("#d62728" if v is ego else "#1f77b4")
        ax.add_patch(Polygon(corners, closed=True, color=color, zorder=4))
    pred = getattr(env, "last_prediction", None)
    if pred is not None:
        means, cov, probs = pred.means[0], pred.cov[0], pred.probs[0]  # (M, A, F, 2), (M, F, 2A, 2A), (M,)
        M, A, F, _ = means.shape
        steps = [t for t in (9, 19, 29) if t < F]
        for m in range(M):
            alpha = float(0.25 + 0.75 * probs[m] / max(probs.max(), 1e-9))
            for a in range(1, A):  # row 0 is the ego
                if not pred.agent_valid[0, a]:
                    continue
                ax.plot(means[m, a, :, 0], means[m, a, :, 1], color="#ff7f0e", lw=1.2, alpha=alpha, zorder=5)
                for t in steps:
                    block = cov[m, t, 2 * a : 2 * a + 2, 2 * a : 2 * a + 2]
                    vals, vecs = np.linalg.eigh(0.5 * (block + block.T))
                    vals = np.sqrt(np.clip(vals, 0.0, None))
                    angle = float(np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1])))
                    ax.add_patch(
                        Ellipse(means[m, a, t], 2 * vals[1], 2 * vals[0], angle=angle, fill=False,
                                ec="#ff7f0e", lw=0.8, alpha=alpha, zorder=5)
                    )  # fmt: skip
    ax.text(
        0.01, 0.02, f"{env.family_name}  t={env.steps * env.dt:5.1f} s  v={ego.speed:4.1f} m/s",
        transform=ax.transAxes, color="white", fontsize=9,
    )  # fmt: skip
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return img
