"""Embedded backbones built offline (Llama, and one LFM2 hybrid): tokenizer trained on the spot, random weights.

The whole pipeline (build-sft -> finetune -> rollout) must run on a machine with no downloaded
weights: tests, CI, the demo. `make_tiny_llama` trains a SentencePiece BPE tokenizer (as LLaMA's) on
the given texts (the SFT corpus, say) with `sentencepiece`, builds a `LlamaForCausalLM` from a
config with a fixed seed and saves both as an ordinary Hugging Face folder (with the SentencePiece
`tokenizer.model`, so llama.cpp converts it as it is), so every later stage loads it with
`AutoModelForCausalLM.from_pretrained(dir)` / `AutoTokenizer.from_pretrained(dir)` exactly like a
real LLaMA-2 checkpoint.

Sizes (`SIZES`; parameter counts with the default vocabulary, embeddings included; "rounds 1-4" is
docs/results/synthetic-world-rounds-1-4.md):
- tiny:  vocab 512,  hidden 64,  4 heads, 2 layers, MLP 128   ->  ~0.1 M parameters (tests)
- small: vocab 2048, hidden 128, 4 heads, 4 layers, MLP 344   ->  ~1.3 M parameters (CPU experiments:
  sized so a few minutes of training on a shared 2-core machine are tens of optimizer steps)
- mini:  vocab 2048, hidden 64,  2 heads, 2 layers, MLP 128   ->  ~0.2 M parameters on the synthetic
  world's corpus (whole words as pieces): the one that learns to read options on a CPU. Matching a word of
  the instruction or the options and copying what goes with it is associative recall, which a model trained
  from scratch learns abruptly after ~100 k examples (bench/learning_curve.py); this is the size that sees
  that many in minutes. Two heads of 32, not four of 16: a head matches one of ~20 object words to another,
  and at 16 dimensions it could not (rounds 1-4: imagination 40% right on unseen scans with four heads, 71%
  with two, at 1,500 steps x 32).
- mini-conv: mini's width in transformers' LFM2 family, two gated convolution layers of kernel 12, then two
  attention layers (~0.28 M on the synthetic world's corpus). Saying the letter of the option that shows the
  imagined word needs each word to know its option's letter, 10-11 tokens back in `C. turn left to <a
  bedroom with a lamp>`; a kernel of 12 carries it there in one layer, where attention layers from scratch
  take ~100 k examples to learn it (rounds 1-4: the recall alone reaches 81% after 16 k examples, mini 56% after
  64 k). The imagination takes two hops of attention: fetch the history's last landmark, then find it in the
  instruction and read the one after it. With one attention layer the agent guessed a landmark the options
  show instead (rounds 1-4: seed 1's imagination right on 80% of its steps on the expert path with one, 100%
  with two; SR 30.00 and 72.67).

Byte fallback means any string encodes (no <unk> surprises on unseen captions).
Special tokens: <s> (bos), </s> (eos), <pad> (pad; a real LLaMA tokenizer has none,
and batching needs one), <unk>.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from ...files.atomic import atomic_dir

SPECIAL_TOKENS = ["<unk>", "<s>", "</s>", "<pad>"]

SIZES: dict[str, dict] = {
    "tiny": dict(vocab_size=512, hidden_size=64, num_layers=2, num_heads=4, intermediate_size=128),
    "small": dict(vocab_size=2048, hidden_size=128, num_layers=4, num_heads=4, intermediate_size=344),
    "mini": dict(vocab_size=2048, hidden_size=64, num_layers=2, num_heads=2, intermediate_size=128),
    "mini-conv": dict(
        vocab_size=2048, hidden_size=64, num_layers=4, num_heads=2, intermediate_size=128, conv_layers=2, conv_kernel=12
    ),
}


def train_tokenizer(texts: Iterable[str], vocab_size: int = 512):
    """A SentencePiece BPE tokenizer trained on `texts`, as LLaMA's own, wrapped as `PreTrainedTokenizerFast`.

    Like LLaMA-2's `tokenizer.model`: BPE pieces with scores, byte fallback (any string encodes:
    a character the pieces lack becomes its UTF-8 bytes `<0x..>`), a "▁" before the text,
    <unk>=0, <s>=1, </s>=2 (plus <pad>=3). The SentencePiece model itself is kept on the
    returned tokenizer (`.spm_model`, bytes) and saved as `tokenizer.model`, so llama.cpp's
    `convert_hf_to_gguf.py` reads it as it reads LLaMA's. Byte fallback needs 4 specials + 256
    bytes + the distinct characters of `texts`; a smaller `vocab_size` counts the learnt pieces on
    top of those. A corpus that cannot fill the vocabulary gives fewer pieces (a soft limit).
    """
    spm_model = _train_sentencepiece([t for t in texts if t], vocab_size)
    tokenizer = _fast_tokenizer(spm_model)
    tokenizer.spm_model = spm_model
    return tokenizer


def _train_sentencepiece(texts: list[str], vocab_size: int) -> bytes:
    """The SentencePiece BPE model (its serialized proto) trained on `texts`, as LLaMA-2's settings."""
    import io

    import sentencepiece as spm

    need = len(SPECIAL_TOKENS) + 256 + len(set("".join(texts)) - {" "}) + 1
    size = vocab_size if vocab_size >= need else need + vocab_size  # below the fallback's own: learnt pieces on top
    buf = io.BytesIO()
    spm.SentencePieceTrainer.train(
        sentence_iterator=iter(texts),
        model_writer=buf,
        vocab_size=size,
        hard_vocab_limit=False,
        model_type="bpe",
        byte_fallback=True,
        character_coverage=1.0,
        split_digits=True,
        unk_id=0,
        bos_id=1,
        eos_id=2,
        pad_id=3,
        pad_piece="<pad>",
        add_dummy_prefix=True,
        remove_extra_whitespaces=False,
        normalization_rule_name="identity",
        allow_whitespace_only_pieces=True,
        max_sentence_length=1 << 20,
        num_threads=1,
        minloglevel=2,  # one thread: the same pieces on every run
    )
    return buf.getvalue()


