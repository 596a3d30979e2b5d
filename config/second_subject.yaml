# Second synthetic subject (issue 9, "Not tuned to the demo"): set only through config keys.
# Adds subject 00007_fast to dataset synwild beside 00000_random: another seed, body, texture scale and
# wrinkle amplitude, a fast motion (two turns, four bend cycles) and temporally correlated pose noise,
# as a real pose estimator drifts. Sizes (frames, resolution, iterations) come from the preset before it.
# Use: snakemake results/synwild/00007_fast/metrics.csv --cores 2 --configfile config/second_subject.yaml
datasets:
  synwild:
    subjects:
      00007_fast:
        # Generated: there is no data/synwild/00007_fast.
        synthetic_fallback: true
        synthetic:
          seed: 7
          # Heavier and shorter than the demo subject (0.7 weight, 0.6 height) and more female.
          phenotype:
            gender: 0.6
            age: 0.6
            muscle: 0.4
            weight: 0.9
            height: 0.35
            proportions: 0.4
          # A coarser checker than the default 0.08 m.
          texture_scale_m: 0.12
          wrinkle_amplitude_mm: 15.0
          motion: fast_turn
          # The pose noise drifts over about 4 frames instead of being drawn per frame.
          pose_noise_frames: 4
