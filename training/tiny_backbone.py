"""Qwen3-VL conditional-generation models built from a config: the tiny offline default and the 2B benchmark.

The tiny backbone stands in for Cosmos-Reason2-2B wherever no real checkpoint is configured
(../shared/MODELS.md): a byte-level BPE tokenizer whose merges are trained on the texts the
policy reads and writes (so the six fields fit in 192 new tokens, as with the real
tokenizer), a small ChatML template, the Qwen2-VL image processor and random weights from
``train.seed``. It is saved with ``save_pretrained`` and loaded back through the same
``from_pretrained(local_dir)`` path a real checkpoint takes.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

import torch
from tokenizers import Regex, Tokenizer, models, normalizers, pre_tokenizers, trainers
from transformers import (
    Qwen2Tokenizer,
    Qwen2VLImageProcessor,
    Qwen3VLConfig,
    Qwen3VLForConditionalGeneration,
    Qwen3VLProcessor,
    Qwen3VLVideoProcessor,
)
from transformers.models.qwen2.tokenization_qwen2 import PRETOKENIZE_REGEX

from schemas.atomic import atomic_path
from schemas.vocab import ReconstructionState
from training.config import ArchitectureParams
from training.dataset import EndoCausalDataset
from training.prompting import prompt_text, target_texts
from training.recipe import RANDOM_WEIGHTS_MARKER

PAD, IM_START, IM_END = "<|endoftext|>", "<|im_start|>", "<|im_end|>"
SPECIAL_TOKENS = (
    PAD,
    IM_START,
    IM_END,
    "<|vision_start|>",
    "<|vision_end|>",
    "<|vision_pad|>",
    "<|image_pad|>",
    "<|video_pad|>",
)
CHAT_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}{% else %}"
    "{% for item in message['content'] %}{% if item['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif item['type'] == 'text' %}{{ item['text'] }}{% endif %}{% endfor %}{% endif %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)
PATCH, MERGE, TEMPORAL_PATCH = 16, 2, 2
_MIN_PIXELS, _MAX_PIXELS = (PATCH * MERGE) ** 2, 1024 * 1024


def train_tokenizer(corpus: Iterable[str], vocab_size: int) -> Qwen2Tokenizer:
    """A Qwen2 byte-level BPE tokenizer whose merges are learnt from ``corpus`` (deterministic)."""
    bpe = Tokenizer(models.BPE())
    bpe.normalizer = normalizers.NFC()
    bpe.pre_tokenizer = pre_tokenizers.Sequence(
        [
            pre_tokenizers.Split(Regex(PRETOKENIZE_REGEX), behavior="isolated"),
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size - len(SPECIAL_TOKENS),
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
        show_progress=False,
    )
    bpe.train_from_iterator(sorted(set(corpus)), trainer)
    model = json.loads(bpe.to_str())["model"]
    tokenizer = Qwen2Tokenizer(
        vocab=model["vocab"],
        merges=[tuple(merge) for merge in model["merges"]],
        unk_token=None,
        eos_token=IM_END,
        pad_token=PAD,
    )
    tokenizer.add_tokens(list(SPECIAL_TOKENS), special_tokens=True)
    return tokenizer


def architecture_config(arch: ArchitectureParams, tokenizer: Qwen2Tokenizer) -> Qwen3VLConfig:
    """A Qwen3-VL config of ``arch`` whose special-token ids are ``tokenizer``'s."""
    ids = {name: tokenizer.convert_tokens_to_ids(f"<|{name}|>") for name in ("image_pad", "video_pad")}
    return Qwen3VLConfig(
        text_config={
            "vocab_size": max(arch.vocab_size, len(tokenizer)),
            "hidden_size": arch.hidden_size,
            "intermediate_size": arch.intermediate_size,
            "num_hidden_layers": arch.layers,
            "num_attention_heads": arch.heads,
            "num_key_value_heads": arch.kv_heads,
            "head_dim": arch.head_dim,
            "rope_parameters": {
                "rope_type": "default",
                "rope_theta": arch.rope_theta,
                "mrope_section": list(arch.mrope_section),
                "mrope_interleaved": True,
            },
            "max_position_embeddings": arch.max_positions,
            "pad_token_id": tokenizer.pad_token_id,
        },
        vision_config={
            "depth": arch.vision_depth,
            "hidden_size": arch.vision_hidden,
            "intermediate_size": arch.vision_intermediate,
            "num_heads": arch.vision_heads,
            "out_hidden_size": arch.hidden_size,
            "patch_size": PATCH,
            "spatial_merge_size": MERGE,
            "temporal_patch_size": TEMPORAL_PATCH,
            "deepstack_visual_indexes": list(arch.deepstack_layers),
        },
        image_token_id=ids["image_pad"],
        video_token_id=ids["video_pad"],
        vision_start_token_id=tokenizer.convert_tokens_to_ids("<|vision_start|>"),
        vision_end_token_id=tokenizer.convert_tokens_to_ids("<|vision_end|>"),
        tie_word_embeddings=True,
    )


def tiny_processor(tokenizer: Qwen2Tokenizer) -> Qwen3VLProcessor:
    """Image/video processors that never resize the (already resized) frames, the tokenizer and the template."""
    size = {"shortest_edge": _MIN_PIXELS, "longest_edge": _MAX_PIXELS}
    common = {"patch_size": PATCH, "merge_size": MERGE, "temporal_patch_size": TEMPORAL_PATCH, "size": size}
    return Qwen3VLProcessor(
        image_processor=Qwen2VLImageProcessor(**common, image_mean=[0.5] * 3, image_std=[0.5] * 3),
        tokenizer=tokenizer,
        video_processor=Qwen3VLVideoProcessor(**common),
        chat_template=CHAT_TEMPLATE,
    )


def random_backbone(
    arch: ArchitectureParams,
    tokenizer: Qwen2Tokenizer,
    seed: int,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
) -> Qwen3VLForConditionalGeneration:
    """A randomly initialised Qwen3-VL of ``arch``, built on ``device`` (the same seed gives the same weights)."""
    torch.manual_seed(seed)
    with torch.device(device):
        model = Qwen3VLForConditionalGeneration._from_config(architecture_config(arch, tokenizer), dtype=dtype)
    return model.eval()


def build_tiny_backbone(directory: Path, corpus: Iterable[str], arch: ArchitectureParams, seed: int) -> Path:
    """Save the tiny model and its processor into ``directory`` (replaced atomically) for
    ``from_pretrained``, with the note that its weights are random (``train.recipe: auto``)."""
    tokenizer = train_tokenizer(corpus, arch.vocab_size)
    model = random_backbone(arch, tokenizer, seed)
    with atomic_path(directory) as tmp:
        model.save_pretrained(tmp)
        tiny_processor(tokenizer).save_pretrained(tmp)
        note = {"weights": "random", "seed": seed, "built_by": "endocausal build-backbone (training/tiny_backbone.py)"}
        (tmp / RANDOM_WEIGHTS_MARKER).write_text(json.dumps(note, indent=2) + "\n")
    return directory


def dataset_corpus(dataset: EndoCausalDataset, history: int) -> list[str]:
    """The texts the policy reads and writes on ``dataset``: every prompt variant and every target.

    Targets appear with their opening shape and with ``not observable`` (geometry dropout).
    """
    states = (None, *ReconstructionState)
    texts = [prompt_text(dataset.instruction, history, s, g) for s in states for g in (True, False)]
    for d in dataset.decisions:
        texts += target_texts(d)
    return texts
