"""Multi-view consistency of a method's views: pose-known reprojection and flow round trips.

Conventions (host side, numpy in and out):
  * Images float32 [H, W, 3] in [0, 1]; depths float32 [H, W], camera z in metres (not
    ray length); a depth that is not finite or <= 0 means "no surface here".
  * Cameras are `fd_jax.Camera` (`fd_jax.splatting.camera.Camera`): OpenCV axes,
    world-to-camera `viewmat`, intrinsics in pixels, pixel (u, v) centred at (u+0.5, v+0.5).
  * Masks bool [H, W]. `unseen_b` is True where the input view I0 did NOT see B's pixel
    (the region only the method itself made up: where consistency is in question).

Pose-known reprojection consistency of a pair (A, B) of one method's views
(`reprojection_consistency`): every pixel of B is lifted with B's depth (a 3D method: the
completed scene's rendered depth at B; a 2D method: I0's depth carried to B), projected
into A and A is sampled there bilinearly (`fd_jax.completion.reproject.backward_warp`,
cubic off). The PSNR of B against that sample counts the pixels that
  - have a surface in B, land in front of A and inside A (bilinear footprint inside),
  - are not occluded in A: A's depth agrees with the point's depth in A within `rel_tol`
    (relative) at all four bilinear samples,
  - I0 did not see (`unseen_b`),
with that mask eroded by `erode_px` (a (2p+1)^2 square; the image border does not erode),
so edges of the mask where bilinear samples mix across a boundary do not count.
For a pure rotation (A and B share a centre) the map is the homography K_A R K_B^-1, exact
with no depth at all (`rotation_consistency`; no occlusion test is needed).
An empty mask gives psnr None and count 0 (None so the value stays valid JSON).

Photometric consistency as the WorldScore benchmark defines it (`flow_consistency`,
`path_flow_consistency`): the forward-backward optical-flow end-point error between
consecutive frames, EPE(p) = |f12(p) + f21(p + f12(p))| in pixels, f21 sampled bilinearly
at the forward-displaced point (replicated at the image border), averaged over the pixels
at least `border_px` from the frame edge (WorldScore crops 15 px). Flow is OpenCV's DIS
(`cv2.DISOpticalFlow_create`, preset `dis_preset`: "ultrafast", "fast" or "medium"; MEDIUM
is the densest and most accurate of the three, no learned weights) on grayscale uint8
frames (the images rounded to 8 bit, then ITU-R BT.601 luma as `cv2.cvtColor` computes it).
WorldScore uses a learned flow network (SEA-RAFT) and samples f21 at the rounded point;
figures from here compare between methods here, not with WorldScore's published numbers.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import cv2
import numpy as np

from fd_jax.completion import reproject
from fd_jax.errors import UserError
from fd_jax.evaluation import metrics
from fd_jax.splatting import camera as camera_lib

__all__ = ["PairConsistency", "PathConsistency", "reprojection_consistency",
           "rotation_consistency", "forward_backward_epe", "dis_flow", "flow_consistency",
           "path_flow_consistency", "DIS_PRESETS"]

DIS_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
               "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
               "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}


class PairConsistency(NamedTuple):
  """psnr (dB; None when count is 0) of B against A sampled at B's pixels, over `count`
  pixels of `mask [H_B, W_B]`; `warped [H_B, W_B, 3]` is A sampled at B (0 where A shows
  nothing of B's pixel)."""
  psnr: float | None
  count: int
  mask: np.ndarray
  warped: np.ndarray


class PathConsistency(NamedTuple):
  """Forward-backward flow EPE (px) of each consecutive pair of a path and their mean."""
  epe: list[float]
  mean: float


def _surface_depth(depth) -> np.ndarray:
  d = np.asarray(depth, np.float32)
  return np.where(np.isfinite(d) & (d > 0), d, np.float32(0.0))


def _erode(mask: np.ndarray, pixels: int) -> np.ndarray:
  if pixels <= 0:
    return mask
  kernel = np.ones((2 * pixels + 1, 2 * pixels + 1), np.uint8)
  # OpenCV's default border for erosion is the maximum: the image edge does not erode.
  return cv2.erode(mask.astype(np.uint8), kernel) > 0


def _check_view(name: str, image, cam: camera_lib.Camera, depth=None) -> None:
  size = (int(cam.height), int(cam.width))
  if np.shape(image) != size + (3,) or (depth is not None and np.shape(depth) != size):
    shapes = f"image {np.shape(image)}" + ("" if depth is None else f", depth {np.shape(depth)}")
    raise ValueError(f"view {name}: {shapes} do not match its {size[1]}x{size[0]} camera")


def _score(image_b, warped, valid, unseen_b, erode_px: int) -> PairConsistency:
  image_b = np.asarray(image_b, np.float32)
  unseen_b = np.asarray(unseen_b, bool)
  if unseen_b.shape != image_b.shape[:2]:
    raise ValueError(f"unseen_b has shape {unseen_b.shape}, B's image {image_b.shape[:2]}")
  mask = _erode(np.asarray(valid, bool) & unseen_b, int(erode_px))
  count = int(mask.sum())
  psnr = float(metrics.psnr(image_b, warped, mask)) if count else None
  return PairConsistency(psnr, count, mask, np.asarray(warped, np.float32))


def reprojection_consistency(image_a, depth_a, cam_a: camera_lib.Camera, image_b, depth_b,
                             cam_b: camera_lib.Camera, unseen_b, *, rel_tol: float,
                             erode_px: int) -> PairConsistency:
  """PSNR of view B against view A warped to B through B's depth (module docstring).

  Args:
    image_a, depth_a, cam_a: view A ([H_A, W_A, 3], [H_A, W_A], its camera).
    image_b, depth_b, cam_b: view B (sizes may differ from A's).
    unseen_b: [H_B, W_B] bool, True where I0 did not see B's pixel.
    rel_tol: relative depth agreement at A's four bilinear samples (occlusion test).
    erode_px: erosion of the counted mask, pixels.
  """
  _check_view("A", image_a, cam_a, depth_a)
  _check_view("B", image_b, cam_b, depth_b)
  warped, valid = reproject.backward_warp(np.asarray(image_a, np.float32),
                                          _surface_depth(depth_a), cam_a,
                                          _surface_depth(depth_b), cam_b, rel_tol=rel_tol,
                                          cubic=False)
  return _score(image_b, np.asarray(warped), np.asarray(valid), unseen_b, erode_px)


def rotation_consistency(image_a, cam_a: camera_lib.Camera, image_b, cam_b: camera_lib.Camera,
                         unseen_b, *, erode_px: int) -> PairConsistency:
  """`reprojection_consistency` for cameras with one centre: the exact homography, no depth.

  Raises ValueError when the camera centres differ.
  """
  _check_view("A", image_a, cam_a)
  _check_view("B", image_b, cam_b)
  # B pixel (OpenCV convention, centre at integers) -> A pixel.
  hom = reproject.rotation_homography(cam_b, cam_a)
  hb, wb = cam_b.height, cam_b.width
  ys, xs = np.mgrid[0:hb, 0:wb].astype(np.float64)
  p = np.stack([xs, ys, np.ones_like(xs)], -1) @ hom.T
  in_front = p[..., 2] > 1e-9  # the third coordinate is the ray's z in A (scaled)
  w3 = np.where(in_front, p[..., 2], 1.0)
  u, v = p[..., 0] / w3, p[..., 1] / w3
  image_a = np.asarray(image_a, np.float32)
  ha, wa = image_a.shape[:2]
  eps = 1e-3  # as backward_warp: border pixel centres land at 0 or w - 1 up to rounding
  inside = in_front & (u >= -eps) & (u <= wa - 1 + eps) & (v >= -eps) & (v <= ha - 1 + eps)
  mu = np.where(inside, u, -1.0).astype(np.float32)
  mv = np.where(inside, v, -1.0).astype(np.float32)
  warped = cv2.remap(image_a, mu, mv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
  warped = np.where(inside[..., None], warped, np.float32(0.0))
  return _score(image_b, warped, inside, unseen_b, erode_px)


# -- WorldScore photometric consistency -------------------------------------------------------

def _gray_u8(frame) -> np.ndarray:
  f = np.asarray(frame, np.float32)
  if f.ndim != 3 or f.shape[-1] != 3:
    raise ValueError(f"a frame must be [H, W, 3], got {f.shape}")
  u8 = np.round(np.clip(f, 0.0, 1.0) * 255.0).astype(np.uint8)
  return cv2.cvtColor(u8, cv2.COLOR_RGB2GRAY)


def dis_flow(frame1, frame2, *, dis_preset: str) -> np.ndarray:
  """Dense flow [H, W, 2] float32 (dx, dy in pixels) from frame1 to frame2 (OpenCV DIS)."""
  if dis_preset not in DIS_PRESETS:
    raise UserError(f"unknown DIS preset {dis_preset!r}; use one of {', '.join(DIS_PRESETS)}")
  dis = cv2.DISOpticalFlow_create(DIS_PRESETS[dis_preset])
  return dis.calc(_gray_u8(frame1), _gray_u8(frame2), None)


def forward_backward_epe(flow12, flow21) -> np.ndarray:
  """EPE(p) = |f12(p) + f21(p + f12(p))| [H, W] float32, f21 sampled bilinearly (flows
  [H, W, 2] in pixels, OpenCV convention: pixel p's centre at its integer index)."""
  flow12 = np.asarray(flow12, np.float32)
  flow21 = np.asarray(flow21, np.float32)
  h, w = flow12.shape[:2]
  ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
  back = cv2.remap(flow21, xs + flow12[..., 0], ys + flow12[..., 1], cv2.INTER_LINEAR,
                   borderMode=cv2.BORDER_REPLICATE)
  return np.linalg.norm(flow12 + back, axis=-1)


def _check_border(shape, border_px: int) -> None:
  h, w = shape[:2]
  if border_px < 0 or 2 * border_px >= min(h, w):
    raise UserError(f"flow border crop of {border_px} px leaves nothing of a {w}x{h} frame; "
                    "use a border below half the smaller side")


def flow_consistency(frame1, frame2, *, dis_preset: str, border_px: int) -> float:
  """Mean forward-backward EPE (px) of two consecutive frames, `border_px` cropped."""
  if np.shape(frame1) != np.shape(frame2):
    raise UserError(f"consecutive frames differ in size: {np.shape(frame1)} vs "
                    f"{np.shape(frame2)}; render every frame of a path at one size")
  _check_border(np.shape(frame1), int(border_px))
  b = int(border_px)
  epe = forward_backward_epe(dis_flow(frame1, frame2, dis_preset=dis_preset),
                             dis_flow(frame2, frame1, dis_preset=dis_preset))
  h, w = epe.shape
  return float(np.mean(epe[b:h - b, b:w - b], dtype=np.float64))


def path_flow_consistency(frames: Sequence, *, dis_preset: str,
                          border_px: int) -> PathConsistency:
  """`flow_consistency` of each consecutive pair of `frames` (>= 2) and their mean."""
  if len(frames) < 2:
    raise UserError(f"flow consistency needs a path of at least 2 frames, got {len(frames)}")
  epe = [flow_consistency(a, b, dis_preset=dis_preset, border_px=border_px)
         for a, b in zip(frames[:-1], frames[1:])]
  return PathConsistency(epe, float(np.mean(epe)))
