"""The browser viewer of a completion run (the optional [viewer] extra: viser).

  splats   GaussianScene -> (centers, covariances, rgbs, opacities) for viser (numpy)
  run      a run's workdir (cameras.json, scene files, step images) as `Run`
  layout   frustum size, the first view and the drawn camera path (numpy)
  scene    the viser scene: splats, camera frustums with images, the path, the GUI
  export   a static copy (viser's serialized scene in its own client)
`serve(workdir)` starts a server; `export_run(workdir, out_dir)` writes the static copy.
Only `scene` and `export` import viser, and only when called.
"""

from __future__ import annotations

import errno
import socket

from fd_jax.errors import UserError
from fd_jax.viewer import run as run_lib
from fd_jax.viewer import splats
from fd_jax.viewer.splats import to_viser

__all__ = ["to_viser", "splats", "load_run", "serve", "export_run", "check_port"]

load_run = run_lib.load_run


def check_port(host: str, port: int) -> None:
  """UserError when `port` on `host` is taken (viser would silently take the next one)."""
  if port == 0:
    return
  with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
    try:
      s.bind((host, int(port)))
    except OSError as e:
      if e.errno == errno.EADDRINUSE:
        raise UserError(f"port {port} on {host} is busy (another viewer?); pass "
                        "--port=N for another, or --port=0 for any free one") from None
      raise UserError(f"cannot serve on {host}:{port}: {e.strerror}") from None


def serve(workdir: str, *, host: str = "127.0.0.1", port: int = 8080):
  """(viser server, RunViewer) of the run in `workdir`, serving until `server.stop()`."""
  from fd_jax.viewer import scene as scene_lib  # pylint: disable=g-import-not-at-top
  run = run_lib.load_run(workdir)
  viser = scene_lib.import_viser()
  check_port(host, port)
  server = viser.ViserServer(host=host, port=int(port), verbose=False)
  if port and server.get_port() != int(port):  # taken between the check and the bind
    server.stop()
    raise UserError(f"port {port} on {host} is busy; pass --port=N for another")
  try:
    server.gui.configure_theme(show_share_button=False, show_logo=False)
    server.gui.main_panel.dock_right()  # beside the canvas, not over it
    view = scene_lib.RunViewer(server, run, background=run.background)
  except BaseException:
    server.stop()
    raise
  return server, view


def export_run(workdir: str, out_dir: str) -> list[str]:
  """Writes the static copy of the run in `workdir` to `out_dir` (see `export`)."""
  from fd_jax.viewer import export as export_lib  # pylint: disable=g-import-not-at-top
  run = run_lib.load_run(workdir)
  return export_lib.export(run, out_dir, background=run.background)
