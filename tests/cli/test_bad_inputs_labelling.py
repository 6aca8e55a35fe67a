"""Bad input to caption, extract-landmarks and label-imagination.

Each case: one line, nothing touched (the rule: bad_input_world.py).
"""

from __future__ import annotations

import pytest
from bad_input_world import (
    D,
    check_one_line,
)

# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    # caption
    (
        "caption-no-images",
        lambda p, o: ("caption", "--images", p.root / "noimg", "--model", p.model, "--out", o / "c.jsonl"),
        "noimg",
    ),
    (
        "caption-images-is-file",
        lambda p, o: ("caption", "--images", p.a_file, "--model", p.model, "--out", o / "c.jsonl"),
        "a_file.txt",
    ),
    (
        "caption-not-a-model",
        lambda p, o: ("caption", "--images", p.a_dir, "--model", p.not_model, "--out", o / "c.jsonl"),
        "not a model folder",
    ),
    (
        "caption-batch-0",
        lambda p, o: ("caption", "--images", p.a_dir, "--model", p.model, "--out", o / "c.jsonl", "--batch-size", "0"),
        "--batch-size",
    ),
    (
        "caption-layout",
        lambda p, o: ("caption", "--images", p.a_dir, "--model", p.model, "--out", o / "c.jsonl", "--layout", "cubes"),
        "'cubes'",
    ),
    (
        "caption-device",
        lambda p, o: ("caption", "--images", p.a_dir, "--model", p.model, "--out", o / "c.jsonl", "--device", "gpu0"),
        "'gpu0'",
    ),
    # extract-landmarks
    (
        "landmarks-heading-string",
        lambda p, o: ("extract-landmarks", *D(p.w_heading_str), "--out", o / "l.jsonl"),
        "R2R_val_unseen.json:1: field 'heading'",
    ),
    (
        "landmarks-heading-nan",
        lambda p, o: ("extract-landmarks", *D(p.w_heading_nan), "--out", o / "l.jsonl"),
        "R2R_val_unseen.json:1: field 'heading'",
    ),
    (
        "landmarks-path-twice",
        lambda p, o: ("extract-landmarks", *D(p.w_twice), "--out", o / "l.jsonl"),
        "appears twice",
    ),
    (
        "landmarks-split-gzip",
        lambda p, o: ("extract-landmarks", *D(p.w_gzip), "--out", o / "l.jsonl"),
        "R2R_val_unseen.json",
    ),
    (
        "landmarks-split-not-list",
        lambda p, o: ("extract-landmarks", *D(p.w_notlist), "--out", o / "l.jsonl"),
        "R2R_val_unseen.json",
    ),
    (
        "landmarks-split-is-dir",
        lambda p, o: ("extract-landmarks", *D(p.w_dir_split), "--out", o / "l.jsonl"),
        "R2R_val_unseen.json",
    ),
    (
        "landmarks-limit-0",
        lambda p, o: ("extract-landmarks", *D(p.world), "--out", o / "l.jsonl", "--limit", "0"),
        "--limit",
    ),
    (
        "landmarks-limit-negative",
        lambda p, o: ("extract-landmarks", *D(p.world), "--out", o / "l.jsonl", "--limit", "-2"),
        "--limit",
    ),
    ("landmarks-onto-split", lambda p, o: ("extract-landmarks", *D(p.world), "--out", p.split), "R2R_val_unseen.json"),
    ("landmarks-out-dir", lambda p, o: ("extract-landmarks", *D(p.world), "--out", p.a_dir), "is a directory"),
    (
        "landmarks-cache-is-out",
        lambda p, o: (
            "extract-landmarks",
            *D(p.world),
            "--backend",
            "hf",
            "--model",
            p.model,
            "--out",
            o / "l.jsonl",
            "--cache",
            o / "l.jsonl",
        ),
        "same file",
    ),
    (
        "landmarks-cache-is-dir",
        lambda p, o: (
            "extract-landmarks",
            *D(p.world),
            "--backend",
            "hf",
            "--model",
            p.model,
            "--out",
            o / "l.jsonl",
            "--cache",
            p.a_dir,
        ),
        "Error: --cache ",
    ),
    (
        "landmarks-cache-onto-split",
        lambda p, o: (
            "extract-landmarks",
            *D(p.world),
            "--backend",
            "hf",
            "--model",
            p.model,
            "--out",
            o / "l.jsonl",
            "--cache",
            p.split,
        ),
        "R2R_val_unseen.json",
    ),
    (
        "landmarks-openai-unreachable",
        lambda p, o: (
            "extract-landmarks",
            *D(p.world),
            "--backend",
            "openai",
            "--base-url",
            "http://127.0.0.1:9/v1",
            "--server-timeout",
            "0.5",
            "--out",
            o / "l.jsonl",
        ),
        "--server-timeout 0.5 s",
    ),
    (
        "landmarks-not-a-model",
        lambda p, o: (
            "extract-landmarks",
            *D(p.world),
            "--backend",
            "hf",
            "--model",
            p.not_model,
            "--out",
            o / "l.jsonl",
        ),
        "not a model folder",
    ),
    ("landmarks-onto-sft", lambda p, o: ("extract-landmarks", *D(p.world), "--out", p.sft), "sft.jsonl"),
    ("landmarks-onto-labels", lambda p, o: ("extract-landmarks", *D(p.world), "--out", p.labels), "labels.jsonl"),
    (
        "landmarks-other-split",
        lambda p, o: ("extract-landmarks", *D(p.world), "--split", "train", "--out", p.landmarks),
        "val_unseen",
    ),
    # label-imagination
    (
        "label-no-landmarks",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.root / "none.jsonl", "--out", o / "x.jsonl"),
        "none.jsonl",
    ),
    (
        "label-landmarks-dir",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.a_dir, "--out", o / "x.jsonl"),
        "a_dir",
    ),
    (
        "label-landmarks-gzip",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.gz_landmarks, "--out", o / "x.jsonl"),
        "landmarks_gz.jsonl",
    ),
    (
        "label-landmarks-not-landmarks",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.labels, "--out", o / "x.jsonl"),
        "labels.jsonl:1",
    ),
    (
        "label-landmarks-other-text",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.landmarks_other, "--out", o / "x.jsonl"),
        "landmarks_other.jsonl:1: field 'instruction'",
    ),
    (
        "label-onto-landmarks",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.landmarks, "--out", p.landmarks),
        "landmarks.jsonl",
    ),
    (
        "label-onto-captions",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.landmarks, "--captions", p.captions, "--out", p.captions),
        "captions.jsonl",
    ),
    (
        "label-image-no-images",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.landmarks, "--mode", "image", "--out", o / "x.jsonl"),
        "--images",
    ),
    (
        "label-batch-0",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.landmarks, "--out", o / "x.jsonl", "--batch-size", "0"),
        "--batch-size",
    ),
    (
        "label-clip",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.landmarks, "--out", o / "x.jsonl", "--clip", "siglip"),
        "'siglip'",
    ),
    (
        "label-causal-lm",
        lambda p, o: ("label", *D(p.world), "--landmarks", p.landmarks, "--model", p.tiny_base, "--out", o / "x.jsonl"),
        "LlamaForCausalLM is a text generator",
    ),
    (
        "label-image-not-clip",
        lambda p, o: (
            "label",
            *D(p.world),
            "--landmarks",
            p.landmarks,
            "--mode",
            "image",
            "--images",
            p.a_dir,
            "--model",
            p.tiny_base,
            "--out",
            o / "x.jsonl",
        ),
        "'llama' is not a CLIP model",
    ),
    (
        "landmarks-closed-port",
        lambda p, o: (
            "extract-landmarks",
            *D(p.world),
            "--backend",
            "openai",
            "--base-url",
            "http://127.0.0.1:9/v1",
            "--out",
            o / "l.jsonl",
        ),
        "nothing answers there",
    ),
    (
        "label-cut-weights",
        lambda p, o: (
            "label",
            *D(p.world),
            "--landmarks",
            p.landmarks,
            "--model",
            p.cut_weights,
            "--out",
            o / "x.jsonl",
        ),
        "model.safetensors: cut short",
    ),
    (
        "label-landmarks-duplicate",
        lambda p, o: (
            "label-imagination",
            *D(p.world),
            "--split",
            "val_unseen",
            "--landmarks",
            p.landmarks_dup,
            "--captions",
            "langnav",
            "--out",
            o / "l.jsonl",
        ),
        "field 'instr_id': duplicate instr_id",
    ),
    (
        "label-landmarks-unknown-id",
        lambda p, o: (
            "label-imagination",
            *D(p.world),
            "--split",
            "val_unseen",
            "--landmarks",
            p.landmarks_unknown,
            "--captions",
            "langnav",
            "--out",
            o / "l.jsonl",
        ),
        "field 'instr_id': '9999_0' is not an instruction of r2r val_unseen",
    ),
    (
        "caption-empty-images",
        lambda p, o: ("caption", "--images", p.a_dir, "--model", p.model, "--out", o / "c.jsonl"),
        "a_dir: no views to caption (no scan folders in it",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
    check_one_line(navcot, inputs, tmp_path, monkeypatch, case)
