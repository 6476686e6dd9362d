"""FID / KID against independent references (scipy sqrtm, a direct MMD loop)."""

import numpy as np
import pytest
import scipy.linalg

from fd_jax.evaluation import distribution_metrics as dm


def _reference_fid(mu1, s1, mu2, s2):
  covmean = scipy.linalg.sqrtm(s1 @ s2).real
  diff = mu1 - mu2
  return diff @ diff + np.trace(s1 + s2 - 2 * covmean)


@pytest.mark.parametrize("d", [1, 3, 16])
def test_frechet_distance_matches_scipy_sqrtm(d):
  rng = np.random.default_rng(d)
  a, b = rng.normal(size=(d, d)), rng.normal(size=(d, d))
  s1, s2 = a @ a.T + 0.1 * np.eye(d), b @ b.T + 0.1 * np.eye(d)
  mu1, mu2 = rng.normal(size=d), rng.normal(size=d)
  assert dm.frechet_distance(mu1, s1, mu2, s2) == pytest.approx(
      _reference_fid(mu1, s1, mu2, s2), rel=1e-8, abs=1e-8)


def test_frechet_distance_known_values():
  # Same distribution: 0. Isotropic: |dmu|^2 + d (s1 - s2)^2 for std devs s1, s2.
  s = np.diag([1.0, 2.0, 3.0])
  assert dm.frechet_distance(np.zeros(3), s, np.zeros(3), s) == pytest.approx(0.0, abs=1e-9)
  got = dm.frechet_distance(np.zeros(2), 4 * np.eye(2), np.array([3.0, 4.0]), 9 * np.eye(2))
  assert got == pytest.approx(25.0 + 2 * (2.0 - 3.0) ** 2)


def test_frechet_distance_of_rank_deficient_covariances():
  # Fewer samples than dimensions (20 images, many features): singular covariances.
  rng = np.random.default_rng(0)
  x, y = rng.normal(size=(5, 12)), rng.normal(size=(5, 12)) + 0.5
  (mu1, s1), (mu2, s2) = dm.feature_statistics(x), dm.feature_statistics(y)
  got = dm.frechet_distance(mu1, s1, mu2, s2)
  assert np.isfinite(got) and got > 0
  assert got == pytest.approx(_reference_fid(mu1, s1, mu2, s2), rel=1e-5)


def test_feature_statistics_and_errors():
  f = np.arange(12.0).reshape(4, 3)
  mu, s = dm.feature_statistics(f)
  np.testing.assert_allclose(mu, f.mean(0))
  np.testing.assert_allclose(s, np.cov(f.T))
  with pytest.raises(ValueError, match="n >= 2"):
    dm.feature_statistics(np.ones((1, 3)))
  with pytest.raises(ValueError, match="mismatched"):
    dm.frechet_distance(np.zeros(2), np.eye(2), np.zeros(3), np.eye(3))


def _reference_kid(x, y):
  d = x.shape[1]
  k = lambda a, b: (a @ b / d + 1.0) ** 3
  m = x.shape[0]
  sxx = sum(k(x[i], x[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
  syy = sum(k(y[i], y[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
  sxy = sum(k(x[i], y[j]) for i in range(m) for j in range(m)) / (m * m)
  return sxx + syy - 2 * sxy


def test_kid_matches_a_direct_unbiased_mmd():
  rng = np.random.default_rng(1)
  x, y = rng.normal(size=(20, 8)), rng.normal(size=(20, 8)) + 0.3
  mean, std = dm.kid(x, y)
  assert mean == pytest.approx(_reference_kid(x, y), rel=1e-10)
  assert std == 0.0  # 20 samples < subset size: one subset, the whole set


def test_kid_is_unbiased_near_zero_for_the_same_distribution():
  rng = np.random.default_rng(2)
  vals = [dm.kid(rng.normal(size=(30, 4)), rng.normal(size=(30, 4)))[0] for _ in range(40)]
  assert abs(np.mean(vals)) < 3 * np.std(vals) / np.sqrt(len(vals))
  shifted = dm.kid(rng.normal(size=(30, 4)), rng.normal(size=(30, 4)) + 1.0)[0]
  assert shifted > 10 * np.std(vals)


def test_kid_subsets_are_seeded():
  rng = np.random.default_rng(3)
  x, y = rng.normal(size=(50, 4)), rng.normal(size=(60, 4))
  a = dm.kid(x, y, num_subsets=10, subset_size=20, seed=5)
  assert a == dm.kid(x, y, num_subsets=10, subset_size=20, seed=5)
  assert a[1] > 0
  with pytest.raises(ValueError, match="same d"):
    dm.kid(x, np.ones((5, 3)))


@pytest.mark.parametrize("n,m,d", [(20, 20, 64), (12, 30, 16), (50, 40, 8)])
def test_frechet_distance_from_features_matches_scipy_sqrtm(n, m, d):
  # Few samples in many dimensions (the evaluation's 20 images x 2048 features) and
  # the opposite: the n x m cross-matrix form against sqrtm of the full covariances.
  rng = np.random.default_rng(n + m + d)
  x = rng.normal(size=(n, d)) @ rng.normal(size=(d, d))
  y = 1.3 * rng.normal(size=(m, d)) + 0.4
  mu1, s1 = x.mean(0), np.cov(x, rowvar=False)
  mu2, s2 = y.mean(0), np.cov(y, rowvar=False)
  assert dm.frechet_distance_features(x, y) == pytest.approx(
      _reference_fid(mu1, s1, mu2, s2), rel=1e-6)
  assert dm.frechet_distance_features(x, x) == pytest.approx(0.0, abs=1e-6 * np.sum(s1))


def test_frechet_distance_from_features_errors():
  with pytest.raises(ValueError, match="n >= 2"):
    dm.frechet_distance_features(np.zeros((1, 4)), np.zeros((5, 4)))
  with pytest.raises(ValueError, match="same d"):
    dm.frechet_distance_features(np.zeros((3, 4)), np.zeros((3, 5)))
