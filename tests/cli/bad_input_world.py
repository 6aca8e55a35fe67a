"""The inputs every bad-input case reads (one synthetic world with its stages' files, tiny models, stand-in
servers), the case rule (`check_one_line`) and the argv pieces cases share. The cases are in
test_bad_inputs_<command>.py: each must end in a non-zero exit, exactly one `Error: ...` line on stderr
(naming the file, line or field where there is one), no traceback, nothing created in the output folder,
and every input byte-identical afterwards. All of it happens before a model would load, so the cases run
in a second each on the synthetic world. `--out` onto each input of a command is refused.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import os
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest


def _snapshot(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _variant(world: Path, dest: Path, edit) -> Path:
    """A copy of the world whose R2R val_unseen split went through `edit(entries) -> entries | bytes`."""
    shutil.copytree(world, dest)
    split = dest / "R2R" / "R2R_val_unseen.json"
    new = edit(json.loads(split.read_text()))
    split.write_bytes(new if isinstance(new, bytes) else json.dumps(new).encode())
    return dest


def _refusing_server() -> str:
    """A llama.cpp stand-in on a free port: /v1/models answers, every request fails with llama.cpp's HTTP 500
    for a field it refuses (what `--server vllm` sends it)."""
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    class H(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def _send(self, code, obj):
            data = json.dumps(obj).encode()
            self.send_response(code)
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self):
            self._send(200, {"object": "list", "data": [{"id": "m", "owned_by": "llamacpp"}]})

        def do_POST(self):
            self.rfile.read(int(self.headers.get("Content-Length", 0)))
            self._send(500, {"error": {"code": 500, "message": "top_k must be >= 0, got -1", "type": "server_error"}})

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return f"http://127.0.0.1:{httpd.server_address[1]}/v1"


def _trickling_server() -> str:
    """A server on a free port that sends its HTTP headers at once, then its answer one byte a second (each read
    returns within any socket timeout, so only a deadline on the whole request ends it)."""
    import threading
    import time
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    class H(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def do_GET(self):
            body = json.dumps({"object": "list", "data": [{"id": "m", "owned_by": "vllm"}]}).encode()
            self.send_response(200)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            for b in body:
                try:
                    self.wfile.write(bytes([b]))
                    self.wfile.flush()
                except OSError:  # the client hung up
                    return
                time.sleep(1.0)

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), H)
    httpd.daemon_threads = True
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return f"http://127.0.0.1:{httpd.server_address[1]}/v1"


@pytest.fixture(scope="session")  # one world for every test_bad_inputs_*.py
def inputs(tmp_path_factory):
    from navcot_cli.datasets import load_episodes
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.labelling.landmarks import LandmarkConfig, extract_landmarks
    from navcot_cli.navigation.baselines import OracleConfig, write_oracle
    from navcot_cli.records import Caption, ImaginationLabel, write_records
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    root = tmp_path_factory.mktemp("inputs")
    w = root / "world"
    make_synthetic_world(w, scans=4, train_paths=4, val_paths=3, views=True)  # views/: every other file the same
    p = SimpleNamespace(
        root=root, world=w, split=w / "R2R" / "R2R_val_unseen.json", train_split=w / "R2R" / "R2R_train.json"
    )
    p.conn = next((w / "connectivity").glob("*_connectivity.json"))
    p.landmarks = root / "landmarks.jsonl"
    extract_landmarks(w, p.landmarks, LandmarkConfig(split="val_unseen", quiet=True))
    eps = load_episodes(w, "r2r", "val_unseen")
    p.landmarks_other = root / "landmarks_other.jsonl"  # the first instruction's text is not the split's
    lines = p.landmarks.read_text().splitlines()
    first_lm = json.loads(lines[0])
    p.landmarks_other.write_text(
        "\n".join([json.dumps({**first_lm, "instruction": "Walk past the piano."}), *lines[1:]]) + "\n"
    )
    p.labels = root / "labels.jsonl"
    write_records(
        p.labels,
        [
            ImaginationLabel(e.instr_id, s, "stop" if s == len(e.path) - 1 else "kitchen")
            for e in eps
            for s in range(len(e.path))
        ],
    )
    p.bad_labels = root / "bad_labels.jsonl"
    p.bad_labels.write_text(json.dumps({"instr_id": eps[0].instr_id, "step": "one", "label": "x"}) + "\n")
    p.sft = root / "sft.jsonl"
    build_sft(w, p.sft, BuildSFTConfig(split="train", tasks=("dap",), quiet=True))
    p.bad_sft = root / "bad_sft.jsonl"
    good = json.loads(p.sft.read_text().splitlines()[0])
    p.bad_sft.write_text(json.dumps(good) + "\n" + json.dumps({**good, "completion": 3}) + "\n")
    p.preds = root / "preds.json"
    write_oracle(w, p.preds, OracleConfig(split="val_unseen"))
    p.preds_badline = root / "preds_badline.jsonl"
    p.preds_badline.write_text(
        json.dumps({"instr_id": eps[0].instr_id, "trajectory": [[eps[0].start, 0, 0]]}) + "\n{not json\n"
    )
    p.preds_bom = root / "preds_bom.json"  # a byte-order mark before the list, then a bad record
    p.preds_bom.write_bytes(b"\xef\xbb\xbf" + json.dumps([{"instr_id": eps[0].instr_id, "trajectory": []}]).encode())
    p.gz_json = root / "preds_gz.json"  # gzip bytes under a .json name
    p.gz_json.write_bytes(gzip.compress(p.preds.read_bytes()))
    p.gz_landmarks = root / "landmarks_gz.jsonl"
    p.gz_landmarks.write_bytes(gzip.compress(p.landmarks.read_bytes()))
    p.captions = root / "captions.jsonl"
    scan, vp = json.loads(p.split.read_text())[0]["scan"], json.loads(p.split.read_text())[0]["path"][0]
    write_records(p.captions, [Caption(scan, vp, v, "a kitchen") for v in range(36)])
    p.empty = root / "empty.jsonl"
    p.empty.write_text("")
    p.a_dir = root / "a_dir"
    p.a_dir.mkdir()
    p.a_file = root / "a_file.txt"
    p.a_file.write_text("not a folder\n")
    p.not_model = root / "not_a_model"  # a folder, but no config.json
    p.not_model.mkdir()
    (p.not_model / "weights.bin").write_bytes(b"\0" * 16)
    p.run = root / "run_mapgpt"  # a finetune run trained on mapgpt-style prompts
    (p.run / "adapter").mkdir(parents=True)
    (p.run / "run_card.json").write_text(
        json.dumps(
            {
                "prompt": {
                    "template": "navcot",
                    "style": "mapgpt",
                    "history": "last",
                    "released_start_bug": False,
                    "tasks": ["cot"],
                }
            }
        )
    )
    # a finished 1-step bias run on a tiny base, another base of the same shape, and runs broken in one way each
    from navcot_cli.models.weights.tiny import make_tiny_llama
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    texts = [r["prompt"] + r["completion"] for r in map(json.loads, p.sft.read_text().splitlines())]
    tiny = {"vocab_size": 300, "hidden_size": 32, "num_layers": 2, "num_heads": 2, "intermediate_size": 64}
    p.tiny_base = make_tiny_llama(root / "tiny_base", texts, **tiny)
    p.model = root / "model"  # passes the model checks; never loaded, the cases fail first
    shutil.copytree(p.tiny_base, p.model)
    p.cut_weights = root / "cut_weights"  # model.safetensors cut short (a copy stopped halfway)
    shutil.copytree(p.tiny_base, p.cut_weights)
    st = p.cut_weights / "model.safetensors"
    st.write_bytes(st.read_bytes()[: st.stat().st_size // 2])
    p.garbage_weights = root / "garbage_weights"  # other bytes under the name
    shutil.copytree(p.tiny_base, p.garbage_weights)
    (p.garbage_weights / "model.safetensors").write_bytes(b"<html>404 Not Found</html>\n" * 8)
    p.config_only = root / "config_only"
    p.config_only.mkdir()
    shutil.copy(p.tiny_base / "config.json", p.config_only)
    p.no_tokenizer = root / "no_tokenizer"
    shutil.copytree(p.tiny_base, p.no_tokenizer, ignore=shutil.ignore_patterns("tokenizer*"))
    p.tiny_other = make_tiny_llama(root / "tiny_other", texts, seed=1, **tiny)  # same shape, other weights
    p.tiny_run = root / "tiny_run"
    finetune(
        FinetuneConfig(
            model=str(p.tiny_base),
            out=str(p.tiny_run),
            train=str(p.sft),
            max_steps=1,
            global_batch=2,
            micro_batch=2,
            quiet=True,
        )
    )
    from navcot_cli.models.weights.peft_methods import MethodConfig

    p.tiny_wide = make_tiny_llama(root / "tiny_wide", texts, **{**tiny, "hidden_size": 64})  # another shape
    p.lora_run = root / "lora_run"  # a LoRA run on tiny_base; its adapter/ also kept alone (no run card)
    finetune(
        FinetuneConfig(
            model=str(p.tiny_base),
            out=str(p.lora_run),
            train=str(p.sft),
            max_steps=1,
            global_batch=2,
            micro_batch=2,
            quiet=True,
            method=MethodConfig(method="lora"),
        )
    )
    p.lone_lora = root / "lone_lora"
    shutil.copytree(p.lora_run / "adapter", p.lone_lora)
    p.lone_bias = root / "lone_bias"
    shutil.copytree(p.tiny_run / "adapter", p.lone_bias)
    p.server = _refusing_server()  # llama.cpp that rejects vLLM's sampling fields with an HTTP 500
    p.unfinished_run = root / "unfinished_run"  # what a full disk left: no run card, a cut tokenizer.json
    shutil.copytree(p.tiny_run, p.unfinished_run)
    (p.unfinished_run / "run_card.json").unlink()
    tj = p.unfinished_run / "tokenizer" / "tokenizer.json"
    tj.write_bytes(tj.read_bytes()[:100])
    p.earlier_export = root / "earlier_export"  # what a first `navcot export` left (the second one failed 16 s in)
    p.earlier_export.mkdir()
    (p.earlier_export / "navcot_export.json").write_text("{}\n")
    from navcot_cli.files.folders import write_marker

    write_marker(p.earlier_export)
    p.badcard_run = root / "badcard_run"
    shutil.copytree(p.tiny_run, p.badcard_run)
    (p.badcard_run / "run_card.json").write_text('{"command": "navcot fine')
    # split files that are broken in one way each
    p.w_heading_str = _variant(w, root / "w_heading_str", lambda es: [{**es[0], "heading": "north"}, *es[1:]])
    p.w_heading_nan = _variant(
        w, root / "w_heading_nan", lambda es: json.dumps([{**es[0], "heading": float("nan")}, *es[1:]]).encode()
    )
    p.w_twice = _variant(w, root / "w_twice", lambda es: [*es, es[0]])
    p.w_scan = _variant(w, root / "w_scan", lambda es: [{**es[0], "scan": "noSuchScan"}, *es[1:]])
    p.w_gzip = _variant(w, root / "w_gzip", lambda es: gzip.compress(json.dumps(es).encode()))
    p.w_notlist = _variant(w, root / "w_notlist", lambda es: {"entries": es})
    from navcot_cli.env import NavGraphs

    first = json.loads(p.split.read_text())[0]
    g = NavGraphs.from_data_dir(w)[first["scan"]]
    far = next(v for v in g.ids if v != first["path"][0] and v not in g.adjacent(first["path"][0]))
    p.jump = (first["path"][0], far)
    p.w_jump = _variant(w, root / "w_jump", lambda es: [{**es[0], "path": [es[0]["path"][0], far]}, *es[1:]])
    preds = json.loads(p.preds.read_text())
    p.preds_dup = root / "preds_dup.json"  # the first episode twice
    p.preds_dup.write_text(json.dumps([*preds, preds[0]]))
    p.preds_strnum = root / "preds_strnum.json"  # headings and elevations quoted
    p.preds_strnum.write_text(
        json.dumps(
            [{**preds[0], "trajectory": [[v, str(h), str(e)] for v, h, e in preds[0]["trajectory"]]}, *preds[1:]]
        )
    )
    for name, step in (
        ("nan", lambda t: [t[0], float("nan"), 0]),
        ("inf", lambda t: [t[0], 0, float("inf")]),
        ("north", lambda t: [t[0], "north", 0]),
        ("north_quoted", lambda t: [t[0], "north", "0"]),
    ):
        f = root / f"preds_heading_{name}.json"  # a JSON NaN / Infinity, a heading as a word
        f.write_text(json.dumps([{**preds[0], "trajectory": [step(t) for t in preds[0]["trajectory"]]}, *preds[1:]]))
        setattr(p, f"preds_heading_{name}", f)
    p.loop = root / "loop_a"  # a symbolic link loop: loop_a -> loop_b -> loop_a
    p.loop.symlink_to(root / "loop_b")
    (root / "loop_b").symlink_to(p.loop)
    p.w_dir_split = root / "w_dir_split"  # a directory where the split file should be
    shutil.copytree(w, p.w_dir_split)
    (p.w_dir_split / "R2R" / "R2R_val_unseen.json").unlink()
    (p.w_dir_split / "R2R" / "R2R_val_unseen.json").mkdir()
    _sweep_inputs(p, eps, lines)
    _visual_inputs(p, texts)
    p.landmarks_train = root / "landmarks_train.jsonl"  # another split's: MEV checked nothing with it
    extract_landmarks(w, p.landmarks_train, LandmarkConfig(split="train", quiet=True))
    p.deep_doc = root / "deep.json"  # a list nested 100,000 deep: a RecursionError traceback once
    p.deep_doc.write_text("[" * 100_000 + "\n")
    p.deep_lines = root / "deep.jsonl"
    p.deep_lines.write_text('{"a": ' * 100_000 + "\n")
    return p


def _visual_inputs(p, texts) -> None:
    """Records that show images, a tiny Qwen2-VL, a VLM run's card (trained on images), and folders of views
    with a view missing or laid out otherwise."""
    from navcot_cli.training.build_sft import BuildSFTConfig, build_sft

    sys.path.insert(0, str(Path(__file__).parents[1]))
    from tiny_vlm import make_tiny_qwen2_vl

    p.views = p.world / "views"
    p.sft_images = p.root / "sft_images.jsonl"
    cfg = BuildSFTConfig(split="train", tasks=("dap",), observations="images", image_size=32, quiet=True)
    build_sft(p.world, p.sft_images, cfg)
    p.vlm = make_tiny_qwen2_vl(p.root / "vlm", texts)
    p.vlm_run = p.root / "vlm_run"  # its run card: trained on images at 32 pixels
    (p.vlm_run / "adapter").mkdir(parents=True)
    prompt = {"template": "navcot", "style": "navcot", "history": "last", "released_start_bug": False}
    card = {"prompt": {**prompt, "observations": "images", "image_size": 32, "tasks": ["dap"]}}
    (p.vlm_run / "run_card.json").write_text(json.dumps(card))
    p.views_missing = p.root / "views_missing"  # the first record's first view gone, and one view of every scan
    shutil.copytree(p.views, p.views_missing)
    first = json.loads(p.sft_images.read_text().splitlines()[0])["images"][0]
    (p.views_missing / first["scan"] / first["viewpoint"] / f"{first['view']}.png").unlink()
    for scan in p.views_missing.iterdir():
        sorted(scan.rglob("*.png"))[-1].unlink()
    from PIL import Image

    bomb = p.root / "bomb.png"
    Image.new("1", (15_000, 15_000)).save(bomb)  # 225 M pixels in ~30 KB
    for name, write in (  # the views views_missing lacks, each replaced by a file that is no image to decode
        ("views_bomb", lambda f: shutil.copy(bomb, f)),
        ("views_truncated", lambda f: f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])),
        ("views_text", lambda f: f.write_text("<svg xmlns='http://www.w3.org/2000/svg'/>")),
    ):
        folder = p.root / name
        shutil.copytree(p.views, folder)
        write(folder / first["scan"] / first["viewpoint"] / f"{first['view']}.png")
        for scan in folder.iterdir():
            write(sorted(scan.rglob("*.png"))[-1])
        setattr(p, name, folder)
    p.views_jpeg_cut = p.root / "views_jpeg_cut"  # the same views as JPEGs, one cut short: verify() read its header
    shutil.copytree(p.views, p.views_jpeg_cut)
    for png in sorted(p.views_jpeg_cut.rglob("*.png")):
        Image.open(png).convert("RGB").save(png.with_suffix(".jpg"), quality=90)
        png.unlink()
    cuts = [p.views_jpeg_cut / first["scan"] / first["viewpoint"] / f"{first['view']}.jpg"]
    cuts += [sorted(scan.rglob("*.jpg"))[-1] for scan in p.views_jpeg_cut.iterdir()]  # one of every scan too
    for cut in cuts:
        cut.write_bytes(cut.read_bytes()[: cut.stat().st_size - 40])
    p.views_loop = p.root / "views_loop"  # a symbolic link to itself: resolving it was a traceback
    p.views_loop.symlink_to("views_loop")
    p.views_flat = p.root / "views_flat"  # VIEWS/scan/viewpoint_view.png: no viewpoint folders
    p.views_unscanned = p.root / "views_unscanned"  # VIEWS/viewpoint/view.png: no scan folders
    for png in p.views.rglob("*.png"):
        scan, vp = png.parent.parent.name, png.parent.name
        for dest in (p.views_flat / scan / f"{vp}_{png.name}", p.views_unscanned / vp / png.name):
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(png, dest)


def _sweep_inputs(p, eps, landmark_lines):
    """Issue 20's second sweep: files that each hold one mistake that used to end 0 or in a traceback."""
    from navcot_cli.models.backends.fake import FakeBackend
    from navcot_cli.navigation.loop import run_rollout
    from navcot_cli.navigation.rollout import RolloutConfig

    root = p.root
    p.empty_list = root / "empty_list.json"
    p.empty_list.write_text("[]\n")
    p.landmarks_dup = root / "landmarks_dup.jsonl"  # the first instruction's landmarks twice, the second other ones
    p.landmarks_dup.write_text(
        "\n".join([*landmark_lines, json.dumps({**json.loads(landmark_lines[0]), "landmarks": ["sofa"]})]) + "\n"
    )
    p.landmarks_unknown = root / "landmarks_unknown.jsonl"  # one more line, of an instruction not in the split
    p.landmarks_unknown.write_text(
        "\n".join([*landmark_lines, json.dumps({**json.loads(landmark_lines[0]), "instr_id": "9999_0"})]) + "\n"
    )
    label_lines = p.labels.read_text().splitlines()
    p.labels_conflict = root / "labels_conflict.jsonl"  # a step labelled twice, differently
    p.labels_conflict.write_text(
        "\n".join([*label_lines, json.dumps({**json.loads(label_lines[0]), "label": "zebra"})]) + "\n"
    )
    p.labels_past_end = root / "labels_past_end.jsonl"  # a label for a step beyond the path's end
    last = json.loads(label_lines[0])
    p.labels_past_end.write_text("\n".join([*label_lines, json.dumps({**last, "step": len(eps[0].path) + 3})]) + "\n")
    first = json.loads(p.captions.read_text().splitlines()[0])
    p.captions_unknown_scan = root / "captions_unknown_scan.jsonl"
    p.captions_unknown_scan.write_text(json.dumps({**first, "scan": "noSuchScan"}) + "\n")
    p.captions_unknown_vp = root / "captions_unknown_vp.jsonl"
    p.captions_unknown_vp.write_text(json.dumps({**first, "viewpoint": "f" * 32}) + "\n")
    # two rollouts of the same episodes that move differently: predictions of one, reasoning of the other
    for name, pick in (("first", lambda _, ls: ls[1] if len(ls) > 1 else ls[0]), ("last", lambda _, ls: ls[-1])):
        run_rollout(
            p.world,
            root / f"preds_{name}.json",
            RolloutConfig(split="val_unseen", limit=2, quiet=True, max_moves=3),
            FakeBackend(respond=lambda _: "no answer", pick=pick),
            reasoning=root / f"steps_{name}.jsonl",
        )
    p.preds_first, p.steps_last = root / "preds_first.json", root / "steps_last.jsonl"
    p.steps_cut = root / "steps_cut.jsonl"  # cut short at a line's end: every line reads, the last steps are gone
    p.steps_cut.write_text("".join(p.steps_last.read_text().splitlines(keepends=True)[:-2]))
    p.preds_last = root / "preds_last.json"
    from navcot_cli.navigation.baselines import OracleConfig, write_oracle

    p.preds_rxr = root / "preds_rxr.json"  # RxR's instruction ids are integers in its files: "0", "1", ... here
    write_oracle(p.world, p.preds_rxr, OracleConfig(dataset="rxr", split="val_unseen"))
    rxr = json.loads(p.preds_rxr.read_text())
    p.preds_int_id = root / "preds_int_id.json"  # the second instr_id a JSON number: it was read as "1"
    p.preds_int_id.write_text(json.dumps([rxr[0], {**rxr[1], "instr_id": int(rxr[1]["instr_id"])}, *rxr[2:]]))
    p.trickle = _trickling_server()
    p.torn_run = root / "torn_run"  # a run whose newest checkpoint was cut short
    shutil.copytree(p.tiny_run, p.torn_run)
    (p.torn_run / "checkpoints" / "step-1").mkdir(parents=True)
    import torch

    whole = root / "whole_state.pt"
    torch.save({"step": 1, "trainable": {}, "optimizer": {}, "rng": torch.get_rng_state()}, whole)
    (p.torn_run / "checkpoints" / "step-1" / "state.pt").write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])


