"""`navcot report` of a visual rollout (`--observations images|both`): each option of a step card shows its view
image, inline at the rollout's --image-size, from the folder its run card names; a missing image or a page too
large is one line with nothing written. (A text rollout's report shows none: tests/evaluation/test_report.py.)"""

from __future__ import annotations

import base64
import io
import json
import re
from pathlib import Path

import pytest

pytest.importorskip("PIL")

pytestmark = pytest.mark.synthetic_world


def _visual_rollout(tmp: Path, data_dir: Path, graphs, size: int = 32) -> tuple[Path, Path, Path]:
    """Two val_unseen episodes walked along their ground truth as `--observations both` records them: each
    option's text its caption, the prompt holding each move's view marker in the options' order; the views
    drawn 64x48, and the rollout's run card."""
    from PIL import Image

    from navcot_cli.datasets import load_episodes
    from navcot_cli.records.view_markers import view_marker

    views = tmp / "views"
    preds, lines = [], []
    for n, ep in enumerate(load_episodes(data_dir, "r2r", "val_unseen")[:2]):
        preds.append({"instr_id": ep.instr_id, "trajectory": [[v, 0.0, 0.0] for v in ep.path]})
        for t, vp in enumerate(ep.path):
            opts = [{"letter": "A", "viewpoint": None, "text": "stop"}]
            prompt = f"Instruction: {ep.instruction} Observation: [A. stop"
            for k, nb in enumerate(graphs[ep.scan].adjacent(vp)):
                view = 12 + k  # a level view per neighbour
                opts.append({"letter": chr(66 + k), "viewpoint": nb, "text": "go to <a hall>"})
                prompt += f", {chr(66 + k)}. go to <a hall> {view_marker(ep.scan, vp, view)}"
                png = views / ep.scan / vp / f"{view}.png"
                png.parent.mkdir(parents=True, exist_ok=True)
                Image.new("RGB", (64, 48), (40 * k, 90, 200 - 30 * n)).save(png)
            nxt = ep.path[t + 1] if t + 1 < len(ep.path) else None
            act = next(o["letter"] for o in opts if o["viewpoint"] == nxt)
            parsed = {"imagination": "hall", "filtered_observation": act, "action": act, "status": "ok"}
            lines.append({"instr_id": ep.instr_id, "step": t, "viewpoint": vp, "options": opts, "prompt": prompt + "].",
                          "raw_output": f"Action: {act}.", "parsed": parsed, "action": act, "action_viewpoint": nxt,
                          "resolution": "parsed"})  # fmt: skip
    pred, reas = tmp / "preds.json", tmp / "preds.json.steps.jsonl"
    pred.write_text(json.dumps(preds))
    reas.write_text("".join(json.dumps(x) + "\n" for x in lines))
    settings = {"stage": "rollout", "observations": "both", "image_size": size, "views": str(views)}
    Path(str(pred) + ".episodes.jsonl.run.json").write_text(json.dumps({"settings": settings}))
    return pred, reas, views


def _cards(page: str) -> list[tuple[int, list[str], list[bytes]]]:
    """Per step card: its options, the names of the view images in them, and those images' PNG bytes."""
    cards = []
    for card in page.split('<li class="step')[1:]:
        options = re.search(r'<ul class="options">(.*?)</ul>', card, re.S).group(1)
        shown = re.findall(r'<img class="view" alt="view ([^"]+)"[^>]* src="data:image/png;base64,([^"]+)"', options)
        cards.append((options.count("<li"), [n for n, _ in shown], [base64.b64decode(b) for _, b in shown]))
    return cards


def test_each_option_shows_its_view_at_the_rollout_size(navcot, tmp_path, data_dir, graphs):
    from PIL import Image

    from navcot_cli.records.view_markers import prompt_views

    pred, reas, views = _visual_rollout(tmp_path, data_dir, graphs)
    r = navcot("report", pred, "--reasoning", reas, "--out", tmp_path / "rep", "--data-dir", data_dir, "-q", "--json")
    assert r.code == 0, r.err
    page = (tmp_path / "rep" / "report.html").read_text()
    steps = [json.loads(x) for x in reas.read_text().splitlines()]
    cards = _cards(page)
    assert len(cards) == len(steps)
    for (n_options, names, pngs), step in zip(cards, steps):
        assert n_options == len(step["options"]) and len(names) == n_options - 1  # every option but stop
        want = ["/".join(map(str, ref)) for ref in prompt_views(step["prompt"])]
        assert names == want
        for name, png in zip(names, pngs):  # the view's own pixels, at --image-size 32 (64x48 -> 32x24)
            got = Image.open(io.BytesIO(png)).convert("RGB")
            assert got.size == (32, 24)
            assert got.getpixel((16, 12)) == Image.open(views / f"{name}.png").convert("RGB").getpixel((32, 24))
    assert "go to &lt;a hall&gt;" in page and "&lt;|view:" not in page  # the caption kept, the marker shown
    assert "views (both, --image-size 32)" in page


def test_a_missing_view_or_too_large_a_page_is_one_line(navcot, tmp_path, data_dir, graphs, monkeypatch):
    from navcot_cli.evaluation import report_views

    pred, reas, views = _visual_rollout(tmp_path, data_dir, graphs)
    base = ("report", pred, "--reasoning", reas, "--data-dir", data_dir, "-q")
    moved = tmp_path / "moved"
    views.rename(moved)  # the run card's folder is gone: one line naming the folder; --views says where it is now
    r = navcot(*base, "--out", tmp_path / "r1")
    assert r.code == 1 and f"{views}: views folder not found" in r.err and r.err.count("\n") == 1, r.err
    assert not (tmp_path / "r1").exists()
    gone = sorted(moved.rglob("*.png"))[3]
    gone.unlink()
    r = navcot(*base, "--views", moved, "--out", tmp_path / "r2")
    assert r.code == 1 and str(gone) in r.err and "view image missing" in r.err and r.err.count("\n") == 1, r.err
    assert not (tmp_path / "r2").exists()
    Image = pytest.importorskip("PIL.Image")
    Image.new("RGB", (64, 48)).save(gone)
    budget = report_views.IMAGE_BUDGET
    monkeypatch.setattr(report_views, "IMAGE_BUDGET", 2000)
    r = navcot(*base, "--views", moved, "--out", tmp_path / "r3")
    assert r.code == 1 and "more than 2,000 bytes into report.html" in r.err and "--sample" in r.err, r.err
    assert not (tmp_path / "r3").exists()
    monkeypatch.setattr(report_views, "IMAGE_BUDGET", budget)
    assert navcot(*base, "--views", moved, "--out", tmp_path / "r4").code == 0
