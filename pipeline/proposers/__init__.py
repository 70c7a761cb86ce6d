"""Mask proposers: SAM 3 (transformers, local checkpoint) and the classical OpenCV default."""

import os

# Nothing is fetched at run time: checkpoints are local directories, and transformers'
# optional hub kernels (mask NMS) are skipped. huggingface_hub reads this when imported.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
