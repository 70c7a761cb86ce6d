"""Tiny randomly-initialised models of the real architectures, built offline for tests.

Each ``build_tiny_*`` function saves a model and its processor with ``save_pretrained``
into a directory, so tests load them through the same ``from_pretrained(local_dir)`` path
the lab uses with real checkpoints (../shared/MODELS.md). Builders seed torch: the same
call writes the same weights.
"""

from __future__ import annotations

from pathlib import Path

import torch
from tokenizers.pre_tokenizers import ByteLevel
from transformers import (
    CLIPTokenizer,
    Sam2VideoVideoProcessor,
    Sam3Config,
    Sam3ImageProcessor,
    Sam3TrackerVideoConfig,
    Sam3VideoConfig,
    Sam3VideoModel,
    Sam3VideoProcessor,
)

SEED = 0

SAM3_IMAGE_SIZE = 224
_SAM3_PATCH = 14
_SAM3_WIDTH = 128  # FPN, detector and tracker width; the tracker needs a multiple of 64 above 64


def byte_level_clip_tokenizer() -> CLIPTokenizer:
    """A CLIPTokenizer over the 256 byte symbols, their ``</w>`` forms and start/end tokens, no merges."""
    symbols = sorted(ByteLevel.alphabet())
    tokens = ["<|startoftext|>", "<|endoftext|>", *symbols, *(f"{s}</w>" for s in symbols)]
    return CLIPTokenizer(vocab={token: i for i, token in enumerate(tokens)}, merges=[])


def tiny_sam3_video_config(tokenizer: CLIPTokenizer) -> Sam3VideoConfig:
    """SAM 3 video (detector + tracker) for CPU tests: ViT hidden 32 with 2 layers at 224 px.

    One query per prompt keeps the number of objects small. Detection thresholds are 0 and
    there is no hotstart delay, so random weights still detect and track objects.
    """
    grid = SAM3_IMAGE_SIZE // _SAM3_PATCH
    vit = {
        "model_type": "sam3_vit_model",
        "hidden_size": 32,
        "intermediate_size": 64,
        "num_hidden_layers": 2,
        "num_attention_heads": 2,
        "image_size": SAM3_IMAGE_SIZE,
        "patch_size": _SAM3_PATCH,
        "pretrain_image_size": SAM3_IMAGE_SIZE,
        "window_size": grid // 2,
        "global_attn_indexes": [1],
    }
    vision = {
        "model_type": "sam3_vision_model",
        "backbone_config": vit,
        "fpn_hidden_size": _SAM3_WIDTH,
        "backbone_feature_sizes": [[4 * grid] * 2, [2 * grid] * 2, [grid] * 2],
    }
    block = {"hidden_size": _SAM3_WIDTH, "num_layers": 1, "num_attention_heads": 2, "intermediate_size": _SAM3_WIDTH}
    text = {
        "vocab_size": len(tokenizer),
        "hidden_size": 32,
        "intermediate_size": 64,
        "projection_dim": 32,
        "num_hidden_layers": 1,
        "num_attention_heads": 2,
        "max_position_embeddings": 32,
        "bos_token_id": tokenizer.bos_token_id,
        "eos_token_id": tokenizer.eos_token_id,
        "pad_token_id": tokenizer.pad_token_id,
    }
    detector = Sam3Config(
        vision_config=vision,
        text_config=text,
        geometry_encoder_config=block,
        detr_encoder_config=block,
        detr_decoder_config={**block, "num_queries": 1},
        mask_decoder_config={"hidden_size": _SAM3_WIDTH, "num_attention_heads": 2},
    )
    tracker = Sam3TrackerVideoConfig(
        vision_config=vision,
        prompt_encoder_config={"hidden_size": _SAM3_WIDTH},
        mask_decoder_config={
            "hidden_size": _SAM3_WIDTH,
            "mlp_dim": _SAM3_WIDTH,
            "num_attention_heads": 2,
            "iou_head_hidden_dim": 32,
        },
        image_size=SAM3_IMAGE_SIZE,
        memory_attention_hidden_size=_SAM3_WIDTH,
        memory_attention_num_layers=1,
        memory_attention_feed_forward_hidden_size=_SAM3_WIDTH,
        memory_encoder_hidden_size=_SAM3_WIDTH,
        memory_encoder_output_channels=64,
        mask_downsampler_embed_dim=_SAM3_WIDTH,
        memory_fuser_embed_dim=_SAM3_WIDTH,
        memory_fuser_intermediate_dim=_SAM3_WIDTH,
    )
    return Sam3VideoConfig(
        detector_config=detector,
        tracker_config=tracker,
        low_res_mask_size=4 * grid,
        score_threshold_detection=0.0,
        new_det_thresh=0.0,
        hotstart_delay=0,
    )


def build_tiny_sam3_video(directory: Path) -> Path:
    """Save a tiny random ``Sam3VideoModel`` and its ``Sam3VideoProcessor`` into ``directory``.

    The tracker's object-score head is biased positive, so tracked objects always count as
    present and keep non-empty masks from frame to frame.
    """
    tokenizer = byte_level_clip_tokenizer()
    torch.manual_seed(SEED)
    model = Sam3VideoModel(tiny_sam3_video_config(tokenizer)).eval()
    with torch.no_grad():
        model.tracker_model.mask_decoder.pred_obj_score_head.proj_out.bias.fill_(10.0)
    size = {"height": SAM3_IMAGE_SIZE, "width": SAM3_IMAGE_SIZE}
    processor = Sam3VideoProcessor(
        image_processor=Sam3ImageProcessor(size=size),
        video_processor=Sam2VideoVideoProcessor(size=size, image_mean=[0.5] * 3, image_std=[0.5] * 3),
        tokenizer=tokenizer,
    )
    directory.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(directory)
    processor.save_pretrained(directory)
    return directory
