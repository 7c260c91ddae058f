"""IPCC sign agreement with follow/yield labels: shares, ROC-AUC, confusion, cluster-bootstrap CIs.

Pair classes (unordered pairs {i, j}, i < j, both agents valid): ``follow`` when follow(i, j) or
follow(j, i) is labelled and no yield is, ``yield`` when yield(i, j) or yield(j, i) is labelled and
no follow is, ``both`` (excluded from every metric, counted), ``none`` otherwise.

Label time (``label_at``): ``t0`` takes the class from the labels at t=0 and scores it against
ρ at every horizon step (does the relation seen now shape the future correlation?); ``step``
takes the class from the labels at the same future step as ρ; ``horizon`` gives a pair one class
for the whole window [t=0, t=F]: ``yield`` if a yield is labelled at any step of it (in either
direction; a yielder that later merges behind its holder and follows it stays a yield pair),
else ``follow`` if a follow is labelled at any step, else ``none``. Merge yields are rare at t=0
(2 of 40 default merge scenes have one) but common within the horizon, hence ``horizon``.

Metrics on a set of (ρ, class) pairs (NaN ρ dropped, counted):
* ``share_follow_pos`` = #{follow, ρ > 0} / #follow; ``share_yield_neg`` = #{yield, ρ < 0} / #yield;
* ``auc``: ROC-AUC of ρ with follow positive, yield negative = P(ρ_follow > ρ_yield) + ½ P(=)
  (Mann–Whitney); 1 = perfectly separated in the asserted direction, 0.5 = chance;
* ``confusion[true][pred]``: counts, predicted ``follow`` if ρ > threshold, ``yield`` if
  ρ < −threshold, else ``none``;
* CIs: percentile bootstrap over *scenes* (pairs of one scene are not independent), seeded.

Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ipcc_sim.errors import UserError

NONE, FOLLOW, YIELD, BOTH = 0, 1, 2, -1
CLASS_NAMES = {NONE: "none", FOLLOW: "follow", YIELD: "yield"}
LABEL_AT = ("t0", "step", "horizon")
DEFAULT_THRESHOLD = 0.2  # |ρ| above which the confusion calls a pair follow (+) or yield (−)


def pair_classes(follow: np.ndarray, yield_to: np.ndarray) -> np.ndarray:
    """Symmetric pair class per step from ordered labels.

    Args:
        follow, yield_to: (A, A, T) bool, ``[i, j, t]``: i follows / yields to j at t.

    Returns:
        (A, A, T) int8 in {NONE, FOLLOW, YIELD, BOTH}.
    """
    f = follow | np.swapaxes(follow, 0, 1)
    y = yield_to | np.swapaxes(yield_to, 0, 1)
    out = np.full(f.shape, NONE, dtype=np.int8)
    out[f & ~y] = FOLLOW
    out[y & ~f] = YIELD
    out[f & y] = BOTH
    return out


def scene_pair_labels(scene, future_steps: int, label_at: str = "t0") -> tuple[np.ndarray, np.ndarray]:
    """Classes and validity of a scene's pairs for each of ``future_steps`` horizon steps.

    Returns:
        ``classes (A, A, F)`` int8 and ``valid (A, A, F)`` bool: both agents valid at t=0 and at
        the future step (ground truth exists), i != j.
    """
    if label_at not in LABEL_AT:
        raise UserError(f"label_at must be one of {LABEL_AT}, got {label_at!r}")
    t0, H, F = scene.current_index, scene.protocol.history_steps, future_steps
    cls = pair_classes(scene.follow, scene.yield_to)  # (A, A, T)
    if label_at == "t0":
        classes = np.repeat(cls[:, :, t0 : t0 + 1], F, axis=2)
    elif label_at == "step":
        classes = cls[:, :, H : H + F]
    else:  # horizon: yield if ever yielding in [t0, t0 + F], else follow if ever following
        window = slice(t0, H + F)
        y = (scene.yield_to[:, :, window] | np.swapaxes(scene.yield_to[:, :, window], 0, 1)).any(-1)
        f = (scene.follow[:, :, window] | np.swapaxes(scene.follow[:, :, window], 0, 1)).any(-1)
        c = np.where(y, YIELD, np.where(f, FOLLOW, NONE)).astype(np.int8)
        classes = np.repeat(c[:, :, None], F, axis=2)
    v = scene.valid[:, H : H + F] & scene.valid[:, t0 : t0 + 1]  # (A, F)
    valid = v[:, None, :] & v[None, :, :] & ~np.eye(scene.num_agents, dtype=bool)[:, :, None]
    return classes, valid


@dataclass(frozen=True)
class PairTable:
    """One row per (scene, unordered pair, horizon step).

    Attributes: scene (n,) int scene index (the bootstrap cluster); family (n,) str; i, j (n,)
    int agents (i < j); step (n,) int horizon step (0 = first future step); cls (n,) int8;
    rho (n,) float.
    """

    scene: np.ndarray
    family: np.ndarray
    i: np.ndarray
    j: np.ndarray
    step: np.ndarray
    cls: np.ndarray
    rho: np.ndarray

    def select(self, mask: np.ndarray) -> PairTable:
        return PairTable(
            *(getattr(self, k)[mask] for k in ("scene", "family", "i", "j", "step", "cls", "rho"))
        )

    def __len__(self) -> int:
        return int(self.rho.shape[0])


def build_pair_table(
    rho: list[np.ndarray], classes: list[np.ndarray], valid: list[np.ndarray], families: list[str]
) -> PairTable:
    """Flatten per-scene (F, A, A) ρ and (A, A, F) classes/validity into a PairTable.

    Scenes may have different A and F (each scene's arrays are used as given). Pairs with
    class BOTH are kept (metrics drop them); invalid pairs are dropped.
    """
    cols: dict[str, list] = {k: [] for k in ("scene", "family", "i", "j", "step", "cls", "rho")}
    for s, (r, c, v, fam) in enumerate(zip(rho, classes, valid, families)):
        F, A, _ = r.shape
        if c.shape != (A, A, F) or v.shape != (A, A, F):
            raise UserError(
                f"build_pair_table: scene {s}: rho {r.shape} vs classes {c.shape}, valid {v.shape}"
            )
        iu, ju = np.triu_indices(A, k=1)
        vv = v[iu, ju]  # (P, F)
        p, f = np.nonzero(vv)
        cols["scene"].append(np.full(p.size, s, dtype=np.int64))
        cols["family"].append(np.full(p.size, fam, dtype="<U32"))
        cols["i"].append(iu[p])
        cols["j"].append(ju[p])
        cols["step"].append(f)
        cols["cls"].append(c[iu[p], ju[p], f].astype(np.int8))
        cols["rho"].append(r[f, iu[p], ju[p]].astype(np.float64))
    if not cols["rho"]:
        empty = {k: np.zeros(0, dtype=d) for k, d in zip(cols, ("i8", "U32", "i8", "i8", "i8", "i1", "f8"))}
        return PairTable(**empty)
    return PairTable(**{k: np.concatenate(v) for k, v in cols.items()})


# ------------------------------------------------------------------ metrics
def roc_auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(pos > neg) + ½ P(pos = neg) over all pairs (Mann–Whitney); NaN if a side is empty."""
    pos, neg = np.asarray(pos, dtype=np.float64), np.asarray(neg, dtype=np.float64)
    if pos.size == 0 or neg.size == 0:
        return float("nan")
    neg_sorted = np.sort(neg)
    lo = np.searchsorted(neg_sorted, pos, side="left")
    hi = np.searchsorted(neg_sorted, pos, side="right")
    return float((lo + 0.5 * (hi - lo)).sum() / (pos.size * neg.size))


def _weighted_auc(pos: np.ndarray, neg: np.ndarray, wpos: np.ndarray, wneg: np.ndarray) -> np.ndarray:
    """Bootstrap AUCs: weights (B, n_pos), (B, n_neg) of each resample -> (B,)."""
    order = np.argsort(neg, kind="stable")
    neg_sorted, wn = neg[order], wneg[:, order]
    cum = np.concatenate([np.zeros((wn.shape[0], 1)), np.cumsum(wn, axis=1)], axis=1)  # (B, n_neg + 1)
    lo = np.searchsorted(neg_sorted, pos, side="left")
    hi = np.searchsorted(neg_sorted, pos, side="right")
    below = cum[:, lo] + 0.5 * (cum[:, hi] - cum[:, lo])  # (B, n_pos)
    num = (wpos * below).sum(1)
    den = wpos.sum(1) * wn.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _ci(values: np.ndarray, level: float) -> list[float | None]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return [None, None]
    a = (1.0 - level) / 2
    return [float(np.quantile(v, a)), float(np.quantile(v, 1 - a))]


def _f(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def sign_metrics(
    rho: np.ndarray,
    cls: np.ndarray,
    cluster: np.ndarray,
    threshold: float = DEFAULT_THRESHOLD,
    n_boot: int = 500,
    seed: int = 0,
    level: float = 0.95,
) -> dict:
    """Sign agreement of ρ with pair classes (see module docstring).

    Args:
        rho: (n,) float; cls: (n,) int classes; cluster: (n,) int bootstrap cluster (scene).
        threshold: |ρ| threshold of the confusion.
        n_boot: bootstrap resamples (0: no CIs).

    Returns:
        JSON-ready dict: counts, ``share_follow_pos``, ``share_yield_neg``, ``auc``,
        ``mean_rho_follow``, ``mean_rho_yield``, ``confusion``, ``threshold`` and ``ci`` (the
        same metric names mapped to [low, high]).
    """
    rho, cls, cluster = np.asarray(rho, dtype=np.float64), np.asarray(cls), np.asarray(cluster)
    fin = np.isfinite(rho)
    n_nan = int((~fin & (cls != BOTH)).sum())
    keep = fin & (cls != BOTH)
    n_both = int((cls == BOTH).sum())
    rho, cls, cluster = rho[keep], cls[keep], cluster[keep]
    fm, ym = cls == FOLLOW, cls == YIELD
    rf, ry = rho[fm], rho[ym]
    out: dict = {
        "n_follow": int(fm.sum()),
        "n_yield": int(ym.sum()),
        "n_none": int((cls == NONE).sum()),
        "n_both_excluded": n_both,
        "n_nan_excluded": n_nan,
        "n_scenes": int(np.unique(cluster).size),
        "share_follow_pos": _f((rf > 0).mean()) if rf.size else None,
        "share_yield_neg": _f((ry < 0).mean()) if ry.size else None,
        "auc": _f(roc_auc(rf, ry)),
        "mean_rho_follow": _f(rf.mean()) if rf.size else None,
        "mean_rho_yield": _f(ry.mean()) if ry.size else None,
        "threshold": float(threshold),
    }
    pred = np.where(rho > threshold, FOLLOW, np.where(rho < -threshold, YIELD, NONE))
    out["confusion"] = {
        CLASS_NAMES[t]: {CLASS_NAMES[p]: int(((cls == t) & (pred == p)).sum()) for p in (FOLLOW, YIELD, NONE)}
        for t in (FOLLOW, YIELD, NONE)
    }
    out["ci"] = {"level": level, "method": f"percentile, {n_boot} scene-cluster resamples, seed {seed}"}
    if n_boot > 0 and (rf.size or ry.size):
        ids, inv = np.unique(cluster, return_inverse=True)
        rng = np.random.default_rng(seed)
        draws = rng.integers(0, ids.size, size=(n_boot, ids.size))  # (B, C)
        counts = np.zeros((n_boot, ids.size))
        np.add.at(counts, (np.arange(n_boot)[:, None], draws), 1.0)
        wf, wy = counts[:, inv[fm]], counts[:, inv[ym]]  # (B, n_f), (B, n_y)
        with np.errstate(invalid="ignore", divide="ignore"):
            sf = (wf * (rf > 0)).sum(1) / wf.sum(1)
            sy = (wy * (ry < 0)).sum(1) / wy.sum(1)
            mf = (wf * rf).sum(1) / wf.sum(1)
            my = (wy * ry).sum(1) / wy.sum(1)
        out["ci"]["share_follow_pos"] = _ci(sf, level) if rf.size else [None, None]
        out["ci"]["share_yield_neg"] = _ci(sy, level) if ry.size else [None, None]
        out["ci"]["mean_rho_follow"] = _ci(mf, level) if rf.size else [None, None]
        out["ci"]["mean_rho_yield"] = _ci(my, level) if ry.size else [None, None]
        out["ci"]["auc"] = _ci(_weighted_auc(rf, ry, wf, wy), level) if rf.size and ry.size else [None, None]
    return out


def sign_summary(
    table: PairTable,
    threshold: float = DEFAULT_THRESHOLD,
    n_boot: int = 500,
    seed: int = 0,
    dt: float | None = None,
    by_step: bool = True,
) -> dict:
    """Sign metrics per family (and ``all``), pooled over the horizon and per horizon step.

    Returns:
        ``{family: {"pooled": metrics, "by_step": {step: metrics}}}``; with ``dt`` each per-step
        entry also carries ``horizon_s`` = (step + 1)·dt.
    """
    out: dict = {}
    fams = sorted(set(table.family.tolist()))
    for fam in [*fams, "all"] if len(fams) > 1 else fams:
        sub = table if fam == "all" else table.select(table.family == fam)
        entry = {"pooled": sign_metrics(sub.rho, sub.cls, sub.scene, threshold, n_boot, seed)}
        if by_step:
            steps = {}
            for f in np.unique(sub.step):
                m = sub.step == f
                steps[int(f)] = sign_metrics(sub.rho[m], sub.cls[m], sub.scene[m], threshold, n_boot, seed)
                if dt is not None:
                    steps[int(f)]["horizon_s"] = round(float((f + 1) * dt), 6)
            entry["by_step"] = steps
        out[fam] = entry
    return out


def rho_agreement(rho_pred: np.ndarray, rho_mc: np.ndarray, significant: np.ndarray) -> dict:
    """Predicted vs empirical (Monte Carlo) ρ over matched entries.

    Args:
        rho_pred, rho_mc: (n,) float, matched (scene, pair, step) entries; NaN in either drops
            the entry.
        significant: (n,) bool, |ρ_MC| significantly non-zero (Fisher z, see
            ``correlation.fisher_significant``).

    Returns:
        ``pearson`` (correlation of the two across entries), ``mae`` (mean |ρ_pred − ρ_MC|),
        ``sign_agreement`` (share of significant entries where sgn ρ_pred = sgn ρ_MC),
        ``n``, ``n_significant``.
    """
    rp, rm, sig = (np.asarray(a) for a in (rho_pred, rho_mc, significant))
    ok = np.isfinite(rp) & np.isfinite(rm)
    rp, rm, sig = rp[ok].astype(np.float64), rm[ok].astype(np.float64), sig[ok].astype(bool)
    pearson = float("nan")
    if rp.size >= 3 and rp.std() > 0 and rm.std() > 0:
        pearson = float(np.corrcoef(rp, rm)[0, 1])
    agree = (np.sign(rp[sig]) == np.sign(rm[sig])).mean() if sig.any() else float("nan")
    return {
        "n": int(rp.size),
        "n_significant": int(sig.sum()),
        "pearson": _f(pearson),
        "mae": _f(np.abs(rp - rm).mean()) if rp.size else None,
        "sign_agreement": _f(agree),
    }


__all__ = [
    "BOTH",
    "CLASS_NAMES",
    "DEFAULT_THRESHOLD",
    "FOLLOW",
    "LABEL_AT",
    "NONE",
    "YIELD",
    "PairTable",
    "build_pair_table",
    "pair_classes",
    "rho_agreement",
    "roc_auc",
    "scene_pair_labels",
    "sign_metrics",
    "sign_summary",
]
