"""The 2D baseline `warp_depth_2d`: I0 forward-warped through its depth to a target camera.

Conventions (host side, numpy in and out):
  * image float32 [H, W, 3] in [0, 1]; depth float32 [H, W], camera z in metres of the
    source camera (a depth that is not finite or <= 0 means "no surface": not warped).
  * Cameras are `fd_jax.Camera` (`fd_jax.splatting.camera.Camera`): OpenCV axes,
    world-to-camera `viewmat`, intrinsics in pixels, pixel (u, v) centred at (u+0.5, v+0.5).
    Any rigid motion between the cameras works (rotation and translation); target and
    source may differ in size and intrinsics.

What it does. Every source pixel is lifted to 3-D with its depth, moved into the target
camera and projected; it lands at a continuous position x (target pixel-centre units).
It is splatted onto the 2x2 target pixels around x with the bilinear ("tent") weights
(1 - |dx|)(1 - |dy|), each contribution carrying the point's depth in the target camera.
Per target pixel the z-buffer keeps the nearest contribution's depth z_front and blends
the contributions within `rel_tol * z_front` of it by their weights (colour and depth).

Why a 2x2 tent and not a nearest-pixel splat:
  * Exact where it can be: for a warp that is locally a shift (a rotation, a translation
    of a fronto-parallel plane), the normalised tent splat IS bilinear interpolation of
    I0 at the back-projected point, and an integer shift reproduces I0 exactly.
  * No cracks: a target pixel receives a contribution from every source sample closer
    than 1 px in both axes, so one-pixel cracks where the warp stretches the image (up to
    2x magnification: moving toward a surface, oblique walls) close without a fill pass;
    what stays empty is wider than the source sampling, i.e. a disocclusion (or content
    I0 never framed).
  * The z-buffer takes the nearest depth over the whole footprint, so a far surface never
    shows through a near one; the price is that a near surface wins every pixel it
    touches (pixel centres up to 0.5 px outside its silhouette).
`hole` is the set of target pixels that nothing landed on (no contribution at all); the
image and depth are 0 there. The hole is what the inpainter fills.

A target much larger than the source (a 128x72 working image scored at 1200x680) would
magnify past the tent's 2x and crack: `upsampled_source` first resizes the source by the
integer factor that brings it to at least the target's size (image bilinear, depth
nearest, so no depth is invented between surfaces; intrinsics `camera.resize`).

The baseline is exact where it can be when it warps I0 at its own (the ground truth's)
resolution rather than the pipeline's working copy: `resample_depth` carries the working
depth to I0's native camera (same pose, other size and intrinsics; any crop is handled,
pixels outside the working image get no surface) by this same z-buffered splat of the
upsampled depth, so depth edges stay with the nearer surface and planes interpolate.

A 2D method has no depth where it inpainted, yet that is where its views' consistency is in
question. `fill_hole_depth` gives the hole a depth, biased to the background: each hole
pixel takes the farthest of the nearest valid depths to its left, right, top and bottom
(a disocclusion shows what lies behind the occluder; content I0 never framed continues
its neighbours).
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from fd_jax.splatting import camera as camera_lib

__all__ = ["DepthWarp", "warp_depth_2d", "upsampled_source", "resample_depth",
           "fill_hole_depth"]


class DepthWarp(NamedTuple):
  """image [H', W', 3] float32, depth [H', W'] float32 (target camera z, metres) and
  hole [H', W'] bool (nothing landed); image and depth are 0 in the hole."""
  image: np.ndarray
  depth: np.ndarray
  hole: np.ndarray


def _intrinsics(cam: camera_lib.Camera):
  return tuple(float(np.asarray(getattr(cam, k))) for k in ("fx", "fy", "cx", "cy"))


def warp_depth_2d(image, depth, src_cam: camera_lib.Camera, dst_cam: camera_lib.Camera, *,
                  rel_tol: float) -> DepthWarp:
  """I0 (`image`, `depth` at `src_cam`) seen from `dst_cam` (module docstring).

  Args:
    rel_tol: contributions within this relative depth of a pixel's nearest one are
      blended; farther ones are hidden behind it.
  """
  image = np.asarray(image, np.float32)
  depth = np.asarray(depth, np.float32)
  h, w = depth.shape
  if image.shape != (h, w, 3):
    raise ValueError(f"image {image.shape} and depth {depth.shape} do not match")
  if not rel_tol >= 0:
    raise ValueError(f"rel_tol must be >= 0, got {rel_tol}")
  fx, fy, cx, cy = _intrinsics(src_cam)
  dfx, dfy, dcx, dcy = _intrinsics(dst_cam)
  wt, ht = int(dst_cam.width), int(dst_cam.height)
  # Source camera -> target camera (float64 matrix; per-pixel work in float32).
  rel = (np.asarray(dst_cam.viewmat, np.float64) @
         np.linalg.inv(np.asarray(src_cam.viewmat, np.float64)))
  # Target homogeneous pixel coordinates of the ray of each source pixel (z = 1):
  # K_dst R K_src^-1 [u + 0.5, v + 0.5, 1], plus K_dst t / depth for the translation.
  ray_x = ((np.arange(w) + 0.5 - cx) / fx).astype(np.float32)[None, :]
  ray_y = ((np.arange(h) + 0.5 - cy) / fy).astype(np.float32)[:, None]
  k_dst = np.array([[dfx, 0.0, dcx - 0.5], [0.0, dfy, dcy - 0.5], [0.0, 0.0, 1.0]])
  m = (k_dst @ rel[:3, :3]).astype(np.float32)  # pixel centres at integers in the target
  kt = (k_dst @ rel[:3, 3]).astype(np.float32)
  with np.errstate(divide="ignore", invalid="ignore"):
    inv_d = np.where(np.isfinite(depth) & (depth > 0), np.float32(1.0) / depth, np.nan)
    hx = m[0, 0] * ray_x + m[0, 1] * ray_y + m[0, 2] + kt[0] * inv_d
    hy = m[1, 0] * ray_x + m[1, 1] * ray_y + m[1, 2] + kt[1] * inv_d
    hz = m[2, 0] * ray_x + m[2, 1] * ray_y + m[2, 2] + kt[2] * inv_d
    # A point at or behind the target camera's plane cannot be seen (NaN: no depth).
    ok = hz * depth > 1e-6
    hz = np.where(ok, hz, np.float32(1.0))
    xt, yt = hx / hz, hy / hz
    ok &= (xt > -1) & (xt < wt) & (yt > -1) & (yt < ht)
  src = np.flatnonzero(ok)
  xt, yt = xt.ravel()[src], yt.ravel()[src]
  z = (hz * depth).ravel()[src]  # the point's depth in the target camera
  j0, i0 = np.floor(xt), np.floor(yt)
  ax, ay = xt - j0, yt - i0
  j0, i0 = j0.astype(np.int64), i0.astype(np.int64)
  corners = []
  for di, dj in ((0, 0), (0, 1), (1, 0), (1, 1)):
    wc = (ax if dj else 1.0 - ax) * (ay if di else 1.0 - ay)
    ii, jj = i0 + di, j0 + dj
    keep = np.flatnonzero((wc > 0) & (ii >= 0) & (ii < ht) & (jj >= 0) & (jj < wt))
    corners.append((ii[keep] * wt + jj[keep], wc[keep], src[keep], z[keep]))
  n = ht * wt
  zfront = np.full(n, np.inf, np.float32)
  for idx, _, _, zc in corners:
    np.minimum.at(zfront, idx, zc)
  acc = np.zeros((5, n))  # weight, weighted r, g, b, weighted depth
  colours = image.reshape(-1, 3)
  for idx, wc, who, zc in corners:
    # The nearest surface and what lies within rel_tol of it.
    keep = np.flatnonzero(zc <= zfront[idx] * np.float32(1.0 + rel_tol))
    idx, wc, who, zc = idx[keep], wc[keep], who[keep], zc[keep]
    acc[0] += np.bincount(idx, weights=wc, minlength=n)
    for c in range(3):
      acc[1 + c] += np.bincount(idx, weights=wc * colours[who, c], minlength=n)
    acc[4] += np.bincount(idx, weights=wc * zc, minlength=n)
  covered = acc[0] > 0
  acc[1:] /= np.where(covered, acc[0], 1.0)
  return DepthWarp(np.moveaxis(acc[1:4], 0, -1).reshape(ht, wt, 3).astype(np.float32),
                   acc[4].reshape(ht, wt).astype(np.float32), ~covered.reshape(ht, wt))


def upsampled_source(image, depth, src_cam: camera_lib.Camera, dst_cam: camera_lib.Camera):
  """(image, depth, camera) of the source resized by the smallest integer factor k that
  makes it at least `dst_cam`'s width and height (k = 1: returned as given)."""
  image = np.asarray(image, np.float32)
  depth = np.asarray(depth, np.float32)
  h, w = depth.shape
  k = max(1, int(np.ceil(max(dst_cam.width / w, dst_cam.height / h) - 1e-9)))
  if k == 1:
    return image, depth, src_cam
  size = (w * k, h * k)
  return (cv2.resize(image, size, interpolation=cv2.INTER_LINEAR),
          cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST),
          camera_lib.resize(src_cam, w * k, h * k))


