"""Default configuration of the FlashDreamer scene-completion job.

Launch (the embedded synthetic room, no downloads):
  python experiments/complete_scene.py --workdir runs/demo
Variants, combinable left to right: `--config configs/default.py:smoke` (seconds),
`:paper` (published settings), `:paper,smoke` (published settings at smoke size).
Override any field: `--config.schedule.angles='(10,-10,20,-20)' --config.seed=3`.
Other configs import this module (`from configs import default`).
"""

import ml_collections

import configs


def get_config(variants: str | None = None) -> ml_collections.ConfigDict:
  """Returns the config with `variants` (comma-separated names of VARIANTS) applied."""
  c = ml_collections.ConfigDict()
  c.seed = 0

  # Input view I0. An empty `image` means the embedded synthetic room (`synthetic_seed`).
  c.input = ml_collections.ConfigDict()
  c.input.image = ""  # PNG/JPEG path (8/16 bit, gray and RGBA converted).
  c.input.depth = ""  # Optional .npy (metres) or 16-bit PNG (millimetres) of I0's depth.
  c.input.depth_png_scale = 0.001  # Metres per unit of a 16-bit depth PNG.
  c.input.fx = 0.0  # Intrinsics in pixels of the ORIGINAL image; 0 = unset.
  c.input.fy = 0.0
  c.input.cx = -1.0  # -1 = image centre.
  c.input.cy = -1.0
  c.input.hfov_deg = 0.0  # Alternative to fx/fy: horizontal field of view; 0 = unset.
  # Without fx/fy/hfov_deg, the focal length comes from the image's EXIF tags
  # (fd_jax.data.exif: FocalLength with `sensor_width_mm`, FocalLengthIn35mmFilm, or
  # FocalLength with FocalPlaneXResolution), else `default_hfov_deg`.
  c.input.exif = True  # False: skip EXIF, use `default_hfov_deg`.
  c.input.sensor_width_mm = 0.0  # The camera sensor's longer side (for FocalLength); 0 = unset.
  c.input.default_hfov_deg = 60.0  # Horizontal FOV when nothing else gives the intrinsics.
  c.input.dataset = ""  # Folder in the Replica-20 layout (see README); needs `scene`.
  c.input.scene = ""  # Scene id within `dataset`, e.g. "3".
  c.input.synthetic_seed = 0  # Room of fd_jax.data.synthetic when `image` and `dataset` are empty.
  c.input.synthetic_hfov_deg = 70.0
  c.input.synthetic_width = 256  # The size the synthetic room is rendered at (it has no own).
  c.input.synthetic_height = 144
  # Working resolution: 0 = the image's own size (after the crop); one side 0 follows
  # the aspect ratio of the other. Huge photographs are shrunk to `max_side` (0 = no cap).
  c.input.width = 0
  c.input.height = 0
  c.input.max_side = 1280
  # Centre-crop to multiples of this first (1 = none; the published recipe uses 64 for
  # a network input).
  c.input.crop_multiple = 1
  c.input.pad = 0  # Padding for learned predictors; renders and losses use the unpadded part.
  # Resizing the cropped image to the working size may stretch its aspect ratio by at
  # most 1.5x; larger changes are refused unless this is set.
  c.input.allow_aspect_change = False

  c.predictor = ml_collections.ConfigDict()
  c.predictor.backend = "geometric"  # geometric (placed on the given depth) or flash3d.
  # Two Gaussians per pixel: a sharp one (exact at I0's camera) and, behind it, a wider
  # one that fills the gaps between pixel centres in rotated views (README "R0").
  c.predictor.scale_factor = 0.25  # Gaussian std dev = factor * depth / focal (pixel footprint).
  c.predictor.thickness = 0.1  # Std dev along the ray, relative to the footprint.
  c.predictor.opacity = 0.99  # Opacity of every geometric Gaussian.
  c.predictor.sh_degree = 0  # SH degree of the predicted colours (0: view-independent).
  c.predictor.second_layer = True  # A second Gaussian behind each pixel.
  # Relative depth offset of the second layer: just behind the first (hidden at I0's
  # camera and in rotations), no deeper. A moved camera sees it between the front
  # layer's pixel centres, where a layer 5 % deeper shows at the wrong parallax (several
  # pixels toward the edges of a forward view) and its rendered depth fails
  # reproject.rel_tol: forward 0.5 m 32.55 dB at 0.05, 34.00 at 0.01 (4 rooms;
  # docs/results.md "The loop's fit"). Rotations do not depend on it.
  c.predictor.second_layer_offset = 0.01
  c.predictor.second_layer_opacity = 0.99
  c.predictor.second_layer_scale_factor = 0.5  # Its footprint factor (0 = scale_factor).
  # On the near side of a depth edge (a 3x3 neighbour more than this much deeper) the
  # second Gaussian is that neighbour's surface and colour: the background extended
  # behind the edge, which moving views uncover (docs/pipeline.md "R0"). 0 = off.
  c.predictor.second_layer_edge_ratio = 0.05
  # New views' hole pixels are lifted at 1/this of the resolution (blocks of d x d pixels,
  # d^2 fewer Gaussians, d times wider): inpainted fills carry little fine detail. 1 = per
  # pixel (e.g. for a diffusion inpainter's detailed fills).
  c.predictor.new_view_downsample = 2
  # backend=flash3d: the .npz written by experiments/convert_flash3d.py (README "Flash3D").
  # Its SH degree (1) and layers come from the checkpoint; input.pad is its border padding.
  c.predictor.params = ""
  c.predictor.flash3d_layers = 0  # Gaussians per pixel to keep: 0 = all (2), 1 = surface only.
  # Keep R0's Gaussians of the input.pad band around I0, as the official Flash3D renders
  # them (they cover content just outside I0's view); new views always drop theirs.
  c.predictor.flash3d_keep_border = True

  c.schedule = ml_collections.ConfigDict()
  # Yaw angles in degrees, visited in this order (positive turns toward +x). The paper's
  # protocol is -30..30 in 10 degree steps; visiting outward and alternating keeps each
  # inpainted strip thin.
  c.schedule.angles = (10.0, -10.0, 20.0, -20.0, 30.0, -30.0)
  # A named schedule (fd_jax.completion.schedule.PRESETS: outward10, outward5, ascending,
  # published_script) replaces `angles` when set.
  c.schedule.preset = ""
  # Metres to move back after the yaw poses (the published 'backward' pose); 0 = none.
  c.schedule.backward = 0.0
  # A camera path of named moves (fd_jax.completion.paths), e.g.
  # "backward:0.5:3,turn_left:30:3" (move:amount:steps; metres or degrees; chained, each
  # in the current camera's frame). Replaces angles / preset / backward when set.
  c.schedule.path = ""
  # The point an `orbit` move turns about, metres ahead on the optical axis; 0 = I0's
  # median depth (depth.constant when I0 has no depth).
  c.schedule.orbit_pivot_m = 0.0
  # A Nerfstudio transforms.json or camera_path.json (camera-to-world, OpenGL axes;
  # fd_jax.data.trajectory) whose cameras are visited in order; replaces angles / preset /
  # backward / path. Only the poses are used (the run keeps I0's intrinsics).
  c.schedule.trajectory = ""
  # The file's world: "i0" = I0's camera frame (what a run's transforms.json holds);
  # "first" = its first camera is I0 (that camera is not visited again).
  c.schedule.trajectory_frame = "i0"
  # Warn at a step whose rendered depth is below this many metres over more than
  # `inside_warning_fraction` of the covered view: the camera sits inside geometry.
  c.schedule.inside_warning_depth_m = 0.05
  c.schedule.inside_warning_fraction = 0.5

  c.mask = ml_collections.ConfigDict()
  c.mask.alpha_threshold = 0.5  # Observed where the rendered alpha exceeds this.
  c.mask.dilate_px = 2  # Grow the hole by this many pixels to avoid seams.

  # Observed pixels of a new view are taken from I0 re-projected through the rendered
  # depth (bicubic where depth-consistent, else bilinear) instead of the scene's own
  # render; see README.
  c.reproject = ml_collections.ConfigDict()
  c.reproject.enabled = True
  c.reproject.rel_tol = 0.02  # Relative depth agreement needed at all 4 samples.

  c.caption = ml_collections.ConfigDict()
  c.caption.backend = "static"  # static (caption.prompt), mapping (JSON file) or transformers_vlm.
  c.caption.prompt = "an indoor room"  # The caption t0 of the static backend.
  c.caption.mapping_file = ""  # JSON {image file name: caption} for the `mapping` backend.
  # `transformers_vlm` (extra [vlm]): a local image-text-to-text model folder, e.g. a copy
  # of Llama-3.2-11B-Vision-Instruct, LLaVA or Qwen2-VL. `prompt` is its fallback caption.
  c.caption.model_path = ""
  c.caption.question = "Describe the scene briefly."  # What the VLM is asked about I0.
  c.caption.style = "short"  # short: one sentence (fits CLIP's 77 tokens); long: detailed.
  c.caption.temperature = 0.0  # 0 = greedy; > 0 samples, seeded by `seed`.
  c.caption.max_new_tokens = 60  # Longest caption the VLM may write.
  c.caption.dtype = "auto"  # auto (float16 on cuda, float32 on cpu), float32, float16, bfloat16.
  c.caption.device = "auto"  # auto (cuda if available), cpu, cuda, cuda:N.

  c.inpaint = ml_collections.ConfigDict()
  c.inpaint.backend = "opencv_telea"  # also opencv_ns, patchmatch, sd2_inpaint, sdxl_inpaint
  c.inpaint.radius = 5  # cv2.inpaint neighbourhood radius (pixels).
  c.inpaint.patch_size = 3  # `patchmatch` (extra [patchmatch]): patch radius in pixels.
  # `sd2_inpaint` / `sdxl_inpaint` (extra [diffusion]): a local diffusers folder, e.g. a
  # copy of stabilityai/stable-diffusion-2-inpainting. The seed comes from the run key.
  c.inpaint.model_path = ""
  c.inpaint.strength = 1.0  # 1 = repaint the hole from noise.
  c.inpaint.steps = 50  # Diffusion denoising steps.
  c.inpaint.guidance_scale = 7.5  # Classifier-free guidance weight of the prompt.
  c.inpaint.negative_prompt = ""  # What the diffusion model should avoid ("" = none).
  c.inpaint.dtype = "auto"  # auto (float16 on cuda, float32 on cpu), float32, float16, bfloat16.
  c.inpaint.device = "auto"  # auto (cuda if available), cpu, cuda, cuda:N.
  c.inpaint.work_pixels = 0  # Model input area (aspect kept, sides % 8); 0 = native (512^2 SD2).
  c.inpaint.mask_dilate_px = 4  # Model mask grown by this (render px); the output keeps `mask`.
  c.inpaint.mask_feather_px = 0  # Blend band outside the hole; 0 = observed pixels bit-exact.

  c.depth = ml_collections.ConfigDict()
  c.depth.backend = "rendered"  # New views: rendered, constant, file, transformers_depth.
  # Depth of I0: auto (the given file or the synthetic / dataset truth; without one, a
  # plane at `constant` when every pose is a pure rotation, where depth cannot change the
  # image, else an error), constant (the given depth, else a plane at `constant`), model
  # (always `depth.backend`'s estimate).
  c.depth.input_backend = "auto"
  c.depth.constant = 3.0  # Metres, for the `constant` backend.
  c.depth.align = True  # Fit scale (and shift) of new depth to the scene on observed pixels.
  c.depth.align_shift = False  # Also fit a shift (not only a scale).
  c.depth.align_iters = 10  # IRLS iterations of the robust fit.
  # `transformers_depth` (extra [depth]): a local depth-estimation model folder, e.g. a
  # copy of Depth-Anything-V2-Metric-Indoor-Large-hf.
  c.depth.model_path = ""
  c.depth.mode = "auto"  # auto (from the model config), metric (metres), relative (disparity).
  c.depth.relative_median_m = 3.0  # Relative output with no scene to align to: median depth.
  c.depth.relative_max_factor = 10.0  # Relative: depth capped at this x the farthest render.
  c.depth.dtype = "auto"  # auto (float16 on cuda, float32 on cpu), float32, float16, bfloat16.
  c.depth.device = "auto"  # auto (cuda if available), cpu, cuda, cuda:N.

  # R0's colours fitted so that its render reproduces I0 at its pixel centres and, between
  # them, I0's `interpolation` (fitted at `supersample` x I0's resolution): a least-squares
  # deconvolution of the per-pixel colours, geometry untouched (fd_jax.completion.colour_fit).
  # Moved views sample R0 between centres everywhere; on the synthetic suite this lifts
  # R0 by 1-2 dB where I0 saw (docs/results.md "R0's colour fit"). iters 0 = off.
  c.r0_fit = ml_collections.ConfigDict()
  c.r0_fit.iters = 30
  c.r0_fit.supersample = 2
  c.r0_fit.interpolation = "cubic"  # of the upsampled target: cubic or linear.
  # > 0: the supersampled view is two, yawed by +- this. Gaussians of a plane facing I0
  # tie in depth there, and one view fits their colours to one tie order (then a yaw one
  # way gains, the other way less); 1.0 balances them for 60 % more fit time.
  c.r0_fit.turn_deg = 0.0
  c.r0_fit.lr = 2e-2  # Adam rate of the SH DC coefficients (as optimise.lr_sh).

  c.optimise = ml_collections.ConfigDict()
  c.optimise.enabled = True  # Adam over all frames after each merge (the merge optimisation).
  # R0 and every lifted view already reproduce their own frames (two layers per pixel);
  # a moved view's frame is I0 re-projected bicubically, which R0's splats reproduce
  # less sharply, and 10 + 10 colour-only iterations on whole 600x340 frames pull the
  # render toward it (4 rooms' forward path 0.25 / 0.5 m, second_layer_offset 0.05: 34.72
  # / 31.98 dB at 2 + 2 with the geometry fitted, 35.38 / 32.55 at 10 + 10 without;
  # 30 + 30 no better; docs/results.md "The loop's fit").
  c.optimise.iters = 10  # Adam iterations after each merge.
  c.optimise.frames_per_iter = 2  # Frames sampled per iteration; 0 = all frames so far.
  c.optimise.always_newest = True  # The frame just merged is in every sampled batch.
  c.optimise.final_iters = 10  # Extra iterations after the last merge (0 = none).
  c.optimise.final_frames_per_iter = 2  # Frames per final iteration; 0 = all.
  # Each drawn frame larger than this many pixels is rendered and scored in a random
  # tile-aligned window of at most this many (a lifted frame's windows contain its
  # hole's centre): patch training, for full-resolution photographs (600x340 frames are
  # whole: their half-frame windows cost 0.2 dB at forward 0.5 m). 0 = whole frames.
  c.optimise.crop_pixels = 250_000
  # Render each drawn frame (or window) from the Gaussians that touch it only (the same
  # loss and gradients, less work on large scenes; fd_jax.completion.optimise).
  c.optimise.visible_only = True
  # Colours and opacities only (off), or also means, rotations and scales (on; auto: on
  # when I0's depth is a measurement, off when it is a plane). With no depth (a plane,
  # pure rotations) the geometry is unobservable and fitting it only blurs R0 (real
  # photographs +1-3 dB off); with a measured depth it cost too wherever measured: the
  # synthetic rooms' exact depth (forward path, 10 + 10 iterations in 100,000-pixel
  # windows: 34.41 / 31.86 dB on against 35.02 / 32.37 off) and the motorcycle's
  # disparity (docs/results.md).
  c.optimise.geometry = "off"
  c.optimise.lr_means = 1e-3  # Adam learning rates per parameter group:
  c.optimise.lr_quats = 1e-3
  c.optimise.lr_log_scales = 3e-3
  c.optimise.lr_opacity = 1e-2
  c.optimise.lr_sh = 2e-2
  # The loss (fd_jax.completion.losses.LOSSES: l1, the published loss, or l1_dssim =
  # (1 - w) L1 + w (1 - SSIM) as in 3DGS) and the optimiser applied per parameter group
  # at the rates above (fd_jax.completion.optimise.OPTIMIZERS: adam).
  c.optimise.loss = "l1"
  c.optimise.ssim_weight = 0.2  # w of l1_dssim (3DGS's value).
  c.optimise.optimizer = "adam"
  c.optimise.input_frame_weight = 1.0  # Weight of I0 relative to completed frames.
  c.optimise.log_every = 10  # Log the L1 loss every this many steps (and the last).

  c.render = ml_collections.ConfigDict()
  # Rasterizer tile side in pixels. 4, not the rasterizer's general default of 8: the
  # pipeline's per-pixel Gaussians span a few pixels, so smaller tiles evaluate half the
  # (pixel, Gaussian) pairs for twice the intersections (600x340 photo 74 -> 65 s, the
  # demo 56 -> 50 s; scenes of larger Gaussians are slower at 4; BENCHMARKS.md).
  c.render.tile_size = 4
  # Low-pass added to every projected covariance (px^2). 3DGS/gsplat use 0.3; 0.1 keeps
  # per-pixel Gaussians sharper (+3 dB on rotated views of the demo, see README).
  c.render.eps2d = 0.1
  c.render.capacity_margin = 1.5  # Head room when planning rasterizer capacities.
  c.render.background = (0.0, 0.0, 0.0)  # RGB behind the Gaussians (black: unobserved reads as 0).

  c.output = ml_collections.ConfigDict()
  c.output.turntable = True  # Write a yaw-sweep video of the final scene.
  c.output.turntable_frames = 24  # Frames per sweep (there and back).
  c.output.turntable_format = "mp4"  # mp4 (falls back to gif without an encoder) or gif.
  # A video of the final scene along the run's path: I0, then every pose in visiting
  # order, slerp/lerp between consecutive cameras (path.mp4; format as the turntable's):
  # auto = for a camera path (schedule.path / trajectory / general poses), not for the yaw
  # schedule, whose sweep the turntable shows; on; off.
  c.output.path_video = "auto"
  c.output.path_video_frames_per_segment = 8  # Frames from one camera to the next.
  # The scene after each step (the viewer's "after step i"): counts = no file, cameras.json
  # says how many of scene.ply's Gaussians each step had (merges only append), shown at
  # their final values; all = every step's own scene in full float32 (scenes/*.npz, ~100
  # MB each at 1200x680) and the final pytree as scene.npz; final = scene.npz only; none =
  # neither (the viewer shows the final scene only).
  c.output.step_scenes = "counts"
  # Per-step images in steps/: inpainted = the hole mask and the completed view (what the
  # fit, transforms.json and the viewer's frustums use); all = also the scene's render
  # there before inpainting (~0.7 MB a step at 1200x680).
  c.output.step_images = "inpainted"
  # The contact sheet's width at most (px): its columns are shrunk to fit (0 = full size).
  c.output.contact_sheet_width = 1920
  # zlib level of every PNG of the run (0-9; the pixels are the same at every level): 6
  # is PIL's default, 1 encodes a 1200x680 view ~3x faster into a file ~12 % larger (the
  # evaluation's, whose runs are removed after their records).
  c.output.png_compress_level = 6
  # Write files on a background thread while the next stage runs (all of them are
  # written, and any error raised, before the run commits its workdir).
  c.output.background = True
  # Also evaluate every yaw after moving back this far (metres; 0 = off): translated
  # views expose the geometry of completed regions, which pure rotations cannot.
  c.output.eval_backward = 0.0
  return configs.apply_variants(c, variants, VARIANTS)


