"""What the runner tells its callbacks: one typed, frozen event per stage output.

A callback is any callable `callback(event) -> None` (`Callback`). One run
(`fd_jax.completion.pipeline.complete`) emits, in this order:

  RunStarted -> Captioned -> Predicted -> Covered
  for each pose, step = 1..N:
    StepStarted -> Observed -> Completed -> Lifted
    [-> FitStarted -> Message* -> Fitted]          (when optimise.enabled and iters > 0)
    -> StepFinished
  [FitStarted -> Message* -> Fitted]   step = 0: the final block (optimise.final_iters)
  -> Finished

The built-in callbacks (`fd_jax.completion.callbacks`: the timer, the workdir outputs,
the progress log) see each event first, then the caller's, in the order given. Events
carry the loop's own values, not copies (numpy images float32 [H, W, 3] in [0, 1], masks
bool [H, W], depth float32 [H, W] metres, `RunState`s with world-space scenes; see
`fd_jax.completion.stages`): treat them as read-only. A callback that raises stops the
run, and the workdir is left as it was.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, Union

import numpy as np

from fd_jax.completion import stages
from fd_jax.completion.schedule import Pose
from fd_jax.data.inputs import InputView
from fd_jax.splatting import camera as camera_lib
from fd_jax.splatting import gaussians as gs

__all__ = ["Callback", "Event", "RunStarted", "Captioned", "Predicted", "Covered",
           "StepStarted", "Observed", "Completed", "Lifted", "FitStarted", "Message",
           "Fitted", "StepFinished", "Finished"]

_event = dataclasses.dataclass(frozen=True, eq=False)  # eq=False: arrays compare by identity


@_event
class RunStarted:
  """Before the first stage. `hosts`: the run's `fd_jax.completion.hosts.Hosts`, every
  field set; `given`: the kinds ("inpaint", ...) the caller gave as objects."""

  config: object
  view: InputView
  poses: tuple[Pose, ...]
  eval_poses: tuple[Pose, ...]
  hosts: object
  given: tuple[str, ...]


@_event
class Captioned:
  """The caption t0 of I0: the prompt of every inpainting."""

  caption: str


@_event
class Predicted:
  """R0 (world = I0's camera frame) and the depth of I0 it was placed on. `plane`: that
  depth is a plane, not a measurement; `geometry`: the fits move means, rotations and
  scales (else colours and opacities only)."""

  scene: gs.GaussianScene
  depth: np.ndarray
  plane: bool
  geometry: bool


@_event
class Covered:
  """R0's coverage {Pose: bool [H, W]} at every evaluation pose (metrics' "before")."""

  observed: dict


@_event
class StepStarted:
  step: int  # 1..total
  total: int
  pose: Pose
  camera: camera_lib.Camera


@_event
class Observed:
  step: int
  pose: Pose
  observation: stages.Observation


@_event
class Completed:
  """The inpainted view, its (aligned) depth and the inpainter's seed."""

  step: int
  pose: Pose
  completed: stages.CompletedView
  seed: int


@_event
class Lifted:
  """The state after the new Gaussians joined the scene (`added` of them)."""

  step: int
  pose: Pose
  state: stages.RunState
  added: int


@_event
class FitStarted:
  step: int  # 0: the final block over all frames
  frames: int
  iters: int


@_event
class Message:
  """A progress line from inside a stage (the fit's losses every optimise.log_every)."""

  text: str


@_event
class Fitted:
  step: int  # 0: the final block
  state: stages.RunState


@_event
class StepFinished:
  """Everything one pose made: its camera, observation, completed view and the state."""

  step: int
  pose: Pose
  camera: camera_lib.Camera
  observation: stages.Observation
  completed: stages.CompletedView
  state: stages.RunState


@_event
class Finished:
  """After the last stage; the built-in callbacks write the final outputs on it."""

  state: stages.RunState


Event = Union[RunStarted, Captioned, Predicted, Covered, StepStarted, Observed, Completed,
              Lifted, FitStarted, Message, Fitted, StepFinished, Finished]


class Callback(Protocol):

  def __call__(self, event: Event) -> None:
    ...
