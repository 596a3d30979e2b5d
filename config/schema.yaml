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
    description: Datasets by name. Results land in results/{dataset}/{subject}/.
    type: object
    minProperties: 1
    additionalProperties:
      type: object
      additionalProperties: false
      required: [root, subjects]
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
          description: Options passed to the reader.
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
              description: Resize frames so the long side has this many pixels, scaling K (0 = native size).
              type: integer
              minimum: 0
              default: 0
        synthetic_fallback:
          description: >
            Dataset-wide default: when a subject's folder is missing, generate the synthetic
            stand-in (a loud warning, recorded in provenance and in metrics.csv's data_source).
          type: boolean
          default: false
        subjects:
          description: Subjects by name (the folder name under root), each with optional overrides.
          type: object
          minProperties: 1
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
          enum: [template_lbs]
        minItems: 1
        default: [template_lbs]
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
