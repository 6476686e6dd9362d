"""Stages given to the runner: an inpainter object through `Hosts`, and one registered by
name and chosen by the config; each must be the one called, its output in the run's files."""

import os

import numpy as np
import pytest
from PIL import Image

import tiny_runs
from fd_jax import backends
from fd_jax.completion import events, hosts, pipeline
from fd_jax.completion.renderer import Renderer
from fd_jax.errors import UserError

MAGENTA = np.array([1.0, 0.0, 1.0], np.float32)


_config = tiny_runs.one_pose_config


class MagentaInpainter:
  """Fills the hole with magenta and records every call."""

  def __init__(self):
    self.calls = []

  def __call__(self, image, mask, *, prompt, seed):
    self.calls.append((image.copy(), mask.copy(), prompt, seed))
    return np.where(mask[..., None], MAGENTA, image).astype(np.float32)


@pytest.fixture(scope="module")
def renderer():
  return Renderer(_config())  # shared: the two runs compile once


def _run(c, workdir, renderer, **kwargs):
  seen = []
  done = pipeline.complete(c, workdir, renderer=renderer, callbacks=[seen.append], **kwargs)
  return done, seen


def _check_inpainter_made_the_step(inpainter, done, seen, workdir):
  (step,) = [e for e in seen if isinstance(e, events.StepFinished)]
  (completed,) = [e for e in seen if isinstance(e, events.Completed)]
  (image, mask, prompt, seed), = inpainter.calls
  obs = step.observation
  np.testing.assert_array_equal(mask, obs.hole)
  np.testing.assert_array_equal(image, obs.guided)
  assert prompt == done.caption and seed == completed.seed
  fill = obs.hole & ~obs.reprojected  # the seam band keeps what I0 saw there
  assert fill.sum() > 20
  np.testing.assert_array_equal(step.completed.image[fill], np.broadcast_to(MAGENTA, (
      int(fill.sum()), 3)))
  png = np.asarray(Image.open(os.path.join(workdir, "steps", "01_+10_inpainted.png")))
  assert (png[fill] == [255, 0, 255]).all()
  assert not (png[~obs.hole] == [255, 0, 255]).all(-1).any()


@pytest.mark.slow
def test_an_inpainter_object_given_through_hosts_is_the_one_called(tmp_path, renderer):
  c = _config()
  c.inpaint.backend = "not_registered_anywhere"  # unused: the object replaces it
  inpainter = MagentaInpainter()
  workdir = str(tmp_path / "run")
  done, seen = _run(c, workdir, renderer, hosts=pipeline.Hosts(inpainter=inpainter))
  _check_inpainter_made_the_step(inpainter, done, seen, workdir)
  (started,) = [e for e in seen if isinstance(e, events.RunStarted)]
  assert started.given == ("inpaint",) and started.hosts.inpainter is inpainter
  assert isinstance(started.hosts.captioner, backends.StaticCaptioner)  # from the config
  log = open(os.path.join(workdir, "log.txt"), encoding="utf-8").read()
  assert ("note: inpaint is the given MagentaInpainter, not "
          "inpaint.backend=not_registered_anywhere") in log


@pytest.mark.slow
def test_a_registered_inpainter_chosen_by_name_is_the_one_called(tmp_path, renderer):
  c = _config()
  c.inpaint.backend = "magenta"
  inpainter, configs = MagentaInpainter(), []
  backends.register("inpaint", "magenta", lambda config: configs.append(config) or inpainter)
  try:
    workdir = str(tmp_path / "run")
    done, seen = _run(c, workdir, renderer)
  finally:
    del backends.INPAINTERS["magenta"]
  assert configs == [c]  # built once, from the run's config
  _check_inpainter_made_the_step(inpainter, done, seen, workdir)
  assert [e.given for e in seen if isinstance(e, events.RunStarted)] == [()]


def test_given_objects_skip_the_name_check_and_bad_hosts_are_refused(tmp_path):
  c = _config()
  c.inpaint.backend = "nope"
  with pytest.raises(UserError, match="unknown inpaint backend 'nope'"):
    pipeline.validate_config(c)
  pipeline.validate_config(c, pipeline.Hosts(inpainter=MagentaInpainter()))
  with pytest.raises(UserError, match="Hosts.inpainter is a str, which is not callable"):
    pipeline.validate_config(c, pipeline.Hosts(inpainter="sd2_inpaint"))
  with pytest.raises(UserError, match="hosts must be a .*Hosts, got dict"):
    pipeline.complete(c, str(tmp_path / "run"), hosts={"inpainter": MagentaInpainter()})
  with pytest.raises(UserError, match="Hosts.predictor needs an int attribute border"):
    pipeline.validate_config(c, pipeline.Hosts(inpainter=MagentaInpainter(),
                                               predictor=lambda image, depth, camera: None))
  assert not os.path.exists(tmp_path / "run")


def test_resolve_builds_only_the_missing_fields():
  c = _config()
  mine = MagentaInpainter()
  got = hosts.resolve(c, hosts.Hosts(inpainter=mine))
  assert got.inpainter is mine and isinstance(got.inpainter, MagentaInpainter)
  assert isinstance(got.depth_estimator, backends.RenderedDepth)
  assert got.predictor.border == 0 and callable(got.captioner)
  assert hosts.Hosts(captioner=len, predictor=got.predictor).given() == ("caption", "predictor")
