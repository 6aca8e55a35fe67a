"""Bad input, tried as a new user would, across every subcommand.

Each case must end in: a non-zero exit, exactly one `Error: ...` line on stderr (naming the file,
line or field where there is one), no traceback, nothing created in the output folder, and every
input byte-identical afterwards. All of it happens before a model would load, so the cases run in
a second each on the synthetic world. `--out` onto each input of a command is refused.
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


@pytest.fixture(scope="module")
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
    from navcot_cli.models.tiny import make_tiny_llama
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
    from navcot_cli.models.peft_methods import MethodConfig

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
    from navcot_cli.navcot_folders import write_marker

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
    p.views_flat = p.root / "views_flat"  # VIEWS/scan/viewpoint_view.png: no viewpoint folders
    p.views_unscanned = p.root / "views_unscanned"  # VIEWS/viewpoint/view.png: no scan folders
    for png in p.views.rglob("*.png"):
        scan, vp = png.parent.parent.name, png.parent.name
        for dest in (p.views_flat / scan / f"{vp}_{png.name}", p.views_unscanned / vp / png.name):
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(png, dest)


def _sweep_inputs(p, eps, landmark_lines):
    """Issue 20's second sweep: files that each hold one mistake that used to end 0 or in a traceback."""
    from navcot_cli.models.fake import FakeBackend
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


