# Every number the pipeline uses. DVC stages declare which keys they read, so
# `dvc exp run -S key=value` re-runs exactly the stages that depend on a key.
seed: 20261212

executor:                 # how every per-episode stage runs; results are the same either way
  backend: local          # local (process pool on this machine) | ray (Ray tasks)
  workers: 2              # episodes at once: local processes, or Ray tasks and a local Ray instance's CPUs
  ray_address: null       # null: start a local Ray instance | auto | host:port | ray://host:port (join a cluster)
  ray_num_cpus_per_task: 1.0

sample:                   # the embedded sample: simulated phantom recordings
  recordings: 6           # the demo's size (split 4 / 1 / 1); alternates esophagus / colon; opening shapes cycle over all five
  max_frames: 720         # an episode longer than this is cut and terminated incomplete
  width: 320
  height: 256
  fps: 20
  incomplete_fraction: 0.25
  recovery_probability: 0.75  # chance that an episode contains a recovery (backward) segment
  inspect_probability: 0.8    # chance that the operator pauses to inspect a visible lesion
  distal_confirmation_probability: 0.75

phantom:
  fov_deg: 110            # horizontal field of view of the endoscope camera
  esophagus:               # ranges [low, high] are drawn uniformly per phantom; sources in the README
    radius_mm: 9.0
    length_mm: 230.0
    curvature_deg_per_100mm: 12.0   # gentle background curvature
    bends: [1, 2]                 # the thoracic curves (aortic arch, left bronchus, hiatus)
    bend_angle_deg: [10.0, 30.0]
    bend_length_mm: [40.0, 80.0]
    fold_depth: 0.0
    fold_period_mm: 0.0
    occluding_folds: [0, 1]       # a mucosal ridge (e.g. a web or the hiatal pinch) that hides part of the lumen
    occluding_fold_depth: [0.25, 0.4]
  colon:
    radius_mm: 13.0
    length_mm: 260.0
    curvature_deg_per_100mm: 45.0
    bends: [1, 3]                 # flexures and sigmoid-like turns
    bend_angle_deg: [40.0, 100.0]
    bend_length_mm: [30.0, 60.0]
    fold_depth: 0.22
    fold_period_mm: 24.0
    occluding_folds: [1, 3]       # deep semilunar (haustral) folds over half the circumference
    occluding_fold_depth: [0.35, 0.6]
  stenosis_radius_fraction: 0.32   # mean throat radius over the normal radius
  stenosis_length_mm: 18.0
  stenosis_eccentricity: [0.0, 0.45]   # the opening's centre off the lumen axis, fraction of the normal radius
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
  shift: null             # a zero-shot domain shift of appearance or motion: the zero_shot stage sets one, the sample has none
  tip:                    # the simulated tip (pipeline/phantom/camera.py, simulator.py)
    entrance_bend_deg: 20.0       # entrance pose per recording: yaw and pitch uniform in +-20
    entrance_roll_deg: 180.0      # and the roll of the view, uniform in +-180
    drift_deg_per_mm: [0.1, 0.3]   # the advancing tip's heading drifts at a rate and in a direction drawn ...
    drift_stretch_mm: [10.0, 35.0] # ... per stretch of this many mm advanced (the shaft's loop settles anew)
    drift_walk_deg: 3.0           # and the heading random-walks: sd 3 deg per sqrt(mm) advanced
    roll_drift_deg_per_mm: [1.5, 4.0]   # the view rolls as the shaft pushed in twists (loops, torque): a rate ...
    roll_drift_stretch_mm: [10.0, 30.0] # ... and a sign, either way, drawn per stretch of this many mm of shaft
    roll_walk_deg: 4.0            # and the roll random-walks: sd 4 deg per sqrt(mm) of shaft pushed in
    free_angle_deg: 25.0          # a forward push advances fully with the way ahead up to 25 deg off the tip's axis,
    stall_angle_deg: 50.0         # less and less beyond, and not at all from 50 deg (the tip pushes into the wall)
    lookahead_radii: 2.0          # the way ahead: the centreline two radii on

