"""Embedded Llama-architecture backbones built offline: tokenizer trained on the spot, random weights.

The whole pipeline (build-sft -> finetune -> rollout) must run on a machine with no
downloaded weights: tests, CI, the demo. `make_tiny_llama` trains a byte-level BPE
tokenizer on the given texts (the SFT corpus, say) with `tokenizers`, builds a
`LlamaForCausalLM` from a config with a fixed seed and saves both as an ordinary
Hugging Face folder, so every later stage loads it with
`AutoModelForCausalLM.from_pretrained(dir)` / `AutoTokenizer.from_pretrained(dir)`
exactly like a real LLaMA-2 checkpoint.

Sizes (`SIZES`; parameter counts with the default vocabulary, embeddings included):
- tiny:  vocab 512,  hidden 64,  4 heads, 2 layers, MLP 128   ->  ~0.1 M parameters (tests)
- small: vocab 2048, hidden 128, 4 heads, 4 layers, MLP 344   ->  ~1.3 M parameters (CPU experiments:
  sized so a few minutes of training on a shared 2-core machine are tens of optimizer steps)

Byte-level BPE means any string encodes (no <unk> surprises on unseen captions).
Special tokens: <s> (bos), </s> (eos), <pad> (pad; a real LLaMA tokenizer has none,
and batching needs one), <unk>.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable

SPECIAL_TOKENS = ["<unk>", "<s>", "</s>", "<pad>"]

SIZES: dict[str, dict] = {
    "tiny": dict(vocab_size=512, hidden_size=64, num_layers=2, num_heads=4, intermediate_size=128),
    "small": dict(vocab_size=2048, hidden_size=128, num_layers=4, num_heads=4, intermediate_size=344),
}


def train_tokenizer(texts: Iterable[str], vocab_size: int = 512):
    """A fast byte-level BPE tokenizer trained on `texts`, wrapped as `PreTrainedTokenizerFast`."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(
        vocab_size=vocab_size,
        special_tokens=SPECIAL_TOKENS,
        initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),  # every byte encodable
        show_progress=False,
    )
    tok.train_from_iterator(list(texts), trainer=trainer)
    # Like LLaMA: prepend <s>, no eos (the trainer appends eos after the completion itself).
    bos = tok.token_to_id("<s>")
    tok.post_processor = processors.TemplateProcessing(single="<s> $A", pair="<s> $A <s> $B", special_tokens=[("<s>", bos)])
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token="<s>",
        eos_token="</s>",
        unk_token="<unk>",
        pad_token="<pad>",
        padding_side="right",
        model_max_length=4096,
    )


def llama_config(tokenizer, hidden_size: int, num_layers: int, num_heads: int | None = None,
                 intermediate_size: int | None = None, max_position_embeddings: int = 2048):
    from transformers import LlamaConfig

    num_heads = num_heads or max(1, hidden_size // 16)
    if hidden_size % num_heads:
        raise ValueError(f"hidden_size {hidden_size} is not a multiple of num_heads {num_heads}")
    return LlamaConfig(
        vocab_size=len(tokenizer),
        hidden_size=hidden_size,
        intermediate_size=intermediate_size or (hidden_size * 8 // 3 // 8 * 8 or 8),  # LLaMA's ~8/3 ratio
        num_hidden_layers=num_layers,
        num_attention_heads=num_heads,
        num_key_value_heads=num_heads,
        max_position_embeddings=max_position_embeddings,
        rms_norm_eps=1e-5,
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
        tie_word_embeddings=False,  # as LLaMA-2
    )


def make_tiny_llama(
    out_dir: str | os.PathLike,
    texts: Iterable[str],
    vocab_size: int = 512,
    hidden_size: int = 64,
    num_layers: int = 2,
    seed: int = 0,
    num_heads: int | None = None,
    intermediate_size: int | None = None,
    max_position_embeddings: int = 2048,
) -> Path:
    """Train a tokenizer on `texts`, build a seeded random Llama, save both to `out_dir`; return it.

    The folder is written beside `out_dir` and renamed into place, so a kill never leaves a
    half-saved model. Same texts and seed -> same tokenizer and same weights.
    """
    import torch
    from transformers import LlamaForCausalLM

    out_dir = Path(out_dir)
    tokenizer = train_tokenizer(texts, vocab_size=vocab_size)
    config = llama_config(tokenizer, hidden_size, num_layers, num_heads, intermediate_size, max_position_embeddings)
    torch.manual_seed(seed)
    model = LlamaForCausalLM(config)
    model.generation_config.pad_token_id = tokenizer.pad_token_id

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        model.save_pretrained(tmp)
        tokenizer.save_pretrained(tmp)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


def count_parameters(model) -> tuple[int, int]:
    """(trainable, total) parameter counts."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return trainable, total