def add_executor_fields(section: ml_collections.ConfigDict) -> None:
  """How a program runs its independent units (fd_jax/executor.py): the fields of
  `eval` (experiments/evaluate.py) and `batch` (experiments/complete_folder.py)."""
  section.executor = "local"  # local (this process, in order) or ray (one task per unit).
  # ray: "" starts a local cluster for the run, "auto" joins this machine's (`ray start`),
  # HOST:PORT joins that head node's cluster.
  section.ray_address = ""
  section.ray_cpus_per_task = 1.0  # Resources each Ray task declares (fractions allowed).
  section.ray_gpus_per_task = 0.0
  section.ray_max_retries = 3  # Re-runs of a task whose worker process died.


def smoke(c: ml_collections.ConfigDict) -> None:
  """A seconds-long run: 128x72, two poses, short optimisation."""
  c.input.width, c.input.height = 128, 72
  c.schedule.angles = (10.0, -10.0)
  c.optimise.iters = 5
  c.optimise.final_iters = 5
  c.output.turntable_frames = 6
  c.output.path_video_frames_per_segment = 2


def paper(c: ml_collections.ConfigDict) -> None:
  """The published settings: 576x320 with a 32 px border, Adam lr 1e-3 x 100 per merge
  over every frame, no depth alignment, no hole dilation, raw-render supervision."""
  c.input.width, c.input.height = 576, 320
  c.input.crop_multiple = 64
  c.input.pad = 32
  # One geometric Gaussian per pixel (the published predictor is Flash3D: backend=flash3d).
  c.predictor.scale_factor, c.predictor.second_layer = 0.5, False
  c.predictor.new_view_downsample = 1  # every pixel of a new view, whole frames
  c.optimise.crop_pixels = 0
  c.optimise.geometry = "on"  # the published code optimises every parameter
  c.predictor.sh_degree = 1
  c.optimise.iters = 100
  c.optimise.frames_per_iter = 0
  c.optimise.final_iters = 0
  c.optimise.lr_means = c.optimise.lr_quats = c.optimise.lr_log_scales = 1e-3
  c.optimise.lr_opacity = c.optimise.lr_sh = 1e-3
  c.depth.align = False
  c.mask.dilate_px = 0
  c.reproject.enabled = False  # the published code supervises with the raw render
  c.render.eps2d = 0.3  # the 3DGS / gsplat value
  c.r0_fit.iters = 0  # the published R0 is the predictor's output


VARIANTS = {"smoke": smoke, "paper": paper}
