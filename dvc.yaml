# The EndoCausal DAG. Each stage is one `endocausal` subcommand; its numbers come from
# params.yaml (listed under `params`, so `dvc exp run -S key=value` re-runs exactly the
# stages that read that key). The code deps (paths under pipeline/, schemas/, annotator/,
# training/) are what the stage's command imports, transitively: regenerate them with
# `endocausal dvc-deps --write` after changing imports (tests/test_dvc_deps.py fails until then).
stages:
  sample:
    desc: Simulate the embedded sample recordings (phantom simulator + scripted teleoperator)
    cmd: endocausal sample --params params.yaml --out data/raw --annotations data/annotations/cvat --groundtruth data/groundtruth
    deps:
      - annotator/cvat.py
      - annotator/masks.py
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/raw_layout.py
      - pipeline/core/video.py
      - pipeline/phantom/anatomy.py
      - pipeline/phantom/annotate.py
      - pipeline/phantom/camera.py
      - pipeline/phantom/episode.py
      - pipeline/phantom/progress.py
      - pipeline/phantom/raster.py
      - pipeline/phantom/recordings.py
      - pipeline/phantom/render.py
      - pipeline/phantom/shifts.py
      - pipeline/phantom/simulator.py
      - pipeline/phantom/teleop.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/motor_command.py
      - pipeline/runtime/config.py
      - pipeline/stages/sample.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/vocab.py
      - training/config.py
    params:
      - seed
      - sample
      - phantom
      - motors
      - teleop
    outs:
      - data/raw
      - data/annotations/cvat
      - data/groundtruth

  ingest:
    desc: Validate every raw recording and write the manifest with the sha256 of each raw file
    cmd: endocausal ingest --params params.yaml --raw data/raw --out data/ingest
    deps:
      - data/raw
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/raw_checks.py
      - pipeline/core/raw_layout.py
      - pipeline/rules/__init__.py
      - pipeline/rules/geometry.py
      - pipeline/rules/motor_command.py
      - pipeline/runtime/config.py
      - pipeline/stages/ingest.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - ingest
    outs:
      - data/ingest

  propose:
    desc: Machine mask proposals (propose.backend - classical by default, sam3 from a local checkpoint)
    cmd: endocausal propose --params params.yaml --ingest data/ingest --raw data/raw --out data/proposals/proposals.parquet
    deps:
      - data/ingest
      - data/raw
      - annotator/masks.py
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/raw_layout.py
      - pipeline/core/video.py
      - pipeline/proposers
      - pipeline/rules/__init__.py
      - pipeline/rules/geometry.py
      - pipeline/rules/motor_command.py
      - pipeline/runtime/config.py
      - pipeline/stages/propose.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - propose
    outs:
      - data/proposals

  export_review:
    desc: Proposals as review tasks for CVAT (video 1.1), COCO and Label Studio
    cmd: endocausal export-review --params params.yaml --proposals data/proposals/proposals.parquet --ingest data/ingest --raw data/raw --out data/review_tasks
    deps:
      - data/proposals
      - data/ingest
      - data/raw
      - annotator/coco.py
      - annotator/cvat.py
      - annotator/geometry.py
      - annotator/labelstudio.py
      - annotator/masks.py
      - annotator/review.py
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/raw_layout.py
      - pipeline/core/video.py
      - pipeline/rules/__init__.py
      - pipeline/rules/geometry.py
      - pipeline/rules/motor_command.py
      - pipeline/runtime/config.py
      - pipeline/stages/export_review.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - review_export
    outs:
      - data/review_tasks

  review_import:
    desc: The annotators' reviewed files (review.dir, a tracked input) matched to the proposals; the recordings kept and those left out
    cmd: endocausal review-import --params params.yaml --reviewed ${review.dir} --ingest data/ingest --proposals data/proposals/proposals.parquet --out data/review
    deps:
      - ${review.dir}
      - data/proposals
      - data/ingest
      - annotator/coco.py
      - annotator/cvat_import.py
      - annotator/geometry.py
      - annotator/labelstudio.py
      - annotator/masks.py
      - annotator/matching.py
      - annotator/review.py
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/rules/__init__.py
      - pipeline/rules/geometry.py
      - pipeline/runtime/config.py
      - pipeline/stages/review_import.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - review
    outs:
      - data/review

  hulls:
    desc: Convex hull, centroid, area and bounding box of every reviewed (not deleted) instance
    cmd: endocausal hulls --params params.yaml --instances data/review/instances.parquet --out data/labels/hulls.parquet
    deps:
      - data/review
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/hulls.py
      - pipeline/rules/__init__.py
      - pipeline/rules/geometry.py
      - pipeline/runtime/config.py
      - pipeline/stages/hulls.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    outs:
      - data/labels/hulls.parquet

  labels:
    desc: Per-decision labels (SPEC 3.5-3.13) and per-episode report targets
    cmd: endocausal labels --params params.yaml --hulls data/labels/hulls.parquet --review data/review --ingest data/ingest --out data/labels
    deps:
      - data/labels/hulls.parquet
      - data/review
      - data/ingest
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/labelling.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/stages/labels.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - labels
    outs:
      - data/labels/decisions.parquet
      - data/labels/episodes.parquet

  split:
    desc: Train / val / test by original recording, stratified by organ; fails on leakage (SPEC 3.14)
    cmd: endocausal split --params params.yaml --recordings data/review/recordings.parquet --decisions data/labels/decisions.parquet --out data/split
    deps:
      - data/review
      - data/labels/decisions.parquet
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/split.py
      - pipeline/rules/__init__.py
      - pipeline/rules/geometry.py
      - pipeline/runtime/config.py
      - pipeline/stages/split.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - split
    outs:
      - data/split

  augment:
    desc: Seeded augmented variants of every training recording, relabelled by the labels rules (SPEC 3.15)
    cmd: endocausal augment --params params.yaml --assignments data/split/assignments.parquet --hulls data/labels/hulls.parquet --review data/review --ingest data/ingest --raw data/raw --out data/augment
    deps:
      - data/split
      - data/labels/hulls.parquet
      - data/review
      - data/ingest
      - data/raw
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/executor.py
      - pipeline/core/labelling.py
      - pipeline/core/raw_layout.py
      - pipeline/core/video.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/stages/augment.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - augment
      - labels
    outs:
      - data/augment

  pointmaps:
    desc: "[X, Y, Z, M] point maps (112 x 112, float16) of the reconstruction-active frames of every original episode (SPEC 3.16)"
    cmd: endocausal pointmaps --params params.yaml --decisions data/labels/decisions.parquet --ingest data/ingest --raw data/raw --out data/pointmaps
    deps:
      - data/labels/decisions.parquet
      - data/ingest
      - data/raw
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/pointmap_views.py
      - pipeline/core/raw_layout.py
      - pipeline/core/video.py
      - pipeline/pointmaps/__init__.py
      - pipeline/pointmaps/photometric.py
      - pipeline/rules/__init__.py
      - pipeline/rules/geometry.py
      - pipeline/rules/motor_command.py
      - pipeline/runtime/config.py
      - pipeline/stages/pointmaps.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - pointmaps
    outs:
      - data/pointmaps

  assemble:
    desc: The released dataset data/endocausal (tables, frames, point maps, info, stats, dataset card)
    cmd: endocausal assemble --params params.yaml --ingest data/ingest --raw data/raw --review data/review --labels data/labels --split data/split --augment data/augment --pointmaps data/pointmaps --proposals data/proposals --out data/endocausal
    deps:
      - data/ingest
      - data/raw
      - data/review
      - data/labels
      - data/split
      - data/augment
      - data/pointmaps
      - data/proposals
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/executor.py
      - pipeline/core/raw_layout.py
      - pipeline/core/split.py
      - pipeline/core/steering_stats.py
      - pipeline/core/video.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/point_map_pack.py
      - pipeline/runtime/config.py
      - pipeline/stages/assemble.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:  # the dataset's sections (pipeline.config.DATASET_SECTIONS), recorded in meta/params.json
      - seed
      - sample
      - phantom
      - motors
      - teleop
      - ingest
      - propose
      - review
      - labels
      - split
      - augment
      - pointmaps
      - assemble
    outs:
      - data/endocausal/tables
      - data/endocausal/frames
      - data/endocausal/pointmaps
      - data/endocausal/meta
      - data/endocausal/README.md
    plots:
      - data/endocausal/plots/motion_action.csv:
          x: split/motion_action
          y: count
          template: bar_horizontal
      - data/endocausal/plots/navigation_state.csv:
          x: split/navigation_state
          y: count
          template: bar_horizontal
      - data/endocausal/plots/episode_length.csv:
          x: episode_id
          y: steps
          template: bar_horizontal
      - data/endocausal/plots/original_motion_action.csv:  # stride decisions of original episodes
          x: share
          y: motion_action
          template: bar_horizontal
      - data/endocausal/plots/original_steering_by_state.csv:
          x: share
          y: navigation_state
          template: bar_horizontal
      - data/endocausal/plots/original_target_offset.csv:  # Chebyshev here; dx and dy in the top-level plots
          x: offset_px
          y: chebyshev
          template: linear

  export_lerobot:
    desc: The assembled dataset in the LeRobotDataset v3.0 layout (one frame per stride decision), for that ecosystem
    cmd: endocausal export-lerobot --params params.yaml --dataset data/endocausal --out data/lerobot
    deps:
      - data/endocausal/tables
      - data/endocausal/frames
      - data/endocausal/meta
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/output_format.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/stages/export_lerobot.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - lerobot
      - ingest.fps
      - labels.stride
    outs:
      - data/lerobot

  audit:
    desc: "Re-verify the built dataset: raw hashes, schemas, split leakage, event order, every label re-derived, augmentations, point maps; fails on any violation"
    cmd: endocausal audit data/endocausal --raw data/raw --params params.yaml --out data/audit
    deps:
      - data/endocausal/tables
      - data/endocausal/frames
      - data/endocausal/pointmaps
      - data/endocausal/meta
      - data/raw
      - annotator/masks.py
      - annotator/matching.py
      - annotator/review.py
      - pipeline/audit
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/executor.py
      - pipeline/core/hulls.py
      - pipeline/core/labelling.py
      - pipeline/core/pointmap_views.py
      - pipeline/core/raw_checks.py
      - pipeline/core/raw_layout.py
      - pipeline/core/split.py
      - pipeline/core/video.py
      - pipeline/pointmaps/__init__.py
      - pipeline/pointmaps/photometric.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/stages/audit.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/audit.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
    params:
      - audit
    outs:
      - data/audit/report.html
      - data/audit/violations.json
    metrics:
      - data/audit/summary.json:
          cache: false

  robot_trial:
    foreach:  # robot_trial@expert, @forward, @random: the simulated trials of each policy that needs no checkpoint
      expert:
        desc: "Closed-loop trials of the rule-based expert (the simulator's ground truth: an upper bound) in the phantom simulator: robot_trial.trials_per_procedure per organ on the sample's phantoms (the paper's 36), robot_trial.unseen_trials_per_procedure on unseen ones, judged by the five criteria of SPEC 4; logs, videos, Table I row"
      forward:
        desc: "Closed-loop trials of the reference policy forward (forward at every decision, stop at runtime.max_decisions), as robot_trial@expert"
      random:
        desc: "Closed-loop trials of the reference policy random (a uniform motion action per decision, seeded by robot_trial.seed and the trial id), as robot_trial@expert"
    do:
      desc: ${item.desc}
      cmd: endocausal robot-trial --policy ${key} --backend sim --params params.yaml --out reports/robot_trial/${key} --metrics metrics/robot_trial_${key}.json
      deps:
        - annotator/masks.py
        - pipeline/cli/__init__.py
        - pipeline/cli/app.py
        - pipeline/cli/stages.py
        - pipeline/config.py
        - pipeline/config_base.py
        - pipeline/core/executor.py
        - pipeline/core/hulls.py
        - pipeline/core/labelling.py
        - pipeline/core/video.py
        - pipeline/evaluation/table_i.py
        - pipeline/evaluation/trials.py
        - pipeline/phantom/anatomy.py
        - pipeline/phantom/camera.py
        - pipeline/phantom/episode.py
        - pipeline/phantom/progress.py
        - pipeline/phantom/raster.py
        - pipeline/phantom/recordings.py
        - pipeline/phantom/render.py
        - pipeline/phantom/shifts.py
        - pipeline/phantom/simulator.py
        - pipeline/phantom/teleop.py
        - pipeline/pointmaps/__init__.py
        - pipeline/pointmaps/photometric.py
        - pipeline/rules/__init__.py
        - pipeline/rules/action.py
        - pipeline/rules/geometry.py
        - pipeline/rules/lesion_memory.py
        - pipeline/rules/motor_command.py
        - pipeline/rules/opening_shape.py
        - pipeline/rules/output_format.py
        - pipeline/rules/point_map_pack.py
        - pipeline/rules/reasoning.py
        - pipeline/rules/reconstruction.py
        - pipeline/rules/report.py
        - pipeline/rules/safety.py
        - pipeline/rules/timeline.py
        - pipeline/runtime
        - pipeline/stages/robot_trial.py
        - schemas/arrow.py
        - schemas/atomic.py
        - schemas/errors.py
        - schemas/records.py
        - schemas/tables.py
        - schemas/vocab.py
        - training/checkpoint.py
        - training/config.py
        - training/constrained.py
        - training/device.py
        - training/errors.py
        - training/frames.py
        - training/fusion.py
        - training/memory.py
        - training/model.py
        - training/pointmap_encoder.py
        - training/policy.py
        - training/prompting.py
        - training/spec.py
      params:
        - seed
        - sample.recordings
        - sample.width
        - sample.height
        - sample.fps
        - phantom
        - motors
        - teleop
        - labels
        - pointmaps
        - assemble.instruction
        - runtime.history
        - runtime.max_decisions
        - runtime.max_invalid_outputs
        - robot_trial
      outs:
        - reports/robot_trial/${key}
      metrics:
        - metrics/robot_trial_${key}.json:
            cache: false

  build_backbone:
    desc: "The tiny offline Qwen3-VL default backbone (train.tiny, random weights from train.seed; BPE tokenizer learnt from the training texts); unused when train.backbone.checkpoint names a real checkpoint"
    cmd: endocausal build-backbone --params params.yaml --data data/endocausal --out models/qwen3vl-tiny
    deps:
      - data/endocausal/tables
      - data/endocausal/meta
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/output_format.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/stages/build_backbone.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
      - training/dataset.py
      - training/errors.py
      - training/frame_cache.py
      - training/frames.py
      - training/prompting.py
      - training/recipe.py
      - training/tiny_backbone.py
    params:
      - train.seed
      - train.tiny
      - train.prompt.history
    outs:
      - models/qwen3vl-tiny

  pretrain_pointmap:
    desc: "PointMap3D encoder f_psi (C3D-style, z_g in R^256) pretrained by masked point-map reconstruction on the training clips, then frozen"
    cmd: endocausal pretrain-pointmap --params params.yaml --data data/endocausal --out models/pointmap_encoder --metrics metrics/pretrain_pointmap
    deps:
      - data/endocausal/tables
      - data/endocausal/pointmaps
      - data/endocausal/meta
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/stages/pretrain_pointmap.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
      - training/dataset.py
      - training/device.py
      - training/errors.py
      - training/frame_cache.py
      - training/frames.py
      - training/pointmap_encoder.py
      - training/pointmap_pretrain.py
    params:
      - train.seed
      - train.device
      - train.pointmap
      - train.loader_workers
    outs:
      - models/pointmap_encoder
    metrics:
      - metrics/pretrain_pointmap/metrics.json:
          cache: false
    plots:
      - metrics/pretrain_pointmap/plots/metrics:
          x: step
          cache: false

  train:
    foreach:  # train@stage1 from the pretrained f_psi, train@stage2 from stage 1's checkpoint
      stage1:
        stage: 1
        init_option: --pointmap
        init: models/pointmap_encoder
        desc: "StenoVLA-3D stage 1 (SPEC 4): the backbone by train.recipe (paper: frozen + LoRA; scratch: every weight), frozen f_psi, fusion, memory and heads; the five losses on stride-4 samples"
      stage2:
        stage: 2
        init_option: --init
        init: models/stage1
        desc: "StenoVLA-3D stage 2 from stage 1: plus transition samples and the previous target controller state, token weights motion 3 / activate-deactivate 20 / no_change 1"
    do:
      desc: ${item.desc}
      cmd: endocausal train --stage ${item.stage} --params params.yaml --data data/endocausal ${item.init_option} ${item.init} --out models/${key} --metrics metrics/train_${key}
      deps:
        - data/endocausal/tables
        - data/endocausal/frames
        - data/endocausal/pointmaps
        - data/endocausal/meta
        - ${item.init}
        - ${train.backbone.checkpoint}
        - pipeline/cli/__init__.py
        - pipeline/cli/app.py
        - pipeline/cli/stages.py
        - pipeline/config.py
        - pipeline/config_base.py
        - pipeline/core/augment.py
        - pipeline/core/dataset_layout.py
        - pipeline/core/labelling.py
        - pipeline/core/video.py
        - pipeline/rules/__init__.py
        - pipeline/rules/action.py
        - pipeline/rules/geometry.py
        - pipeline/rules/lesion_memory.py
        - pipeline/rules/motor_command.py
        - pipeline/rules/opening_shape.py
        - pipeline/rules/output_format.py
        - pipeline/rules/point_map_pack.py
        - pipeline/rules/reasoning.py
        - pipeline/rules/reconstruction.py
        - pipeline/rules/report.py
        - pipeline/rules/safety.py
        - pipeline/rules/timeline.py
        - pipeline/runtime/config.py
        - pipeline/stages/train.py
        - schemas/arrow.py
        - schemas/atomic.py
        - schemas/augment.py
        - schemas/dataset.py
        - schemas/errors.py
        - schemas/pointmaps.py
        - schemas/records.py
        - schemas/split.py
        - schemas/tables.py
        - schemas/vocab.py
        - training/checkpoint.py
        - training/chunks.py
        - training/config.py
        - training/constrained.py
        - training/dataset.py
        - training/device.py
        - training/errors.py
        - training/frame_cache.py
        - training/frames.py
        - training/fusion.py
        - training/memory.py
        - training/model.py
        - training/pointmap_encoder.py
        - training/prompting.py
        - training/recipe.py
        - training/spec.py
        - training/train.py
      params:  # stage 2 reads its architecture from stage 1's checkpoint: the stage-1 keys re-run it through models/stage1
        - train.seed
        - train.device
        - train.backbone
        - train.lora
        - train.prompt
        - train.heads
        - train.loss
        - train.geometry_dropout
        - train.recipe
        - train.recipes
        - train.optimizer
        - train.chunk_length
        - train.loader_workers
        - train.${key}
        - train.ablation
      outs:
        - models/${key}
      metrics:
        - metrics/train_${key}/metrics.json:
            cache: false
      plots:
        - metrics/train_${key}/plots/metrics:
            x: step
            cache: false

  train_endovla:
    foreach:  # the EndoVLA* baseline (Table I): train@stage1/@stage2 with train.endovla's switches (no geometry fusion, no memory)
      stage1:
        stage: 1
        init_option: --pointmap
        init: models/pointmap_encoder
        desc: "The EndoVLA* baseline, stage 1: as train@stage1 with the switches of train.endovla (the same backbone, frames, instruction and actions; no geometry fusion, no temporal or persistent memory)"
      stage2:
        stage: 2
        init_option: --init
        init: models/endovla_stage1
        desc: "The EndoVLA* baseline, stage 2 from its stage 1, as train@stage2"
    do:
      desc: ${item.desc}
      cmd: endocausal train --stage ${item.stage} --params params.yaml --data data/endocausal ${item.init_option} ${item.init} --model endovla --out models/endovla_${key} --metrics metrics/train_endovla_${key}
      deps:
        - data/endocausal/tables
        - data/endocausal/frames
        - data/endocausal/pointmaps
        - data/endocausal/meta
        - ${item.init}
        - ${train.backbone.checkpoint}
        - pipeline/cli/__init__.py
        - pipeline/cli/app.py
        - pipeline/cli/stages.py
        - pipeline/config.py
        - pipeline/config_base.py
        - pipeline/core/augment.py
        - pipeline/core/dataset_layout.py
        - pipeline/core/labelling.py
        - pipeline/core/video.py
        - pipeline/rules/__init__.py
        - pipeline/rules/action.py
        - pipeline/rules/geometry.py
        - pipeline/rules/lesion_memory.py
        - pipeline/rules/motor_command.py
        - pipeline/rules/opening_shape.py
        - pipeline/rules/output_format.py
        - pipeline/rules/point_map_pack.py
        - pipeline/rules/reasoning.py
        - pipeline/rules/reconstruction.py
        - pipeline/rules/report.py
        - pipeline/rules/safety.py
        - pipeline/rules/timeline.py
        - pipeline/runtime/config.py
        - pipeline/stages/train.py
        - schemas/arrow.py
        - schemas/atomic.py
        - schemas/augment.py
        - schemas/dataset.py
        - schemas/errors.py
        - schemas/pointmaps.py
        - schemas/records.py
        - schemas/split.py
        - schemas/tables.py
        - schemas/vocab.py
        - training/checkpoint.py
        - training/chunks.py
        - training/config.py
        - training/constrained.py
        - training/dataset.py
        - training/device.py
        - training/errors.py
        - training/frame_cache.py
        - training/frames.py
        - training/fusion.py
        - training/memory.py
        - training/model.py
        - training/pointmap_encoder.py
        - training/prompting.py
        - training/recipe.py
        - training/spec.py
        - training/train.py
      params:  # stage 2 reads its architecture from stage 1's checkpoint: the stage-1 keys re-run it through models/stage1
        - train.seed
        - train.device
        - train.backbone
        - train.lora
        - train.prompt
        - train.heads
        - train.loss
        - train.geometry_dropout
        - train.recipe
        - train.recipes
        - train.optimizer
        - train.chunk_length
        - train.loader_workers
        - train.${key}
        - train.endovla
      outs:
        - models/endovla_${key}
      metrics:
        - metrics/train_endovla_${key}/metrics.json:
            cache: false
      plots:
        - metrics/train_endovla_${key}/plots/metrics:
            x: step
            cache: false

  evaluate:
    desc: "Open-loop evaluation of StenoVLA-3D on the recorded test episodes (SPEC 4): greedy, at most 192 new tokens; Semantic, Action, report, per-state accuracy, confusion"
    cmd: endocausal evaluate --params params.yaml --checkpoint models/stage2 --dataset data/endocausal --out reports/evaluation/stenovla --metrics metrics/evaluate_stenovla.json
    deps:
      - models/stage2
      - ${train.backbone.checkpoint}
      - data/endocausal/tables
      - data/endocausal/frames
      - data/endocausal/pointmaps
      - data/endocausal/meta
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/evaluation/open_loop.py
      - pipeline/evaluation/scores.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/output_format.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/runtime/lockstep.py
      - pipeline/runtime/policy.py
      - pipeline/stages/evaluate.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/checkpoint.py
      - training/chunks.py
      - training/config.py
      - training/constrained.py
      - training/dataset.py
      - training/device.py
      - training/errors.py
      - training/frame_cache.py
      - training/frame_reading.py
      - training/frames.py
      - training/fusion.py
      - training/memory.py
      - training/model.py
      - training/pointmap_encoder.py
      - training/policy.py
      - training/prompting.py
      - training/spec.py
    params:
      - evaluate
      - train.device
      - train.decode
    outs:
      - reports/evaluation/stenovla
    metrics:
      - metrics/evaluate_stenovla.json:
          cache: false

  evaluate_endovla:
    desc: "Open-loop evaluation of the EndoVLA* baseline, as evaluate: the same test decisions"
    cmd: endocausal evaluate --params params.yaml --checkpoint models/endovla_stage2 --dataset data/endocausal --out reports/evaluation/endovla --metrics metrics/evaluate_endovla.json
    deps:
      - models/endovla_stage2
      - ${train.backbone.checkpoint}
      - data/endocausal/tables
      - data/endocausal/frames
      - data/endocausal/pointmaps
      - data/endocausal/meta
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/evaluation/open_loop.py
      - pipeline/evaluation/scores.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/output_format.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/runtime/lockstep.py
      - pipeline/runtime/policy.py
      - pipeline/stages/evaluate.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/checkpoint.py
      - training/chunks.py
      - training/config.py
      - training/constrained.py
      - training/dataset.py
      - training/device.py
      - training/errors.py
      - training/frame_cache.py
      - training/frame_reading.py
      - training/frames.py
      - training/fusion.py
      - training/memory.py
      - training/model.py
      - training/pointmap_encoder.py
      - training/policy.py
      - training/prompting.py
      - training/spec.py
    params:
      - evaluate
      - train.device
      - train.decode
    outs:
      - reports/evaluation/endovla
    metrics:
      - metrics/evaluate_endovla.json:
          cache: false

  train_continuous:
    desc: "The continuous-action baseline (the paper's pi0.5 row): a CNN regressing the motor command from the train.prompt frames; deadband tau chosen on the validation split"
    cmd: endocausal train-continuous --params params.yaml --data data/endocausal --out models/continuous --metrics metrics/train_continuous.json
    deps:
      - data/endocausal/tables
      - data/endocausal/frames
      - data/endocausal/meta
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/continuous_action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime/config.py
      - pipeline/runtime/policy.py
      - pipeline/stages/train_continuous.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/config.py
      - training/continuous.py
      - training/dataset.py
      - training/errors.py
      - training/frame_cache.py
      - training/frames.py
    params:
      - train.seed
      - train.prompt
      - train.continuous
    outs:
      - models/continuous
    metrics:
      - metrics/train_continuous.json:
          cache: false

  evaluate_continuous:
    desc: "Open-loop evaluation of the continuous baseline on the recorded test episodes (SPEC 4): Action (its commands mapped by the deadband-cosine rule); Semantic --"
    cmd: endocausal evaluate-continuous --params params.yaml --checkpoint models/continuous --dataset data/endocausal --out reports/evaluation/continuous --metrics metrics/evaluate_continuous.json
    deps:
      - models/continuous
      - data/endocausal/tables
      - data/endocausal/frames
      - data/endocausal/meta
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/augment.py
      - pipeline/core/dataset_layout.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/evaluation/open_loop.py
      - pipeline/evaluation/scores.py
      - pipeline/rules
      - pipeline/runtime/config.py
      - pipeline/runtime/lockstep.py
      - pipeline/runtime/policy.py
      - pipeline/stages/evaluate.py
      - pipeline/stages/evaluate_continuous.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/checkpoint.py
      - training/chunks.py
      - training/config.py
      - training/constrained.py
      - training/continuous.py
      - training/dataset.py
      - training/device.py
      - training/errors.py
      - training/frame_cache.py
      - training/frame_reading.py
      - training/frames.py
      - training/fusion.py
      - training/memory.py
      - training/model.py
      - training/pointmap_encoder.py
      - training/policy.py
      - training/prompting.py
      - training/spec.py
    params:
      - evaluate
    outs:
      - reports/evaluation/continuous
    metrics:
      - metrics/evaluate_continuous.json:
          cache: false

  robot_trial_stenovla:
    desc: "Closed-loop trials of the trained StenoVLA-3D in the phantom simulator, as robot_trial@expert, with its open-loop scores in the Table I row"
    cmd: endocausal robot-trial --policy stenovla --checkpoint models/stage2 --backend sim --params params.yaml --open-loop metrics/evaluate_stenovla.json --out reports/robot_trial/stenovla --metrics metrics/robot_trial_stenovla.json
    deps:
      - models/stage2
      - ${train.backbone.checkpoint}
      - metrics/evaluate_stenovla.json
      - annotator/masks.py
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/hulls.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/evaluation/table_i.py
      - pipeline/evaluation/trials.py
      - pipeline/phantom/anatomy.py
      - pipeline/phantom/camera.py
      - pipeline/phantom/episode.py
      - pipeline/phantom/progress.py
      - pipeline/phantom/raster.py
      - pipeline/phantom/recordings.py
      - pipeline/phantom/render.py
      - pipeline/phantom/shifts.py
      - pipeline/phantom/simulator.py
      - pipeline/phantom/teleop.py
      - pipeline/pointmaps/__init__.py
      - pipeline/pointmaps/photometric.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/output_format.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime
      - pipeline/stages/robot_trial.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/checkpoint.py
      - training/config.py
      - training/constrained.py
      - training/device.py
      - training/errors.py
      - training/frames.py
      - training/fusion.py
      - training/memory.py
      - training/model.py
      - training/pointmap_encoder.py
      - training/policy.py
      - training/prompting.py
      - training/spec.py
    params:
      - seed
      - sample.recordings
      - sample.width
      - sample.height
      - sample.fps
      - phantom
      - motors
      - teleop
      - labels
      - pointmaps
      - assemble.instruction
      - runtime.history
      - runtime.max_decisions
      - runtime.max_invalid_outputs
      - robot_trial
      - train.device
      - train.decode
    outs:
      - reports/robot_trial/stenovla
    metrics:
      - metrics/robot_trial_stenovla.json:
          cache: false

  robot_trial_endovla:
    desc: "Closed-loop trials of the EndoVLA* baseline, as robot_trial_stenovla, with its open-loop scores in its Table I row"
    cmd: endocausal robot-trial --policy endovla --checkpoint models/endovla_stage2 --backend sim --params params.yaml --open-loop metrics/evaluate_endovla.json --out reports/robot_trial/endovla --metrics metrics/robot_trial_endovla.json
    deps:
      - models/endovla_stage2
      - ${train.backbone.checkpoint}
      - metrics/evaluate_endovla.json
      - annotator/masks.py
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core/executor.py
      - pipeline/core/hulls.py
      - pipeline/core/labelling.py
      - pipeline/core/video.py
      - pipeline/evaluation/table_i.py
      - pipeline/evaluation/trials.py
      - pipeline/phantom/anatomy.py
      - pipeline/phantom/camera.py
      - pipeline/phantom/episode.py
      - pipeline/phantom/progress.py
      - pipeline/phantom/raster.py
      - pipeline/phantom/recordings.py
      - pipeline/phantom/render.py
      - pipeline/phantom/shifts.py
      - pipeline/phantom/simulator.py
      - pipeline/phantom/teleop.py
      - pipeline/pointmaps/__init__.py
      - pipeline/pointmaps/photometric.py
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/output_format.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime
      - pipeline/stages/robot_trial.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/records.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/checkpoint.py
      - training/config.py
      - training/constrained.py
      - training/device.py
      - training/errors.py
      - training/frames.py
      - training/fusion.py
      - training/memory.py
      - training/model.py
      - training/pointmap_encoder.py
      - training/policy.py
      - training/prompting.py
      - training/spec.py
    params:
      - seed
      - sample.recordings
      - sample.width
      - sample.height
      - sample.fps
      - phantom
      - motors
      - teleop
      - labels
      - pointmaps
      - assemble.instruction
      - runtime.history
      - runtime.max_decisions
      - runtime.max_invalid_outputs
      - robot_trial
      - train.device
      - train.decode
      - train.endovla
    outs:
      - reports/robot_trial/endovla
    metrics:
      - metrics/robot_trial_endovla.json:
          cache: false

  zero_shot:
    desc: "The trained StenoVLA-3D, unchanged, under the four zero-shot domain shifts: the test recordings re-simulated (open loop) and the seen trials (closed loop) under each (the paper's Table III)"
    cmd: endocausal zero-shot --policy stenovla --checkpoint models/stage2 --dataset data/endocausal --params params.yaml --out reports/zero_shot --table reports/table_zero_shot.md --metrics metrics/zero_shot.json
    deps:
      - data/endocausal
      - models/stage2
      - ${train.backbone.checkpoint}
      - annotator/coco.py
      - annotator/cvat.py
      - annotator/cvat_import.py
      - annotator/geometry.py
      - annotator/labelstudio.py
      - annotator/masks.py
      - annotator/matching.py
      - annotator/review.py
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/config.py
      - pipeline/config_base.py
      - pipeline/core
      - pipeline/evaluation/open_loop.py
      - pipeline/evaluation/scores.py
      - pipeline/evaluation/table_i.py
      - pipeline/evaluation/trials.py
      - pipeline/evaluation/zero_shot_table.py
      - pipeline/phantom/anatomy.py
      - pipeline/phantom/annotate.py
      - pipeline/phantom/camera.py
      - pipeline/phantom/episode.py
      - pipeline/phantom/progress.py
      - pipeline/phantom/raster.py
      - pipeline/phantom/recordings.py
      - pipeline/phantom/render.py
      - pipeline/phantom/shifts.py
      - pipeline/phantom/simulator.py
      - pipeline/phantom/teleop.py
      - pipeline/pointmaps/__init__.py
      - pipeline/pointmaps/photometric.py
      - pipeline/proposers
      - pipeline/rules/__init__.py
      - pipeline/rules/action.py
      - pipeline/rules/geometry.py
      - pipeline/rules/lesion_memory.py
      - pipeline/rules/motor_command.py
      - pipeline/rules/opening_shape.py
      - pipeline/rules/output_format.py
      - pipeline/rules/point_map_pack.py
      - pipeline/rules/reasoning.py
      - pipeline/rules/reconstruction.py
      - pipeline/rules/report.py
      - pipeline/rules/safety.py
      - pipeline/rules/timeline.py
      - pipeline/runtime
      - pipeline/stages/assemble.py
      - pipeline/stages/augment.py
      - pipeline/stages/dataset_chain.py
      - pipeline/stages/evaluate.py
      - pipeline/stages/hulls.py
      - pipeline/stages/ingest.py
      - pipeline/stages/labels.py
      - pipeline/stages/pointmaps.py
      - pipeline/stages/propose.py
      - pipeline/stages/review_import.py
      - pipeline/stages/robot_trial.py
      - pipeline/stages/sample.py
      - pipeline/stages/split.py
      - pipeline/stages/zero_shot.py
      - schemas/arrow.py
      - schemas/atomic.py
      - schemas/augment.py
      - schemas/dataset.py
      - schemas/errors.py
      - schemas/pointmaps.py
      - schemas/records.py
      - schemas/split.py
      - schemas/tables.py
      - schemas/vocab.py
      - training/checkpoint.py
      - training/chunks.py
      - training/config.py
      - training/constrained.py
      - training/dataset.py
      - training/device.py
      - training/errors.py
      - training/frame_cache.py
      - training/frame_reading.py
      - training/frames.py
      - training/fusion.py
      - training/memory.py
      - training/model.py
      - training/pointmap_encoder.py
      - training/policy.py
      - training/prompting.py
      - training/spec.py
    params:
      - seed
      - executor
      - sample
      - phantom
      - motors
      - teleop
      - ingest
      - propose
      - review
      - labels
      - split
      - augment
      - pointmaps
      - assemble
      - evaluate
      - runtime.history
      - runtime.max_decisions
      - runtime.max_invalid_outputs
      - robot_trial
      - train.device
      - train.decode
      - train.prompt
      - zero_shot
    outs:
      - reports/zero_shot
      - reports/table_zero_shot.md
    metrics:
      - metrics/zero_shot.json:
          cache: false

  results:
    desc: Table I of every policy (Semantic, Action, Esophag., Colon., Avg.) beside the paper's rows, with per-decision latency, and each policy's success on unseen phantoms (generalisation); the ablation table of the settings this repro trained (the full model, EndoVLA*)
    cmd: endocausal results metrics/robot_trial_stenovla.json metrics/robot_trial_endovla.json metrics/robot_trial_expert.json metrics/robot_trial_forward.json metrics/robot_trial_random.json --open-loop continuous=metrics/evaluate_continuous.json --out reports/table_i.md --ablation-out reports/table_ablation.md
    deps:
      - metrics/evaluate_continuous.json
      - metrics/robot_trial_stenovla.json
      - metrics/robot_trial_endovla.json
      - metrics/robot_trial_expert.json
      - metrics/robot_trial_forward.json
      - metrics/robot_trial_random.json
      - pipeline/cli/__init__.py
      - pipeline/cli/app.py
      - pipeline/cli/stages.py
      - pipeline/evaluation/ablation_table.py
      - pipeline/evaluation/table_i.py
      - pipeline/stages/results.py
      - schemas/atomic.py
      - schemas/errors.py
      - schemas/vocab.py
    outs:
      - reports/table_i.md:
          cache: false
      - reports/table_ablation.md:
          cache: false

# Plots of files inside stage output directories (DVC forbids declaring them as outputs again).
plots:
  - reports/evaluation/stenovla/confusion.csv:
      template: confusion
      x: predicted
      y: actual
  - reports/evaluation/stenovla/per_navigation_state.csv:
      template: bar_horizontal
      x: accuracy
      y: navigation_state
  - original_target_offset_axes:  # stride decisions of original episodes: target centroid - image centre, 10 px bins
      template: linear
      x: offset_px
      y:
        data/endocausal/plots/original_target_offset.csv: [dx, dy]