def D(w):
    return ("--data-dir", w)


def SFT_DAP(p):
    """build-sft of val_unseen's DAP records on captions, before the flags a case adds."""
    return ("build-sft", *D(p.world), "--split", "val_unseen", "--tasks", "dap")


def VERIFY(p, o):
    """rollout with --select verify on the tiny model, before the verifier flags a case adds."""
    sampled = ("--temperature", "1", "--samples", "2", "--select", "verify")
    return ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.model, *sampled, "--out", o / "p.json")


VISUAL = {  # each command shown images, before the flags a case adds (rollout's last two: --model VLM)
    "build-sft": lambda p, o: (
        "build-sft",
        *D(p.world),
        "--tasks",
        "dap",
        "--observations",
        "images",
        "--out",
        o / "s.jsonl",
    ),
    "finetune": lambda p, o: ("finetune", "--train", p.sft_images, "--out", o / "r", "--model", p.vlm),
    "rollout": lambda p, o: (
        "rollout",
        *D(p.world),
        "--split",
        "val_unseen",
        "--mode",
        "dap",
        "--observations",
        "images",
        "--image-size",
        "32",
        "--out",
        o / "p.json",
        "--model",
        p.vlm,
    ),  # fmt: skip
}


def check_one_line(navcot, inputs, tmp_path, monkeypatch, case) -> None:
    """The one rule every case keeps: a non-zero exit, one `Error: ...` line naming the needle, no
    traceback, nothing created, every input byte-identical."""
    name, argv, needle = case
    out = tmp_path / "out"
    out.mkdir()
    monkeypatch.chdir(out)  # a stray relative path would land here and be seen
    monkeypatch.setenv("NAVCOT_DATA", str(inputs.root / "no_default_data"))
    before = _snapshot(inputs.root)
    r = navcot(*argv(inputs, out))
    lines = r.err.strip().splitlines()
    if os.environ.get("SHOW_ERRORS"):
        print(f"\n{name}: {r.code} {r.err.strip()}", file=sys.__stderr__)
    assert r.code != 0, f"{name}: exit 0\n{r.out}{r.err}"
    assert "Traceback" not in r.err and len(lines) == 1 and lines[0].startswith("Error: "), f"{name}:\n{r.err}"
    assert needle in lines[0], f"{name}: {lines[0]!r} does not name {needle!r}"
    assert list(out.iterdir()) == [], f"{name} created {[p.name for p in out.iterdir()]}"
    assert _snapshot(inputs.root) == before, f"{name} changed an input"
