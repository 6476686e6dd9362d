"""Ray casting the room: exact ray / box hits, shading, and the rendered views.

Cameras: any object with `fx, fy, cx, cy, viewmat, width, height` (e.g.
`fd_jax.splatting.camera.Camera`), fields read with `np.asarray`; `viewmat [4,4]` is
world-to-camera, intrinsics in pixels, pixel (u, v) centred at (u + 0.5, v + 0.5).
Rays have unit camera-z direction, so the hit distance t is the camera depth (metres).

`render_view` returns `rgb [H,W,3] float32` in [0, 1] (sRGB-encoded display values;
the supersamples are blurred by a Gaussian camera PSF and averaged in LINEAR colour
before encoding) and `depth [H,W] float32`: camera-space z in metres (not ray length)
of the first surface hit by the ray through the pixel centre. The room is closed, so
every pixel hits. Shading is Lambertian from the room's point lights with hard box
shadows, a crude bounce term and ambient occlusion near corners and furniture feet.
"""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np

from fd_jax.data.synthetic.materials import MATERIALS
from fd_jax.data.synthetic.room import NUM_ROOM_FACES, Room
from fd_jax.data.synthetic.colour import linear_to_srgb
from fd_jax.data.synthetic.textures import Hits
from fd_jax.splatting import camera as camera_lib

_EPS = 1e-4   # minimum hit distance (metres) of a box, so a ray never hits its own start.


def _safe_inv(d):
  d = np.where(np.abs(d) < 1e-12, np.float32(1e-12), d)
  return (1.0 / d).astype(np.float32)


def _trace(room: Room, o, d):
  """Closest hit of rays o + t d (o [3] or [N,3], d [N,3]); returns t, surf, axis."""
  inv = _safe_inv(d)
  o = np.asarray(o, np.float32)
  if o.ndim == 1:
    ox, oy, oz = (np.float32(x) for x in o)
  else:
    ox, oy, oz = (np.ascontiguousarray(o[:, i]) for i in range(3))
  ix, iy, iz = (np.ascontiguousarray(inv[:, i]) for i in range(3))
  n = d.shape[0]
  # Room interior: exit distance along each axis.
  lo, hi = room.bounds_min, room.bounds_max
  tfar = np.stack([np.where(ix > 0, (hi[0] - ox) * ix, (lo[0] - ox) * ix),
                   np.where(iy > 0, (hi[1] - oy) * iy, (lo[1] - oy) * iy),
                   np.where(iz > 0, (hi[2] - oz) * iz, (lo[2] - oz) * iz)], 1)
  axis = np.argmin(tfar, 1)
  t = tfar[np.arange(n), axis].astype(np.float32)
  surf = 2 * axis + (d[np.arange(n), axis] > 0)
  for k in range(room.num_boxes):
    bl, bh = room.box_min[k], room.box_max[k]
    tx1, tx2 = (bl[0] - ox) * ix, (bh[0] - ox) * ix
    ty1, ty2 = (bl[1] - oy) * iy, (bh[1] - oy) * iy
    tz1, tz2 = (bl[2] - oz) * iz, (bh[2] - oz) * iz
    nx, fx_ = np.minimum(tx1, tx2), np.maximum(tx1, tx2)
    ny, fy_ = np.minimum(ty1, ty2), np.maximum(ty1, ty2)
    nz, fz_ = np.minimum(tz1, tz2), np.maximum(tz1, tz2)
    tn = np.maximum(np.maximum(nx, ny), nz)
    tf = np.minimum(np.minimum(fx_, fy_), fz_)
    hit = (tn <= tf) & (tn > _EPS) & (tn < t)
    idx = np.flatnonzero(hit)
    if idx.size:
      t[idx] = tn[idx]
      surf[idx] = NUM_ROOM_FACES + k
      axis[idx] = np.argmax(np.stack([nx[idx], ny[idx], nz[idx]], 1), 1)
  return t, surf, axis


def _occluded(room: Room, o, d, boxes):
  """Any-hit of segments o + t d, t in (0, 1), against the listed boxes."""
  inv = _safe_inv(d)
  ox, oy, oz = (np.ascontiguousarray(o[:, i]) for i in range(3))
  ix, iy, iz = (np.ascontiguousarray(inv[:, i]) for i in range(3))
  occ = np.zeros(d.shape[0], bool)
  for k in boxes:
    bl, bh = room.box_min[k], room.box_max[k]
    tx1, tx2 = (bl[0] - ox) * ix, (bh[0] - ox) * ix
    ty1, ty2 = (bl[1] - oy) * iy, (bh[1] - oy) * iy
    tz1, tz2 = (bl[2] - oz) * iz, (bh[2] - oz) * iz
    tn = np.maximum(np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2)),
                    np.minimum(tz1, tz2))
    tf = np.minimum(np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2)),
                    np.maximum(tz1, tz2))
    occ |= (tn <= tf) & (tf > 0.0) & (tn < 1.0)
  return occ


