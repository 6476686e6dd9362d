"""Distribution metrics over image features: Frechet distance (FID) and KID.

  Features are float64 numpy arrays [n, d] (e.g. 2048-d Inception pool features of n
  images); both metrics compare the set of generated images with the set of real ones
  at one evaluation angle. Host-side numpy: they run once per table cell.

  * Frechet distance between Gaussians fitted to the two sets:
      |mu1 - mu2|^2 + tr(S1 + S2 - 2 (S1 S2)^(1/2)),
    with tr (S1 S2)^(1/2) = sum sqrt(eig(S1^(1/2) S2 S1^(1/2))) (symmetric, PSD), so no
    general matrix square root (and none of its complex round-off) is needed.
    With n of a few tens it is strongly biased upward: report n beside it.
    From the features themselves (`frechet_distance_features`), with centred features
    A [n, d], B [m, d]: tr (S1 S2)^(1/2) = sum of the singular values of
    A B^T / sqrt((n - 1)(m - 1)), exact and O(n m d) instead of O(d^3) when n, m << d.
  * KID: the unbiased estimate of MMD^2 with the cubic polynomial kernel
    k(x, y) = (x.y / d + 1)^3, averaged over subsets (all samples when n is small).
"""

from __future__ import annotations

import numpy as np

__all__ = ["feature_statistics", "frechet_distance", "frechet_distance_features", "kid"]


def feature_statistics(features) -> tuple[np.ndarray, np.ndarray]:
  """(mean [d], covariance [d, d]) with the unbiased (n - 1) normalisation."""
  f = np.asarray(features, np.float64)
  if f.ndim != 2 or f.shape[0] < 2:
    raise ValueError(f"need features [n >= 2, d], got shape {f.shape}")
  return f.mean(0), np.cov(f, rowvar=False)


def _psd_sqrt(s: np.ndarray) -> np.ndarray:
  w, v = np.linalg.eigh((s + s.T) / 2)
  return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_distance(mu1, sigma1, mu2, sigma2) -> float:
  """Frechet distance between N(mu1, sigma1) and N(mu2, sigma2) (see module doc)."""
  mu1, mu2 = np.asarray(mu1, np.float64), np.asarray(mu2, np.float64)
  s1, s2 = np.atleast_2d(sigma1).astype(np.float64), np.atleast_2d(sigma2).astype(np.float64)
  if mu1.shape != mu2.shape or s1.shape != s2.shape or s1.shape != (mu1.size, mu1.size):
    raise ValueError(f"mismatched statistics: {mu1.shape} {s1.shape} vs {mu2.shape} {s2.shape}")
  r1 = _psd_sqrt(s1)
  eig = np.linalg.eigvalsh(r1 @ s2 @ r1)
  tr_sqrt = np.sum(np.sqrt(np.clip(eig, 0.0, None)))
  diff = mu1 - mu2
  return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_sqrt)


def frechet_distance_features(real, fake) -> float:
  """Frechet distance of the Gaussians fitted to two feature sets [n, d] and [m, d]
  (unbiased covariances), through the small n x m cross matrix (see module doc)."""
  x, y = np.asarray(real, np.float64), np.asarray(fake, np.float64)
  if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1] or min(x.shape[0], y.shape[0]) < 2:
    raise ValueError(f"need features [n >= 2, d] of the same d, got {x.shape} and {y.shape}")
  a, b = x - x.mean(0), y - y.mean(0)
  na, nb = x.shape[0] - 1, y.shape[0] - 1
  tr_sqrt = np.sum(np.linalg.svd(a @ b.T, compute_uv=False)) / np.sqrt(na * nb)
  diff = x.mean(0) - y.mean(0)
  return float(diff @ diff + np.sum(a * a) / na + np.sum(b * b) / nb - 2.0 * tr_sqrt)


def kid(real, fake, *, num_subsets: int = 100, subset_size: int = 1000,
        seed: int = 0) -> tuple[float, float]:
  """(mean, std) over subsets of the unbiased polynomial-kernel MMD^2 estimate.

  Subsets have min(subset_size, n_real, n_fake) samples, drawn without replacement
  with a fixed seed; with fewer samples than `subset_size` every subset is the whole
  set and the std is 0.
  """
  x, y = np.asarray(real, np.float64), np.asarray(fake, np.float64)
  if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
    raise ValueError(f"need features [n, d] of the same d, got {x.shape} and {y.shape}")
  m = min(subset_size, x.shape[0], y.shape[0])
  if m < 2:
    raise ValueError("KID needs at least 2 samples in each set")
  d = x.shape[1]
  rng = np.random.default_rng(seed)
  full = m == x.shape[0] == y.shape[0]
  values = []
  for _ in range(1 if full else num_subsets):
    xs = x if full else x[rng.choice(x.shape[0], m, replace=False)]
    ys = y if full else y[rng.choice(y.shape[0], m, replace=False)]
    kxx = (xs @ xs.T / d + 1.0) ** 3
    kyy = (ys @ ys.T / d + 1.0) ** 3
    kxy = (xs @ ys.T / d + 1.0) ** 3
    off = 1.0 / (m * (m - 1))
    values.append(off * (kxx.sum() - np.trace(kxx)) + off * (kyy.sum() - np.trace(kyy))
                  - 2.0 * kxy.mean())
  return float(np.mean(values)), float(np.std(values))
