"""navcot finetune / init-model on a tiny offline Llama: methods, loss mask, resume, 7B parameter counts."""

from __future__ import annotations

import json
import math
import random
import shutil
import sys

import pytest

torch = pytest.importorskip("torch")

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models.base import IGNORE  # noqa: E402
from navcot_cli.models.weights.peft_methods import MethodConfig, apply_method  # noqa: E402
from navcot_cli.models.weights.tiny import count_parameters, make_tiny_llama  # noqa: E402
from navcot_cli.models.weights.trained_runs import load_trained  # noqa: E402
from navcot_cli.training import finetune as ft  # noqa: E402
from navcot_cli.training.checkpoints import resume_key  # noqa: E402
from navcot_cli.training.sft_data import encode, load_examples  # noqa: E402

OBJS = ["door", "stairs", "kitchen", "bed", "table", "sofa", "window", "hallway"]


def _records(n, seed):
    rng = random.Random(seed)
    out = []
    for i in range(n):
        views = rng.sample(OBJS, rng.randint(2, 4))
        opts = ["A. stop"] + [f"{chr(66 + j)}. turn left to <a {v}>" for j, v in enumerate(views)]
        g = rng.randrange(len(views))
        letter = chr(66 + g)
        prompt = f"Instruction: walk to the {views[g]}.\nOptions:\n" + "\n".join(opts) + "\nAnswer:"
        for task in ("cot", "dap"):
            comp = (
                f" Imagination: {views[g]}. Filtered observation: {letter} matches the imagination. Action: {letter}."
                if task == "cot"
                else f" Action: {letter}."
            )
            out.append(
                {
                    "id": f"{i}_{task}",
                    "instr_id": f"{i // 2}_0",
                    "step": i % 2,
                    "task": task,
                    "prompt": prompt,
                    "completion": comp,
                    "letters": [chr(65 + k) for k in range(len(opts))],
                    "action": letter,
                }
            )
    return out


@pytest.fixture(scope="module")
def assets(tmp_path_factory):
    d = tmp_path_factory.mktemp("ft")
    train, val = _records(24, 0), _records(6, 1)
    for name, recs in (("train.jsonl", train), ("val.jsonl", val)):
        (d / name).write_text("".join(json.dumps(r) + "\n" for r in recs))
    base = make_tiny_llama(
        d / "base",
        [r["prompt"] + r["completion"] for r in train],
        vocab_size=300,
        hidden_size=32,
        num_layers=2,
        num_heads=2,
        intermediate_size=64,
    )
    return d, base


def _cfg(d, base, out, **kw):
    kw = {"method": MethodConfig(method="bias"), "max_steps": 3, "global_batch": 4, "micro_batch": 2, **kw}
    return ft.FinetuneConfig(
        model=str(base), out=str(d / out), train=str(d / "train.jsonl"), warmup_frac=0.0, quiet=True, **kw
    )


# ---------------------------------------------------------------- the loss mask


def test_loss_mask_covers_only_the_completion(assets):
    from transformers import AutoTokenizer

    _, base = assets
    tok = AutoTokenizer.from_pretrained(base)
    prompt, comp = "Instruction: walk to the door.\nA. stop\nB. turn left to <a door>\nAnswer:", " Action: B."
    ids, labels, trunc = encode(tok, prompt, comp, 400)
    c = tok(comp, add_special_tokens=False)["input_ids"] + [tok.eos_token_id]
    assert not trunc and len(ids) == len(labels)
    assert ids[0] == tok.bos_token_id and ids[-len(c) :] == c
    kept = [y for y in labels if y != IGNORE]
    assert kept == c  # exactly the completion + </s>, nothing of the prompt
    assert all(y == IGNORE for y in labels[: len(ids) - len(c)])
    assert tok.decode(kept, skip_special_tokens=True) == comp
    # too long: the prompt loses its *left* end, <s> and the whole target stay
    ids2, labels2, trunc2 = encode(tok, prompt * 20, comp, 60)
    assert trunc2 and len(ids2) == 60 and ids2[0] == tok.bos_token_id
    assert [y for y in labels2 if y != IGNORE] == c


