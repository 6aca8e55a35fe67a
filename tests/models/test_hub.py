"""Hub ids (`org/name`, `org/name@rev`) through the standard Hugging Face cache, offline.

A tiny model is laid out exactly as `huggingface_hub` caches a download
(`$HF_HOME/hub/models--org--name/snapshots/<commit>/` + `refs/main`), HF_HUB_OFFLINE=1 is set,
and every stage that takes a `--model` is run with the id: it must see the same model as with
the folder, and an id that is neither a folder nor cached is one line saying both were tried.
"""

from __future__ import annotations

import json
import shutil

import pytest

torch = pytest.importorskip("torch")

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models import get_backend  # noqa: E402
from navcot_cli.models.weights.hub import model_label, parse_hub_id, resolve_model  # noqa: E402

COMMIT = "0123456789abcdef0123456789abcdef01234567"


def _cache(root, repo: str, folder, commit: str = COMMIT):
    """Copy `folder` into a hub-cache layout under root/hub (as huggingface_hub leaves a download)."""
    org, name = repo.split("/")
    entry = root / "hub" / f"models--{org}--{name}"
    snap = entry / "snapshots" / commit
    shutil.copytree(folder, snap)
    (entry / "refs").mkdir(parents=True)
    (entry / "refs" / "main").write_text(commit)
    return snap


@pytest.fixture
def hub(tmp_path, monkeypatch):
    from navcot_cli.models.weights.tiny import make_tiny_llama

    texts = ["Instruction: walk to the door. Answer: Action: B."] * 20
    folder = make_tiny_llama(tmp_path / "tiny", texts, vocab_size=300, hidden_size=32, num_layers=1, seed=0)
    home = tmp_path / "hf_home"
    snap = _cache(home, "navcot-test/tiny-llama", folder)
    monkeypatch.setenv("HF_HOME", str(home))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return folder, snap


def test_ids_resolve_to_the_cached_snapshot(hub):
    folder, snap = hub
    assert parse_hub_id("org/name@v1.0") == ("org/name", "v1.0") and parse_hub_id("runs/a/b") is None
    for spec in ("navcot-test/tiny-llama", f"navcot-test/tiny-llama@{COMMIT}", "navcot-test/tiny-llama@main"):
        assert resolve_model(spec) == snap
    assert resolve_model(folder) == folder  # a folder is a folder, whatever it looks like
    assert model_label(snap) == f"navcot-test/tiny-llama@{COMMIT}"


def test_neither_folder_nor_cached_id_is_one_line_naming_both(hub):
    with pytest.raises(NavcotError) as e:
        resolve_model("navcot-test/not-there", "--model")
    msg = str(e.value)
    assert "\n" not in msg and "no such folder" in msg and "HF_HUB_OFFLINE=1: the hub was not asked" in msg
    assert "hf_home" in msg and msg.endswith(("?", "asked)")), msg  # whole: never cut mid-sentence
    with pytest.raises(NavcotError, match="not a hub id"):
        resolve_model("no/such/folder/here")


def test_a_missing_folder_under_a_local_folder_is_a_path_at_once(hub, tmp_path, monkeypatch):
    """`--model runs/tiny` before it was made: `runs` is a folder here, so this names a path; it was asked
    of the hub as an id (24-31 s and five retries on an offline machine). A cached id stays an id."""
    monkeypatch.delenv("HF_HUB_OFFLINE")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    (tmp_path / "navcot-test").mkdir()
    with pytest.raises(NavcotError) as e:  # before the hub is asked
        resolve_model("runs/tiny", "--model")
    assert "names a path, not a hub id" in str(e.value) and "\n" not in str(e.value)
    assert resolve_model("navcot-test/tiny-llama") == hub[1]


def test_rollout_backend_by_id_is_the_folder_model(hub):
    folder, _ = hub
    prompts = ["Instruction: walk to", "Answer:"]
    by_id = get_backend("hf", model_path="navcot-test/tiny-llama", device="cpu")
    by_dir = get_backend("hf", model_path=folder, device="cpu")
    assert by_id.generate(prompts, 6) == by_dir.generate(prompts, 6)
    assert by_id.name == f"hf:navcot-test/tiny-llama@{COMMIT}"


