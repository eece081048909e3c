"""Analytic expected improvement, shared by the bandit's training stop rule, the execution-time
one-step rule and the Bayesian-optimisation baseline.

Paper, section "Stopping Rule during Learning" (after Snoek et al. 2012):
``EI(a) = (mu(a) - best) * Phi(Z) + sigma(a) * phi(Z)`` with ``Z = (mu(a) - best) / sigma(a)``, where
``best`` is the highest posterior mean over the arms.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def expected_improvement(mu: np.ndarray | float, sigma: np.ndarray | float, best: float) -> np.ndarray:
    """Element-wise EI of N(mu, sigma^2) over ``best``; sigma = 0 gives max(mu - best, 0)."""
    mu = np.asarray(mu, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    if np.any(sigma < 0) or not np.all(np.isfinite(sigma)):
        raise ValueError("expected_improvement: sigma must be finite and >= 0")
    if not (np.all(np.isfinite(mu)) and np.isfinite(best)):
        raise ValueError("expected_improvement: mu and best must be finite")
    gap = mu - best
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(sigma > 0, gap / np.where(sigma > 0, sigma, 1.0), 0.0)
    ei = gap * ndtr(z) + sigma * _INV_SQRT_2PI * np.exp(-0.5 * z * z)
    return np.where(sigma > 0, ei, np.maximum(gap, 0.0))
