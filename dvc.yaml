# The EndoCausal DAG. Each stage is one `endocausal` subcommand; its numbers come from
# params.yaml (listed under `params`, so `dvc exp run -S key=value` re-runs exactly the
# stages that read that key).
stages:
  sample:
    desc: Simulate the embedded sample recordings (phantom simulator + scripted teleoperator)
    cmd: endocausal sample --params params.yaml --out data/raw --annotations data/annotations/cvat --groundtruth data/groundtruth
    deps:
      - pipeline/phantom
      - pipeline/rules
      - annotator/cvat.py
      - schemas/records.py
      - schemas/vocab.py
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
      - pipeline/ingest.py
      - schemas
    params:
      - ingest
    outs:
      - data/ingest