def _fast_tokenizer(spm_model: bytes):
    """The same pieces as a transformers fast tokenizer (what finetune and rollout load)."""
    import sentencepiece as spm
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors
    from transformers import PreTrainedTokenizerFast
    from transformers.tokenization_utils_base import generate_merges

    sp = spm.SentencePieceProcessor(model_proto=spm_model)
    # The same pieces as a fast tokenizer: BPE merges in score order (what SentencePiece's and
    # llama.cpp's encoders do: join the best-scoring adjacent pair first), byte fallback.
    pieces = [sp.id_to_piece(i) for i in range(sp.get_piece_size())]
    vocab = {p: i for i, p in enumerate(pieces)}
    special = [p for i, p in enumerate(pieces) if sp.is_control(i) or sp.is_unknown(i) or sp.is_byte(i)]
    tok = Tokenizer(
        models.BPE(
            vocab=vocab,
            merges=generate_merges(vocab, skip_tokens=special),
            unk_token="<unk>",
            fuse_unk=True,
            byte_fallback=True,
        )
    )
    # Spaces become "▁" and one goes before a text that does not start with a space, as in
    # transformers' own (non-legacy) Llama tokenizer: a completion " Action: B" encodes alone as it
    # does inside prompt + completion. SentencePiece and llama.cpp prepend "▁" always; the two
    # agree on every text that starts with no space (prompts do).
    tok.pre_tokenizer = pre_tokenizers.Metaspace(replacement="\u2581", prepend_scheme="first", split=False)
    # Unlike LLaMA's, no Strip of the first space: a continuation (" Action: B") decodes with its
    # leading space, as servers return it, so prompt + decoded text is the text the model saw.
    # A completion-style text (starting with a space) round-trips: decode(encode(" x")) == " x".
    tok.decoder = decoders.Sequence([decoders.Replace("\u2581", " "), decoders.ByteFallback(), decoders.Fuse()])
    # Like LLaMA: prepend <s>, no eos (the trainer appends eos after the completion itself).
    tok.post_processor = processors.TemplateProcessing(
        single="<s> $A", pair="<s> $A <s> $B", special_tokens=[("<s>", 1)]
    )
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        bos_token="<s>",
        eos_token="</s>",
        unk_token="<unk>",
        pad_token="<pad>",
        padding_side="right",
        model_max_length=4096,
        add_prefix_space=True,
    )
    return tokenizer


def save_tokenizer(tokenizer, out_dir: Path) -> None:
    """`save_pretrained`, plus the SentencePiece model as `tokenizer.model` where there is one."""
    tokenizer.save_pretrained(out_dir)
    spm_model = getattr(tokenizer, "spm_model", None)
    if spm_model:
        (Path(out_dir) / "tokenizer.model").write_bytes(spm_model)


def llama_config(
    tokenizer,
    hidden_size: int,
    num_layers: int,
    num_heads: int | None = None,
    intermediate_size: int | None = None,
    max_position_embeddings: int = 2048,
):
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


def conv_hybrid_config(tokenizer, llama, conv_layers: int, conv_kernel: int):
    """An LFM2 config of `llama`'s sizes whose first `conv_layers` layers are gated convolutions of `conv_kernel`."""
    from transformers import Lfm2Config

    n = llama.num_hidden_layers
    return Lfm2Config(
        vocab_size=llama.vocab_size,
        hidden_size=llama.hidden_size,
        intermediate_size=llama.intermediate_size,
        block_auto_adjust_ff_dim=False,  # the MLP width as given, not LFM2's rounding to multiples of 256
        num_hidden_layers=n,
        num_attention_heads=llama.num_attention_heads,
        num_key_value_heads=llama.num_key_value_heads,
        layer_types=["conv"] * conv_layers + ["full_attention"] * (n - conv_layers),
        conv_L_cache=conv_kernel,
        max_position_embeddings=llama.max_position_embeddings,
        norm_eps=llama.rms_norm_eps,
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
        tie_word_embeddings=False,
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
    overwrite: bool | None = None,
    conv_layers: int = 0,
    conv_kernel: int = 3,
) -> Path:
    """Train a tokenizer on `texts`, build a seeded random Llama, save both to `out_dir`; return it.
    With `conv_layers`, the same sizes as an LFM2 hybrid: that many convolution layers, then attention.

    The folder is written beside `out_dir` and renamed into place (`files.atomic.atomic_dir`), so a kill
    never leaves a half-saved model; an existing `out_dir` is replaced only when it is empty or an
    earlier one navcot made and `overwrite`. Same texts and seed -> same tokenizer and same weights.
    """
    import torch
    from transformers import AutoModelForCausalLM

    out_dir = Path(out_dir)
    tokenizer = train_tokenizer(texts, vocab_size=vocab_size)
    config = llama_config(tokenizer, hidden_size, num_layers, num_heads, intermediate_size, max_position_embeddings)
    if conv_layers:
        config = conv_hybrid_config(tokenizer, config, conv_layers, conv_kernel)
    torch.manual_seed(seed)
    model = AutoModelForCausalLM.from_config(config)
    model.generation_config.pad_token_id = tokenizer.pad_token_id

    with atomic_dir(out_dir, overwrite=overwrite) as tmp:
        model.save_pretrained(tmp)
        save_tokenizer(tokenizer, tmp)
    return out_dir


def count_parameters(model) -> tuple[int, int]:
    """(trainable, total) parameter counts."""
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return trainable, total
