"""Configs of the tiny in-process runs that several test files share (one pose, 64x36,
no turntable: a run in seconds once compiled, and the same shapes, so compiled once)."""

from configs import default


def one_pose_config():
  c = default.get_config("smoke")
  c.input.width, c.input.height = 64, 36
  c.schedule.angles = (10.0,)
  c.output.turntable = False
  return c
