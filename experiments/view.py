r"""Shows a completion run in the browser (viser): its scenes, cameras and images.

  python experiments/view.py --workdir runs/demo            # serves; prints the URL
  python experiments/view.py --workdir runs/demo --export runs/demo_viewer
  python -m http.server -d runs/demo_viewer 8000            # the static copy, no fd_jax
The run is a workdir of experiments/complete_scene.py (it needs cameras.json). Needs the
[viewer] extra (viser). See docs/viewer.md.
"""

import threading

from absl import flags

from fd_jax import cli

ROOT = cli.repo_root(__file__)

from fd_jax import viewer  # pylint: disable=g-import-not-at-top,wrong-import-position

_WORKDIR = cli.define_workdir(help_string="The run's workdir (experiments/complete_scene.py).")
_HOST = flags.DEFINE_string("host", "127.0.0.1", "Address to serve on (0.0.0.0: every "
                            "interface).")
_PORT = flags.DEFINE_integer("port", 8080, "Port to serve on (0: any free port).")
_EXPORT = flags.DEFINE_string("export", None, "Write a static copy to this folder and "
                              "exit instead of serving.")


def main(argv):
  cli.no_extra_args(argv)
  if _EXPORT.value:
    cli.check_workdir(_EXPORT.value)
    paths = viewer.export_run(_WORKDIR.value, _EXPORT.value)
    print(f"wrote {', '.join(paths)}; serve it with: python -m http.server -d "
          f"{_EXPORT.value} 8000, then open http://localhost:8000/", flush=True)
    return
  server, _ = viewer.serve(_WORKDIR.value, host=_HOST.value, port=_PORT.value)
  print(f"viewer of {_WORKDIR.value}: http://{_HOST.value}:{server.get_port()}/ "
        "(Ctrl-C stops it)", flush=True)
  try:
    threading.Event().wait()
  except KeyboardInterrupt:
    pass
  finally:
    server.stop()


if __name__ == "__main__":
  cli.run(main)
