$schema: "https://json-schema.org/draft/2020-12/schema"
title: JacobianAvatar pipeline configuration
description: >
  Validated by workflow/rules/common.smk (snakemake.utils.validate), which also fills in the
  defaults given here. Presets in config/*.yaml override parts of config/config.yaml.
type: object
additionalProperties: false
required: [datasets]

properties:
  datasets:
    description: >
      Datasets by name. Results land in results/{dataset}/{subject}/. Dataset and subject names are
      letters, digits, "_" and "-", with single dots between them (no leading or trailing dot, no "..",
      no "/"), so that no result can land outside results/ or in another dataset's folder.
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[A-Za-z0-9_-]+(\\.[A-Za-z0-9_-]+)*$"}
    additionalProperties:
      type: object
      additionalProperties: false
      required: [root, subjects]
      # The "video" reader (the default) accepts only the reader_options listed below: a typo fails here.
      if: {properties: {reader: {enum: [video, folder]}}}
      then: {properties: {reader_options: {propertyNames: {enum: [stride, max_frames, resize, train_fraction, source]}}}}
      properties:
        root:
          description: Folder holding one sub-folder per subject, {root}/{subject}/ (docs/data-format.md).
          type: string
        reader:
          description: >
            Reader that turns a subject folder into frames.zarr, by name in the avatar.io.readers
            registry ("video" = video file or image folder plus cameras.npz and poses.npz;
            "synthetic" = always generate the synthetic subject).
          type: string
          default: video
        reader_options:
          description: Options passed to the reader (those listed are the "video" reader's; for it, no other key is allowed).
          type: object
          default: {}
          properties:
            stride:
              description: Keep every k-th frame.
              type: integer
              minimum: 1
              default: 1
            max_frames:
              description: Keep at most this many frames after striding (0 = all).
              type: integer
              minimum: 0
              default: 0
            resize:
              description: Resize frames so the long side has this many pixels, or to [H, W], scaling K (0 = native size).
              type: [integer, array]
              minimum: 0
              items: {type: integer, minimum: 1}
              minItems: 2
              maxItems: 2
              default: 0
            train_fraction:
              description: Share of the kept frames in the train split (the first ones) when the subject has no split.json (reader default 0.8).
              type: number
              exclusiveMinimum: 0
              maximum: 1
            source:
              description: Which input to read when the folder holds several (video.mp4, video.avi or images); unset or null picks the only one present.
              type: [string, "null"]
              enum: [video.mp4, video.avi, images, null]
        synthetic_fallback:
          description: >
            Dataset-wide default: when a subject's folder is missing, generate the synthetic
            stand-in (a loud warning, recorded in provenance and in metrics.csv's data_source).
          type: boolean
          default: false
        subjects:
          description: Subjects by name (the folder name under root; a safe name as for datasets), each with optional overrides.
          type: object
          minProperties: 1
          propertyNames: {pattern: "^[A-Za-z0-9_-]+(\\.[A-Za-z0-9_-]+)*$"}
          additionalProperties:
            type: [object, "null"]
            additionalProperties: false
            properties:
              synthetic_fallback:
                description: Per-subject override of the dataset's synthetic_fallback.
                type: boolean

  synthetic:
    description: The synthetic subject generator (avatar/synth), used by the fallback and by reader "synthetic".
    type: object
    default: {}
    additionalProperties: false
    properties:
      seed:
        description: Random seed; the same seed gives the same subject bit for bit.
        type: integer
        default: 0
      n_frames:
        description: Number of frames.
        type: integer
        minimum: 2
        default: 48
      height:
        description: Image height in pixels.
        type: integer
        minimum: 16
        default: 256
      width:
        description: Image width in pixels.
        type: integer
        minimum: 16
        default: 256
      phenotype:
        description: Anny phenotype of the subject (label -> value in [0, 1], e.g. gender, age, muscle, weight, height, proportions); it should differ from the template's.
        type: object
        default: {gender: 0.3, age: 0.5, muscle: 0.7, weight: 0.7, height: 0.6, proportions: 0.5}
        additionalProperties:
          type: number
          minimum: 0
          maximum: 1
      garment_torso_mm:
        description: Shirt thickness over torso and arms, in millimetres.
        type: number
        minimum: 0
        default: 12.0
      garment_legs_mm:
        description: Trouser thickness over the legs, in millimetres.
        type: number
        minimum: 0
        default: 8.0
      wrinkle_amplitude_mm:
        description: Pose-dependent wrinkle amplitude at full joint bend, in millimetres.
        type: number
        minimum: 0
        default: 10.0
      motion:
        description: Procedural motion ("turn_and_bend" = a full turn while elbows and knees bend).
        type: string
        default: turn_and_bend
      pose_noise_deg:
        description: Standard deviation of the rotation noise added to each joint of the poses handed to the pipeline, in degrees.
        type: number
        minimum: 0
        default: 3.0
      trans_noise_m:
        description: Standard deviation of the root-translation noise, in metres.
        type: number
        minimum: 0
        default: 0.01
      subdivide:
        description: Midpoint subdivisions of the Anny body before dressing, so the mesh resolves the wrinkles (1 = 53k vertices).
        type: integer
        minimum: 0
        default: 1
      motion_params:
        description: "Overrides of the motion parameters (avatar.synth.motion.TurnAndBendParams), for example {knee_deg: 60}."
        type: object
        default: {}
      camera_distance_m:
        description: Distance of the static camera from the body's centre, in front of it.
        type: number
        exclusiveMinimum: 0
        default: 3.0
      fov_deg:
        description: Vertical field of view in degrees; null fits the focal length so the whole motion stays in frame.
        type: [number, "null"]
        default: null
      frame_margin:
        description: Fraction of the half-image kept free around the body when fitting the focal length.
        type: number
        minimum: 0
        maximum: 0.9
        default: 0.08
      light_dir:
        description: World direction from the body toward the directional light.
        type: array
        items: {type: number}
        minItems: 3
        maxItems: 3
        default: [0.4, 0.6, 0.7]
      ambient:
        description: Ambient share of the Lambertian shading.
        type: number
        minimum: 0
        maximum: 1
        default: 0.35
      texture_scale_m:
        description: Period of the body's checker texture in metres (one cell is half of it).
        type: number
        exclusiveMinimum: 0
        default: 0.08
      train_fraction:
        description: Share of frames in the train split (the first frames); the rest are test.
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 1
        default: 0.8
      supersample:
        description: Images are rendered at this many samples per pixel side and box-filtered down (antialiased edges and texture, as a camera integrates over its pixels); ground truth stays point-sampled.
        type: integer
        minimum: 1
        maximum: 4
        default: 2
      batch_frames:
        description: Frames rendered at once while generating (memory against speed).
        type: integer
        minimum: 1
        default: 8
      device:
        description: Torch device of the generation; CPU by default, so a seed gives the same bits everywhere.
        type: string
        default: cpu

  template:
    description: Body template exported by build_template.
    type: object
    default: {}
    additionalProperties: false
    properties:
      model:
        description: Body model; "anny" is built in.
        type: string
        enum: [anny]
        default: anny
      phenotype:
        description: Anny phenotype of the template (label -> value in [0, 1]); empty = Anny's default body.
        type: object
        default: {}
        additionalProperties:
          type: number
          minimum: 0
          maximum: 1

  models:
    description: User-provided ONNX model files for the pseudo-labels; an empty or missing path falls back to the OpenCV method with one warning, a model with the wrong signature stops with an error.
    type: object
    default: {}
    additionalProperties: false
    properties:
      sapiens_seg:
        description: Sapiens segmentation ONNX (input [B,3,1024,768] normalised RGB; output 28-class logits).
        type: string
        default: ""
      sapiens_normal:
        description: Sapiens normal ONNX (input [B,3,1024,768] normalised RGB; output 3-channel normals).
        type: string
        default: ""
      waft:
        description: WAFT optical-flow ONNX (two RGB frames 0-255 [B,3,H,W], optional initial flow; output flow [B,2,H,W]).
        type: string
        default: ""

  labels:
    description: infer_labels options.
    type: object
    default: {}
    additionalProperties: false
    properties:
      batch_size:
        description: Frames per ONNX call.
        type: integer
        minimum: 1
        default: 1
      sapiens_input_hw:
        description: Model input size [H, W] for ONNX models with a dynamic size (default 1024x768, Sapiens' own).
        type: [array, "null"]
        items: {type: integer, minimum: 16}
        minItems: 2
        maxItems: 2
        default: null
      masks:
        description: Overrides of the classical mask parameters (avatar.labels.classical_masks.MaskParams); a key left out keeps the default named in its description.
        type: object
        default: {}
        additionalProperties: false
        properties:
          max_background_frames: {description: Frames sampled (evenly spaced) for the background model (default 25)., type: integer, minimum: 1}
          threshold: {description: Robust colour z-score above which a pixel is foreground (default 4.0)., type: number, exclusiveMinimum: 0}
          low_threshold: {description: Z-score below which a pixel of GrabCut's band is sure background (default 1.5)., type: number, minimum: 0}
          luminance_weight: {description: Weight of the luminance difference relative to the chroma channels (default 0.5)., type: number, minimum: 0}
          noise_floor: {description: 'Smallest per-pixel noise sigma, Lab 0-255 units (default 2.0).', type: number, exclusiveMinimum: 0}
          cluster_radius: {description: Lab distance (luminance weighted) of one background colour cluster (default 10.0)., type: number, exclusiveMinimum: 0}
          min_reliability: {description: Enclosed holes whose background was seen less often than this share are filled (default 0.4)., type: number, minimum: 0, maximum: 1}
          open_px: {description: 'Opening radius in pixels, removes speckle (default 1).', type: integer, minimum: 0}
          close_px: {description: 'Closing radius in pixels, bridges small gaps (default 3).', type: integer, minimum: 0}
          keep_fraction: {description: Keep components of at least this share of the largest (default 0.1)., type: number, minimum: 0, maximum: 1}
          max_hole_fraction: {description: Fill enclosed holes smaller than this share of the mask area (default 0.01)., type: number, minimum: 0, maximum: 1}
          grabcut_iters: {description: GrabCut iterations; 0 disables GrabCut (default 2)., type: integer, minimum: 0}
          band_px: {description: Width in pixels of GrabCut's probable zone on each side of the boundary (default 6)., type: integer, minimum: 1}
          moving_fraction: {description: 'Static-camera check, median foreground share above which the camera counts as moving (default 0.5).', type: number, minimum: 0, maximum: 1}
          moving_shift_px: {description: 'Static-camera check, median global shift between frames in pixels above which the camera counts as moving (default 1.0).', type: number, minimum: 0}
      normals:
        description: Overrides of the silhouette-inflation normal prior (avatar.labels.classical_normals.InflationParams); a key left out keeps the default named in its description.
        type: object
        default: {}
        additionalProperties: false
        properties:
          smooth_sigma: {description: Gaussian sigma in pixels on the height field; 0 = no smoothing (default 1.5)., type: number, minimum: 0}
          max_radius_px: {description: 'Largest disk tried for the local tube radius, in pixels (default 512).', type: integer, minimum: 1}
      seed:
        description: Seed of OpenCV's random state (GrabCut) for the classical masks; 0 is the state of a fresh process.
        type: integer
        minimum: 0
        default: 0
      progress:
        description: Show progress bars.
        type: boolean
        default: true

  flow:
    description: infer_flow options.
    type: object
    default: {}
    additionalProperties: false
    properties:
      method:
        description: Classical fallback estimator.
        type: string
        enum: [dis, farneback]
        default: dis
      dis_preset:
        description: DIS preset.
        type: string
        enum: [ultrafast, fast, medium]
        default: medium
      dis:
        description: Overrides of DIS parameters (avatar.labels.flow_cv.DisFlow); a key left out keeps the preset's value. finest_scale 0 runs the finest level at full resolution (about 3x the time of the preset, clearly more accurate on fine texture).
        type: object
        default: {finest_scale: 0}
        additionalProperties: false
        properties:
          finest_scale: {description: Finest pyramid level processed (0 = full resolution)., type: integer, minimum: 0}
          patch_size: {description: Patch side in pixels., type: integer, minimum: 1}
          patch_stride: {description: Stride between patches in pixels (at most patch_size)., type: integer, minimum: 1}
          gradient_descent_iterations: {description: Gradient-descent iterations per patch., type: integer, minimum: 1}
          var_refine_iterations: {description: Variational refinement iterations (0 = none)., type: integer, minimum: 0}
          var_refine_alpha: {description: Variational refinement smoothness weight., type: number, minimum: 0}
          var_refine_delta: {description: Variational refinement colour-constancy weight., type: number, minimum: 0}
          var_refine_gamma: {description: Variational refinement gradient-constancy weight., type: number, minimum: 0}
          use_mean_normalization: {description: Normalise patch means (robust to illumination changes)., type: boolean}
          use_spatial_propagation: {description: Propagate good patch matches to neighbours., type: boolean}
      farneback:
        description: Overrides of the Farneback parameters (avatar.labels.flow_cv.FarnebackParams); a key left out keeps the default named in its description.
        type: object
        default: {}
        additionalProperties: false
        properties:
          pyr_scale: {description: Scale between pyramid levels (default 0.5)., type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
          levels: {description: Pyramid levels (default 3)., type: integer, minimum: 1}
          winsize: {description: Averaging window in pixels (default 15)., type: integer, minimum: 1}
          iterations: {description: Iterations per level (default 3)., type: integer, minimum: 1}
          poly_n: {description: Neighbourhood of the polynomial expansion in pixels (default 5)., type: integer, minimum: 1}
          poly_sigma: {description: Gaussian sigma of the polynomial expansion (default 1.2)., type: number, exclusiveMinimum: 0}
      waft_stride:
        description: Pad WAFT inputs to a multiple of this many pixels.
        type: integer
        minimum: 1
        default: 112
      batch_size:
        description: Frames per ONNX call.
        type: integer
        minimum: 1
        default: 1
      progress:
        description: Show progress bars.
        type: boolean
        default: true

  canonical:
    description: fit_canonical (avatar.train.canonical.FitConfig).
    type: object
    default: {}
    additionalProperties: false
    properties:
      target_faces: {description: Face count of the remeshed template (the coarse canonical mesh)., type: integer, minimum: 100, default: 6000}
      iterations: {description: Optimisation steps (one mini-batch of frames each)., type: integer, minimum: 0, default: 300}
      batch_frames: {description: Frames rendered per step., type: integer, minimum: 1, default: 4}
      lr_verts: {description: AdamUniform learning rate of the Large Steps variable u., type: number, exclusiveMinimum: 0, default: 0.003}
      smooth_lambda: {description: Large Steps lambda in u = (I + lambda L) x (uniform Laplacian)., type: number, minimum: 0, default: 20.0}
      lr_pose: {description: Adam learning rate of the per-frame pose corrections (radians and metres)., type: number, minimum: 0, default: 0.003}
      w_mask: {description: Weight of the L1 silhouette loss., type: number, minimum: 0, default: 1.0}
      w_normal: {description: Weight of the normal loss (1 - cos) times the labels' recommended weight., type: number, minimum: 0, default: 0.5}
      w_laplacian: {description: Weight of the uniform-Laplacian regulariser on the displacement from the template., type: number, minimum: 0, default: 10.0}
      w_pose: {description: Weight of the L2 prior keeping rotation corrections small., type: number, minimum: 0, default: 1.0}
      w_trans: {description: Weight of the L2 prior keeping translation corrections small., type: number, minimum: 0, default: 10.0}
      pose_start: {description: Fraction of the iterations during which poses stay fixed so the shape absorbs the template-subject difference first., type: number, minimum: 0, maximum: 1, default: 0.5}
      pose_joints: {description: 'Joints whose rotations are corrected: "root" (global orientation), "major" (root, spine, neck, head, limbs) or "all".', type: string, enum: [root, major, all], default: all}
      w_smooth: {description: Weight of the temporal prior on the refined poses (squared second differences of joint rotation matrices and root translation over consecutive frames; 0 = off)., type: number, minimum: 0, default: 10.0}
      resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0}
      checkpoint_every: {description: Save a resumable checkpoint every this many steps., type: integer, minimum: 1, default: 50}
      log_every: {description: Record the loss curve every this many steps., type: integer, minimum: 1, default: 10}
      seed: {description: Seed of the mini-batch sampling., type: integer, default: 0}

  subdivision:
    description: subdivide_canonical.
    type: object
    default: {}
    additionalProperties: false
    properties:
      levels: {description: Subdivision levels (the paper uses 2)., type: integer, minimum: 0, default: 2}
      method: {description: '"midpoint" keeps vertices on the coarse surface; "loop" smooths.', type: string, enum: [midpoint, loop], default: midpoint}

  evaluation:
    description: Geometry evaluation and metrics.csv.
    type: object
    default: {}
    additionalProperties: false
    properties:
      variants:
        description: Variants measured and listed in metrics.csv (one row per variant and split).
        type: array
        items:
          type: string
          enum: [template_lbs, canonical_lbs]
        minItems: 1
        default: [template_lbs, canonical_lbs]
      frame_stride:
        description: Evaluate every k-th frame of each split.
        type: integer
        minimum: 1
        default: 1
      n_samples:
        description: Area-weighted surface samples per mesh for Chamfer and F1.
        type: integer
        minimum: 100
        default: 10000
      ne_resolution:
        description: Square resolution in pixels of the four orthogonal normal renders used for NE.
        type: integer
        minimum: 16
        default: 256
      icp:
        description: Rigidly align each reconstruction to the ground truth with ICP before measuring.
        type: boolean
        default: true
      seed:
        description: Seed for the surface sampling.
        type: integer
        default: 0