# (id, argv(p, out) -> tuple, a needle the one line must contain)
CASES = [
    # navcot data ...
    ("check-no-folder", lambda p, o: ("data", "check", "--data-dir", p.root / "nowhere"), "nowhere"),
    (
        "check-path-jump",
        lambda p, o: ("data", "check", *D(p.w_jump), "--split", "val_unseen"),
        "1 path jumping between viewpoints that are not adjacent (instr_id ",
    ),
    (
        "oracle-follow-reference-jump",
        lambda p, o: (
            "data",
            "oracle",
            *D(p.w_jump),
            "--split",
            "val_unseen",
            "--follow-reference",
            "--out",
            o / "x.json",
        ),
        "not adjacent",
    ),
    (  # ignored without a word under captions
        "build-sft-views-under-captions",
        lambda p, o: (
            *SFT_DAP(p),
            "--views",
            "/nonexistent",
            "--out",
            o / "s",
        ),
        "--views is read only with --observations images|both",
    ),  # fmt: skip
    (
        "build-sft-image-size-under-captions",
        lambda p, o: (
            *SFT_DAP(p),
            "--image-size",
            "112",
            "--out",
            o / "s",
        ),
        "--image-size is read only with --observations images|both",
    ),  # fmt: skip
    (
        "rollout-verify-landmarks-of-another-split",
        lambda p, o: (*VERIFY(p, o), "--landmarks", p.landmarks_train),
        "names none of the 9 instructions of r2r val_unseen (of another split?)",
    ),
    (
        "rollout-verify-landmarks-empty",
        lambda p, o: (*VERIFY(p, o), "--landmarks", p.empty),
        "(it is empty): MEV would check nothing",
    ),
    (
        "score-deeply-nested",
        lambda p, o: ("score", p.deep_doc, *D(p.world), "--split", "val_unseen"),
        "deep.json: not valid JSON (nested deeper than navcot reads)",
    ),
    (
        "build-sft-deeply-nested-labels",
        lambda p, o: ("build-sft", *D(p.world), "--split", "val_unseen", "--labels", p.deep_lines, "--out", o / "s"),
        "deep.jsonl:1: not valid JSON (nested deeper",
    ),
    (
        "build-sft-deeply-nested-captions",
        lambda p, o: (
            *SFT_DAP(p),
            "--captions",
            p.deep_lines,
            "--out",
            o / "s",
        ),
        "deep.jsonl:1: not valid JSON (nested deeper",
    ),  # fmt: skip
    (
        "score-duplicate",
        lambda p, o: ("score", p.preds_dup, *D(p.world), "--split", "val_unseen"),
        "preds_dup.json:10: field 'instr_id': duplicate instr_id",
    ),
    (
        "score-integer-instr-id",  # RxR's 1 was read as "1" and scored
        lambda p, o: ("score", p.preds_int_id, *D(p.world), "--dataset", "rxr", "--split", "val_unseen"),
        "preds_int_id.json:2: field 'instr_id' must be a string, got integer",
    ),
    (
        "rollout-openai-trickling-server",  # headers at once, then a byte a second: a socket timeout never fires
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            p.trickle,
            "--server-timeout",
            "2",
            "--out",
            o / "p.json",
        ),
        "/v1/models: no answer for 2 s (no complete answer in time; --server-timeout 2 s)",
    ),
    (
        "score-numbers-as-strings",
        lambda p, o: ("score", p.preds_strnum, *D(p.world), "--split", "val_unseen"),
        "preds_strnum.json:1: field 'trajectory[0]' heading and elevation must be numbers, got strings",
    ),
    ("check-unknown-split", lambda p, o: ("data", "check", *D(p.world), "--split", "val_nope"), "val_nope"),
    ("synthetic-out-is-file", lambda p, o: ("data", "synthetic", "--out", p.a_file), "is a file"),
    ("synthetic-scans-1", lambda p, o: ("data", "synthetic", "--out", o / "w", "--scans", "1"), "--scans"),
    (
        "make-r4r-onto-r2r",
        lambda p, o: ("data", "make-r4r", *D(p.world), "--split", "train", "--out", p.train_split),
        "R2R_train.json",
    ),
    (
        "make-r4r-unknown-split",
        lambda p, o: ("data", "make-r4r", *D(p.world), "--split", "nope", "--out", o / "r.json"),
        "nope",
    ),
    (
        "make-r4r-out-dir",
        lambda p, o: ("data", "make-r4r", *D(p.world), "--split", "train", "--out", p.a_dir),
        "is a directory",
    ),
    (
        "import-captions-no-source",
        lambda p, o: ("data", "import-captions", "--format", "jsonl", "--out", o / "c.jsonl"),
        "--source",
    ),
    (
        "import-captions-onto-source",
        lambda p, o: ("data", "import-captions", "--format", "jsonl", "--source", p.captions, "--out", p.captions),
        "captions.jsonl",
    ),
    (
        "import-captions-bad-format",
        lambda p, o: ("data", "import-captions", "--format", "blip", "--out", o / "c.jsonl"),
        "'blip' is not one of",
    ),
    (
        "oracle-out-under-file",
        lambda p, o: ("data", "oracle", *D(p.world), "--split", "val_unseen", "--out", p.a_file / "x.json"),
        "is a file, not a folder",
    ),
    (
        "oracle-bad-dataset",
        lambda p, o: ("data", "oracle", "--dataset", "r3r", "--split", "x", "--out", o / "x.json"),
        "'r3r'",
    ),
    (
        "oracle-onto-split",
        lambda p, o: ("data", "oracle", *D(p.world), "--split", "val_unseen", "--out", p.split),
        "R2R_val_unseen.json",
    ),
    (
        "random-walk-steps-0",
        lambda p, o: (
            "data",
            "random-walk",
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r.json",
            "--steps",
            "0",
        ),
        "--steps",
    ),
    (
        "random-walk-steps-huge",
        lambda p, o: (
            "data",
            "random-walk",
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r.json",
            "--steps",
            "1000000000000",
        ),
        "--steps",
    ),
    (
        "synthetic-train-paths-huge",
        lambda p, o: ("data", "synthetic", "--out", o / "w", "--train-paths", "100000000"),
        "--train-paths",
    ),
    (
        "synthetic-val-paths-huge",
        lambda p, o: ("data", "synthetic", "--out", o / "w", "--val-paths", "100000000"),
        "--val-paths",
    ),
    ("synthetic-scans-huge", lambda p, o: ("data", "synthetic", "--out", o / "w", "--scans", "100000000"), "--scans"),
    (
        "random-walk-onto-connectivity",
        lambda p, o: ("data", "random-walk", *D(p.world), "--split", "val_unseen", "--out", p.conn),
        "_connectivity.json",
    ),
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
    # build-sft
    (
        "build-sft-onto-labels",
        lambda p, o: ("build-sft", *D(p.world), "--split", "val_unseen", "--labels", p.labels, "--out", p.labels),
        "labels.jsonl",
    ),
    (
        "build-sft-onto-extra",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--tasks",
            "dap",
            "--extra-episodes",
            p.train_split,
            "--out",
            p.train_split,
        ),
        "R2R_train.json",
    ),
    (
        "build-sft-onto-captions",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--captions", p.captions, "--out", p.captions),
        "captions.jsonl",
    ),
    ("build-sft-no-labels", lambda p, o: ("build-sft", *D(p.world), "--out", o / "s.jsonl"), "--labels"),
    (
        "build-sft-n-scans-alone",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--n-scans", "2", "--out", o / "s.jsonl"),
        "--n-scans needs --n-paths",
    ),
    (
        "build-sft-bad-label-step",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--split",
            "val_unseen",
            "--labels",
            p.bad_labels,
            "--out",
            o / "s.jsonl",
        ),
        "bad_labels.jsonl:1: field 'step'",
    ),
    (
        "build-sft-extra-is-dir",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--extra-episodes", p.a_dir, "--out", o / "s.jsonl"),
        "a_dir",
    ),
    ("build-sft-template", lambda p, o: ("build-sft", "--template", "llama", "--out", o / "s.jsonl"), "'llama'"),
    (
        "build-sft-captions-missing",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--tasks",
            "dap",
            "--captions",
            p.root / "nocaps.jsonl",
            "--out",
            o / "s.jsonl",
        ),
        "nocaps.jsonl",
    ),
    (
        "build-sft-unknown-scan",
        lambda p, o: ("build-sft", *D(p.w_scan), "--split", "val_unseen", "--tasks", "dap", "--out", o / "s.jsonl"),
        "noSuchScan",
    ),
    # init-model
    (
        "init-model-no-sft",
        lambda p, o: ("init-model", "--sft", p.root / "nosft.jsonl", "--out", o / "m"),
        "nosft.jsonl",
    ),
    ("init-model-size", lambda p, o: ("init-model", "--sft", p.sft, "--out", o / "m", "--size", "huge"), "'huge'"),
    ("init-model-onto-sft", lambda p, o: ("init-model", "--sft", p.sft, "--out", p.sft), "is a file"),
    # finetune
    (
        "finetune-not-a-model",
        lambda p, o: ("finetune", "--model", p.not_model, "--train", p.sft, "--out", o / "r"),
        "not a model folder",
    ),
    (
        "finetune-model-missing",
        lambda p, o: ("finetune", "--model", p.root / "nomodel", "--train", p.sft, "--out", o / "r"),
        "nomodel",
    ),
    (
        "finetune-max-steps-0",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--max-steps", "0"),
        "--max-steps",
    ),
    (
        "finetune-lr-nan",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--lr", "nan"),
        "--lr",
    ),
    (
        "finetune-lr-inf",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--lr", "inf"),
        "--lr",
    ),
    (
        "finetune-micro-0",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--micro-batch", "0"),
        "--micro-batch",
    ),
    (
        "finetune-global-0",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--global-batch", "0"),
        "--global-batch",
    ),
    (
        "finetune-warmup-2",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--warmup-frac", "2"),
        "--warmup-frac",
    ),
    (
        "finetune-method",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--method", "bais"),
        "'bais' is not one of 'bias', 'adapter', 'lora', 'full'",
    ),
    (
        "finetune-precision",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", o / "r", "--precision", "fp8"),
        "'fp8'",
    ),
    (
        "finetune-train-and-hf",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--hf-dataset", "x/y", "--out", o / "r"),
        "exactly one",
    ),
    ("finetune-no-train", lambda p, o: ("finetune", "--model", p.model, "--out", o / "r"), "--train FILE"),
    (
        "finetune-train-is-dir",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.a_dir, "--out", o / "r"),
        "a_dir",
    ),
    (
        "finetune-eval-bad-line",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--eval", p.bad_sft, "--out", o / "r"),
        "bad_sft.jsonl:2: field 'completion'",
    ),
    (
        "finetune-train-bad-line",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.bad_sft, "--out", o / "r"),
        "bad_sft.jsonl:2: field 'completion'",
    ),
    (
        "finetune-eval-empty",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--eval", p.empty, "--out", o / "r"),
        "empty.jsonl: no records",
    ),
    (
        "finetune-out-is-model",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", p.model),
        "input",
    ),
    (
        "finetune-out-is-file",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft, "--out", p.a_file),
        "a_file.txt: is a file, expected a folder",
    ),
    # rollout
    (
        "rollout-onto-split",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.model, "--out", p.split),
        "R2R_val_unseen.json",
    ),
    (
        "rollout-reasoning-is-out",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--reasoning",
            o / "p.json",
        ),
        "same file",
    ),
    (
        "rollout-reasoning-onto-captions",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--captions",
            p.captions,
            "--out",
            o / "p.json",
            "--reasoning",
            p.captions,
        ),
        "captions.jsonl",
    ),
    (
        "rollout-openai-no-url",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--backend", "openai", "--out", o / "p.json"),
        "--base-url",
    ),
    (
        "rollout-server-refuses-the-request",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            p.server,
            "--server",
            "vllm",
            "--out",
            o / "p.json",
        ),
        "HTTP 500: top_k must be >= 0, got -1",
    ),
    (
        "rollout-closed-port",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            "http://127.0.0.1:9/v1",
            "--out",
            o / "p.json",
        ),
        "http://127.0.0.1:9/v1/models: nothing answers there",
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
        "rollout-not-a-model",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.not_model, "--out", o / "p.json"),
        "not a model folder",
    ),
    (
        "rollout-shard",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--shard",
            "3/2",
        ),
        "--shard",
    ),
    (
        "rollout-max-moves-0",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--max-moves",
            "0",
        ),
        "--max-moves",
    ),
    (
        "rollout-adapter-is-file",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--adapter",
            p.a_file,
            "--out",
            o / "p.json",
        ),
        "a_file.txt",
    ),
    (
        "rollout-other-prompts",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--adapter",
            p.run,
            "--out",
            o / "p.json",
        ),
        "--style mapgpt in training",
    ),
    # a separate verifier (--verifier-model/--verifier-adapter): checked before either model loads
    (
        "rollout-verifier-without-verify",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--verifier-model",
            p.model,
            "--out",
            o / "p.json",
        ),
        "--verifier-model/--verifier-adapter (the backend TFV and MEV ask) needs --select verify",
    ),
    ("rollout-verifier-missing", lambda p, o: (*VERIFY(p, o), "--verifier-model", p.root / "none"), "--verifier-model"),
    (
        "rollout-verifier-adapter-missing",
        lambda p, o: (*VERIFY(p, o), "--verifier-adapter", p.root / "none"),
        "--verifier-adapter",
    ),
    ("rollout-verifier-is-file", lambda p, o: (*VERIFY(p, o), "--verifier-model", p.a_file), "a_file.txt: is a file"),
    (
        "rollout-verifier-learnt-no-verifying",  # tiny_run learnt dap only
        lambda p, o: (*VERIFY(p, o), "--verifier-adapter", p.tiny_run),
        "field 'prompt.tasks': the verifier was trained on dap, neither tfv nor mev",
    ),
    (
        "rollout-verifier-other-base",
        lambda p, o: (*VERIFY(p, o), "--verifier-model", p.tiny_other, "--verifier-adapter", p.tiny_run),
        "but --verifier-model",
    ),
    (
        "rollout-verifier-cut-weights",
        lambda p, o: (*VERIFY(p, o), "--verifier-model", p.cut_weights),
        "--verifier-model",
    ),
    ("rollout-verifier-vlm", lambda p, o: (*VERIFY(p, o), "--verifier-model", p.vlm), "a vision-language model"),
    (
        "rollout-verifier-adapter-on-a-server",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--backend",
            "openai",
            "--base-url",
            "http://127.0.0.1:9/v1",
            *("--temperature", "1", "--samples", "2", "--select", "verify"),
            *("--verifier-adapter", p.tiny_run, "--out", o / "p.json"),
        ),
        "--verifier-adapter needs --backend hf",
    ),
    (
        "rollout-unknown-scan",
        lambda p, o: ("rollout", *D(p.w_scan), "--split", "val_unseen", "--model", p.model, "--out", o / "p.json"),
        "noSuchScan",
    ),
    (
        "rollout-batch-0",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--batch-size",
            "0",
        ),
        "--batch-size",
    ),
    (
        "rollout-adapter-unfinished",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--adapter",
            p.unfinished_run,
            "--out",
            o / "p.json",
        ),
        "unfinished_run: an unfinished `navcot finetune` run (no ",
    ),
    (
        "rollout-adapter-unfinished-sub",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--adapter",
            p.unfinished_run / "adapter",
            "--out",
            o / "p.json",
        ),
        "run_card.json: training stopped",
    ),
    (
        "rollout-adapter-bad-card",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--adapter",
            p.badcard_run,
            "--out",
            o / "p.json",
        ),
        "badcard_run/run_card.json:1: not valid JSON",
    ),
    (
        "rollout-adapter-other-base",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_other,
            "--adapter",
            p.tiny_run,
            "--out",
            o / "p.json",
        ),
        "tiny_run/run_card.json: field 'base_model'",
    ),
    (
        "rollout-lora-other-base",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_wide,
            "--adapter",
            p.lora_run,
            "--out",
            o / "p.json",
        ),
        "lora_run/run_card.json: field 'base_model'",
    ),
    (
        "rollout-lone-lora-other-shape",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_wide,
            "--adapter",
            p.lone_lora,
            "--out",
            o / "p.json",
        ),
        "lone_lora/adapter_model.safetensors: tensor 'base_model.model.model.layers.0.self_attn.",
    ),
    (
        "rollout-lone-bias-other-shape",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_wide,
            "--adapter",
            p.lone_bias,
            "--out",
            o / "p.json",
        ),
        "but --model ",
    ),
    (
        "rollout-cut-weights",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.cut_weights, "--out", o / "p.json"),
        "cut_weights: model.safetensors: cut short",
    ),
    (
        "rollout-garbage-weights",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.garbage_weights,
            "--out",
            o / "p.json",
        ),
        "garbage_weights: model.safetensors: not a safetensors file",
    ),
    (
        "rollout-config-only",
        lambda p, o: ("rollout", *D(p.world), "--split", "val_unseen", "--model", p.config_only, "--out", o / "p.json"),
        "config_only: holds no weights",
    ),
    (
        "rollout-no-tokenizer",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.no_tokenizer,
            "--out",
            o / "p.json",
        ),
        "no_tokenizer: holds no tokenizer",
    ),
    (
        "rollout-threads-huge",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.model,
            "--out",
            o / "p.json",
            "--threads",
            "100000",
        ),
        "--threads 100000: ",
    ),
    (
        "finetune-cut-weights",
        lambda p, o: ("finetune", "--model", p.cut_weights, "--train", p.sft, "--out", o / "r"),
        "cut_weights: model.safetensors: cut short",
    ),
    (
        "finetune-config-only",
        lambda p, o: ("finetune", "--model", p.config_only, "--train", p.sft, "--out", o / "r"),
        "config_only: holds no weights",
    ),
    (
        "finetune-no-tokenizer",
        lambda p, o: ("finetune", "--model", p.no_tokenizer, "--train", p.sft, "--out", o / "r"),
        "no_tokenizer: holds no tokenizer",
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
    # export
    ("export-unfinished", lambda p, o: ("export", p.unfinished_run, "--out", o / "e"), "unfinished"),
    (
        "export-into-earlier-export",
        lambda p, o: ("export", p.tiny_run, "--out", p.earlier_export),
        "earlier_export: holds an earlier navcot output; pass --overwrite to replace it",
    ),
    ("export-bad-card", lambda p, o: ("export", p.badcard_run, "--out", o / "e"), "run_card.json:1"),
    (
        "export-other-base",
        lambda p, o: ("export", p.tiny_run, "--base-model", p.tiny_other, "--out", o / "e"),
        "field 'base_model'",
    ),
    (
        "finetune-init-from-unfinished",
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--init-from",
            p.unfinished_run,
            "--out",
            o / "r",
        ),
        "unfinished",
    ),
    (
        "finetune-init-from-other-base",
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_other,
            "--train",
            p.sft,
            "--init-from",
            p.tiny_run,
            "--out",
            o / "r",
        ),
        "field 'base_model'",
    ),
    (
        "rollout-memory-negative",
        lambda p, o: ("rollout", "--model", p.model, "--dry-run", "--memory-gb", "-5"),
        "--memory-gb",
    ),
    (
        "rollout-memory-nan",
        lambda p, o: ("rollout", "--model", p.model, "--dry-run", "--memory-gb", "nan"),
        "--memory-gb",
    ),
    # merge-rollouts
    ("merge-missing-part", lambda p, o: ("merge-rollouts", p.root / "shard0.json", "--out", o / "m.json"), "shard0"),
    ("merge-onto-part", lambda p, o: ("merge-rollouts", p.preds, "--out", p.preds), "preds.json"),
    # score
    (
        "score-missing",
        lambda p, o: ("score", p.root / "nopreds.json", *D(p.world), "--split", "val_unseen"),
        "nopreds.json",
    ),
    ("score-dir", lambda p, o: ("score", p.a_dir, *D(p.world), "--split", "val_unseen"), "a_dir"),
    ("score-gzip-json", lambda p, o: ("score", p.gz_json, *D(p.world), "--split", "val_unseen"), "preds_gz.json"),
    (
        "score-bom-list",
        lambda p, o: ("score", p.preds_bom, *D(p.world), "--split", "val_unseen"),
        "preds_bom.json:1: field 'trajectory' is empty",
    ),
    (
        "score-bad-line",
        lambda p, o: ("score", p.preds_badline, *D(p.world), "--split", "val_unseen"),
        "preds_badline.jsonl:2",
    ),
    (
        "score-per-episode-onto-preds",
        lambda p, o: ("score", p.preds, *D(p.world), "--split", "val_unseen", "--per-episode", p.preds),
        "preds.json",
    ),
    (
        "score-heading-nan",
        lambda p, o: ("score", p.preds_heading_nan, *D(p.world), "--split", "val_unseen"),
        "preds_heading_nan.json:1: field 'trajectory[0][1]' must be a finite number, got NaN",
    ),
    (
        "score-elevation-infinity",
        lambda p, o: ("score", p.preds_heading_inf, *D(p.world), "--split", "val_unseen"),
        "preds_heading_inf.json:1: field 'trajectory[0][2]' must be a finite number, got Infinity",
    ),
    (
        "score-heading-word",
        lambda p, o: ("score", p.preds_heading_north, *D(p.world), "--split", "val_unseen"),
        "preds_heading_north.json:1: field 'trajectory[0][1]' must be a number, got string",
    ),
    (
        "score-heading-word-quoted",
        lambda p, o: ("score", p.preds_heading_north_quoted, *D(p.world), "--split", "val_unseen"),
        "field 'trajectory[0]' heading and elevation must be numbers (radians), got 'north', '0'",
    ),
    (
        "score-symlink-loop",
        lambda p, o: ("score", p.loop, *D(p.world), "--split", "val_unseen"),
        "loop_a: a symbolic link loop",
    ),
    (
        "oracle-out-symlink-loop",
        lambda p, o: ("data", "oracle", *D(p.world), "--split", "val_unseen", "--out", p.loop),
        "loop_a: a symbolic link loop (it leads back to itself); give another path",
    ),
    ("score-unknown-split", lambda p, o: ("score", p.preds, *D(p.world), "--split", "val_nope"), "val_nope"),
    # issue 20, the second sweep: these ended 0 with a wrong result, or in a traceback
    (
        "score-partial-empty-list",
        lambda p, o: ("score", p.empty_list, *D(p.world), "--split", "val_unseen", "--partial"),
        "empty_list.json: holds no predictions",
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
        "build-sft-labels-conflict",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--split",
            "val_unseen",
            "--labels",
            p.labels_conflict,
            "--out",
            o / "s.jsonl",
        ),
        "step 0 (first at line 1)",
    ),
    (
        "build-sft-label-past-end",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--split",
            "val_unseen",
            "--labels",
            p.labels_past_end,
            "--out",
            o / "s.jsonl",
        ),
        "whose path has steps 0 to",
    ),
    (
        "build-sft-tokenizer-not-one",
        lambda p, o: ("build-sft", *D(p.world), "--tasks", "dap", "--tokenizer", p.a_dir, "--out", o / "s.jsonl"),
        "--tokenizer",
    ),
    (
        "build-sft-tokenizer-missing",
        lambda p, o: (
            "build-sft",
            *D(p.world),
            "--tasks",
            "dap",
            "--tokenizer",
            p.root / "no_tok",
            "--out",
            o / "s.jsonl",
        ),
        "no_tok: not found",
    ),
    (
        "finetune-micro-above-global",
        lambda p, o: (
            "finetune",
            "--model",
            p.model,
            "--train",
            p.sft,
            "--out",
            o / "r",
            "--global-batch",
            "2",
            "--micro-batch",
            "4",
        ),
        "--micro-batch 4 is larger than --global-batch 2",
    ),
    (
        "finetune-dry-run-micro-above-global",
        lambda p, o: ("finetune", "--model", p.model, "--dry-run", "--global-batch", "2", "--micro-batch", "4"),
        "--micro-batch 4 is larger than --global-batch 2",
    ),
    (
        "finetune-resume-torn-checkpoint",
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--out",
            p.torn_run,
            "--resume",
            "--max-steps",
            "2",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
        ),
        "step-1/state.pt: not a whole checkpoint",
    ),
    (
        "finetune-resume-finished-no-checkpoint",  # it trained from step 0 and replaced the run
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--out",
            p.tiny_run,
            "--resume",
            "--max-steps",
            "2",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
        ),
        "whose checkpoints are gone); pass --overwrite to train it anew",
    ),
    (
        "finetune-resume-unfinished-no-checkpoint",  # it trained from step 0 and replaced the run
        lambda p, o: (
            "finetune",
            "--model",
            p.tiny_base,
            "--train",
            p.sft,
            "--out",
            p.unfinished_run,
            "--resume",
            "--max-steps",
            "2",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
        ),
        "unfinished_run: no checkpoint to continue from (no ",
    ),
    (
        "caption-empty-images",
        lambda p, o: ("caption", "--images", p.a_dir, "--model", p.model, "--out", o / "c.jsonl"),
        "a_dir: no views to caption (no scan folders in it",
    ),
    (
        "import-captions-unknown-scan",
        lambda p, o: (
            "data",
            "import-captions",
            "--format",
            "jsonl",
            "--source",
            p.captions_unknown_scan,
            *D(p.world),
            "--out",
            o / "c.jsonl",
        ),
        "scans have no connectivity file",
    ),
    (
        "import-captions-unknown-viewpoint",
        lambda p, o: (
            "data",
            "import-captions",
            "--format",
            "jsonl",
            "--source",
            p.captions_unknown_vp,
            *D(p.world),
            "--out",
            o / "c.jsonl",
        ),
        "is not in scan",
    ),
    (
        "import-captions-empty-source",
        lambda p, o: ("data", "import-captions", "--format", "jsonl", "--source", p.empty, "--out", o / "c.jsonl"),
        "no captions in it",
    ),
    (
        "report-reasoning-cut-short",
        lambda p, o: (
            "report",
            p.preds_last,
            "--reasoning",
            p.steps_cut,
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r",
        ),
        "a reasoning file cut short",
    ),  # fmt: skip
    (
        "report-reasoning-of-another-rollout",
        lambda p, o: (
            "report",
            p.preds_first,
            "--reasoning",
            p.steps_last,
            *D(p.world),
            "--split",
            "val_unseen",
            "--out",
            o / "r",
        ),
        "predictions and reasoning of two rollouts?",
    ),
    (
        "rollout-max-new-tokens-huge",
        lambda p, o: (
            "rollout",
            *D(p.world),
            "--split",
            "val_unseen",
            "--model",
            p.tiny_base,
            "--max-new-tokens",
            "10000000",
            "--out",
            o / "p.json",
        ),
        "--max-new-tokens 10000000: the model's context holds",
    ),
    # report
    (
        "report-no-reasoning",
        lambda p, o: ("report", p.preds, "--reasoning", p.root / "noreason.jsonl", *D(p.world), "--out", o / "r"),
        "noreason.jsonl",
    ),
    (
        "report-out-is-file",
        lambda p, o: ("report", p.preds, "--reasoning", p.labels, *D(p.world), "--out", p.a_file),
        "is a file",
    ),
    (
        "report-sample-0",
        lambda p, o: ("report", p.preds, "--reasoning", p.labels, "--out", o / "r", "--sample", "0"),
        "--sample",
    ),
    *[  # what an option shows: images from a folder of views (--observations images), a VLM's training
        (f"{cmd}-{name}", lambda p, o, c=cmd, f=flags: VISUAL[c](p, o) + f(p), needle)
        for cmd in ("build-sft", "finetune", "rollout")
        for name, flags, needle in (
            ("view-missing", lambda p: ("--views", p.views_missing), "view image missing"),
            ("views-flat", lambda p: ("--views", p.views_flat), "not in viewpoint folders"),
            ("views-unscanned", lambda p: ("--views", p.views_unscanned), "not a folder of views laid out by scan"),
            ("view-bomb", lambda p: ("--views", p.views_bomb), "more pixels than navcot decodes"),
            ("view-truncated", lambda p: ("--views", p.views_truncated), "not a readable image"),
            ("view-not-an-image", lambda p: ("--views", p.views_text), "not a readable image"),
        )
    ],
    (
        "finetune-images-text-model",
        lambda p, o: ("finetune", "--model", p.model, "--train", p.sft_images, "--out", o / "r"),
        "is text-only",
    ),
    (
        "finetune-vlm-adapter-method",
        lambda p, o: VISUAL["finetune"](p, o) + ("--method", "adapter"),
        "--method adapter is not offered for a vision-language model",
    ),
    (
        "finetune-out-onto-views",
        lambda p, o: ("finetune", "--model", p.vlm, "--train", p.sft_images, "--views", p.views, "--out", p.views),
        "is an input of this command",
    ),
    (
        "finetune-vlm-init-from",
        lambda p, o: VISUAL["finetune"](p, o) + ("--init-from", "org/a-hub-run"),
        "--init-from is not offered for a vision-language model",
    ),
    (
        "rollout-images-text-model",
        lambda p, o: (*VISUAL["rollout"](p, o)[:-2], "--model", p.model),
        "needs a vision-language model",
    ),
    (
        "rollout-image-run-on-captions",
        lambda p, o: (*VISUAL["rollout"](p, o), "--adapter", p.vlm_run, "--observations", "captions"),
        "--observations images in training, captions here",
    ),
    (  # a server takes images on chat only: refused before /v1/models is asked (nothing listens there)
        "rollout-images-server-completions",
        lambda p, o: (*VISUAL["rollout"](p, o)[:-2], "--backend", "openai", "--base-url", "http://127.0.0.1:9/v1"),
        "--observations images|both needs --api chat",
    ),
    (
        "rollout-max-request-mb-local",
        lambda p, o: (*VISUAL["rollout"](p, o), "--max-request-mb", "5"),
        "--max-request-mb needs --backend openai",
    ),
    (
        "rollout-image-run-other-size",
        lambda p, o: (*VISUAL["rollout"](p, o), "--adapter", p.vlm_run, "--image-size", "64"),
        "--image-size 32 in training, 64 here",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line_and_touches_nothing(navcot, inputs, tmp_path, monkeypatch, case):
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


def test_at_least_fifty_kinds_over_every_subcommand():
    import typer.main

    from navcot_cli.cli import app, load_commands

    assert len(CASES) >= 50
    load_commands()  # typer builds the group from the commands registered so far
    root = typer.main.get_command(app)
    commands = {n for n, c in root.commands.items() if not hasattr(c, "commands")} - {"label-imagination"}
    commands |= {f"data {n}" for n in root.commands["data"].commands}
    tried = set()
    for _, argv, _ in CASES:
        args = argv(_Any(), Path("o"))
        tried.add(" ".join(args[:2]) if args[0] == "data" else args[0])
    known = {
        "score",
        "data check",
        "data synthetic",
        "data make-r4r",
        "data import-captions",
        "data oracle",
        "data random-walk",
        "caption",
        "extract-landmarks",
        "label",
        "build-sft",
        "init-model",
        "finetune",
        "rollout",
        "merge-rollouts",
        "report",
    }
    assert known <= tried, sorted(known - tried)
    assert not (commands & known) - tried


class _Any:
    """Stands in for the inputs namespace when only the command names are wanted."""

    def __getattr__(self, name):
        return Path(name)


def test_debug_shows_the_traceback(inputs, tmp_path, monkeypatch, capsys):
    import sys

    from navcot_cli.cli import main
    from navcot_cli.errors import NavcotError

    monkeypatch.setenv("NAVCOT_DEBUG", "1")
    monkeypatch.setattr(
        sys,
        "argv",
        ["navcot", "score", str(tmp_path / "none.json"), "--split", "val_unseen", "--data-dir", str(inputs.world)],
    )
    with pytest.raises(NavcotError):
        main()


def test_an_unwritable_place_is_one_line(navcot, inputs, tmp_path):
    """An OSError that no check foresaw is still one line naming the path: a folder that cannot be
    made (under /proc) and, when not root, a folder without write permission."""
    import os

    targets = [Path("/proc") / f"navcot-{os.getpid()}" / "x.json"] if Path("/proc/self").is_dir() else []
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    if not os.access(ro, os.W_OK):  # root may write anywhere
        targets.append(ro / "x.json")
    try:
        for target in targets:
            r = navcot("data", "oracle", "--data-dir", inputs.world, "--split", "val_unseen", "--out", target)
            lines = r.err.strip().splitlines()
            assert r.code == 1 and len(lines) == 1 and "Traceback" not in r.err, r.err
            assert lines[0].startswith("Error: ") and str(target.parent) in lines[0], lines[0]
            assert not target.exists()
    finally:
        ro.chmod(0o700)
    assert list(ro.iterdir()) == []


def test_an_adapter_is_refused_on_its_base_re_initialised_in_place(navcot, inputs, tmp_path):
    """The run card records the base by content: the same folder holding other weights (init-model
    --overwrite, another seed) is another base, for rollout and export alike; the true base passes."""
    from navcot_cli.models.tiny import make_tiny_llama
    from navcot_cli.models.trained_runs import check_trained_runs, read_trained_run
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    base, run = tmp_path / "base", tmp_path / "run"
    shutil.copytree(inputs.tiny_base, base)
    finetune(
        FinetuneConfig(
            model=str(base), out=str(run), train=str(inputs.sft), max_steps=1, global_batch=2, micro_batch=2, quiet=True
        )
    )
    card = json.loads((run / "run_card.json").read_text())
    assert card["base_model"]["path"] == str(base.resolve()) and card["base_model"]["sha256"].startswith("sha256:")
    check_trained_runs(base, run)  # its own base passes
    assert read_trained_run(run).base_hash == card["base_model"]["sha256"]
    texts = [r["prompt"] + r["completion"] for r in map(json.loads, inputs.sft.read_text().splitlines())]
    make_tiny_llama(
        base,
        texts,
        vocab_size=300,
        hidden_size=32,
        num_layers=2,
        num_heads=2,
        intermediate_size=64,
        seed=1,
        overwrite=True,
    )  # re-initialised in place: same path, same shape
    for argv in (
        (
            "rollout",
            "--data-dir",
            inputs.world,
            "--split",
            "val_unseen",
            "--model",
            base,
            "--adapter",
            run,
            "--out",
            tmp_path / "p.json",
        ),
        ("export", run, "--out", tmp_path / "e"),
    ):
        r = navcot(*argv)
        lines = r.err.strip().splitlines()
        assert r.code == 1 and len(lines) == 1 and "Traceback" not in r.err, r.err
        assert "run_card.json: field 'base_model'" in lines[0] and str(base) in lines[0], lines[0]
    assert not (tmp_path / "p.json").exists() and not (tmp_path / "e").exists()


@pytest.mark.parametrize("name", ["preds_dup", "preds_strnum", "preds_badline", "preds_int_id"])
def test_data_validate_and_score_apply_one_set_of_rules(navcot, inputs, name):
    """What `score` refuses, `data validate` reports as a bad line, in the same words."""
    f = getattr(inputs, name)
    s = navcot("score", f, "--data-dir", inputs.world, "--split", "val_unseen")
    v = navcot("data", "validate", f, "--format", "predictions")
    assert s.code == 1 and v.code == 1, (s.err, v.out, v.err)
    assert s.err.strip().removeprefix("Error: ") in v.out.splitlines(), (s.err, v.out)
    assert v.err.strip().endswith("1 bad (predictions)"), v.err


def test_rxr_predictions_with_string_ids_still_score(navcot, inputs):
    """RxR's integer instruction_id is turned into a string when its split is read, so navcot's own RxR
    predictions ("0", "1", ...) score; only a JSON number in the predictions file is refused."""
    r = navcot("score", inputs.preds_rxr, *D(inputs.world), "--dataset", "rxr", "--split", "val_unseen", "--json")
    assert r.code == 0, r.err
    assert json.loads(r.out)["sr"] == 100.0, r.out


def test_a_trickling_server_ends_at_the_deadline(navcot, inputs, tmp_path):
    """A server that sends its headers, then a byte a second: the rollout ends at --server-timeout, not when
    (or if) the answer completes."""
    import time

    t0 = time.monotonic()
    r = navcot(
        "rollout",
        *D(inputs.world),
        "--split",
        "val_unseen",
        "--backend",
        "openai",
        "--base-url",
        inputs.trickle,
        "--server-timeout",
        "2",
        "--out",
        tmp_path / "p.json",
    )
    took = time.monotonic() - t0
    assert r.code == 1 and r.err.strip().startswith(f"Error: {inputs.trickle}/models: no answer for 2 s"), r.err
    assert took < 6, f"{took:.1f} s"


def test_a_lone_adapter_fits_its_own_base(inputs):
    """The shape check of an adapter kept without its run card refuses nothing that fits."""
    from navcot_cli.models.trained_runs import check_trained_runs

    assert check_trained_runs(inputs.tiny_base, inputs.lone_lora) == []
    assert check_trained_runs(inputs.tiny_base, inputs.lone_bias) == []


def test_silent_wrong_runs_say_so(navcot, inputs, tmp_path):
    """Issue 20: a full finetune given as --adapter runs its own weights (--model unused): said before
    anything loads; a rollout whose answers mostly fail to parse (a base model without its adapter)
    ends 0 with a warning line; --quiet hides transformers' "Loading weights" bar too."""
    from navcot_cli.models.peft_methods import MethodConfig
    from navcot_cli.training.finetune import FinetuneConfig, finetune

    full = tmp_path / "full_run"
    finetune(
        FinetuneConfig(
            model=str(inputs.tiny_base),
            out=str(full),
            train=str(inputs.sft),
            max_steps=1,
            global_batch=2,
            micro_batch=2,
            quiet=True,
            method=MethodConfig(method="full"),
        )
    )
    r = navcot(
        "rollout",
        "--data-dir",
        inputs.world,
        "--split",
        "val_unseen",
        "--model",
        inputs.tiny_wide,
        "--adapter",
        full,
        "--out",
        tmp_path / "p.json",
        "--limit",
        "1",
        "--max-moves",
        "2",
        "--quiet",
    )
    lines = r.err.strip().splitlines()
    assert r.code == 0, r.err
    assert lines[0] == (
        f"Warning: --adapter {full} is a full finetune ({full / 'model'} holds every weight): the model "
        f"that runs is {full / 'model'}; --model {inputs.tiny_wide} is not used"
    ), lines[0]
    assert "Loading weights" not in r.err and "it/s" not in r.err, r.err
    r = navcot(
        "rollout",
        "--data-dir",
        inputs.world,
        "--split",
        "val_unseen",
        "--model",
        inputs.tiny_base,
        "--out",
        tmp_path / "q.json",
        "--limit",
        "1",
        "--max-moves",
        "2",
        "--quiet",
        "--json",
    )
    summary = json.loads(r.out)
    asked = sum(n for k, n in summary["parse_status"].items() if k != "not_asked")
    warn = [x for x in r.err.splitlines() if x.startswith("Warning: ")]
    assert r.code == 0 and asked and len(warn) == 1, r.err
    assert f"{asked} of {asked} model answers (100%) did not parse" in warn[0] and "--adapter" in warn[0], warn


def test_a_pipe_path_is_read_once(navcot, inputs):
    """Issue 24: `navcot score <(cat preds.json)` was refused as "not a file"; a pipe is read once."""
    import subprocess

    cmd = (
        f'{sys.executable} -m navcot_cli score <(cat "{inputs.preds}") --data-dir "{inputs.world}" '
        "--split val_unseen --json"
    )
    r = subprocess.run(
        ["bash", "-c", cmd],
        capture_output=True,
        text=True,
        check=False,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")},
    )
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["episodes"] == len(json.loads(inputs.preds.read_text()))


@pytest.mark.parametrize("method,limit", [("full", 100_000), ("bias", 20_000), ("bias", 2_000)])
def test_a_full_disk_under_finetune_is_one_line(inputs, tmp_path, method, limit):
    """Issue 20: a full disk while finetune saves (the weights: safetensors' own I/O error; the tokenizer:
    the tokenizers library's) was a traceback. A file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored) makes
    every write past `limit` bytes fail as a full disk does, without a mount."""
    import resource
    import signal
    import subprocess

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    before = _snapshot(inputs.tiny_base)
    out = tmp_path / "run"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "navcot_cli",
            "finetune",
            "--model",
            str(inputs.tiny_base),
            "--train",
            str(inputs.sft),
            "--out",
            str(out),
            "--method",
            method,
            "--max-steps",
            "1",
            "--global-batch",
            "2",
            "--micro-batch",
            "2",
            "--save-every",
            "1",
            "--quiet",
        ],
        preexec_fn=limited,
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")},
    )
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and "Traceback" not in r.stderr and len(lines) == 1, r.stderr[-3000:]
    assert lines[0].startswith(f"Error: {out}/") and "the disk is full or a size limit was reached" in lines[0], lines
    assert not (out / "run_card.json").exists()
    assert _snapshot(inputs.tiny_base) == before


