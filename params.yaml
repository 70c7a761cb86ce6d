# Every number the pipeline uses. DVC stages declare which keys they read, so
# `dvc exp run -S key=value` re-runs exactly the stages that depend on a key.
seed: 20261212

executor:
  workers: 2              # local worker processes for per-recording work

sample:                   # the embedded sample: simulated phantom recordings
  recordings: 8           # alternates esophagus / colon; opening shapes cycle over all five
  max_frames: 520         # an episode longer than this is cut and terminated incomplete
  width: 320
  height: 256
  fps: 20
  incomplete_fraction: 0.25
  recovery_probability: 0.5   # chance that an episode contains a recovery (backward) segment
  inspect_probability: 0.6    # chance that the operator pauses to inspect a visible lesion
  distal_confirmation_probability: 0.75

phantom:
  fov_deg: 110            # horizontal field of view of the endoscope camera
  esophagus:
    radius_mm: 9.0
    length_mm: 230.0
    curvature_deg_per_100mm: 12.0
    fold_depth: 0.0
    fold_period_mm: 0.0
  colon:
    radius_mm: 13.0
    length_mm: 260.0
    curvature_deg_per_100mm: 45.0
    fold_depth: 0.22
    fold_period_mm: 24.0
  stenosis_radius_fraction: 0.32   # mean throat radius over the normal radius
  stenosis_length_mm: 18.0
  polyp_radius_mm: [2.2, 4.0]
  polyp_height_mm: [2.0, 4.5]
  ulcer_radius_mm: [2.5, 4.5]
  max_polyps: 2
  max_ulcers: 1
  light_falloff_eps_mm: 2.0
  specular_shininess: 40.0
  specular_strength: 0.55
  vignetting: 0.45
  noise_sigma: 0.012

motors:                   # canonical motor-command mapping gains (SPEC §4, Hardware)
  yaw_deg_per_frame: 0.9
  pitch_deg_per_frame: 0.9
  axial_mm_per_frame: 0.55
  bend_length_mm: 14.0    # bending section: lateral tip offset per unit bend
  max_bend_deg: 55.0

teleop:
  hold_frames: 4          # the operator re-decides every decision stride
  tau_px: 28              # the operator centres more tightly than tau_a
  confirm_distance_mm: 70.0
  prepare_distance_mm: 30.0
  usable_view_frames: [8, 20]
  settle_frames: 24       # frames in the normal distal lumen before stop
  stop_frames: 8
  wall_clearance_mm: 1.2

ingest:
  fps: 20

labels:
  tau_a: 40               # px, motion-action threshold (SPEC §3.7)
  stride: 4
