"""Pure torch Gaussian algebra batched over leading dims: joint covariances, Cholesky, densities."""

from ipcc_sim.gaussian.joint import (
    bivariate_cov,
    bivariate_tril,
    block_diag,
    diagonal_blocks,
    expand_pairs,
    ipcc_joint_cov,
    isolate_invalid,
    kron_eye2,
    mask_pairs,
    masked_log_prob,
    mix_with_identity,
    structured_joint_cov,
)
from ipcc_sim.gaussian.linalg import (
    CholeskyResult,
    condition,
    log_prob,
    log_prob_precision_tril,
    log_prob_tril,
    safe_cholesky,
    sample,
)

__all__ = [
    "CholeskyResult",
    "bivariate_cov",
    "bivariate_tril",
    "block_diag",
    "condition",
    "diagonal_blocks",
    "expand_pairs",
    "ipcc_joint_cov",
    "isolate_invalid",
    "kron_eye2",
    "log_prob",
    "log_prob_precision_tril",
    "log_prob_tril",
    "mask_pairs",
    "masked_log_prob",
    "mix_with_identity",
    "safe_cholesky",
    "sample",
    "structured_joint_cov",
]
