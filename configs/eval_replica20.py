r"""Evaluation on a folder in the Replica-20 layout (the paper's protocol, Table 1).

  python experiments/evaluate.py --config configs/eval_replica20.py \
      --config.data.root=/data/replica20 --workdir runs/eval_replica20
  # methods and variants (see `variants` below and the README):
  python experiments/evaluate.py --config configs/eval_replica20.py --workdir W \
      --config.data.root=DIR --config.methods=flashdreamer,r0_only,step5
  # one of 4 shards (an array job); then experiments/merge_results.py:
  python experiments/evaluate.py ... --config.eval.shard_index=2 --config.eval.num_shards=4
  # one Ray task per (method, scene) on a running cluster (docs/scaling.md):
  python experiments/evaluate.py ... --config.eval.executor=ray --config.eval.ray_address=auto
Every pipeline field is under `pipeline`, e.g. --config.pipeline.inpaint.backend=opencv_ns.
"""

import ml_collections

import configs
from configs import default


# warp_depth_2d's z-buffer blends the contributions within this relative depth of a
# pixel's nearest one (`reproject.rel_tol` of its method; the pipeline's own value is for
# its re-projection check): the best of 0.02-0.16 over the path protocol's five moves on
# 20 rooms (docs/results.md "The loop's fit"; a splat's neighbours on a slanted floor
# differ by more than 2 %). experiments/motorcycle_stereo.py's baseline uses it too.
WARP_DEPTH_REL_TOL = 0.12


def method(kind: str, **pipeline) -> ml_collections.ConfigDict:
  """An evaluation method: a `kind` (pipeline, r0_only, warp_inpaint_2d,
  warp_homography, warp_depth_2d) and overrides of the `pipeline` config as nested dicts, e.g.
  `method("pipeline", depth=dict(align=False))`."""
  return ml_collections.ConfigDict({"kind": kind, "pipeline": pipeline})