motors:                   # canonical motor-command mapping gains (SPEC §4, Hardware)
  yaw_deg_per_frame: 0.9
  pitch_deg_per_frame: 0.9
  axial_mm_per_frame: 0.55
  bend_length_mm: 14.0    # bending section: lateral tip offset per unit bend
  max_bend_deg: 55.0

teleop:                   # the scripted operator (pipeline/phantom/teleop.py); ranges [low, high] drawn per episode
  hold_frames: 4          # the operator re-decides every decision stride
  deadband: [0.25, 0.6]            # the operator's centring tolerance, a fraction of the half-width (320 px: 40-96 px),
                                   # narrower or wider than labels.tau_a (40 px: 0.25)
  stenosis_deadband_factor: 0.6    # aligning with and traversing the stenosis, it centres 0.6 x as tightly
  reaction_delay_decisions: [0, 2] # each decision acts on the view of this many decisions before
  overshoot_probability: 0.35      # a correction is held too long ...
  overshoot_decisions: [1, 3]      # ... by 1 to 3 decisions
  hand_noise_probability: 0.08     # per decision: a spurious steering command in a random direction
  lapse_probability: 0.05          # per decision: attention lapses, pushing forward while the target drifts
  lapse_decisions: [3, 8]          # how long a lapse lasts
  single_axis_probability: 0.8     # per episode: the operator turns one wheel at a time, the larger offset first
  confirm_distance_mm: 70.0
  prepare_distance_mm: 30.0
  usable_view_frames: [8, 20]
  settle_frames: 24       # frames in the normal distal lumen before stop
  stop_frames: 8
  wall_clearance_mm: 1.2

ingest:
  fps: 20

propose:
  backend: classical      # classical (embedded OpenCV algorithm) | sam3 (local checkpoint)
  prompts: [polyp, ulcer, stenosis, lumen]
  min_area_px: 30
  sam3:
    checkpoint: models/sam3   # directory for from_pretrained; its sha256 goes into provenance
    model_id: facebook/sam3
    score_threshold: 0.5
    mask_threshold: 0.5
    chunk_frames: 64
    device: auto
  classical:                # embedded OpenCV proposer (pipeline/proposers/classical.py)
    work_width: 160
    luma_sigma_px: 0.5
    lumen_level: 0.35
    lumen_close_px: 7
    lumen_min_area: 0.015
    lumen_ring_ratio: 4.0
    stenosis_level: 0.2
    stenosis_rim_px: 3
    stenosis_rim_contrast: 1.2
    stenosis_min_solidity: 0.7
    chroma_sigma_px: 1.0
    chroma_floor: 4.0
    background_sigma_px: 12.0
    background_outlier: 0.03
    valid_luma: 0.25
    polyp_redness: 0.03
    polyp_core_redness: 0.09
    polyp_open_px: 3
    polyp_min_area: 0.001
    polyp_max_area: 0.3
    polyp_min_solidity: 0.75
    ulcer_pallor: 0.03
    ulcer_yellowness: 0.0
    ulcer_rim_redness: -0.01
    ulcer_open_px: 3
    ulcer_rim_px: 2
    ulcer_min_area: 0.001
    ulcer_max_area: 0.3
    ulcer_min_solidity: 0.75
    track_min_iou: 0.2
    track_max_jump: 0.08
    track_max_gap: 5

review_export:
  cvat_masks: false            # true: CVAT tasks carry masks (CVAT RLE) instead of polygons
  labelstudio_stride: 20       # every n-th frame becomes a Label Studio task

review:
  dir: data/annotations/cvat   # the annotators' exports; the sample's CVAT XML stands in for them
  format: cvat                 # cvat | coco | labelstudio
  accept_iou: 0.9              # reviewed mask vs its proposal: accepted at or above, edited below
  match_iou: 0.3               # below this a reviewed instance matches no proposal (added)
  lenient: false               # true: quarantine bad elements into the report instead of failing
  label_map: {}                # tool label -> our class/event name

