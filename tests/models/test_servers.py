"""A REAL llama.cpp server (llama-cpp-python, pinned in constraints.txt) serving a model finetuned here.

`make test-servers` runs this file (marker `servers`; `make test` deselects it). The chain:
synthetic world -> offline landmarks -> imagination labels -> build-sft -> init-model (SentencePiece
tokenizer) -> finetune (full: 60 steps learn the CoT format from random weights; bias tuning alone
does not move a random backbone) -> `navcot export --gguf` (llama.cpp's own converter, F32) ->
`python -m llama_cpp.server` on a free 127.0.0.1 port, started and ended by PID by this file.
A bias-tuned run on top is exported to GGUF too, and llama.cpp's logits are checked against it.

Checked: the server rollout (`--backend openai --server llamacpp`) equals the local backend on the
exported folder, every asked step's letter came from a grammar-constrained request (no
fallback_stop); extract-landmarks works through the server; a server killed mid-rollout stops the
run with one line, and a rerun against a restarted server ends with the unbroken run's predictions.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

pytestmark = pytest.mark.servers

llama_cpp = pytest.importorskip(
    "llama_cpp", reason="llama-cpp-python[server] is not installed (make test-servers installs it)"
)
REPO = Path(__file__).resolve().parents[2]
CONVERTER = os.environ.get("NAVCOT_GGUF_CONVERTER") or str(REPO / ".venv" / "llama.cpp" / "convert_hf_to_gguf.py")
EPISODES = 8  # val_unseen episodes rolled out


def require_converter() -> None:
    """`make test-servers` puts llama.cpp's converter in place: without it these tests fail, they do not skip."""
    if not Path(CONVERTER).is_file():
        pytest.fail(
            f"llama.cpp's converter not found at {CONVERTER}: run `make llama-cpp` or set NAVCOT_GGUF_CONVERTER"
        )