def test_finetune_and_init_from_by_id(hub, tmp_path):
    from navcot_cli.models.weights.peft_methods import MethodConfig
    from navcot_cli.models.weights.trained_runs import load_trained
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    recs = [
        {
            "id": f"{i}",
            "instr_id": f"{i}_0",
            "step": 0,
            "task": "dap",
            "prompt": "Instruction: walk to the door.",
            "completion": " Action: B.",
            "letters": ["A", "B"],
            "action": "B",
        }
        for i in range(8)
    ]
    (tmp_path / "train.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    kw = dict(
        model="navcot-test/tiny-llama",
        train=str(tmp_path / "train.jsonl"),
        method=MethodConfig(method="bias"),
        max_steps=1,
        global_batch=4,
        micro_batch=4,
        quiet=True,
        device="cpu",
    )
    card = finetune(FinetuneConfig(out=str(tmp_path / "ft"), **kw))
    assert card["parameters"]["trainable"] > 0
    # the run names the base by its id, and loads back through the cache
    assert (
        json.loads((tmp_path / "ft" / "adapter" / "navcot_method.json").read_text())["base_model"]
        == "navcot-test/tiny-llama"
    )
    model, _ = load_trained(tmp_path / "ft")
    assert model is not None
    _cache(tmp_path / "hf_home", "navcot-test/tiny-run", tmp_path / "ft")
    card2 = finetune(FinetuneConfig(out=str(tmp_path / "ft2"), init_from="navcot-test/tiny-run", **kw))
    assert card2["config"]["init_from"] == "navcot-test/tiny-run"


def test_sentence_model_by_id(hub, tmp_path):
    """label-imagination's sentence model and llm-clip's --sim-model: same vectors by id as by folder."""
    from navcot_cli.models.weights.embedders import SentenceEmbedder, default_sentence_model

    try:
        folder = default_sentence_model()
    except NavcotError:
        pytest.skip("no bundled sentence model")
    _cache(tmp_path / "hf_home", "sentence-transformers/all-MiniLM-L6-v2", folder)
    a = SentenceEmbedder("sentence-transformers/all-MiniLM-L6-v2", device="cpu").encode_text(["a door", "stairs"])
    b = SentenceEmbedder(folder, device="cpu").encode_text(["a door", "stairs"])
    assert (abs(a - b) < 1e-6).all()


def test_cli_rollout_with_an_uncached_id_fails_before_loading(hub, tmp_path):
    from typer.testing import CliRunner

    from navcot_cli.cli import app

    r = CliRunner().invoke(
        app,
        [
            "rollout",
            "--split",
            "val_unseen",
            "--out",
            str(tmp_path / "p.json"),
            "--model",
            "navcot-test/absent",
            "--data-dir",
            str(tmp_path),
        ],
    )
    assert r.exit_code != 0 and not (tmp_path / "p.json").exists()


def test_blip_and_clip_by_id(hub, tmp_path):
    """caption's BLIP and label-imagination's CLIP: the id loads the cached snapshot."""
    from PIL import Image
    from tiny_vision import make_tiny_blip, make_tiny_hf_clip

    from navcot_cli.labelling.caption import BlipCaptioner
    from navcot_cli.models.weights.embedders import HFClipEmbedder

    blip, clip = make_tiny_blip(tmp_path / "blip"), make_tiny_hf_clip(tmp_path / "clip")
    _cache(tmp_path / "hf_home", "navcot-test/tiny-blip", blip)
    _cache(tmp_path / "hf_home", "navcot-test/tiny-clip", clip)
    img = [Image.new("RGB", (32, 32), (200, 30, 30))]
    assert BlipCaptioner("navcot-test/tiny-blip", "cpu")(img, "", 4) == BlipCaptioner(blip, "cpu")(img, "", 4)
    a = HFClipEmbedder("navcot-test/tiny-clip", "cpu").encode_text(["a door"])
    assert (abs(a - HFClipEmbedder(clip, "cpu").encode_text(["a door"])) < 1e-6).all()


def test_a_typo_offline_and_a_cache_without_refs_main_are_one_whole_line(hub):
    """Issue 20: an offline typo ended cut mid-sentence (`...To enable repo look-ups a)`); a cache holding
    snapshots/<rev> but no refs/main failed the bare id the same way."""
    _, snap = hub
    with pytest.raises(NavcotError) as e:
        resolve_model("navcot-test/tiny-lama", "--model")
    assert str(e.value).endswith("(HF_HUB_OFFLINE=1: the hub was not asked); did you mean navcot-test/tiny-llama?")
    (snap.parents[1] / "refs" / "main").unlink()
    with pytest.raises(NavcotError) as e:
        resolve_model("navcot-test/tiny-llama", "--model")
    assert f"holds navcot-test/tiny-llama snapshot {COMMIT[:12]} but no refs/main saying which is main" in str(
        e.value
    ) and str(e.value).endswith(
        f"give navcot-test/tiny-llama@{COMMIT} (a snapshot's folder name) or the folder itself"
    ), str(e.value)
    assert resolve_model(f"navcot-test/tiny-llama@{COMMIT}") == snap  # ... which resolves without refs
