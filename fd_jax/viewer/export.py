"""A static copy of a run's viewer: viser's serialized scene inside viser's own client.

  DIR/index.html   viser's prebuilt web client with the recording embedded (no server:
                   open it through any static file server, `python -m http.server`)
  DIR/scene.viser  the same recording as a file, for viser's client `?playbackPath=`
The recording plays the run: R0 (the input-only scene), the scene after each merge step,
then the final scene, `seconds_per_scene` each, with the camera frustums, their images
and the camera path; the client's timeline scrubs and pauses it. GUI controls are not
recorded (viser serializes the scene only), so the static copy has no yaw slider.
"""

from __future__ import annotations

import base64
import os

from fd_jax.data import writers
from fd_jax.viewer import run as run_lib
from fd_jax.viewer import scene as scene_lib

__all__ = ["export"]


def _client_html(viser) -> str:
  path = os.path.join(os.path.dirname(viser.__file__), "client", "build", "index.html")
  with open(path, encoding="utf-8") as f:
    return f.read()


def export(run: run_lib.Run, out_dir: str, *, background=(0.0, 0.0, 0.0),
           seconds_per_scene: float = 2.0) -> list[str]:
  """Writes the static copy of `run` to `out_dir`; returns the paths written."""
  viser = scene_lib.import_viser()
  server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
  try:
    viewer = scene_lib.RunViewer(server, run, background=background, gui=False)
    for choice in viewer.choices:
      if choice.key not in viewer._nodes:  # pylint: disable=protected-access
        viewer.add_scene_node(choice.key, visible=False)
    serializer = server.get_scene_serializer()
    order = [c.key for c in viewer.choices[1:]] + [scene_lib.FINAL]
    for key in order:
      viewer.show_scene(key)
      serializer.insert_sleep(float(seconds_per_scene))
    data = serializer.serialize()
  finally:
    server.stop()
  html = _client_html(viser)
  inject = ("<script>window.__VISER_EMBED_DATA__=\""
            + base64.b64encode(data).decode("ascii")
            + "\";window.__VISER_EMBED_CONFIG__={darkMode:false};</script>")
  head_end = html.index("</head>")
  os.makedirs(out_dir, exist_ok=True)
  index = os.path.join(out_dir, "index.html")
  scene_file = os.path.join(out_dir, "scene.viser")
  with writers.atomic_write(scene_file) as f:
    f.write(data)
  with writers.atomic_write(index, "w") as f:
    f.write(html[:head_end] + inject + html[head_end:])
  return [index, scene_file]