def cli(*args, env=None, check=True) -> subprocess.CompletedProcess:
    r = subprocess.run(
        [sys.executable, "-m", "navcot_cli", *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO / "src"), **(env or {})},
        cwd=REPO,
    )
    if check and r.returncode != 0:
        raise AssertionError(f"navcot {' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")
    return r


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LlamaServer:
    """`python -m llama_cpp.server` as a child process this test owns (started and ended by PID); `extra`
    flags go after the usual ones (a vision model's `--chat_format mtmd --clip_model_path MMPROJ`)."""

    def __init__(self, gguf: Path, port: int, log: Path, extra: tuple[str, ...] = ()):
        self.gguf, self.port, self.log, self.proc, self.extra = gguf, port, log, None, tuple(map(str, extra))
        self.url = f"http://127.0.0.1:{port}/v1"

    def start(self) -> LlamaServer:
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "llama_cpp.server",
                "--model",
                str(self.gguf),
                "--model_alias",
                "navcot-tiny",
                "--host",
                "127.0.0.1",
                "--port",
                str(self.port),
                "--n_ctx",
                "4096",
                "--n_threads",
                "2",
                "--seed",
                "0",
                *self.extra,
            ],
            stdout=open(self.log, "ab"),  # noqa: SIM115 (the server outlives this call; stop() closes it)
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(f"llama.cpp server exited: {self.log.read_text()[-2000:]}")
            try:
                with urllib.request.urlopen(self.url + "/models", timeout=2) as r:
                    if r.status == 200:
                        return self
            except OSError:
                time.sleep(0.2)
        raise AssertionError("llama.cpp server did not come up in 60 s")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)  # by PID: this process only
            self.proc.wait(timeout=30)
        self.proc = None


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A world, a finetuned tiny model, its export (+ F32 GGUF)."""
    require_converter()
    d = tmp_path_factory.mktemp("servers")
    world = d / "world"
    cli("data", "synthetic", "--out", world, "--scans", 4, "--train-paths", 30, "--val-paths", EPISODES // 3 + 1)
    dd = ["--data-dir", world]
    cli("extract-landmarks", "--split", "train", *dd, "--out", d / "lm.jsonl", "--quiet")
    cli(
        "label-imagination",
        "--split",
        "train",
        *dd,
        "--landmarks",
        d / "lm.jsonl",
        "--out",
        d / "labels.jsonl",
        "--quiet",
    )
    cli(
        "build-sft",
        "--split",
        "train",
        *dd,
        "--tasks",
        "cot",
        "--labels",
        d / "labels.jsonl",
        "--out",
        d / "sft.jsonl",
        "--quiet",
    )
    cli("init-model", "--sft", d / "sft.jsonl", "--out", d / "base", "--size", "tiny", "--bench-steps", 0)
    cli(
        "finetune",
        "--model",
        d / "base",
        "--train",
        d / "sft.jsonl",
        "--method",
        "full",
        "--max-steps",
        60,
        "--global-batch",
        8,
        "--lr",
        "5e-3",
        "--warmup-frac",
        "0.1",
        "--out",
        d / "ft",
        "--quiet",
    )
    cli("export", d / "ft", "--out", d / "exported", "--gguf", "--converter", CONVERTER)
    return d, world


@pytest.fixture(scope="module")
def server(trained):
    d, _ = trained
    srv = LlamaServer(d / "exported" / "model-f32.gguf", free_port(), d / "server.log").start()
    yield srv
    srv.stop()


def rollout_args(world, out, *extra):
    return [
        "rollout",
        "--split",
        "val_unseen",
        "--data-dir",
        world,
        "--limit",
        EPISODES,
        "--out",
        out,
        "--reasoning",
        str(out) + ".steps.jsonl",
        "--quiet",
        *extra,
    ]


def steps_of(out) -> list[dict]:
    return [json.loads(x) for x in Path(str(out) + ".steps.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def local_run(trained):
    d, world = trained
    out = d / "local.json"
    cli(*rollout_args(world, out, "--model", d / "exported", "--threads", 1))
    return out


def test_export_folder_is_standard_and_carded(trained):
    d, _ = trained
    info = json.loads((d / "exported" / "navcot_export.json").read_text())
    conf = json.loads((d / "exported" / "config.json").read_text())
    assert info["method"] == "full" and conf["architectures"] == ["LlamaForCausalLM"]
    assert (d / "exported" / "tokenizer.model").exists() and (d / "exported" / "model-f32.gguf").stat().st_size > 0
    card = (d / "exported" / "README.md").read_text()
    sha = json.loads((d / "ft" / "run_card.json").read_text())["data"]["train_sha256"]
    assert sha in card and "navcot 0." in card and str(d / "ft") in card
    assert json.loads((d / "ft" / "run_card.json").read_text())["metrics"]["train_loss_last"] < 1.5  # it learned


def test_bias_tuned_run_keeps_its_biases_in_gguf(trained):
    """Bias tuning folded into attention_bias/mlp_bias survives llama.cpp's converter: same logits (F32)."""
    import numpy as np
    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    d, _ = trained
    cli(
        "finetune",
        "--model",
        d / "base",
        "--train",
        d / "sft.jsonl",
        "--method",
        "bias",
        "--max-steps",
        3,
        "--global-batch",
        4,
        "--lr",
        "5e-2",
        "--warmup-frac",
        "0",
        "--out",
        d / "ft-bias",
        "--quiet",
    )
    cli("export", d / "ft-bias", "--out", d / "exported-bias", "--gguf", "--converter", CONVERTER)
    conf = json.loads((d / "exported-bias" / "config.json").read_text())
    assert conf["attention_bias"] is True and conf["mlp_bias"] is True
    tok = AutoTokenizer.from_pretrained(d / "exported-bias")
    hf = AutoModelForCausalLM.from_pretrained(d / "exported-bias").eval()
    assert float(hf.model.layers[0].self_attn.o_proj.bias.detach().abs().max()) > 0  # trained, not zero
    text = (d / "sft.jsonl").read_text().splitlines()[0]
    whole = json.loads(text)["prompt"]
    # its last ~600 characters, from the start of a word: a piece that starts with a space or mid-word is
    # where llama.cpp's and transformers' SentencePiece front ends may split differently
    prompt = whole[whole.index(" ", len(whole) - 600) + 1 :]
    ids = tok(prompt)["input_ids"]
    llm = llama_cpp.Llama(str(d / "exported-bias" / "model-f32.gguf"), n_ctx=1024, logits_all=True, verbose=False)
    try:
        assert llm.tokenize(prompt.encode(), add_bos=True, special=False) == ids  # same SentencePiece tokens
        llm.eval(ids)
        theirs = np.array(llm.scores[: len(ids)])
    finally:
        llm.close()
    with torch.no_grad():
        ours = hf(torch.tensor([ids])).logits[0].numpy()
    assert np.abs(theirs - ours).max() < 1e-3 and theirs[-1].argmax() == ours[-1].argmax()


def test_exported_model_answers_as_the_run_with_adapter(trained, local_run):
    """The exported folder and `--model base --adapter run` give the same trajectories and CoTs."""
    d, world = trained
    out = d / "adapter.json"
    cli(*rollout_args(world, out, "--model", d / "base", "--adapter", d / "ft", "--threads", 1))
    assert json.loads(out.read_text()) == json.loads(local_run.read_text())
    assert [s["raw_output"] for s in steps_of(out)] == [s["raw_output"] for s in steps_of(local_run)]


def test_server_rollout_equals_local_backend(trained, server, local_run):
    d, world = trained
    out = d / "server.json"
    r = cli(
        *rollout_args(
            world,
            out,
            "--backend",
            "openai",
            "--server",
            "llamacpp",
            "--base-url",
            server.url,
            "--served-model",
            "navcot-tiny",
            "--concurrency",
            4,
        )
    )
    assert json.loads(out.read_text()) == json.loads(local_run.read_text()), r.stderr
    srv_steps, loc_steps = steps_of(out), steps_of(local_run)
    assert [s["action"] for s in srv_steps] == [s["action"] for s in loc_steps]
    asked = [s for s in srv_steps if s["resolution"] != "forced_stop"]
    assert asked and all(s["resolution"] == "constrained" for s in asked)  # every letter from the grammar request
    # the chains of thought are the same text (the letter's token may carry a "." locally), except where the
    # model ended (eos) before "Action:": a server cannot tell that from its stop string, so it asks the letter
    # after " Action:" under the grammar and records it; the local backend scores the same letter unrecorded
    for a, b in zip(srv_steps, loc_steps):
        if b["resolution"] == "scored" and "Action:" not in b["raw_output"]:
            assert a["raw_output"] == b["raw_output"] + f" Action: {b['action']}", (a, b)
        else:
            assert a["raw_output"].rstrip(".") == b["raw_output"].rstrip("."), (a, b)