def _surface_bounds(room: Room, surf):
  lo = np.concatenate([np.broadcast_to(room.bounds_min, (NUM_ROOM_FACES, 3)), room.box_min])
  hi = np.concatenate([np.broadcast_to(room.bounds_max, (NUM_ROOM_FACES, 3)), room.box_max])
  return lo[surf], hi[surf]


def _shade(room: Room, o, d, t, surf, axis, pix_angle):
  """Linear radiance [N,3] of the hits."""
  n_rays = d.shape[0]
  m = np.arange(n_rays)
  p = (o + t[:, None] * d).astype(np.float32)
  dax = d[m, axis]
  nsign = np.where(dax > 0, -1.0, 1.0).astype(np.float32)
  dlen = np.linalg.norm(d, axis=1)
  cos = np.abs(dax) / dlen
  fw = (t * dlen * pix_angle / np.sqrt(np.maximum(cos, 0.05))).astype(np.float32)
  lo, hi = _surface_bounds(room, surf)
  mat = room.surface_material[surf]
  albedo = np.zeros((n_rays, 3), np.float32)
  emis = np.zeros((n_rays, 3), np.float32)
  order = np.argsort(mat, kind="stable")
  bounds = np.searchsorted(mat[order], np.arange(len(MATERIALS) + 1))
  for mid in range(len(MATERIALS)):
    idx = order[bounds[mid]:bounds[mid + 1]]
    if idx.size == 0:
      continue
    ctx = Hits(room, p[idx], axis[idx], nsign[idx], surf[idx], fw[idx], lo[idx], hi[idx])
    a, e = MATERIALS[mid](ctx)
    albedo[idx] = a
    if e is not None:
      emis[idx] = e

  # Lambertian lighting from the point lights, with hard shadows from the boxes.
  normal = np.zeros((n_rays, 3), np.float32)
  normal[m, axis] = nsign
  irr = np.broadcast_to(room.ambient, (n_rays, 3)).copy()
  # Crude bounce light: ceilings (normal +y, facing down) see the lit floor.
  irr *= (1.0 + 0.6 * np.maximum(normal[:, 1], 0.0) + 0.15 * np.maximum(-normal[:, 1], 0.0)
          )[:, None]
  lit_mask = np.any(albedo > 0, axis=1)
  shadow_boxes = np.flatnonzero(room.box_casts_shadow)
  for lp, lc, cast in zip(room.light_pos, room.light_rgb, room.light_casts_shadow):
    lv = lp[None, :] - p
    r2 = np.sum(lv * lv, 1)
    ndl = nsign * lv[m, axis] / np.sqrt(r2)
    ok = lit_mask & (ndl > 0)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
      continue
    vis = np.ones(idx.size, np.float32)
    if cast:
      o_s = p[idx] + 2e-3 * normal[idx]
      occ = _occluded(room, o_s, lv[idx] - 2e-3 * normal[idx], shadow_boxes)
      vis = np.where(occ, np.float32(0.0), vis)
    e = (ndl[idx] * vis / (r2[idx] + 0.3))[:, None] * lc[None, :]
    irr[idx] += e

  # Ambient occlusion: darken room corners and the floor around furniture feet.
  ao = np.ones(n_rays, np.float32)
  rm = np.flatnonzero(surf < NUM_ROOM_FACES)
  if rm.size:
    pr = p[rm]
    dd = np.minimum(pr - room.bounds_min, room.bounds_max - pr)
    dd[np.arange(rm.size), axis[rm]] = np.inf
    ao[rm] = 1.0 - 0.35 * np.exp(-np.min(dd, 1) / 0.35)
  up = np.flatnonzero((axis == 1) & (nsign < 0) & lit_mask)
  if up.size:
    pu = p[up]
    fac = np.ones(up.size, np.float32)
    for k in range(room.num_boxes):
      bl, bh = room.box_min[k], room.box_max[k]
      if bh[1] - bl[1] < 0.02:
        continue
      near = np.abs(pu[:, 1] - bh[1]) < 0.02
      if not near.any():
        continue
      ddx = np.maximum(np.maximum(bl[0] - pu[:, 0], pu[:, 0] - bh[0]), 0)
      ddz = np.maximum(np.maximum(bl[2] - pu[:, 2], pu[:, 2] - bh[2]), 0)
      dist = np.sqrt(ddx * ddx + ddz * ddz)
      fac *= np.where(near, 1.0 - 0.5 * np.exp(-dist / 0.1), 1.0)
    ao[up] *= fac
  return (albedo * irr * ao[:, None] + emis) * np.float32(room.exposure)


def _camera_fields(camera):
  fx = float(np.asarray(camera.fx))
  fy = float(np.asarray(camera.fy))
  cx = float(np.asarray(camera.cx))
  cy = float(np.asarray(camera.cy))
  viewmat = np.asarray(camera.viewmat, np.float64)
  return fx, fy, cx, cy, viewmat, int(camera.width), int(camera.height)