labels:
  tau_a: 40               # px, motion-action threshold (SPEC §3.7)
  stride: 4               # a decision every 4th frame
  write_margin: 0.25      # memory write when the visible area beats the best so far by 25 %
  polyp_margin_px: 24     # a polyp hull this near the centre-to-target path: avoid_polyp_contact
  centre_fraction: 0.15   # spatial words: the centre band spans +-15 % of width / height
  offset_quantum_px: 20   # the reasoning's target offset, rounded to a multiple of 20 px (1: exact pixels; SPEC §3.12)
  min_visible_px: 100     # a polyp, ulcer or stenosis is present (episode report, trial judge, expert) where its hull covers 100 px at a decision (SPEC §3.13)
  geometry:               # when a decision has point maps (SPEC §3.11, §4): labels, loader, open-loop evaluation and the runtime
    view_stride: 2        # views: every 2nd frame of the reconstruction-active interval (the paper's stride)
    views: 16             # a request takes the interval's latest 16 views
    min_decisions_between: 5   # a new request only when none is pending and >= 5 decisions after the previous one
    wait_decisions: 1     # a request made at decision k is complete at k + 1, recorded and simulated (DA3 3.6 s < VLA 25 s)

split:                    # by original recording, stratified by organ (SPEC §3.14)
  seed: 20261212          # shuffles each organ's recordings; the same seed gives the same split
  train: 0.8              # fractions, summing to 1: 320 / 40 / 40 of 400 recordings
  val: 0.1
  test: 0.1

augment:                  # training split only (SPEC §3.15); each variant's drawn parameters are stored
  variants: 1             # per training recording: aug-1 (the demo's size; SPEC 15's dataset has about 7: aug-1 .. aug-7)
  seed: 20261212          # with the recording and variant index, seeds each variant's draw
  rotation_max_deg: 45    # rotation about the image centre, uniform in +-45 degrees
  hflip_probability: 0.5
  vflip_probability: 0.5
  brightness: [0.75, 1.25]   # factor ranges, drawn uniformly
  contrast: [0.75, 1.25]
  saturation: [0.75, 1.25]
  colour_gain: 0.08       # per-channel RGB gains in 1 +- 0.08
  blur_sigma_max: 1.5     # Gaussian blur sigma in [0, 1.5] px
  write_frames: false     # true: also write each variant's stride frames; false: the loader renders them

pointmaps:                # per-view [X, Y, Z, M] at 112 x 112 (SPEC §3.16), reconstruction-active frames
  backend: photometric    # photometric (embedded: inverse-square falloff of the tip's light) | da3
  photometric:            # pipeline/pointmaps/photometric.py; levels are fractions of 8-bit full scale
    gamma: 2.2            # linear = encoded ** 2.2
    vignetting: 0.45      # corner brightness 1 - 0.45 (the phantom camera's, phantom.vignetting); 0: none
    blur_sigma_px: 1.0    # Gaussian blur of the linear luminance
    dark_level: 0.06      # brightest channel below this: too dark for depth (far lumen, outside the field of view)
    saturation_level: 0.98   # any channel at or above: clipped
    specular_ratio: 1.5   # highlight: linear luminance 1.5 x its local median
    specular_window_px: 15
    mask_dilate_px: 2     # highlights and clipped pixels grow by 2 px
  da3:                    # pipeline/pointmaps/da3.py: Depth Anything 3 in .venv-da3 (make da3-env)
    checkpoint: models/da3-base   # directory for from_pretrained; its sha256 goes into provenance
    model_id: depth-anything/DA3-BASE
    process_res: 504      # longest side of the frames DA3 sees (then multiples of 14)
    conf_percentile: 40   # per view, points under the 40th percentile of DA3's confidence are invalid
    batch_frames: 16      # consecutive views reconstructed together as one scene
    device: auto

assemble:                 # data/endocausal: tables, frames, point maps, meta, plots, dataset card
  version: 0.1.0
  license: unknown        # the dataset card's license, a Hugging Face license id (e.g. cc-by-4.0): set it to publish
  instruction: Navigate the endoscope through the lumen, traverse the stenosis, reconstruct it and report lesions.