def test_served_model_is_checked_and_auto_detects_llamacpp(trained, server):
    d, world = trained
    r = cli(
        *rollout_args(
            world, d / "bad.json", "--backend", "openai", "--base-url", server.url, "--served-model", "gpt-4"
        ),
        check=False,
    )
    assert r.returncode == 1 and "not served (served: navcot-tiny)" in r.stderr and r.stderr.count("\n") == 1
    from navcot_cli.models.backends.openai_compat import OpenAIBackend

    assert OpenAIBackend(server.url).server == "llamacpp"  # owned_by "me": llama-cpp-python


def test_extract_landmarks_through_the_server(trained, server):
    d, world = trained
    for api in ("completions", "chat"):
        out = d / f"lm_server_{api}.jsonl"
        cli(
            "extract-landmarks",
            "--backend",
            "openai",
            "--base-url",
            server.url,
            "--api",
            api,
            "--split",
            "val_unseen",
            "--data-dir",
            world,
            "--limit",
            3,
            "--max-new-tokens",
            12,
            "--out",
            out,
            "--quiet",
        )
        rows = [json.loads(x) for x in out.read_text().splitlines()]
        assert len(rows) == 3 and all(isinstance(r["landmarks"], list) for r in rows)
        cache = [json.loads(x) for x in Path(str(out) + ".cache.jsonl").read_text().splitlines()]
        assert len(cache) == 3  # three model calls went to the server


def test_server_killed_mid_rollout_then_resumed(trained, server, tmp_path):
    """Kill the server while the rollout runs: one line, finished episodes kept; restart, rerun = unbroken run."""
    d, world = trained
    unbroken = d / "server.json"
    if not unbroken.exists():
        pytest.skip("needs test_server_rollout_equals_local_backend's output")
    out = tmp_path / "broken.json"
    args = rollout_args(
        world,
        out,
        "--backend",
        "openai",
        "--server",
        "llamacpp",
        "--base-url",
        server.url,
        "--batch-size",
        1,
        "--concurrency",
        1,
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "navcot_cli", *map(str, args), "--server-timeout", "3"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO / "src")},
        cwd=REPO,
    )
    work = Path(str(out) + ".episodes.jsonl")
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if work.exists() and work.read_text().count("\n") >= 2:
                break
            time.sleep(0.05)
        server.stop()
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        if server.proc is None:
            server.start()  # the next tests (and the resume) need it back
    kept = work.read_text().count("\n")
    assert proc.returncode == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and "rerun the same command to resume" in lines[0], err
    assert "Traceback" not in err and 2 <= kept < EPISODES and not out.exists()
    cli(*args)  # the restarted server; the rerun resumes from the work file
    assert json.loads(out.read_text()) == json.loads(unbroken.read_text())
    assert work.read_text().count("\n") == EPISODES  # nothing lost, nothing twice


def test_sampled_server_rollout_repeats_its_seed(trained, server):
    """--samples 4 --seed S on llama-cpp-python: one seeded request per sample (it ignores `n`), the same file
    twice whatever the request order, another seed other samples; --select verify reads TFV from its logprobs
    (this model learnt cot only: True and False are not among its top 20 tokens, so P(True) is 0.5 throughout)."""
    d, world = trained
    sampled = ["--backend", "openai", "--server", "llamacpp", "--base-url", server.url]
    sampled += ["--samples", 4, "--temperature", 0.8, "--top-p", 0.95]
    runs = {}
    for name, extra in [
        ("a", ["--seed", 5, "--concurrency", 4]),
        ("b", ["--seed", 5, "--concurrency", 1]),
        ("c", ["--seed", 6]),
        ("v", ["--seed", 5, "--select", "verify"]),
    ]:
        out = d / f"sampled_{name}.json"
        cli(*rollout_args(world, out, *sampled, *extra))
        runs[name] = (out.read_text(), steps_of(out))
    assert runs["a"] == runs["b"]  # predictions and every sampled chain
    assert [s.get("samples") for s in runs["c"][1]] != [s.get("samples") for s in runs["a"][1]]
    asked = [s for s in runs["a"][1] if s["resolution"] != "forced_stop"]
    chains = [x for s in asked for x in s["samples"]]
    assert asked and len(chains) == 4 * len(asked) and all(x["resolution"] != "fallback_stop" for x in chains)
    assert any(x["resolution"] == "constrained" for x in chains)  # letters from the grammar request
    checks = [c for s in runs["v"][1] if "selection" in s for c in s["selection"]["checks"].values()]
    assert checks and all(0 <= c["tfv_p_true"] <= 1 for c in checks)