@pytest.mark.parametrize("command", ["init-model", "export"])
def test_a_full_disk_under_init_model_and_export_is_one_error_line(inputs, tmp_path, command):
    """Issue 20: a full disk while init-model or export saved the weights was safetensors' traceback; the
    file-size limit of the finetune case above stands in for it. (transformers' own save bars may precede it.)"""
    import resource
    import signal
    import subprocess

    def limited():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    out = tmp_path / "out"
    argv = {
        "init-model": ["init-model", "--sft", str(inputs.sft), "--out", str(out), "--size", "tiny"],
        "export": ["export", str(inputs.tiny_run), "--out", str(out)],
    }[command]
    before = _snapshot(inputs.root)
    r = subprocess.run(
        [sys.executable, "-m", "navcot_cli", *argv],
        preexec_fn=limited,
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")},
    )
    errors = [x for x in r.stderr.splitlines() if x.startswith("Error: ")]
    assert r.returncode == 1 and "Traceback" not in r.stderr and len(errors) == 1, r.stderr[-3000:]
    assert errors[0].startswith(f"Error: {out}") and "the disk is full or a size limit was reached" in errors[0]
    assert not out.exists() and _snapshot(inputs.root) == before


@pytest.mark.parametrize("command", ["init-model", "export"])
def test_quiet_hides_transformers_bars_under_init_model_and_export(inputs, tmp_path, command):
    """Issue 20: init-model and export had no --quiet, and transformers' "Loading weights" and "Writing model
    shards" bars filled stderr. Each run is a fresh process: in this one transformers' bars may already be off."""
    import subprocess

    argv = {
        "init-model": ["init-model", "--sft", str(inputs.sft), "--size", "tiny", "--bench-steps", "0"],
        "export": ["export", str(inputs.tiny_run)],
    }[command]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src")}
    env.pop("HF_HUB_DISABLE_PROGRESS_BARS", None)
    errs = {}
    for quiet in ((), ("--quiet",)):
        out = tmp_path / f"out{len(quiet)}"
        r = subprocess.run(
            [sys.executable, "-m", "navcot_cli", *argv, "--out", str(out), *quiet],
            capture_output=True,
            text=True,
            check=False,
            timeout=300,
            env=env,
        )
        assert r.returncode == 0 and (out / "config.json").is_file(), r.stderr[-3000:]
        errs[quiet] = r.stderr
    assert "Writing model shards" in errs[()] and "it/s" in errs[()], errs[()]  # what --quiet is to hide
    assert "Loading weights" not in errs[("--quiet",)] and "Writing model shards" not in errs[("--quiet",)]
    assert "it/s" not in errs[("--quiet",)], errs[("--quiet",)]


def test_an_exported_model_keeps_its_runs_prompt_checks(navcot, inputs, tmp_path):
    """An exported folder is refused under other prompts as its run is (it ran with exit 0: the export's own
    record held the settings, and rollout did not read it)."""
    out = tmp_path / "export"
    assert navcot("export", inputs.tiny_run, "--out", out, "--quiet").code == 0, "export failed"
    assert json.loads((out / "navcot_export.json").read_text())["prompt"]["template"] == "navcot"
    r = navcot(
        "rollout", *D(inputs.world), "--split", "val_unseen", "--model", out, "--template", "navcot-no-example",
        "--out", tmp_path / "p.json",
    )  # fmt: skip
    lines = r.err.strip().splitlines()
    assert r.code != 0 and len(lines) == 1 and "navcot_export.json: field 'prompt'" in lines[0], r.err
    assert not (tmp_path / "p.json").exists()