def get_config(variants: str | None = None) -> ml_collections.ConfigDict:
  """The evaluation config with `variants` (names of VARIANTS, comma-separated) applied."""
  c = ml_collections.ConfigDict()
  c.seed = 0

  c.data = ml_collections.ConfigDict()
  c.data.root = ""  # Folder in the Replica-20 layout (input/, gt/{angle}/).
  c.data.scenes = ""  # Comma-separated scene ids; "" = every scene of the folder.
  c.data.num_scenes = 0  # Keep the first N of those (0 = all).
  c.data.synthetic = False  # Evaluate on fd_jax's synthetic suite instead (see eval_synthetic).
  c.data.synthetic_count = 20
  c.data.synthetic_first_seed = 100
  c.data.synthetic_width = 600
  c.data.synthetic_height = 340
  c.data.synthetic_supersample = 3

  # Methods to run: comma-separated names of `variants`.
  c.methods = "flashdreamer,r0_only,warp_inpaint_2d"
  # name -> method(kind, **overrides of `pipeline` below). Kinds: pipeline (the full loop),
  # r0_only (R0 of the configured predictor rendered, holes left; `flash3d_only` is its
  # deprecated old name), warp_inpaint_2d (R0 rendered at each angle,
  # holes inpainted), warp_homography (I0 at its own resolution warped exactly by the
  # rotation's homography K R K^-1, holes inpainted by the same inpainter and prompt),
  # warp_depth_2d (I0 at its own resolution forward-warped through its depth, carried
  # there from the working resolution, with a z-buffer, holes inpainted likewise; exact
  # for translations too).
  c.variants = ml_collections.ConfigDict()
  v = c.variants
  v.flashdreamer = method("pipeline")
  v.r0_only = method("r0_only")
  v.warp_inpaint_2d = method("warp_inpaint_2d")
  v.warp_homography = method("warp_homography")
  v.warp_depth_2d = method("warp_depth_2d", reproject=dict(rel_tol=WARP_DEPTH_REL_TOL))
  v.step5 = method("pipeline", schedule=dict(preset="outward5"))  # 5 degree increments
  v.no_optimise = method("pipeline", optimise=dict(enabled=False))  # merge without Adam
  v.no_align = method("pipeline", depth=dict(align=False))
  # Depth alignment matters when new-view depth has a scale error: a constant depth
  # plane with and without the scale fit to the scene.
  v.const_depth = method("pipeline", depth=dict(backend="constant"))
  v.const_depth_no_align = method("pipeline", depth=dict(backend="constant", align=False))
  v.inpaint_ns = method("pipeline", inpaint=dict(backend="opencv_ns"))
  v.inpaint_telea = method("pipeline", inpaint=dict(backend="opencv_telea"))
  # Prompt length (only diffusion inpainters read the prompt): a short fixed caption vs
  # the dataset's caption mapping.
  v.prompt_short = method("pipeline", caption=dict(backend="static", prompt="a room"))
  v.prompt_long = method("pipeline", caption=dict(backend="mapping"))
  v.published = method("pipeline", depth=dict(align=False), mask=dict(dilate_px=0),
                       reproject=dict(enabled=False), render=dict(eps2d=0.3),
                       optimise=dict(frames_per_iter=0, final_iters=0))

  c.eval = ml_collections.ConfigDict()
  c.eval.angles = (-30.0, -20.0, -10.0, 10.0, 20.0, 30.0)  # yaw; ground truth exists for these
  # The path protocol instead (configs/eval_paths.py): "name=spec" camera paths of named
  # moves (fd_jax.completion.paths), e.g. ("forward=forward:0.5:2",); () = the yaw angles.
  c.eval.paths = ()
  c.eval.shard_index = 0  # This process evaluates scenes shard_index, +num_shards, ...
  c.eval.num_shards = 1
  # One (method, scene) unit at a time here, or one Ray task each (docs/scaling.md):
  # executor, ray_address, ray_cpus_per_task, ray_gpus_per_task, ray_max_retries.
  default.add_executor_fields(c.eval)
  # Keep each pipeline method's own workdir W/runs/{method}/{scene}/ (PLY, steps, views:
  # ~150 MB a scene at 1200x680). False: removed once the scene's record is written (the
  # tables and the report read only results/, features/ and records/).
  c.eval.keep_runs = False

  # Multi-view consistency of each method's views (fd_jax.evaluation.view_consistency):
  # pairs of consecutive evaluation views in ascending angle order.
  c.consistency = ml_collections.ConfigDict()
  c.consistency.enabled = True
  c.consistency.erode_px = 2  # Erosion of the counted reprojection mask (pixels).
  c.consistency.rel_tol = 0.02  # Relative depth agreement of the occlusion test.
  c.consistency.border_px = 15  # Frame border cropped from the flow EPE (WorldScore's).
  c.consistency.dis_preset = "medium"  # OpenCV DIS flow preset: ultrafast, fast, medium.

  c.metrics = ml_collections.ConfigDict()
  # Features of FID/KID: inception_fid (needs the [metrics] extra), auto (inception_fid
  # when installed, else none), or "" (none: FID/KID n/a).
  c.metrics.fid_extractor = "inception_fid"
  c.metrics.clip_model_path = ""  # Local CLIP ViT-B/32 (transformers); "" = CLIP n/a.
  c.metrics.device = "cpu"
  c.metrics.batch_size = 16

  # The pipeline every `pipeline` method runs (configs/default.py), changed for evaluation:
  c.pipeline = default.get_config()
  p = c.pipeline
  # The input's own resolution (input.width = height = 0, no crop): the whole
  # ground-truth frame at the size it is scored at.
  p.caption.backend = "mapping"  # input/image_prompt_mapping.json of the dataset
  p.output.turntable = False
  p.output.png_compress_level = 1  # its runs' files are removed unless eval.keep_runs
  return configs.apply_variants(c, variants, VARIANTS)


def smoke(c: ml_collections.ConfigDict) -> None:
  """3 scenes, 128x72 pipeline, short optimisation, FID only when the extra is there."""
  c.data.num_scenes = 3
  c.metrics.fid_extractor = "auto"
  p = c.pipeline
  p.input.width, p.input.height = 128, 72
  p.optimise.iters = 5
  p.optimise.final_iters = 5


def paper(c: ml_collections.ConfigDict) -> None:
  """Every pipeline method with the published settings (configs/default.py:paper)."""
  default.paper(c.pipeline)


VARIANTS = {"smoke": smoke, "paper": paper}