def _rays(fx, fy, cx, cy, viewmat, u, v):
  """World origin [3] and directions [N,3] with unit camera z (so t is camera depth)."""
  r = viewmat[:3, :3]
  o = -r.T @ viewmat[:3, 3]
  xc = ((np.asarray(u, np.float64) - cx) / fx).astype(np.float32)
  yc = ((np.asarray(v, np.float64) - cy) / fy).astype(np.float32)
  d = np.empty((xc.size, 3), np.float32)
  for i in range(3):   # d_world = R^T d_cam with d_cam = (xc, yc, 1).
    d[:, i] = np.float32(r[0, i]) * xc + np.float32(r[1, i]) * yc + np.float32(r[2, i])
  return o.astype(np.float32), d


def render_view(room: Room, camera, *, supersample: int = 3, psf_sigma_px: float = 0.5):
  """Renders `room` from `camera`.

  Colour is the image a real camera records: the scene radiance blurred by the
  camera's point-spread function (an isotropic Gaussian of `psf_sigma_px` output
  pixels, standing in for lens, sensor and demosaicing blur), then integrated over
  each pixel (the average of an s x s grid of samples), all in linear light.
  The PSF makes views band-limited like real photographs; without it (0) a box
  filtered render aliases, and even an exact homography warp of one view predicts a
  rotated view only to about 27-29 dB PSNR at 256x144 (36-37 dB with the PSF).

  Args:
    room: from `make_room`.
    camera: `fd_jax.splatting.camera.Camera` (or anything with its fields); must be inside the room.
    supersample: s >= 1, samples per pixel along each axis.
    psf_sigma_px: standard deviation of the camera PSF in output pixels (>= 0).

  Returns:
    rgb: [H, W, 3] float32 in [0, 1], sRGB-encoded.
    depth: [H, W] float32, camera-space z (metres) of the first hit of the ray through
      each pixel centre (not averaged, so depth edges stay exact).
  """
  ss = int(supersample)
  if ss < 1:
    raise ValueError(f"supersample must be >= 1, got {supersample}")
  if not psf_sigma_px >= 0:
    raise ValueError(f"psf_sigma_px must be >= 0, got {psf_sigma_px}")
  fx, fy, cx, cy, viewmat, w, h = _camera_fields(camera)
  # The PSF reaches `m` pixels beyond the frame: render that margin, crop after blurring.
  m = int(math.ceil(3.0 * psf_sigma_px))
  hm, wm = h + 2 * m, w + 2 * m
  offs = (np.arange(ss, dtype=np.float64) + 0.5) / ss
  uu = (np.arange(-m, w + m)[None, None, :, None] + offs[None, None, None, :])
  vv = (np.arange(-m, h + m)[:, None, None, None] + offs[None, :, None, None])
  uu, vv = np.broadcast_arrays(uu, vv)
  o, d = _rays(fx, fy, cx, cy, viewmat, uu.ravel(), vv.ravel())
  pix_angle = 1.0 / (0.5 * (fx + fy) * ss)
  rgb = np.zeros((hm * ss * wm * ss, 3), np.float32)
  chunk = 1 << 17
  for s0 in range(0, d.shape[0], chunk):
    dd = d[s0:s0 + chunk]
    t, surf, axis = _trace(room, o, dd)
    lin = _shade(room, o, dd, t, surf, axis, pix_angle)
    rgb[s0:s0 + chunk] = np.clip(lin, 0.0, 1.0)
  rgb = rgb.reshape(hm * ss, wm * ss, 3)
  if psf_sigma_px > 0:
    rgb = cv2.GaussianBlur(rgb, (0, 0), psf_sigma_px * ss, borderType=cv2.BORDER_REFLECT)
  rgb = rgb.reshape(hm, ss, wm, ss, 3).mean(axis=(1, 3))[m:m + h, m:m + w]
  # Depth from the pixel-centre rays.
  uc, vc = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
  oc, dcen = _rays(fx, fy, cx, cy, viewmat, uc.ravel(), vc.ravel())
  depth = np.empty(h * w, np.float32)
  for s0 in range(0, dcen.shape[0], chunk):
    depth[s0:s0 + chunk] = _trace(room, oc, dcen[s0:s0 + chunk])[0]
  return linear_to_srgb(np.clip(rgb, 0.0, 1.0)), depth.reshape(h, w)


def render_yaw_views(room: Room, camera, angles_deg: Sequence[float], **kw):
  """Renders the views of `camera` yawed by each angle (degrees, + turns toward +x).

  Returns:
    {float(angle): (rgb [H,W,3], depth [H,W])} as from `render_view`.
  """
  out = {}
  for a in angles_deg:
    out[float(a)] = render_view(room, camera_lib.rotate_yaw(camera, float(a)), **kw)
  return out
