"""One smoke run of the pipeline with every transformers-based backend at once.

The VLM captioner, SD2 inpainting and learned depth (tiny local models from
tests/tiny_models.py) in one `experiments/complete_scene.py :smoke` run: each backend's
real code path inside the program, with one program start instead of three. SDXL,
PatchMatch and Flash3D have their own runs in their test files.
"""

import json
import os
import subprocess
import sys

import pytest

from configs import default
from fd_jax import backends

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow
def test_smoke_run_with_vlm_caption_sd2_inpainting_and_learned_depth(tmp_path_factory):
  pytest.importorskip("torch", reason="needs the [diffusion,vlm,depth] extras")
  pytest.importorskip("diffusers", reason="needs the [diffusion] extra")
  pytest.importorskip("transformers", reason="needs the [vlm] / [depth] extras")
  import tiny_models  # pylint: disable=g-import-not-at-top
  root = tmp_path_factory.mktemp("models")
  llava = tiny_models.save_llava(root / "llava")
  sd2 = tiny_models.save_sd2_inpaint(root / "sd2")
  depth = tiny_models.save_depth_anything(root / "depth", metric=False)
  workdir = tmp_path_factory.mktemp("run") / "run"
  cmd = [sys.executable, os.path.join(ROOT, "experiments", "complete_scene.py"),
         f"--config={ROOT}/configs/default.py:smoke", f"--workdir={workdir}",
         "--config.caption.backend=transformers_vlm", f"--config.caption.model_path={llava}",
         "--config.caption.device=cpu", "--config.caption.max_new_tokens=12",
         "--config.inpaint.backend=sd2_inpaint", f"--config.inpaint.model_path={sd2}",
         "--config.inpaint.steps=2", "--config.inpaint.device=cpu",
         "--config.depth.backend=transformers_depth", f"--config.depth.model_path={depth}",
         "--config.depth.device=cpu",
         "--config.schedule.angles=(10,)", "--config.output.turntable=False"]
  proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=900)
  assert proc.returncode == 0, proc.stderr[-3000:]
  metrics = json.loads((workdir / "metrics.json").read_text())
  assert metrics["angles"]["10"]["coverage_after"] == pytest.approx(1.0)
  assert (workdir / "steps" / "01_+10_inpainted.png").is_file()
  log = (workdir / "log.txt").read_text()
  assert "depth aligned" in log  # the relative depth went through the alignment
  config = json.loads((workdir / "config.json").read_text())
  assert (config["caption"]["backend"], config["inpaint"]["backend"],
          config["depth"]["backend"]) == ("transformers_vlm", "sd2_inpaint", "transformers_depth")
  # The caption in the workdir is the model's caption of the input image.
  from fd_jax.completion import schedule  # pylint: disable=g-import-not-at-top
  from fd_jax.data import inputs
  c = default.get_config("smoke")
  c.caption.backend, c.caption.model_path = "transformers_vlm", str(llava)
  c.caption.device, c.caption.max_new_tokens = "cpu", 12
  view = inputs.load_input(c.input, schedule.evaluation_poses(
      schedule.poses_from_config(c.schedule)))
  caption = backends.make_backend(backends.CAPTIONERS, "caption", "transformers_vlm", c)(view.image)
  assert (workdir / "caption.txt").read_text().strip() == caption
