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
            "synthetic" = always generate the synthetic subject; SMPL-family poses retargeted to the
            template: "smpl_video" (a video + GVHMR or SMPL npz), "vid2avatar", "instant_avatar",
            "dna_rendering"; docs/data-format.md).
          type: string
          default: video
        reader_options:
          description: Options passed to the reader (the "video" reader's, then those of the SMPL-family readers, each naming its reader; docs/data-format.md).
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
            pose_file:
              description: "smpl_video: the pose file to read when the folder holds several (hmr4d_results.pt, smpl.npz or smpl.pkl)."
              type: [string, "null"]
              enum: [hmr4d_results.pt, smpl.npz, smpl.pkl, null]
            model:
              description: "smpl_video: the SMPL family of the poses (smpl, smplh, smplx); unset: smplx for GVHMR, else from body_pose's size."
              type: [string, "null"]
              enum: [smpl, smplh, smplx, null]
            pose_axes:
              description: "SMPL-family readers: the frame the poses are given in (opencv = a camera frame with y down, y_up, z_up as AMASS); unset takes the reader's default (docs/data-format.md)."
              type: [string, "null"]
              enum: [opencv, y_up, z_up, null]
            smpl_model:
              description: "SMPL-family readers: your own SMPL/SMPL-X model file (.npz with v_template, shapedirs, J_regressor; read without pickle) for the exact pelvis J0(beta); unset uses the mean-body constant (docs/data-format.md states the error)."
              type: [string, "null"]
            pelvis:
              description: "SMPL-family readers: the pelvis J0 in metres [x, y, z], overriding the mean-body constant."
              type: [array, "null"]
              items: {type: number}
              minItems: 3
              maxItems: 3
            split_frames:
              description: "instant_avatar: image index ranges [start, stop, step] of each pose file's split ({train: [...], val: [...], test: [...]}); unset lays the splits end to end over the images."
              type: [object, "null"]
            seed:
              description: "dna_rendering: seed of the per-frame camera draw."
              type: integer
            cameras:
              description: "dna_rendering: camera ids the per-frame camera is drawn from; unset = every camera of camera_group."
              type: [array, "null"]
              items: {type: [string, integer]}
            camera_group:
              description: "dna_rendering: the .smc camera group (Camera_5mp or Camera_12mp)."
              type: string
            mesh_frame_offset:
              description: "vid2avatar: image frame i takes the ground-truth mesh numbered i + this offset (meshes/*.npz, the number is the last digits of the file name; docs/data-format.md). Check the pairing per sequence: SynWild's baseline scripts use +2 on some."
              type: integer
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
              reader_options:
                description: Per-subject overrides of the dataset's reader_options (the reader rejects unknown keys).
                type: object
              synthetic:
                description: >
                  Per-subject overrides of the synthetic settings (any key of the top-level synthetic block:
                  seed, phenotype label by label, motion, motion_params, garment, ...), so one dataset can hold
                  several generated subjects. Checked by avatar.synth.SynthConfig (unknown keys rejected).
                type: object
              template:
                description: Per-subject overrides of the template settings (phenotype label by label).
                type: object
                additionalProperties: false
                properties:
                  model:
                    description: Body model; "anny" is built in.
                    type: string
                    enum: [anny]
                  phenotype:
                    description: Anny phenotype labels of this subject's template (value in [0, 1]).
                    type: object
                    additionalProperties:
                      type: number
                      minimum: 0
                      maximum: 1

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
        description: Procedural motion ("turn_and_bend" = a full turn while elbows and knees bend; "stand_still" = almost no motion; "fast_turn" = two turns with four bend cycles).
        type: string
        enum: [turn_and_bend, stand_still, fast_turn]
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
      pose_noise_frames:
        description: Correlation length of the pose noise in frames; 1 = independent per frame, k > 1 = a smooth random walk over about k frames (Hann-filtered white noise, same RMS), as real pose estimators drift.
        type: integer
        minimum: 1
        default: 1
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
      dataset_masks:
        description: Use the masks shipped with the dataset (frames.zarr `masks`, e.g. vid2avatar mask/ or instant_avatar masks/) instead of inferring them; recorded in provenance; an error when the reader shipped none.
        type: boolean
        default: false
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
        description: Seed of OpenCV's random state (GrabCut) for the classical masks; 0 is the state of a fresh process (pose-guided masks seed frame t's GrabCut with seed * 1000003 + t).
        type: integer
        minimum: 0
        default: 0
      pose_guided:
        description: Pose-guided classical masks (avatar.labels.pose_guided_masks.GuideParams), used when there is no segmentation model.
        type: object
        default: {}
        additionalProperties: false
        properties:
          enabled: {description: 'Use the projected template when there is no segmentation model (False: the unguided classical masks).', type: boolean, default: true}
          erode_fraction: {description: 'Sure-foreground erosion of the projected silhouette, times its bounding-box height.', type: number, minimum: 0, default: 0.06}
          dilate_fraction: {description: 'Extent of the probable zone around the projected silhouette, times its bounding-box height.', type: number, minimum: 0, default: 0.12}
          prior_width_fraction: {description: 'Width of the spatial prior around the projected silhouette, times its bounding-box height: P(foreground) goes from prior_confidence deep inside to 1 - prior_confidence far outside, 0.5 on the silhouette (tanh of the signed distance over this width); 0 = no prior (the colour model alone decides the zone).', type: number, minimum: 0, default: 0.03}
          prior_confidence: {description: The spatial prior's P(foreground) far inside the projected silhouette (and 1 - it far outside)., type: number, minimum: 0.5, maximum: 1, default: 0.8}
          exclude_fraction: {description: 'Background-model samples within this of the projected silhouette (times its bounding-box height) are left out: pixels near the body are background in the frames the body is farther away (a person who turns in place always keeps the zone over the same pixels). The template''s scale is estimated with dilate_fraction.', type: number, minimum: 0, default: 0.02}
          grabcut_iters: {description: GrabCut iterations per frame., type: integer, minimum: 1, default: 3}
          grabcut_min_agreement: {description: 'IoU of GrabCut''s mask with the trimap''s foreground below which the trimap''s foreground is kept instead, when it is the closer to the projected body.', type: number, minimum: 0, maximum: 1, default: 0.8}
          warn_min_fraction: {description: A mask covering less than this fraction of the image is implausible (warned)., type: number, minimum: 0, default: 0.002}
          warn_min_iou: {description: A mask whose IoU with the projected body is below this is implausible (warned)., type: number, minimum: 0, maximum: 1, default: 0.25}
          batch_frames: {description: Frames projected at once., type: integer, minimum: 1, default: 8}
          rescale_passes: {description: Times the template's global scale is re-estimated from the masks and the masks made again (0 = never)., type: integer, minimum: 0, default: 2}
          rescale_tolerance: {description: A scale within this of the current one ends the re-estimation., type: number, minimum: 0, default: 0.03}
          scale_min: {description: Smallest template scale tried., type: number, exclusiveMinimum: 0, default: 0.6}
          scale_max: {description: Largest template scale tried., type: number, exclusiveMinimum: 0, default: 1.4}
          scale_candidates: {description: Number of evenly spaced scales tried., type: integer, minimum: 1, default: 17}
          scale_frames: {description: Frames (evenly spaced) the scale is estimated on., type: integer, minimum: 1, default: 6}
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

  body_shape:
    description: fit_body_shape (avatar.train.body_shape.ShapeConfig).
    type: object
    default: {}
    additionalProperties: false
    properties:
      iterations: {description: Adam steps after the scale grid search; 0 keeps the grid's scale., type: integer, minimum: 0, default: 100}
      batch_frames: {description: 'Train frames rendered per step; 0 renders every train frame (full-batch descent: each step descends one fixed loss, so the fit settles where the loss does, not where the last batches led).', type: integer, minimum: 0, default: 0}
      lr_shape: {description: Adam learning rate of the phenotype logits and the log scale., type: number, minimum: 0, default: 0.03}
      lr_trans: {description: Adam learning rate of the root translation corrections (metres)., type: number, minimum: 0, default: 0.003}
      lr_schedule: {description: 'Schedule of both learning rates (avatar.train.schedule): "constant", "linear" or "cosine".', type: string, enum: [constant, linear, cosine], default: cosine}
      adam_eps: {description: 'Adam''s epsilon: large enough that the loss''s flat directions (scale against phenotype) step by their gradient, not by the full rate (Adam''s usual 1e-8 lets a tiny label change steer them).', type: number, exclusiveMinimum: 0, default: 0.0001}
      w_mask: {description: Weight of the L1 silhouette loss., type: number, minimum: 0, default: 1.0}
      w_normal: {description: 'Weight of the normal loss, times the labels'' own recommended weight (a prior gets less).', type: number, minimum: 0, default: 0.5}
      w_trans: {description: Weight of the L2 prior on the translation corrections (metres squared)., type: number, minimum: 0, default: 10.0}
      w_phenotype: {description: Weight of the L2 prior that keeps the phenotype near the template's., type: number, minimum: 0, default: 0.01}
      scale_min: {description: Smallest global scale of the grid search., type: number, exclusiveMinimum: 0, default: 0.6}
      scale_max: {description: Largest global scale of the grid search., type: number, exclusiveMinimum: 0, default: 1.4}
      scale_candidates: {description: Number of scales tried by the grid search (evenly spaced)., type: integer, minimum: 1, default: 33}
      grid_frames: {description: Train frames (evenly spaced) the grid search scores., type: integer, minimum: 1, default: 8}
      resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5}
      checkpoint_every: {description: Save a resumable checkpoint every this many steps., type: integer, minimum: 1, default: 25}
      log_every: {description: Record the loss curve every this many steps., type: integer, minimum: 1, default: 10}
      seed: {description: Seed for mini-batch sampling., type: integer, default: 0}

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
      lr_pose: {description: 'Adam learning rate of the per-frame pose corrections (radians, metres).', type: number, minimum: 0, default: 0.003}
      w_mask: {description: Weight of the L1 silhouette loss., type: number, minimum: 0, default: 1.0}
      w_normal: {description: 'Weight of the normal loss, times the labels'' own recommended weight (a prior gets less).', type: number, minimum: 0, default: 0.5}
      w_laplacian: {description: Weight of the uniform-Laplacian regulariser on the displacement from the template., type: number, minimum: 0, default: 10.0}
      w_pose: {description: Weight of the L2 prior that keeps rotation corrections small (radians squared)., type: number, minimum: 0, default: 1.0}
      w_trans: {description: Weight of the L2 prior that keeps translation corrections small (metres squared)., type: number, minimum: 0, default: 10.0}
      pose_start: {description: 'Fraction of the iterations during which poses stay fixed, so the shape first absorbs the template-subject difference instead of the poses compensating for it.', type: number, minimum: 0, maximum: 1, default: 0.5}
      pose_joints: {description: 'Joints whose rotations are corrected: "root" (global orientation), "major" (root, spine, neck, head, limbs) or "all" (joints the images barely see get no image gradient and keep their input poses).', type: string, enum: [root, major, all], default: all}
      w_smooth: {description: 'Weight of the temporal jitter prior on the corrected poses (avatar.reconstruction.poses.temporal_prior: squared second differences over consecutive frames of the rotation matrices'' and the root translation''s high-frequency part; 0 = off).', type: number, minimum: 0, default: 30.0}
      smooth_frames: {description: 'Gaussian sigma (frames) of that prior''s smoothing: motion slower than about 1/(2 pi sigma) cycles per frame counts as real and is not penalised; faster changes count as jitter.', type: number, minimum: 0, default: 1.0}
      w_flow: {description: 'Weight of the optical-flow term on pairs of consecutive train frames (avatar.train.pose_flow: each seen vertex''s projected motion t-1 -> t against the images'' flow, estimated once; L1 in normalised image coordinates; 0 = off). Active while the poses are fitted; the shape gets no gradient from it.', type: number, minimum: 0, default: 1.0}
      flow_pairs: {description: 'Pairs of consecutive train frames the flow term compares per step, drawn from (seed, iteration); 0 = all.', type: integer, minimum: 0, default: 8}
      flow_visibility_every: {description: Steps between updates of which vertices the flow term compares (z-buffer of every train frame at the current poses)., type: integer, minimum: 1, default: 50}
      resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0}
      joints_follow_fit: {description: 'How far each rest joint follows the skin-weighted mean displacement of its vertices, in [0, 1]: 0 keeps the shaped template''s joints (fit_body_shape''s body model places them), 1 moves each joint with its vertices. The fitted displacement is garment, pose compensation and shape correction mixed, so its mean is a poor joint estimate (docs/notes/2026-12-25-body-shape-and-canonical-fit.md).', type: number, minimum: 0, maximum: 1, default: 0.0}
      checkpoint_every: {description: Save a resumable checkpoint every this many steps., type: integer, minimum: 1, default: 50}
      log_every: {description: Record the loss curve every this many steps., type: integer, minimum: 1, default: 10}
      seed: {description: Seed for mini-batch sampling., type: integer, default: 0}

  subdivision:
    description: subdivide_canonical.
    type: object
    default: {}
    additionalProperties: false
    properties:
      levels: {description: Subdivision levels (the paper uses 2)., type: integer, minimum: 0, default: 1}
      method: {description: '"midpoint" keeps vertices on the coarse surface; "loop" smooths.', type: string, enum: [midpoint, loop], default: midpoint}

  njf:
    description: train_njf_coarse and train_njf_fine (avatar.train.njf); each variant is one trained model.
    type: object
    default: {}
    additionalProperties: false
    properties:
      coarse:
        description: train_njf_coarse (avatar.train.njf.NJFConfig).
        type: object
        default: {}
        additionalProperties: false
        properties:
          iterations: {description: Optimisation steps (one mini-batch of consecutive train-frame pairs each)., type: integer, minimum: 0, default: 150}
          batch_pairs: {description: 'Pairs (t-1, t) of consecutive train frames per step (2 frames rendered per pair).', type: integer, minimum: 1, default: 1}
          lr: {description: Adam learning rate of the MLPs (Jacobian and colour fields)., type: number, minimum: 0, default: 0.003}
          lr_triplane: {description: Learning rate of the tri-plane features (see `triplane_optimizer`)., type: number, minimum: 0, default: 0.03}
          triplane_optimizer: {description: 'Optimiser of the tri-plane features: "adam_uniform" (Adam with one second-moment scale per plane tensor, avatar.geometry.large_steps.AdamUniform: each texel moves in proportion to its gradient, at most lr_triplane per step) or "adam" (torch Adam: every texel with any gradient moves about lr_triplane per step, however few faces read it).', type: string, enum: [adam_uniform, adam], default: adam}
          color_triplane_optimizer: {description: 'How the colour''s share of the tri-plane gradient (through the colour field''s vertex latents) steps: "shared" (summed with the geometry''s share and stepped by `triplane_optimizer`) or "adam" (stepped apart by per-texel torch Adam at lr_triplane, the geometry''s share by `triplane_optimizer`): a texture texel''s evidence is its own pixels, while AdamUniform''s one scale per tensor, set by the largest gradient, left the fine tri-plane''s colour texels almost still.', type: string, enum: [shared, adam], default: shared}
          color_init_steps: {description: 'A fine stage built on a coarse one first fits its base colours c_b (E_f at lr_triplane, psi_b at lr: Adam, L1) to the coarse stage''s base colours carried to the fine vertices (`carried_base_colors`) for this many steps, before the image steps; 0 = off. The coarse colour field was only seen at the coarse vertices; read at the fine mesh''s new vertices it is not what the coarse render interpolated there.', type: integer, minimum: 0, default: 0}
          lr_schedule: {description: 'Learning-rate schedule of both optimisers: "constant", "linear" or "cosine" (both to 0 at the last step).', type: string, enum: [constant, linear, cosine], default: constant}
          resolution: {description: 'Tri-plane resolution (paper: 64 coarse, 128 fine).', type: integer, minimum: 2, default: 64}
          channels: {description: 'Tri-plane channels per plane (paper: 32).', type: integer, minimum: 1, default: 32}
          hidden: {description: Hidden width of the Jacobian-field MLPs., type: integer, minimum: 1, default: 64}
          color_hidden: {description: Hidden width of the colour MLPs., type: integer, minimum: 1, default: 64}
          screening_weight: {description: 'Poisson screening weight lambda_Phi (paper: 5 coarse, 1 fine); 0 = plain Poisson (translation pinned).', type: number, minimum: 0, default: 5.0}
          screen: {description: 'Screening matrix S (avatar.geometry.poisson): "normalized" (resolution- and unit-independent), "mass" or "identity".', type: string, enum: [normalized, mass, identity], default: normalized}
          padding: {description: 'Tri-plane box padding, as a fraction of the mesh''s extent per side.', type: number, minimum: 0, default: 0.1}
          pose_conditioning: {description: 'What each face''s Jacobian field reads of the pose code: "local" (the joints that bend its skin, by the skinning weights: avatar.models.pose_code.joint_influence) or "global" (all 21 major joints).', type: string, enum: [local, global], default: local}
          pose_rank: {description: 'Rank of the Jacobian field''s pose-linear head (avatar.models.jacobian_field.PoseBilinear: coefficients from the latent times the pose code, added to the MLPs'' heads); 0 = none. A fine stage built on a coarse one without the head starts its head at its own initialisation (J unchanged at step 0).', type: integer, minimum: 0, default: 0}
          lr_pose: {description: Adam learning rate of the pose-linear head (`pose_rank`; falls with the schedule like `lr`)., type: number, minimum: 0, default: 0.01}
          w_rgb: {description: RGB L1 weight (paper 10)., type: number, minimum: 0, default: 10.0}
          w_ssim: {description: D-SSIM (1 - SSIM) weight (paper 2)., type: number, minimum: 0, default: 2.0}
          w_lpips: {description: LPIPS weight (paper 2); 0 with one warning when the AlexNet weights are not on the machine., type: number, minimum: 0, default: 2.0}
          w_mask: {description: Mask L1 weight (unstated in the paper; chosen so the silhouette error weighs like the RGB L1)., type: number, minimum: 0, default: 10.0}
          w_normal: {description: Normal (1 - cos) weight times the labels' normal_loss_weight (unstated in the paper; like D-SSIM)., type: number, minimum: 0, default: 2.0}
          w_residual: {description: 'Residual flow weight (paper 10 coarse, 20 fine). The flows are measured in normalised image coordinates ([-1, 1] across the image), so the weight means the same at any resolution (in pixels, a 2 px error at 128 px weighed as much as 16 px at 1024 px).', type: number, minimum: 0, default: 10.0}
          w_sdf: {description: 'SDF normal prior weight (paper 1 coarse, 0.1 fine).', type: number, minimum: 0, default: 1.0}
          sdf_face: {description: lambda_face inside L_SDF (eq. 12)., type: number, minimum: 0, default: 1.0}
          sdf_vertex: {description: lambda_vertex inside L_SDF (eq. 12)., type: number, minimum: 0, default: 1.0}
          w_reg: {description: 'Weight of L_reg, the mean over frames, vertices and coordinates of |Phi - V| in metres (paper 1).', type: number, minimum: 0, default: 1.0}
          w_laplacian: {description: 'Weight of the Laplacian smoothness of Phi - V: the umbrella operator (a vertex minus its neighbours'' mean) squared, averaged over vertices, coordinates and frames (paper 5000 coarse, 30000 fine).', type: number, minimum: 0, default: 5000.0}
          w_color_base: {description: 'Dual-Laplacian weight on the base colours C_b (face umbrella squared, averaged; paper 1 coarse, 0.1 fine).', type: number, minimum: 0, default: 1.0}
          w_color: {description: 'Dual-Laplacian weight on the colours C (face umbrella squared, averaged; paper 1 coarse, 0.1 fine).', type: number, minimum: 0, default: 1.0}
          residual_backend: {description: 'Residual flow estimator when no WAFT model is configured: "opencv_dis" or "opencv_farneback".', type: string, enum: [opencv_dis, opencv_farneback], default: opencv_dis}
          resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5}
          checkpoint_every: {description: Save a resumable checkpoint every this many steps., type: integer, minimum: 1, default: 50}
          log_every: {description: Record the loss curve every this many steps., type: integer, minimum: 1, default: 10}
          seed: {description: Seed of the pair sampling., type: integer, default: 0}
      fine:
        description: train_njf_fine (avatar.train.njf.NJFConfig; the fine defaults from STAGE_DEFAULTS).
        type: object
        default: {}
        additionalProperties: false
        properties:
          iterations: {description: Optimisation steps (one mini-batch of consecutive train-frame pairs each)., type: integer, minimum: 0, default: 60}
          batch_pairs: {description: 'Pairs (t-1, t) of consecutive train frames per step (2 frames rendered per pair).', type: integer, minimum: 1, default: 1}
          lr: {description: Adam learning rate of the MLPs (Jacobian and colour fields)., type: number, minimum: 0, default: 0.001}
          lr_triplane: {description: Learning rate of the tri-plane features (see `triplane_optimizer`)., type: number, minimum: 0, default: 0.01}
          triplane_optimizer: {description: 'Optimiser of the tri-plane features: "adam_uniform" (Adam with one second-moment scale per plane tensor, avatar.geometry.large_steps.AdamUniform: each texel moves in proportion to its gradient, at most lr_triplane per step) or "adam" (torch Adam: every texel with any gradient moves about lr_triplane per step, however few faces read it).', type: string, enum: [adam_uniform, adam], default: adam_uniform}
          color_triplane_optimizer: {description: 'How the colour''s share of the tri-plane gradient (through the colour field''s vertex latents) steps: "shared" (summed with the geometry''s share and stepped by `triplane_optimizer`) or "adam" (stepped apart by per-texel torch Adam at lr_triplane, the geometry''s share by `triplane_optimizer`): a texture texel''s evidence is its own pixels, while AdamUniform''s one scale per tensor, set by the largest gradient, left the fine tri-plane''s colour texels almost still.', type: string, enum: [shared, adam], default: adam}
          color_init_steps: {description: 'A fine stage built on a coarse one first fits its base colours c_b (E_f at lr_triplane, psi_b at lr: Adam, L1) to the coarse stage''s base colours carried to the fine vertices (`carried_base_colors`) for this many steps, before the image steps; 0 = off. The coarse colour field was only seen at the coarse vertices; read at the fine mesh''s new vertices it is not what the coarse render interpolated there.', type: integer, minimum: 0, default: 30}
          lr_schedule: {description: 'Learning-rate schedule of both optimisers: "constant", "linear" or "cosine" (both to 0 at the last step).', type: string, enum: [constant, linear, cosine], default: linear}
          resolution: {description: 'Tri-plane resolution (paper: 64 coarse, 128 fine).', type: integer, minimum: 2, default: 128}
          channels: {description: 'Tri-plane channels per plane (paper: 32).', type: integer, minimum: 1, default: 32}
          hidden: {description: Hidden width of the Jacobian-field MLPs., type: integer, minimum: 1, default: 64}
          color_hidden: {description: Hidden width of the colour MLPs., type: integer, minimum: 1, default: 64}
          screening_weight: {description: 'Poisson screening weight lambda_Phi (paper: 5 coarse, 1 fine); 0 = plain Poisson (translation pinned).', type: number, minimum: 0, default: 1.0}
          screen: {description: 'Screening matrix S (avatar.geometry.poisson): "normalized" (resolution- and unit-independent), "mass" or "identity".', type: string, enum: [normalized, mass, identity], default: normalized}
          padding: {description: 'Tri-plane box padding, as a fraction of the mesh''s extent per side.', type: number, minimum: 0, default: 0.1}
          pose_conditioning: {description: 'What each face''s Jacobian field reads of the pose code: "local" (the joints that bend its skin, by the skinning weights: avatar.models.pose_code.joint_influence) or "global" (all 21 major joints).', type: string, enum: [local, global], default: local}
          pose_rank: {description: 'Rank of the Jacobian field''s pose-linear head (avatar.models.jacobian_field.PoseBilinear: coefficients from the latent times the pose code, added to the MLPs'' heads); 0 = none. A fine stage built on a coarse one without the head starts its head at its own initialisation (J unchanged at step 0).', type: integer, minimum: 0, default: 0}
          lr_pose: {description: Adam learning rate of the pose-linear head (`pose_rank`; falls with the schedule like `lr`)., type: number, minimum: 0, default: 0.01}
          w_rgb: {description: RGB L1 weight (paper 10)., type: number, minimum: 0, default: 10.0}
          w_ssim: {description: D-SSIM (1 - SSIM) weight (paper 2)., type: number, minimum: 0, default: 2.0}
          w_lpips: {description: LPIPS weight (paper 2); 0 with one warning when the AlexNet weights are not on the machine., type: number, minimum: 0, default: 2.0}
          w_mask: {description: Mask L1 weight (unstated in the paper; chosen so the silhouette error weighs like the RGB L1)., type: number, minimum: 0, default: 10.0}
          w_normal: {description: Normal (1 - cos) weight times the labels' normal_loss_weight (unstated in the paper; like D-SSIM)., type: number, minimum: 0, default: 2.0}
          w_residual: {description: 'Residual flow weight (paper 10 coarse, 20 fine). The flows are measured in normalised image coordinates ([-1, 1] across the image), so the weight means the same at any resolution (in pixels, a 2 px error at 128 px weighed as much as 16 px at 1024 px).', type: number, minimum: 0, default: 20.0}
          w_sdf: {description: 'SDF normal prior weight (paper 1 coarse, 0.1 fine).', type: number, minimum: 0, default: 0.1}
          sdf_face: {description: lambda_face inside L_SDF (eq. 12)., type: number, minimum: 0, default: 1.0}
          sdf_vertex: {description: lambda_vertex inside L_SDF (eq. 12)., type: number, minimum: 0, default: 1.0}
          w_reg: {description: 'Weight of L_reg, the mean over frames, vertices and coordinates of |Phi - V| in metres (paper 1).', type: number, minimum: 0, default: 1.0}
          w_laplacian: {description: 'Weight of the Laplacian smoothness of Phi - V: the umbrella operator (a vertex minus its neighbours'' mean) squared, averaged over vertices, coordinates and frames (paper 5000 coarse, 30000 fine).', type: number, minimum: 0, default: 30000.0}
          w_color_base: {description: 'Dual-Laplacian weight on the base colours C_b (face umbrella squared, averaged; paper 1 coarse, 0.1 fine).', type: number, minimum: 0, default: 0.1}
          w_color: {description: 'Dual-Laplacian weight on the colours C (face umbrella squared, averaged; paper 1 coarse, 0.1 fine).', type: number, minimum: 0, default: 0.1}
          residual_backend: {description: 'Residual flow estimator when no WAFT model is configured: "opencv_dis" or "opencv_farneback".', type: string, enum: [opencv_dis, opencv_farneback], default: opencv_dis}
          resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5}
          checkpoint_every: {description: Save a resumable checkpoint every this many steps., type: integer, minimum: 1, default: 20}
          log_every: {description: Record the loss curve every this many steps., type: integer, minimum: 1, default: 10}
          seed: {description: Seed of the pair sampling., type: integer, default: 0}
      variants:
        description: >
          NJF variants by name (the results folder): the stage that trains it, the coarse variant a
          fine one builds on (null or absent = none, e.g. njf_no_c2f) and switches, NJFConfig keys
          overriding the stage's settings.
        type: object
        additionalProperties:
          type: object
          additionalProperties: false
          required: [stage]
          properties:
            stage: {description: Which stage trains it., type: string, enum: [coarse, fine]}
            coarse: {description: The coarse variant whose encoder a fine variant adds (eq. 5)., type: [string, "null"], default: null}
            switches: {description: NJFConfig settings overriding the stage's (e.g. w_sdf 0)., type: object, default: {}}
        default:
          njf_coarse: {stage: coarse}
          njf_fine: {stage: fine, coarse: njf_coarse}
          njf_no_sdf_coarse: {stage: coarse, switches: {w_sdf: 0.0}}
          njf_no_sdf: {stage: fine, coarse: njf_no_sdf_coarse, switches: {w_sdf: 0.0}}
          njf_no_residual_coarse: {stage: coarse, switches: {w_residual: 0.0}}
          njf_no_residual: {stage: fine, coarse: njf_no_residual_coarse, switches: {w_residual: 0.0}}
          njf_no_screening_coarse: {stage: coarse, switches: {screening_weight: 0.0}}
          njf_no_screening: {stage: fine, coarse: njf_no_screening_coarse, switches: {screening_weight: 0.0}}
          njf_no_c2f: {stage: fine}

  gaussians:
    description: train_gaussians, export_gaussians and export_gaussians_frame (avatar.train.gaussians); the variant `ours`.
    type: object
    default: {}
    additionalProperties: false
    properties:
      geometry: {description: 'The fine NJF variant whose frozen geometry carries the Gaussians (and whose refined poses drive `ours`).', type: string, default: njf_fine}
      export_frame: {description: 'Frame at which export_gaussians_frame writes the posed Gaussians (export/gaussians_frame_{t}.ply); checked against frames.zarr when it is on disk.', type: integer, minimum: 0, default: 0}
      align:
        description: align_train_poses (avatar.eval.rgb_refine.AlignConfig) - the train poses aligned against the train frames' RGB and label masks with an NJF variant's mesh colours before train_gaussians (learning rate, chunks, joints and priors from `refinement`).
        type: object
        default: {}
        additionalProperties: false
        properties:
          variant: {description: The NJF variant (njf.variants) whose frozen mesh colours the frames are compared with., type: string, default: njf_coarse}
          iterations: {description: 'Adam steps per chunk of train frames and per level of `scales` (0 = off: the train poses as fitted).', type: integer, minimum: 0, default: 6}
          scales: {description: 'Resolutions of the levels (fractions of the frame resolution), coarse to fine.', type: array, items: {type: number, exclusiveMinimum: 0, maximum: 1}, minItems: 1, default: [0.25, 0.5]}
          w_rgb: {description: Weight of the composited-RGB L1., type: number, minimum: 0, default: 1.0}
          w_mask: {description: Weight of the mask L1 (label masks)., type: number, minimum: 0, default: 1.0}
          background: {description: Constant RGB (0..1) both the render and the masked frame are composited onto., type: array, items: {type: number, minimum: 0, maximum: 1}, minItems: 3, maxItems: 3, default: [1.0, 1.0, 1.0]}
      train:
        description: train_gaussians (avatar.train.gaussians.GaussianConfig; loss weights the paper's GS column).
        type: object
        default: {}
        additionalProperties: false
        properties:
          iterations: {description: Optimisation steps (one mini-batch of consecutive train-frame pairs each)., type: integer, minimum: 0, default: 100}
          batch_pairs: {description: 'Pairs (t-1, t) of consecutive train frames per step (2 frames rendered per pair).', type: integer, minimum: 1, default: 1}
          lr: {description: Adam learning rate of psi_G and the colour field., type: number, minimum: 0, default: 0.005}
          lr_triplane: {description: Adam learning rate of the appearance tri-plane features., type: number, minimum: 0, default: 0.05}
          lr_opacity: {description: Adam learning rate of the opacity logits., type: number, minimum: 0, default: 0.03}
          lr_inset: {description: Adam learning rate of the layer's inset below the mesh surface (face sizes; 0 = the layer stays on it)., type: number, minimum: 0, default: 0.03}
          hidden: {description: Hidden width of psi_G., type: integer, minimum: 1, default: 64}
          opacity: {description: Initial opacity of every Gaussian., type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.99}
          thickness: {description: Initial normal-direction scale as a fraction of the face's in-plane scales., type: number, minimum: 0, default: 0.1}
          size: {description: Initial in-plane scales as a fraction of the face's (the triangle's second moments)., type: number, exclusiveMinimum: 0, default: 1.5}
          supersample: {description: 'Samples per pixel side the Gaussians are rendered with and averaged, in training and wherever they are drawn (1 = one at each pixel centre): the 0.3 px^2 dilation then acts at the samples'' size.', type: integer, minimum: 1, maximum: 4, default: 2}
          antialiased: {description: 'Render with the opacity-compensated low-pass filter (Mip-Splatting, gsplat''s "antialiased" mode): sub-pixel Gaussians do not grow to the dilation''s size, so silhouettes stay as sharp as the mesh''s.', type: boolean, default: true}
          upsample: {description: Refinement factor of the appearance tri-planes copied from njf_fine (1 = their resolution)., type: integer, minimum: 1, default: 2}
          w_rgb: {description: RGB L1 weight (paper 10)., type: number, minimum: 0, default: 10.0}
          w_ssim: {description: D-SSIM weight (paper 2)., type: number, minimum: 0, default: 2.0}
          w_lpips: {description: LPIPS weight (paper 2); 0 with one warning when the AlexNet weights are not on the machine., type: number, minimum: 0, default: 2.0}
          w_mask: {description: 'Weight of the coverage term: mean |alpha - label mask|_1 over the rendered train frames (0 = off): opaque splats inside the silhouette, whatever the background colour.', type: number, minimum: 0, default: 10.0}
          w_scale: {description: 'L2 weight on psi_G''s log-scale changes s, a mean over entries (paper 10).', type: number, minimum: 0, default: 10.0}
          w_offset: {description: 'L2 weight on psi_G''s offsets o, in face sizes, a mean over entries (paper 1).', type: number, minimum: 0, default: 1.0}
          w_scale_lap: {description: 'Weight of the umbrella dual Laplacian of s, squared and averaged over entries (paper 5000).', type: number, minimum: 0, default: 5000.0}
          w_offset_lap: {description: 'Weight of the umbrella dual Laplacian of o, squared and averaged over entries (paper 10).', type: number, minimum: 0, default: 10.0}
          w_residual: {description: Residual flow weight on the Gaussian flow map (paper 20); flows in normalised image coordinates., type: number, minimum: 0, default: 20.0}
          residual_backend: {description: 'Residual flow estimator when no WAFT model is configured: "opencv_dis" or "opencv_farneback".', type: string, enum: [opencv_dis, opencv_farneback], default: opencv_dis}
          resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0}
          lr_pose: {description: 'Adam learning rate of per-train-frame pose corrections learned with the Gaussians (radians, metres; 0 = the train poses as given).', type: number, minimum: 0, default: 0.003}
          w_pose: {description: 'L2 prior on those rotation corrections (radians squared, summed over joints, mean over frames).', type: number, minimum: 0, default: 1.0}
          w_trans: {description: 'L2 prior on those translation corrections (metres squared, mean over frames).', type: number, minimum: 0, default: 10.0}
          pose_joints: {description: 'Joints whose train rotations are corrected: "root", "major" or "all" (avatar.reconstruction.poses).', type: string, enum: [root, major, all], default: all}
          checkpoint_every: {description: Save a resumable checkpoint every this many steps., type: integer, minimum: 1, default: 50}
          log_every: {description: Record the loss curve every this many steps., type: integer, minimum: 1, default: 10}
          seed: {description: Seed of the pair sampling., type: integer, default: 0}

  rendering:
    description: evaluate_rendering (avatar.eval.rendering.RenderingConfig) for the variants that render colour.
    type: object
    default: {}
    additionalProperties: false
    properties:
      variants:
        description: Variants whose images are measured (psnr, ssim, lpips in metrics.csv); names in njf.variants or ours.
        type: array
        items:
          type: string
        default: [njf_coarse, njf_fine, ours]
      background: {description: Constant RGB (0..1) the person is composited onto in prediction and target alike., type: array, items: {type: number, minimum: 0, maximum: 1}, minItems: 3, maxItems: 3, default: [1.0, 1.0, 1.0]}
      resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0}
      frame_stride: {description: Evaluate every k-th frame of each split., type: integer, minimum: 1, default: 1}
      batch_frames: {description: Frames rendered together., type: integer, minimum: 1, default: 4}
      rgb_iterations: {description: 'Adam steps of the test-time pose refinement against RGB and mask (label mask) per chunk of test frames at each level of rgb_scales (one count for every level, or one per level), from the variant''s refined poses (0 = measure at those poses).', type: [integer, array], minimum: 0, items: {type: integer, minimum: 0}, minItems: 1, default: [6, 6, 30]}
      rgb_scales: {description: 'Resolutions (fractions of the evaluation resolution) of that refinement''s levels, coarse to fine.', type: array, items: {type: number, exclusiveMinimum: 0, maximum: 1}, minItems: 1, default: [0.25, 0.5, 1.0]}
      rgb_deformation_every: {description: 'refinement.deformation_every of that refinement: steps between evaluations of the Gaussians'' pose-dependent appearance (psi_G, colour field), held in between (0 = every step). The variant''s pose-dependent shape is evaluated once, at the starting poses, and held through the refinement.', type: integer, minimum: 0, default: 5}
      refine_w_rgb: {description: Weight of the composited-RGB L1 in that refinement., type: number, minimum: 0, default: 1.0}
      refine_w_mask: {description: Weight of the mask L1 in that refinement., type: number, minimum: 0, default: 1.0}
      save_images: {description: 'Write the side-by-side PNGs of the test frames (input, the variant, error).', type: boolean, default: true}

  refinement:
    description: refine_test_poses, test-time pose refinement of every variant (avatar.eval.refine.RefineConfig).
    type: object
    default: {}
    additionalProperties: false
    properties:
      iterations: {description: Adam steps per chunk of frames., type: integer, minimum: 0, default: 50}
      batch_frames: {description: Frames refined together in one vectorised loop (one chunk); consecutive frames., type: integer, minimum: 1, default: 10}
      lr_pose: {description: 'Adam learning rate of the pose corrections (radians, metres).', type: number, minimum: 0, default: 0.003}
      adam_eps: {description: 'Adam''s epsilon: a gradient well below it moves its pose correction proportionally less. Adam''s usual 1e-8 gives every correction a full step from the first one, also those the images barely see (a tenth of the joint components have gradients below 1e-5, against a median of 4e-4): their direction is noise, and a 1e-6 change of the labels moved the refined rotations by 2e-4 rad.', type: number, exclusiveMinimum: 0, default: 1.0e-05}
      w_mask: {description: Weight of the L1 silhouette loss., type: number, minimum: 0, default: 1.0}
      w_normal: {description: 'Weight of the normal loss (1 - cos), times the labels'' recommended normal weight.', type: number, minimum: 0, default: 0.5}
      w_pose: {description: Weight of the L2 prior keeping rotation corrections small (radians squared)., type: number, minimum: 0, default: 1.0}
      w_trans: {description: Weight of the L2 prior keeping translation corrections small (metres squared)., type: number, minimum: 0, default: 10.0}
      w_smooth: {description: Weight of the temporal jitter prior over a chunk's consecutive frames (0 = each frame alone)., type: number, minimum: 0, default: 0.0}
      smooth_frames: {description: Gaussian sigma (frames) of that prior's smoothing (avatar.reconstruction.poses.temporal_prior)., type: number, minimum: 0, default: 1.0}
      pose_joints: {description: 'Joints whose rotations are refined: "root", "major" or "all" (avatar.reconstruction.poses.corrected_joints).', type: string, enum: [root, major, all], default: all}
      resolution_scale: {description: Render and compare at this fraction of the frame resolution., type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5}
      w_flow: {description: 'Weight of the optical-flow term over consecutive frames (module docstring; 0 = off): per pair the mean L1 between the seen vertices'' projected motion and the images'' flow, in normalised image coordinates.', type: number, minimum: 0, default: 1.0}
      deformation_every: {description: 'Steps between evaluations of the variant''s pose-dependent canonical shape (Variant.deformation: NJF''s Jacobian field and Poisson solve), evaluated at that step''s poses and held until the next, with the gradient through the skinning only; 0 = evaluate and differentiate it at every step. LBS variants are the same either way.', type: integer, minimum: 0, default: 5}

  evaluation:
    description: Geometry evaluation, metrics.csv and ablation.csv.
    type: object
    default: {}
    additionalProperties: false
    properties:
      variants:
        description: Variants measured and listed in metrics.csv (one row per variant and split), template_lbs, canonical_lbs, names in njf.variants or ours (the Gaussians; geometry columns those of gaussians.geometry).
        type: array
        items:
          type: string
        minItems: 1
        default: [template_lbs, canonical_lbs, njf_coarse, njf_fine, ours]
      ablation_variants:
        description: Variants of results/{dataset}/{subject}/ablation.csv (one row per variant and split; not on the main command's path), template_lbs, canonical_lbs or names in njf.variants.
        type: array
        items:
          type: string
        minItems: 1
        default: [njf_fine, njf_no_sdf, njf_no_residual, njf_no_screening, njf_no_c2f]
      frame_stride:
        description: Evaluate every k-th frame of each split.
        type: integer
        minimum: 1
        default: 1
      train_stride:
        description: Of the frames frame_stride keeps, evaluate every k-th train frame (the train rows are for reference; the protocol's numbers are the test split's, always all of them).
        type: integer
        minimum: 1
        default: 4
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

  avatar:
    description: The avatar that export, animate and report use (their own targets, not part of all).
    type: object
    default: {}
    additionalProperties: false
    properties:
      variant:
        description: >
          Which variant: canonical_lbs = the fine canonical mesh (canonical/fine.ply, rig_fine.zarr,
          poses.zarr) posed by LBS; ours = the full method, the njf_fine mesh (pose-dependent deformation;
          exports, normal maps) with the trained Gaussians (animation RGB).
        type: string
        enum: [canonical_lbs, ours]
        default: ours
      color_frames:
        description: Train frames (evenly spread) baked into the vertex colours (0 = no colours).
        type: integer
        minimum: 0
        default: 16

  export:
    description: The export stage (results/{dataset}/{subject}/export/).
    type: object
    default: {}
    additionalProperties: false
    properties:
      motion:
        description: Motion of the GLB animation track and the PLY sequence, a name in animation.motions ("" = none).
        type: string
        default: turn_and_bend
      ply_stride:
        description: Write every k-th frame of the motion as motion_frames/mesh_frame_{t}.ply (0 = no PLY sequence).
        type: integer
        minimum: 0
        default: 10

  animation:
    description: The animate stage (results/{dataset}/{subject}/animation/{motion}.mp4 and _normals.mp4).
    type: object
    default: {}
    additionalProperties: false
    properties:
      motions:
        description: >
          Motions by name (the {motion} wildcard; results/{dataset}/{subject}/animation/{motion}.mp4). A
          safe name as for datasets: letters, digits, "_" and "-", with single dots between them.
        type: object
        default: {turn_and_bend: {source: builtin, n_frames: 60}}
        propertyNames: {pattern: "^[A-Za-z0-9_-]+(\\.[A-Za-z0-9_-]+)*$"}
        additionalProperties:
          type: object
          additionalProperties: false
          properties:
            source:
              description: builtin (procedural, no file), aist, amass or gvhmr (files, retargeted from SMPL).
              type: string
              enum: [builtin, aist, amass, gvhmr]
              default: builtin
            motion:
              description: For builtin, the procedural motion (avatar/synth/motion.py MOTIONS); default the entry's name.
              type: string
            path:
              description: For files, the motion file.
              type: string
            n_frames:
              description: For builtin, the number of frames.
              type: integer
              minimum: 2
            seed:
              description: For builtin, the seed of the motion's jitter (default 0).
              type: integer
            options:
              description: For builtin, overrides of the motion's parameters (e.g. elbow_deg).
              type: object
            axes:
              description: For files, the axes of the file's world (default AIST++ and GVHMR y_up, AMASS z_up; opencv = a camera frame).
              type: string
              enum: [y_up, z_up, opencv]
            fps:
              description: For files, the source frame rate (default AIST++ 60, AMASS its mocap_framerate, GVHMR 30).
              type: number
              exclusiveMinimum: 0
            max_frames:
              description: Keep at most this many frames after resampling (0 = all).
              type: integer
              minimum: 0
      fps:
        description: Video frame rate; file motions are resampled to it.
        type: number
        exclusiveMinimum: 0
        default: 30
      height:
        description: Video height in pixels.
        type: integer
        minimum: 16
        default: 256
      width:
        description: Video width in pixels.
        type: integer
        minimum: 16
        default: 256
      camera:
        description: fixed (in front of the body) or orbit (around it).
        type: string
        enum: [fixed, orbit]
        default: fixed
      orbit_turns:
        description: Turns of the orbiting camera over the video.
        type: number
        default: 1.0
      fov_deg:
        description: Field of view across the smaller image side, degrees.
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 180
        default: 30.0
      elevation_deg:
        description: Camera elevation above the motion's centre, degrees.
        type: number
        minimum: -89
        maximum: 89
        default: 5.0
      background:
        description: Background colour, RGB in [0, 1].
        type: array
        items: {type: number, minimum: 0, maximum: 1}
        minItems: 3
        maxItems: 3
        default: [1.0, 1.0, 1.0]
      antialias:
        description: Antialiased silhouettes (slower).
        type: boolean
        default: true
      batch_frames:
        description: Frames rendered per batch.
        type: integer
        minimum: 1
        default: 4
      range_margin_deg:
        description: A frame is out of the training range when a joint bends this many degrees beyond every train pose.
        type: number
        minimum: 0
        default: 15.0

  report:
    description: The per-subject report (report.html) and the batch summary.
    type: object
    default: {}
    additionalProperties: false
    properties:
      test_frames:
        description: Test frames shown side by side (input, ours, normals, error).
        type: integer
        minimum: 0
        default: 3
      turntable_views:
        description: Views in the turntable strip of the canonical avatar.
        type: integer
        minimum: 1
        default: 8
      image_size:
        description: Size in pixels of each turntable view.
        type: integer
        minimum: 16
        default: 192
      spread:
        description: >
          experiments/sensitivity.py's JSON for the preset (relative to the repository, or absolute): the
          report's table of how far each metric moves under a 1e-6 label perturbation and under other
          seeds. "" = no table, a note that differences may be noise.
        type: string
        default: experiments/results/sensitivity_cpu.json