def resample_depth(depth, src_cam: camera_lib.Camera, dst_cam: camera_lib.Camera, *,
                   rel_tol: float) -> np.ndarray:
  """`depth [h, w]` of `src_cam` seen from `dst_cam` (usually the same pose at another
  size: the working depth at I0's native resolution): `upsampled_source`, then the
  z-buffered splat of `warp_depth_2d`. float32 [H', W'], 0 where nothing landed."""
  depth = np.asarray(depth, np.float32)
  zeros = np.zeros(depth.shape + (3,), np.float32)
  return warp_depth_2d(*upsampled_source(zeros, depth, src_cam, dst_cam), dst_cam,
                       rel_tol=rel_tol).depth


def _nearest_valid(depth: np.ndarray, valid: np.ndarray, reverse: bool) -> np.ndarray:
  """Per pixel, the depth of the nearest valid pixel before it along axis 1 (after it with
  `reverse`), 0 where there is none."""
  if reverse:
    return _nearest_valid(depth[:, ::-1], valid[:, ::-1], False)[:, ::-1]
  h, w = depth.shape
  last = np.maximum.accumulate(np.where(valid, np.arange(w), -1), axis=1)
  found = last >= 0
  return np.where(found, depth[np.arange(h)[:, None], np.maximum(last, 0)], 0.0)


def fill_hole_depth(depth, hole) -> np.ndarray:
  """`depth [H, W]` with each `hole` pixel (and each pixel without a positive finite depth)
  set to the farthest of the nearest valid depths along its row and column (both ways);
  0 where its row and column hold no valid pixel. float32."""
  depth = np.asarray(depth, np.float32)
  valid = ~np.asarray(hole, bool) & np.isfinite(depth) & (depth > 0)
  d = np.where(valid, depth, np.float32(0.0))
  candidates = [_nearest_valid(d, valid, False), _nearest_valid(d, valid, True),
                _nearest_valid(d.T, valid.T, False).T, _nearest_valid(d.T, valid.T, True).T]
  return np.where(valid, d, np.max(candidates, axis=0)).astype(np.float32)
