"""extract-landmarks: the offline matcher, the LLM path (tiny Llama, fake), resume and cache."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from navcot_cli.errors import NavcotError
from navcot_cli.files.fingerprint import card_path
from navcot_cli.labelling.landmarks import PROMPT, LandmarkConfig, extract_landmarks, parse_landmarks
from navcot_cli.labelling.offline_landmarks import OfflineExtractor, head_word, landmark_recall
from navcot_cli.models.backends.fake import FakeBackend
from navcot_cli.models.spec import BackendSpec

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def _lines(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines()]


def test_offline_matcher_longest_match_adjectives_order_plurals():
    ex = OfflineExtractor(["kitchen", "kitchen#counter", "door", "left", "stairs", "dining room", "room"])
    got = ex.extract(
        "Turn left into the kitchen, pass the kitchen counters and the red door; "
        "go up the stairs to the dining room. Stop at the door."
    )
    # longest phrase wins ("kitchen counters" not "kitchen"), plural folded for matching,
    # colour adjective kept, direction word "left" never a landmark, repeats dropped
    assert got == ["kitchen", "kitchen counters", "red door", "stairs", "dining room"]
    assert ex.extract("Walk forward and wait.") == []


def test_parse_landmarks_and_head_words():
    assert parse_landmarks(" Kitchen, fridge;\n1. the door., fridge, none") == ["kitchen", "fridge", "the door"]
    assert head_word("picture of the girl") == "picture"
    assert head_word("Sliding glass doors") == "door"
    r = landmark_recall([["kitchen", "red doors"]], [["kitchen", "door", "stairs"]])
    assert r["recall"] == pytest.approx(2 / 3) and r["precision"] == 1.0 and r["exact_recall"] == pytest.approx(1 / 3)


def test_offline_recall_on_hand_annotated_instructions(data_dir):
    from navcot_cli.datasets import load_episodes

    ex = OfflineExtractor.from_data_dir(data_dir)
    instr = {e.instr_id: e.instruction for e in load_episodes(data_dir, "r2r", "val_unseen")}
    gold = _lines(FIXTURES / "landmarks_gold.jsonl")
    assert len(gold) >= 40
    for held in (False, True):
        part = [g for g in gold if g.get("heldout", False) == held]
        r = landmark_recall([ex.extract(instr[g["instr_id"]]) for g in part], [g["landmarks"] for g in part])
        print("heldout" if held else "dev", r)
        assert r["recall"] >= 0.85 and r["precision"] >= 0.85


def test_offline_stage_end_to_end_and_resume_after_interrupt(data_dir, tmp_path):
    cfg = LandmarkConfig(split="val_unseen", limit=40, quiet=True)
    full = tmp_path / "full.jsonl"
    s = extract_landmarks(data_dir, full, cfg)
    assert s["written"] == 40
    recs = _lines(full)
    assert [r["instr_id"] for r in recs][:3] == [r["instr_id"] for r in recs][:3] and len(
        {r["instr_id"] for r in recs}
    ) == 40
    assert all(isinstance(r["landmarks"], list) for r in recs) and sum(map(len, (r["landmarks"] for r in recs))) > 80
    # a killed run: 17 complete lines and a torn one
    part = tmp_path / "part.jsonl"
    text = full.read_text().splitlines(keepends=True)
    part.write_text("".join(text[:17]) + text[17][:10])
    shutil.copy(card_path(full), card_path(part))  # a killed run leaves its run card
    s2 = extract_landmarks(data_dir, part, cfg)
    assert s2["resumed"] == 17 and s2["written"] == 23
    assert part.read_text() == full.read_text()
    assert extract_landmarks(data_dir, part, cfg)["written"] == 0  # rerun: nothing to do


class _Interrupting(FakeBackend):
    def __init__(self, after, **kw):
        super().__init__(**kw)
        self.after = after

    def generate(self, prompts, max_new_tokens, stop=None):
        if len(self.calls) >= self.after:
            raise KeyboardInterrupt
        return super().generate(prompts, max_new_tokens, stop)


def test_llm_path_prompt_parse_and_resume(synthetic_world, tmp_path):
    data_dir = synthetic_world  # an LLM backend needs no vocabulary files: any split will do
    cfg = LandmarkConfig(split="val_unseen", limit=10, batch_size=3, quiet=True)
    fake = FakeBackend(responses={"Instruction": "hallway, stairs, hallway\nignored"})
    full = tmp_path / "full.jsonl"
    extract_landmarks(data_dir, full, cfg, backend=fake)
    assert len(fake.calls) == 10
    first = fake.calls[0]
    assert first.startswith(PROMPT.split("{instruction}")[0]) and first.endswith("Landmarks:")
    assert all(r["landmarks"] == ["hallway", "stairs"] for r in _lines(full))

    part = tmp_path / "part.jsonl"
    with pytest.raises(KeyboardInterrupt):
        extract_landmarks(data_dir, part, cfg, backend=_Interrupting(6, responses=fake.responses))
    assert len(_lines(part)) == 6
    extract_landmarks(data_dir, part, cfg, backend=FakeBackend(responses=fake.responses))
    assert part.read_text() == full.read_text()


def test_tiny_llama_end_to_end_then_cache_hit_loads_no_model(synthetic_world, tmp_path):
    data_dir = synthetic_world
    from navcot_cli.models.weights.tiny import make_tiny_llama

    model = make_tiny_llama(
        tmp_path / "llama", [PROMPT] * 5 + ["kitchen, door, stairs"] * 5, vocab_size=200, hidden_size=32, num_layers=1
    )
    cfg = LandmarkConfig(
        split="val_unseen", limit=4, backend=BackendSpec("hf", model=str(model)), max_new_tokens=8, quiet=True
    )
    cache = tmp_path / "cache.jsonl"
    s1 = extract_landmarks(data_dir, tmp_path / "a.jsonl", cfg, cache_path=cache)
    assert s1["written"] == 4 and s1["model_calls"] == 4
    import navcot_cli.models as models

    real = models.get_backend
    models.get_backend = lambda *a, **k: (_ for _ in ()).throw(AssertionError("a model was loaded"))
    try:
        s2 = extract_landmarks(data_dir, tmp_path / "b.jsonl", cfg, cache_path=cache)
    finally:
        models.get_backend = real
    assert s2["model_calls"] == 0
    assert (tmp_path / "a.jsonl").read_text() == (tmp_path / "b.jsonl").read_text()


def test_cli_json_and_clean_errors(data_dir, tmp_path):
    navcot = [sys.executable, "-m", "navcot_cli.cli"] if False else [str(Path(sys.executable).parent / "navcot")]
    out = tmp_path / "lm.jsonl"
    r = subprocess.run(
        navcot
        + ["extract-landmarks", "--data-dir", str(data_dir), "--limit", "3", "--out", str(out), "--quiet", "--json"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["written"] == 3 and len(_lines(out)) == 3
    r = subprocess.run(
        navcot
        + [
            "extract-landmarks",
            "--data-dir",
            str(data_dir),
            "--backend",
            "hf",
            "--out",
            str(tmp_path / "x.jsonl"),
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert (
        r.returncode == 1 and r.stderr.startswith("Error: --backend hf needs --model") and "Traceback" not in r.stderr
    )
    with pytest.raises(NavcotError, match="unknown landmark backend"):
        extract_landmarks(data_dir, tmp_path / "y.jsonl", LandmarkConfig(backend="gpt9", quiet=True))
