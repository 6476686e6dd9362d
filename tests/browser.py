"""Headless Chromium for the tests: Debian's `chromium` driven by Playwright's Python client.

No browser is downloaded: Playwright launches the system binary (`CHROMIUM`), with a
fresh profile per session and the flags a root user in a container needs. WebGL runs on
SwiftShader (software), so the viewer renders without a GPU.

  missing()            None, or what is absent ("chromium", "playwright")
  session(viewport)    context manager -> Session (a page, its console errors)
  static_server(dir)   context manager -> URL of `python -m http.server` serving dir
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request

CHROMIUM = os.environ.get("FD_JAX_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         # WebGL without a GPU: Chromium only falls back to SwiftShader when told to.
         "--enable-unsafe-swiftshader", "--use-angle=swiftshader")


# Console errors of viser's own client that do not depend on the scene: its splat quad
# geometry has a 2-component "position" attribute, so three.js's frustum culling computes
# a NaN bounding sphere for it and logs this (the splats still draw; tested by PSNR).
KNOWN_CLIENT_ERRORS = ("THREE.BufferGeometry.computeBoundingSphere(): Computed radius is NaN",)


def unexpected(errors) -> list:
  """The console errors that are not KNOWN_CLIENT_ERRORS."""
  return [e for e in errors if not e.startswith(KNOWN_CLIENT_ERRORS)]


def missing() -> str | None:
  """What the browser tests lack, or None."""
  if not os.path.isfile(CHROMIUM):
    return "chromium (apt-get install -y chromium)"
  try:
    import playwright.sync_api  # pylint: disable=g-import-not-at-top,unused-import
  except ImportError:
    return "playwright (pip install playwright; no browser download needed)"
  return None


@dataclasses.dataclass
class Session:
  page: object  # playwright.sync_api.Page
  errors: list  # console errors and uncaught page errors, as text

  def goto(self, url: str, *, timeout_s: float = 60.0):
    self.page.goto(url, wait_until="load", timeout=timeout_s * 1000)

  def wait_for(self, js: str, *, timeout_s: float = 60.0):
    """Waits until the JavaScript expression `js` is truthy."""
    self.page.wait_for_function(js, timeout=timeout_s * 1000, polling=200)

  def screenshot(self, path: str | None = None, selector: str | None = None, *,
                 full_page: bool = False) -> bytes:
    if selector:
      return self.page.locator(selector).first.screenshot(path=path, animations="disabled",
                                                         timeout=60_000)
    return self.page.screenshot(path=path, animations="disabled", full_page=full_page,
                                timeout=60_000)


@contextlib.contextmanager
def session(viewport=(1280, 720)):
  """A fresh headless Chromium page of `viewport` (CSS px, device scale 1)."""
  from playwright.sync_api import sync_playwright  # pylint: disable=g-import-not-at-top
  with tempfile.TemporaryDirectory(prefix="fd_jax_chromium_") as profile, \
      sync_playwright() as p:
    context = p.chromium.launch_persistent_context(
        profile, executable_path=CHROMIUM, headless=True, args=list(FLAGS),
        viewport={"width": int(viewport[0]), "height": int(viewport[1])},
        device_scale_factor=1, chromium_sandbox=False)
    try:
      page = context.pages[0] if context.pages else context.new_page()
      errors = []
      page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
      page.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
      yield Session(page, errors)
    finally:
      context.close()


def free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


@contextlib.contextmanager
def static_server(directory: str):
  """`python -m http.server` on 127.0.0.1 serving `directory`; yields its URL."""
  port = free_port()
  proc = subprocess.Popen([sys.executable, "-m", "http.server", str(port), "--bind",
                           "127.0.0.1", "--directory", directory],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
  url = f"http://127.0.0.1:{port}/"
  try:
    deadline = time.monotonic() + 20
    while True:
      try:
        with urllib.request.urlopen(url, timeout=2):
          break
      except OSError:
        if time.monotonic() > deadline or proc.poll() is not None:
          raise RuntimeError(f"http.server on port {port} did not start") from None
        time.sleep(0.1)
    yield url
  finally:
    proc.terminate()
    proc.wait(timeout=10)