def test_train_loss_is_completion_cross_entropy(assets):
    """The first logged loss equals a hand-computed CE over completion tokens of the first global batch."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from navcot_cli.training.sft_data import global_batch_indices

    d, base = assets
    card = ft.finetune(_cfg(d, base, "ce", max_steps=1))
    tok = AutoTokenizer.from_pretrained(base)
    model = AutoModelForCausalLM.from_pretrained(base).eval()
    exs = load_examples(str(d / "train.jsonl"))
    tot = cnt = 0
    for i in global_batch_indices(len(exs), 0, 4, 0):
        ids, labels, _ = encode(tok, exs[i].prompt, exs[i].completion, 400)
        logits = model(input_ids=torch.tensor([ids])).logits[0]
        for t in range(1, len(ids)):
            if labels[t] != IGNORE:
                tot -= torch.log_softmax(logits[t - 1], -1)[labels[t]].item()
                cnt += 1
    assert card["history"][0]["loss"] == pytest.approx(tot / cnt, rel=1e-4)


def test_completion_loss_projects_only_the_labelled_positions(assets):
    """The output layer sees only the positions that predict a completion token, and the loss is the sum the
    full (B, T, V) logits give — also through the fallback for a forward without `logits_to_keep`."""
    from transformers import AutoModelForCausalLM

    from navcot_cli.training.sft_data import collate, completion_loss

    _, base = assets
    model = AutoModelForCausalLM.from_pretrained(base).eval()
    batch = [
        ([1] + list(range(5, 40)), [IGNORE] * 30 + list(range(30, 36))),
        ([1] + list(range(7, 30)), [IGNORE] * 18 + list(range(20, 25))),
    ]
    ids, att, lab = collate(batch, 0)
    seen = []
    hook = model.get_output_embeddings().register_forward_hook(lambda m, inp, out: seen.append(inp[0].shape[1]))
    loss = completion_loss(model, ids, att, lab)
    hook.remove()
    logits = model(input_ids=ids, attention_mask=att).logits
    full = torch.nn.functional.cross_entropy(
        logits[:, :-1].reshape(-1, logits.size(-1)), lab[:, 1:].reshape(-1), ignore_index=IGNORE, reduction="sum"
    )
    labelled = int((lab[:, 1:] != IGNORE).any(0).sum())
    assert seen == [labelled] and labelled < ids.shape[1] - 1
    assert loss.item() == pytest.approx(full.item(), rel=1e-5)

    class NoKeep(torch.nn.Module):  # a causal LM whose forward takes no logits_to_keep
        def __init__(self, inner):
            super().__init__()
            self.inner = inner

        def forward(self, input_ids, attention_mask):
            return self.inner(input_ids=input_ids, attention_mask=attention_mask)

    assert completion_loss(NoKeep(model), ids, att, lab).item() == pytest.approx(full.item(), rel=1e-5)


# ---------------------------------------------------------------- each method


@pytest.mark.parametrize("method", ["bias", "adapter", "lora", "full"])
def test_method_trains_saves_and_reloads(assets, method):
    from transformers import AutoModelForCausalLM

    d, base = assets
    card = ft.finetune(
        _cfg(
            d,
            base,
            f"run_{method}",
            method=MethodConfig(method=method),
            eval=str(d / "val.jsonl"),
            eval_limit=4,
            gen_tokens=8,
        )
    )
    out = d / f"run_{method}"
    assert (out / "run_card.json").exists() and (out / "loss_curve.png").stat().st_size > 1000
    assert (out / ("model" if method == "full" else "adapter")).is_dir() and (out / "tokenizer").is_dir()
    saved = json.loads((out / "run_card.json").read_text())
    assert saved["parameters"]["trainable"] == card["parameters"]["trainable"] > 0
    from navcot_cli.records import RunCard, read_record, validate

    assert read_record(out / "run_card.json", RunCard).to_json() == saved  # the run card reads back as its record
    assert validate(out / "run_card.json", "run-card") == (1, [])
    assert len(saved["history"]) == 3 and len(saved["data"]["train_sha256"]) == 64
    m = saved["metrics"]
    assert 0 <= m["action_acc"] <= 1 and math.isfinite(m["eval_loss"]) and m["eval_examples"] == 4
    if method != "full":
        assert card["parameters"]["fraction"] < 0.2

    # zero-initialised additions: step-1 loss equals the untouched base model's
    base_card = ft.finetune(_cfg(d, base, f"ref_{method}", method=MethodConfig(method="full"), max_steps=1))
    assert card["history"][0]["loss"] == pytest.approx(base_card["history"][0]["loss"], rel=1e-5)

    # reload from disk gives a model that differs from the base and answers like the trained one
    model, tok = load_trained(out)
    x = torch.tensor([tok("Instruction: walk to the door.")["input_ids"]])
    base_logits = AutoModelForCausalLM.from_pretrained(base)(input_ids=x).logits
    trained_logits = model(input_ids=x).logits
    assert not torch.allclose(base_logits, trained_logits)
    model2, _ = load_trained(out)
    assert torch.equal(trained_logits, model2(input_ids=x).logits)

    # rollout's decoding loop (prefix cache, draft tokens) on this run answers as transformers' generate
    from navcot_cli.models.backends.hf_local import TransformersBackend

    prompts = [r["prompt"] for r in _records(4, 2) if r["task"] == "cot"]
    want = []
    for p in prompts:
        enc = tok(p, return_tensors="pt")
        with torch.no_grad():
            ids = model.generate(**enc, max_new_tokens=10, do_sample=False, pad_token_id=tok.eos_token_id)
        new = ids[0, enc["input_ids"].shape[1] :].tolist()
        want.append(
            tok.decode(new[: new.index(tok.eos_token_id)] if tok.eos_token_id in new else new, skip_special_tokens=True)
        )
    be = TransformersBackend(base, out, block=4)
    for _ in range(2):  # the second time the prompts' prefixes come from the cache
        assert [g.text for g in be.generate(prompts, 10)] == want
    assert be.store.hit_tokens > 0


def test_bias_tuning_freezes_everything_else(assets):
    from transformers import AutoModelForCausalLM

    _, base = assets
    model = apply_method(AutoModelForCausalLM.from_pretrained(base), MethodConfig(method="bias"))
    names = [n for n, p in model.named_parameters() if p.requires_grad]
    assert all(n.endswith(".bias") or n.endswith("norm.weight") for n in names)
    assert sum(n.endswith("q_proj.bias") for n in names) == model.config.num_hidden_layers
    assert all(float(p.detach().abs().sum()) == 0 for n, p in model.named_parameters() if n.endswith(".bias"))


# ---------------------------------------------------------------- resume, batching, init-from


def test_resume_gives_the_unbroken_run(assets, monkeypatch):
    d, base = assets
    kw = dict(
        method=MethodConfig(method="lora", lora_dropout=0.1), max_steps=4, save_every=2
    )  # dropout: RNG must resume too
    whole = ft.finetune(_cfg(d, base, "whole", **kw))

    real_save = ft.save_checkpoint

    def save_then_die(*a, **k):
        real_save(*a, **k)
        raise KeyboardInterrupt  # killed right after the step-2 checkpoint

    monkeypatch.setattr(ft, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        ft.finetune(_cfg(d, base, "broken", **kw))
    monkeypatch.setattr(ft, "save_checkpoint", real_save)
    assert not (d / "broken" / "run_card.json").exists()
    # a resume under other settings is refused, naming the setting; data and model count by content
    from dataclasses import replace

    lines = (d / "train.jsonl").read_text().splitlines(keepends=True)
    (d / "train_edited.jsonl").write_text("".join(lines[:-1]))  # one record fewer
    (d / "train_copy.jsonl").write_text("".join(lines))  # same bytes, another path
    other_base = d / "base_edited"
    shutil.copytree(base, other_base)
    (other_base / "config.json").write_text((base / "config.json").read_text().replace("}", ', "x_edited": 1}', 1))
    resume = _cfg(d, base, "broken", resume=True, **kw)
    for change, name in (
        (dict(lr=5e-4), "lr"),
        (dict(seed=1), "seed"),
        (dict(train=str(d / "train_edited.jsonl")), "train"),
        (dict(model=str(other_base)), "model"),
        (dict(max_length=300), "max_length"),
        (dict(method=MethodConfig(method="lora", lora_dropout=0.0)), r"method\.lora_dropout"),
    ):
        with pytest.raises(NavcotError, match=rf"other settings \(fingerprint\): {name} is .* now, was "):
            ft.finetune(replace(resume, **change))
    assert not (d / "broken" / "run_card.json").exists()
    resumed = ft.finetune(replace(resume, train=str(d / "train_copy.jsonl")))
    assert resumed["settings"]["train"] == resume_key(resume)["train"] and resumed["fingerprint"]
    assert resumed["training"]["resumed_from"] == 2
    assert [h["loss"] for h in resumed["history"]] == [h["loss"] for h in whole["history"]]
    from safetensors.torch import load_file

    a = load_file(str(d / "whole" / "adapter" / "adapter_model.safetensors"))
    b = load_file(str(d / "broken" / "adapter" / "adapter_model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_resume_of_a_new_folder_starts_and_of_a_run_without_checkpoints_is_refused(assets, capsys):
    """--resume on a folder that holds nothing of a run yet starts at step 0 (said on stderr); on a finished run
    whose checkpoints are gone, or a run that saved none, it is refused naming what is missing, before the model
    loads, and the run is left as it was (it used to train from step 0 and replace it)."""
    from dataclasses import replace

    d, base = assets
    card = ft.finetune(_cfg(d, base, "resume_fresh", resume=True, max_steps=1))
    err = capsys.readouterr().err
    assert card["training"]["resumed_from"] == 0
    assert f"--resume: {d / 'resume_fresh'} holds no run yet; training from step 0" in err, err
    done = d / "resume_fresh"  # finished, and saved no checkpoint (no --save-every)
    unfinished = d / "resume_unfinished"
    shutil.copytree(done, unfinished)
    (unfinished / "run_card.json").unlink()
    for run, what in ((done, "a finished run"), (unfinished, "a run that saved none yet")):
        before = {f: f.read_bytes() for f in run.rglob("*") if f.is_file()}
        with pytest.raises(NavcotError, match=rf"no checkpoint to continue from \(.*; {what}.*--overwrite"):
            ft.finetune(replace(_cfg(d, base, run.name, resume=True, max_steps=1), model="/nowhere/not-loaded"))
        assert {f: f.read_bytes() for f in run.rglob("*") if f.is_file()} == before


def test_micro_batch_split_does_not_change_the_step(assets):
    d, base = assets
    one = ft.finetune(_cfg(d, base, "mb4", max_steps=2, micro_batch=4))
    four = ft.finetune(_cfg(d, base, "mb1", max_steps=2, micro_batch=1))
    for x, y in zip(one["history"], four["history"]):
        assert x["loss"] == pytest.approx(y["loss"], rel=1e-5)


def test_init_from_starts_from_the_previous_adapter(assets):
    from safetensors.torch import load_file

    d, base = assets
    ft.finetune(_cfg(d, base, "pre", max_steps=2))
    # lr 0: the second run must save exactly what it loaded
    ft.finetune(_cfg(d, base, "post", max_steps=1, lr=0.0, min_lr=0.0, init_from=str(d / "pre")))
    a = load_file(str(d / "pre" / "adapter" / "bias_tuning.safetensors"))
    b = load_file(str(d / "post" / "adapter" / "bias_tuning.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert any(float(a[k].abs().sum()) > 0 for k in a if k.endswith(".bias"))
    with pytest.raises(NavcotError, match="trained with --method bias"):
        ft.finetune(_cfg(d, base, "post2", method=MethodConfig(method="lora"), init_from=str(d / "pre")))


def test_lr_schedule_matches_accessory():
    cfg = ft.FinetuneConfig(model="m", out="o", lr=1e-3, min_lr=5e-6, warmup_frac=0.5)
    assert ft.lr_at(0, 100, cfg) == 0.0
    assert ft.lr_at(25, 100, cfg) == pytest.approx(5e-4)
    assert ft.lr_at(50, 100, cfg) == pytest.approx(1e-3)
    assert ft.lr_at(75, 100, cfg) == pytest.approx(5e-6 + (1e-3 - 5e-6) * 0.5)
    assert ft.lr_at(100, 100, cfg) == pytest.approx(5e-6)


# ---------------------------------------------------------------- evaluation accounting


class _ConstantAnswer(torch.nn.Module):
    """Always answers `text` (a deterministic fake model for the accuracy bookkeeping)."""

    def __init__(self, tok, text):
        super().__init__()
        self.answer = tok(text, add_special_tokens=False)["input_ids"] + [tok.eos_token_id]
        self.vocab = len(tok)

    def forward(self, input_ids, attention_mask=None):
        return type("O", (), {"logits": torch.zeros(*input_ids.shape, self.vocab)})()

    def generate(self, input_ids, max_new_tokens, **kw):
        tail = torch.tensor(self.answer[:max_new_tokens]).expand(input_ids.size(0), -1)
        return torch.cat([input_ids, tail], 1)


def test_eval_counts_actions_and_imaginations(assets):
    from transformers import AutoTokenizer

    from navcot_cli.training.sft_eval import evaluate

    d, base = assets
    tok = AutoTokenizer.from_pretrained(base)
    recs = [json.loads(x) for x in (d / "val.jsonl").read_text().splitlines()]
    answer = " Imagination: door. Filtered observation: B matches the imagination. Action: B."
    m = evaluate(_ConstantAnswer(tok, answer), tok, d / "val.jsonl", None, 400, None, 120, "cpu")
    expect_b = sum(r["completion"].rstrip(".").endswith("Action: B") for r in recs) / len(recs)
    assert m["action_acc"] == pytest.approx(expect_b) and m["no_action_rate"] == 0
    assert m["predicted_letters"] == {"B": len(recs)} and sum(m["target_letters"].values()) == len(recs)
    assert m["majority_baseline_acc"] == max(m["target_letters"].values()) / len(recs)
    cot = [r for r in recs if r["task"] == "cot"]
    assert m["imagination_acc"] == pytest.approx(sum(" Imagination: door." in r["completion"] for r in cot) / len(cot))
    assert m["eval_loss"] == pytest.approx(math.log(len(tok)), rel=1e-5)  # uniform logits
    by_task = {t: [r for r in recs if r["task"] == t] for t in {r["task"] for r in recs}}
    assert m["answer_acc_by_task"] == {
        t: pytest.approx(sum(r["completion"].strip() == answer.strip() for r in rs) / len(rs))
        for t, rs in by_task.items()
    }


def test_eval_scores_verifier_answers_whole(assets):
    # tfv and mev name no action: their accuracy is the whole answer's (True./False., the masked landmark)
    from transformers import AutoTokenizer

    from navcot_cli.records import SFTSample
    from navcot_cli.training.sft_eval import evaluate

    _, base = assets
    tok = AutoTokenizer.from_pretrained(base)
    rec = lambda i, task, c: SFTSample(f"x_{i}_{task}", "x", i, task, "Input: p\nOutput: ", c, ("A", "B"), "B")  # noqa: E731
    recs = [rec(0, "tfv", "True."), rec(1, "tfv", "False."), rec(2, "mev", "door."), rec(3, "mev", "sofa.")]
    m = evaluate(_ConstantAnswer(tok, " true"), tok, recs, None, 400, None, 8, "cpu")
    assert m["answer_acc_by_task"] == {"mev": 0.0, "tfv": 0.5} and m["action_examples"] == 0
    m = evaluate(_ConstantAnswer(tok, " Door."), tok, recs, None, 400, None, 8, "cpu")
    assert m["answer_acc_by_task"] == {"mev": 0.5, "tfv": 0.0}


# ---------------------------------------------------------------- 7B architectures (meta device, no weights)


def _meta_llama(**kw):
    from transformers import LlamaConfig, LlamaForCausalLM

    cfg = LlamaConfig(
        hidden_size=4096,
        intermediate_size=11008,
        num_hidden_layers=32,
        num_attention_heads=32,
        num_key_value_heads=32,
        vocab_size=32000,
        **kw,
    )
    with torch.device("meta"):
        return LlamaForCausalLM(cfg)


def test_bias_tuning_counts_1_6m_on_llama2_7b():
    model = apply_method(_meta_llama(max_position_embeddings=4096, rms_norm_eps=1e-5), MethodConfig(method="bias"))
    trainable, total = count_parameters(model)
    # 32 x (q,k,v,o 4x4096 + gate,up 2x11008 + down 4096 + two norms 2x4096) + final norm 4096
    assert trainable == 32 * (4 * 4096 + 2 * 11008 + 4096 + 2 * 4096) + 4096 == 1_626_112  # paper: 1.6 M
    assert total - trainable == 6_738_149_376  # LLaMA-2-7B's frozen 6.74 B


def test_adapter_counts_1_2m_on_llama_7b():
    model = apply_method(
        _meta_llama(max_position_embeddings=2048, rms_norm_eps=1e-6),
        MethodConfig(method="adapter", adapter_len=10, adapter_layers=30),
    )
    trainable, _ = count_parameters(model)
    assert trainable == 30 * (10 * 4096 + 1) == 1_228_830  # paper: 1.2 M


# ---------------------------------------------------------------- CLI


def test_cli_bad_record_is_one_line_error(assets, tmp_path, monkeypatch, capsys):
    from navcot_cli.cli import main

    d, base = assets
    bad = tmp_path / "bad.jsonl"
    good = json.loads((d / "train.jsonl").read_text().splitlines()[0])
    bad.write_text(json.dumps(good) + "\n" + json.dumps({**good, "completion": 3}) + "\n")
    monkeypatch.setattr(
        sys,
        "argv",
        ["navcot", "finetune", "--model", str(base), "--train", str(bad), "--out", str(tmp_path / "o"), "--quiet"],
    )
    with pytest.raises(SystemExit) as e:
        main()
    assert e.value.code == 1
    err = capsys.readouterr().err.strip()
    assert err == f"Error: {bad}:2: field 'completion' must be a non-empty string, got integer"
    assert not (tmp_path / "o").exists()


def test_hf_dataset_reads_like_the_jsonl(assets, tmp_path):
    datasets = pytest.importorskip("datasets")
    d, _ = assets
    recs = [json.loads(x) for x in (d / "train.jsonl").read_text().splitlines()]
    datasets.Dataset.from_list(recs).save_to_disk(str(tmp_path / "ds"))
    a = load_examples(str(d / "train.jsonl"), tasks=("dap",))
    b = load_examples(hf_dataset=str(tmp_path / "ds"), tasks=("dap",))
    assert a == b and len(a) == len(recs) // 2


def test_init_model_builds_a_loadable_backbone(assets, tmp_path):
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from navcot_cli.training.init_model import InitModelConfig, init_model

    d, _ = assets
    info = init_model(
        InitModelConfig(sft=(str(d / "train.jsonl"),), out=str(tmp_path / "m"), size="tiny", bench_steps=0)
    )
    model = AutoModelForCausalLM.from_pretrained(tmp_path / "m")
    tok = AutoTokenizer.from_pretrained(tmp_path / "m")
    assert info["parameters"] == sum(p.numel() for p in model.parameters())
    assert model.config.vocab_size == len(tok) <= 512 and tok.pad_token_id is not None
    # a completion (it starts with a space) round-trips through the SentencePiece tokenizer
    text = " Imagination: door. Filtered observation: B matches the imagination. Action: B."
    assert tok.decode(tok(text, add_special_tokens=False)["input_ids"]) == text
    assert (tmp_path / "m" / "tokenizer.model").exists()  # what llama.cpp's converter reads
    # trained on the corpus: its words are single tokens, far fewer tokens than bytes
    assert len(tok(text, add_special_tokens=False)["input_ids"]) < len(text) / 3
    with pytest.raises(NavcotError, match="--size"):
        init_model(InitModelConfig(sft=(str(d / "train.jsonl"),), out=str(tmp_path / "x"), size="huge"))