lerobot:                  # optional export of data/endocausal as LeRobotDataset v3.0 (endocausal export-lerobot)
  include_augmented: false   # true: also the augmented training variants, re-rendered from their stored transforms
  episodes_per_file: 50   # episodes packed into one data parquet and one mp4
  chunks_size: 1000       # files per chunk directory
  robot_type: endocausal-3dof-endoscope

evaluate:                 # open-loop evaluation (SPEC 4): greedy decoding by train.decode, at stride labels.stride
  split: test             # the recorded (unaugmented) episodes of this split
  lockstep: 16            # episodes replayed side by side, each round's decisions in one batch (1: one at a time)
  max_decisions: null     # the first this many decisions of each episode (null: all)

audit:                    # endocausal audit: re-verifies data/endocausal against the raw files and the rules
  scale_tolerance: 0.005  # |95th percentile of a stored view's valid Z - 1| allowed (float16 rounding)
  listed: 200             # violations printed and tabled in the report; data/audit/violations.json has all

train:                    # StenoVLA-3D (SPEC §4 Training; training/): endocausal build-backbone, pretrain-pointmap, train
  seed: 20261212          # torch seed of every stage (and of the tiny backbone's weights)
  device: auto            # auto (cuda when available) | cpu | cuda[:n]
  backbone:
    checkpoint: models/qwen3vl-tiny   # any local Qwen3-VL conditional-generation directory (the lab: Cosmos-Reason2-2B)
    dtype: float32        # float32 | bfloat16 | float16 (frozen backbone; the new modules stay float32)
  tiny:                   # the offline default backbone (training/tiny_backbone.py), random weights
    vocab_size: 1024      # byte-level BPE merges trained on the training split's prompts and targets, up to this
    hidden_size: 64       # d
    intermediate_size: 128
    layers: 2
    heads: 4
    kv_heads: 2
    head_dim: 16
    mrope_section: [4, 2, 2]
    vision_depth: 2
    vision_hidden: 32
    vision_intermediate: 64
    vision_heads: 2
    deepstack_layers: [0]
    rope_theta: 5.0e+6
    max_positions: 32768
  full_size:              # the 2B architecture (Qwen3-VL-2B-Instruct, Cosmos-Reason2-2B's base) for bench policy --full-size
    vocab_size: 151936
    hidden_size: 2048     # d
    intermediate_size: 6144
    layers: 28
    heads: 16
    kv_heads: 8
    head_dim: 128
    mrope_section: [24, 20, 20]
    vision_depth: 24
    vision_hidden: 1024
    vision_intermediate: 4096
    vision_heads: 16
    deepstack_layers: [5, 11, 17]
    rope_theta: 5.0e+6
    max_positions: 262144
  lora:                   # on q/k/v/o of the language model only
    rank: 16
    alpha: 32
    dropout: 0.05
  prompt:
    image_size: [64, 96]  # (height, width) every frame is resized to; multiples of 32. Cosmos: [256, 320] (min_pixels)
    history: 4            # previous decision frames, oldest first, before the current frame
  pointmap:               # f_psi, C3D-style 3D convolutions over the 4 x 16 x 112 x 112 clip
    embed_dim: 256        # z_g
    channels: [4, 8, 16, 32]      # one conv block each (C3D itself: [64, 128, 256, 512])
    pretrain:             # its own stage: masked point-map reconstruction, then frozen
      epochs: 1           # the demo's size; the learning experiment: 3
      batch_size: 8
      lr: 1.0e-3
      weight_decay: 0.01
      mask_ratio: 0.5     # views hidden from the encoder, whose XYZ the decoder reconstructs
      target_size: 14     # reconstructed XYZ grid side (112 / 8, validity-weighted mean pooling)
  heads:
    memory_dim: 512       # e_k, h_k, each lesion slot: the report input is 512 + 3 x 512 + 3 = 2051
    report_hidden: 512
    dropout: 0.1          # F_proj's dropout
  loss:                   # lambda
    lm: 1.0
    report: 1.0
    lesion: 0.5
    write: 0.25           # positive-class weight per class: negatives / positives of the training split
    shape: 0.1
    review: 0.5           # needs-review samples in the LM, lesion and write losses
  geometry_dropout: 0.5   # geometry omitted (v_g = 0, o_k target `not observable`) with this probability
  recipe: auto            # how the backbone learns (training/recipe.py): auto = scratch for the random backbone
                          # build_backbone makes (its note endocausal_backbone.json), paper for any other checkpoint
  recipes:                # the new modules, losses, memory and two stages are the same in both
    paper:                # SPEC 4: a pretrained backbone, frozen, with rank-16 LoRA
      backbone_trainable: false
      lr_backbone: 0.0
      lr_lora: 5.0e-6
      lr_other: 5.0e-5    # phi, gate, F_proj, GRU, lesion memory and heads, report network, shape head
      warmup_steps: 0
      schedule: constant
      stage1_epochs: 3
      stage2_epochs: 1
      open_episodes: 64   # episode visits under way at most (they open at the rate they end) ...
      episodes_per_step: 4  # ... of which each step draws 4 and takes the next chunk of each (4 x 4 = 16 decisions)
      memory_trains_backbone: true  # the lesion, write and report losses reach LoRA through e_k's inputs
      stage2_lr_scale: 1.0  # stage 2 at the same rates (SPEC 4)
    scratch:              # a randomly initialised backbone: every weight trained (README "What the scratch recipe needed": the sweep)
      backbone_trainable: true
      lr_backbone: 1.0e-3
      lr_lora: 1.0e-3
      lr_other: 1.0e-3
      warmup_steps: 20    # linear warm-up, then the schedule to the stage's last step
      schedule: constant  # cosine: the rate has decayed before the image is read
      stage1_epochs: 1    # the demo's size ([3/7]: make demo in 10 minutes); the learning experiment: 3
      stage2_epochs: 1
      open_episodes: 64   # one episode at a time, or all in step, leaves the image unread (README "StenoVLA-3D training")
      episodes_per_step: 4
      memory_trains_backbone: false  # the memory losses' gradient into a random backbone keeps it from reading the image
      stage2_lr_scale: 0.1  # stage 2 at a tenth of stage 1's rates: at the same rates it unlearnt stage 1's steering (README "The learning experiment")
  optimizer:              # AdamW, in every recipe
    weight_decay: 0.01
    grad_clip: 1.0        # global norm over all trainable parameters
  chunk_length: 4         # consecutive decisions of one episode in a step; its memory is detached between chunks
  loader_workers: 1       # DataLoader processes rendering chunks (0: in the training process)
  stage1:
    transitions: false    # stride-4 samples only
    controller_state: false
    token_weights: {motion: 1.0, activate: 1.0, no_change: 1.0, lesion: 1.0}
    state_flip: 0.0       # no controller state in stage 1's prompts: nothing to flip
  stage2:                 # continues from stage 1
    transitions: true     # plus the off-stride reconstruction-transition samples
    controller_state: true   # the prompt carries the previous target controller state s^r_{k-1}
    token_weights: {motion: 3.0, activate: 20.0, no_change: 1.0, lesion: 1.0}
    state_flip: 0.0       # share of stride prompts showing the other executed state, the command read against
                          # it (rule 8); 0: every prompt shows the recorded state (SPEC 4)
  decode:
    max_new_tokens: 192   # greedy
    use_cache: true       # the same greedy text as without (tests/test_training_model.py), faster; the paper
                          # timed its decisions with the cache off (endocausal bench policy times both)
    constrained: true     # only well-formed outputs: the six tags in order, closed vocabularies, within the budget
                          # (training/constrained.py, lm-format-enforcer); false: free greedy decoding as the paper
  latency:                # endocausal bench policy
    decisions: 3          # timed decisions per setting, after one warm-up
    full_size_image_size: [256, 320]
  ablation:               # the paper's ablation table (dvc exp run -S train.ablation.X=false); all true = the full model
    reasoning: true       # false: the LM target's reasoning is empty (<reasoning></reasoning>), so no trace is emitted
    temporal_memory: true # false: no GRU, h_k = 0 for the lesion head, slots and report; history frames stay in the prompt
    persistent_memory: true   # false: no lesion slots / write head, s = p = 0 (no write loss); the report reads h_K
    geometry_fusion: true # false: v_g = 0 always (no residual, no shape head or loss); o_k target `not observable`
  endovla:                # the EndoVLA* baseline of Table I (train_endovla, endocausal train --model endovla): the same
    reasoning: true       # backbone, frames, instruction and action space trained by the same recipe and stages,
    temporal_memory: false  # without the memory components ...
    persistent_memory: false
    geometry_fusion: false  # ... and without geometry fusion
  continuous:             # the continuous-action baseline (Table I's pi0.5 row): a CNN regressing the motor command
    channels: [16, 32, 64]  # stride-2 3x3 convs over the train.prompt frames (history + current, stacked)
    epochs: 8
    lr: 0.001
    batch_size: 32
    deadbands: [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0]
                            # tau candidates: a command shorter than tau is stop; chosen on the validation split

