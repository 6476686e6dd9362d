"""The focal length of a photograph from its EXIF tags, in pixels of the stored image.

  Tags are read from the Exif sub-IFD (where cameras write them), else from IFD0, with
  Pillow; the pixels are the file's as stored (fd_jax does not apply the EXIF
  orientation), so the image's x axis is the sensor's as recorded. Sources, first match:
  1. `FocalLength` (mm) with a sensor width given by the user (`sensor_width_mm`, the
     sensor's longer side): fx = f * long side px / sensor width.  ("exif_focal_sensor")
  2. `FocalLengthIn35mmFilm` (mm, 35 mm equivalent): the 36 mm width of the 35 mm frame
     spans the image's longer side, fx = f35 * long side px / 36.  ("exif_35mm")
     Makers that define the equivalent by the diagonal (43.27 mm) agree with this for
     3:2 images; for a 4:3 image this fx is 4% below theirs (a slightly wider view).
  3. `FocalLength` with `FocalPlaneXResolution` (pixels per `FocalPlaneResolutionUnit`
     on the sensor, for an image of `ExifImageWidth` pixels, else the file's width):
     fx = f * resolution / unit in mm * width / ExifImageWidth.  ("exif_focal_sensor")
  Missing, zero, non-finite or unreadable tags count as absent: None is returned.
"""

from __future__ import annotations

import dataclasses
import logging
import math

from PIL import ExifTags, Image

__all__ = ["ExifFocal", "focal_from_exif", "read_tags", "FILM_35MM_WIDTH_MM"]

FILM_35MM_WIDTH_MM = 36.0  # The 35 mm film frame is 36 x 24 mm.
# FocalPlaneResolutionUnit -> millimetres (2 inch and 3 cm are EXIF's; 4 mm and 5 um are
# written by some cameras).
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}
_TAGS = {"FocalLength": ExifTags.Base.FocalLength,
         "FocalLengthIn35mmFilm": ExifTags.Base.FocalLengthIn35mmFilm,
         "FocalPlaneXResolution": ExifTags.Base.FocalPlaneXResolution,
         "FocalPlaneResolutionUnit": ExifTags.Base.FocalPlaneResolutionUnit,
         "ExifImageWidth": ExifTags.Base.ExifImageWidth}


@dataclasses.dataclass(frozen=True)
class ExifFocal:
  """fx in pixels of the stored image; `source` "exif_35mm" or "exif_focal_sensor";
  `detail` says which tags (and values) gave it."""
  fx: float
  source: str
  detail: str


def _positive(value) -> float | None:
  try:
    out = float(value)
  except (TypeError, ValueError, ZeroDivisionError):
    return None
  return out if math.isfinite(out) and out > 0 else None


def read_tags(path: str) -> dict[str, float]:
  """The focal-length tags of the image at `path` that are present and positive."""
  try:
    with Image.open(path) as im:
      exif = im.getexif()
      sub = exif.get_ifd(ExifTags.IFD.Exif)
  except Exception as e:  # pylint: disable=broad-except
    logging.info("no EXIF read from %s: %s", path, e)
    return {}
  out = {}
  for name, tag in _TAGS.items():
    value = _positive(sub.get(tag, exif.get(tag)))
    if value is not None:
      out[name] = value
  return out


def focal_from_exif(path: str, width: int, height: int, *,
                    sensor_width_mm: float = 0.0) -> ExifFocal | None:
  """fx (px) of the `width` x `height` stored image at `path` from EXIF, or None."""
  tags = read_tags(path)
  focal = tags.get("FocalLength")
  long_side = max(width, height)
  if focal and sensor_width_mm > 0:
    return ExifFocal(focal * long_side / sensor_width_mm, "exif_focal_sensor",
                     f"FocalLength {focal:g} mm, input.sensor_width_mm {sensor_width_mm:g}")
  f35 = tags.get("FocalLengthIn35mmFilm")
  if f35:
    return ExifFocal(f35 * long_side / FILM_35MM_WIDTH_MM, "exif_35mm",
                     f"FocalLengthIn35mmFilm {f35:g} mm")
  resolution = tags.get("FocalPlaneXResolution")
  unit_mm = _UNIT_MM.get(int(tags.get("FocalPlaneResolutionUnit", 2)))
  if focal and resolution and unit_mm:
    recorded = tags.get("ExifImageWidth", width)
    px_per_mm = resolution / unit_mm * width / recorded
    return ExifFocal(focal * px_per_mm, "exif_focal_sensor",
                     f"FocalLength {focal:g} mm, sensor width {width / px_per_mm:.4g} mm "
                     "from FocalPlaneXResolution")
  return None
