"""The ``endocausal`` command line, split by concern.

- ``stages``: one subcommand per DVC stage; paths come from ``dvc.yaml``, numbers from params.yaml
- ``tools``: commands for people (schema export, provenance, proposal quality, depth error)
- ``bench``: throughput benchmarks (``endocausal bench ...``)
- ``review``: the annotators' Label Studio server and export (``endocausal review serve|pull``)

Heavy modules are imported inside the commands to keep ``--help`` fast, and so that a stage's
code dependencies are its own command's imports (``tests/test_dvc_deps.py``).
"""

from pipeline.cli import bench, review, stages, tools  # noqa: F401  (each registers its commands on the app)
from pipeline.cli.app import app

__all__ = ["app"]