runtime:                  # the closed loop (pipeline/runtime): a decision every labels.stride frames of the camera
  history: 4              # previous decision frames in each observation
  max_decisions: 150      # an episode the policy has not ended (stop in the normal lumen) stops here
  max_invalid_outputs: 3  # malformed outputs in a row end the episode (each one holds the motors)
  hardware:               # the lab robot: see README "Closed loop and robot trials"
    port: /dev/ttyUSB0    # the four-motor driver's serial port (any pyserial URL)
    baudrate: 115200
    ack_timeout_s: 0.5    # a command line unanswered this long: emergency stop
    max_command_hz: 20.0  # command lines per second at most; a faster one waits
    camera: "0"           # OpenCV capture source: device index, video file or stream URL
    frame_timeout_s: 1.0  # no new camera frame for this long: emergency stop
    width: 320            # frames resized to the policy's training resolution
    height: 256
    fx: 112.03            # calibrated intrinsics at width x height, px (these: the phantom camera's)
    fy: 112.03
    cx: 159.5
    cy: 127.5

zero_shot:                # endocausal zero-shot: the policy, unchanged, on the test recordings re-simulated and on trials under each shift
  shifts: [texture, view, deformation, reflection]   # the paper's Table III, in its order
  view:                   # another lens and a more bent entrance
    fov_deg: 85.0         # horizontal field of view (the sample's: phantom.fov_deg 110)
    entrance_bend_deg: 35.0   # entrance yaw and pitch uniform in +-this (the sample's: 20)
  reflection:             # stronger, broader highlights and a flowing wet film that glints
    specular_gain: 2.5    # times phantom.specular_strength
    specular_shininess: 14.0  # replaces phantom.specular_shininess (40): broader highlights
    glare: 0.8            # the wet film's glints
    glare_speed_mm_per_frame: 0.6   # how fast the film flows along the wall
  deformation:            # the wall moves and the folds deform; the ground truth is the moved wall's
    amplitude: 0.14       # a peristaltic wave: radius change, fraction of the radius
    period_frames: 32.0   # 1.6 s at 20 fps
    wavelength_mm: 50.0
    fold_amplitude: 0.1   # the cross-section ovalises by this fraction ...
    fold_period_frames: 46.0   # ... with this period (2.3 s)
  texture:                # a mucosa the training phantoms never had
    hue_deg: 20.0         # hue rotated by this
    saturation: 1.35      # saturation scaled by this
    family: 0.7           # weight of an unseen texture family (a cellular crypt pattern)
  max_decisions: 8        # open loop: the first 8 decisions of each re-simulated test episode (null: all; the demo's size)
  trials_per_procedure: 1 # closed-loop trials per organ and shift, on the seen trials' phantoms (the demo's; the paper: 36)

robot_trial:              # endocausal robot-trial --backend sim: closed-loop trials in the phantom simulator
  seed: 20261212          # draws each trial's motion seed (drift, noise), the unseen phantoms and the random policy's moves
  trials_per_procedure: 1 # seen trials per organ, on the sample's phantoms from their entrance pose (Table I; the demo's size); the paper's protocol is 36
  unseen_trials_per_procedure: 0  # per organ, on phantoms the sample never used (generalisation, reported apart); the demo runs none, for its 10 minutes
  lockstep: 16            # StenoVLA-3D trials side by side per process, each round's decisions in one batch (1: one at a time)
