"""`navcot label-imagination`: the imagination label of every expert step.

NavCoT's imagination label at step t is the instruction landmark most similar
to the ground-truth next view: the view the agent, standing on path[t], sees
path[t+1] in (the candidate's `view_index`, walking the expert path with the
simulator's start heading and move rule). Similarity is

* image mode: CLIP, landmark text vs the view image (rendered views or
  Matterport skyboxes, see `labelling.caption.PanoramaImages`);
* text mode: a sentence-embedding model, landmark text vs that view's caption.

Each distinct landmark and each distinct caption/image is embedded once. The
last step (standing on the goal) is labelled "stop". An instruction with no
landmarks (53 of R2R's 16,388 with the offline extractor) has nothing to pick
from: in text mode its label falls back to the caption of the ground-truth
view (marked `"fallback": "caption"`), which is what the agent should expect to
see; in image mode it stays null, and build-sft reports those steps.

Reads landmarks as `records.Landmarks` ('-': standard input). Output JSONL of
`records.ImaginationLabel`, one line per (instr_id, step):
`{"instr_id", "step", "label", "scores": {landmark: cosine}, "view"}` ('-': standard output, no resume).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..env.expert import walk_expert_path
from ..errors import NavcotError, where
from ..progress import progress
from ..records import ImaginationLabel, Landmarks, RecordWriter, display, is_stdio, read_records


@dataclass(frozen=True)
class LabelConfig:
    dataset: str = "r2r"
    split: str = "val_unseen"
    version: str | None = None  # REVERIE v1/v2 (default v2); the episodes' hash records which
    mode: str = "text"  # text | image
    captions: str = "langnav"  # text mode: a CaptionStore source
    model_path: str | None = None  # text: sentence-transformers folder; image: CLIP folder / checkpoint
    clip: str = "hf"  # image mode: hf | open_clip
    clip_arch: str = "ViT-B-32"  # open_clip architecture name
    images: str | None = None  # image mode: folder of views or of skybox scans
    image_layout: str = "views"  # views | skybox
    batch_size: int = 64
    device: str = "auto"
    chunk: int = 512  # episodes per embedding round
    limit: int | None = None
    quiet: bool = False
    overwrite: bool = False  # start the output again instead of resuming


def expert_steps(graph, episode) -> list[tuple[str, int | None]]:
    """[(viewpoint, view of the next viewpoint)] for each step of the expert path; the last step has view None."""
    return [(m.state.viewpoint, m.next.view_index if m.next else None) for m in walk_expert_path(graph, episode)]


class _Scorer:
    """Lazily loads the embedder; caches every landmark and view embedding it computes."""

    def __init__(self, cfg: LabelConfig, data_dir: Path):
        self.cfg, self.data_dir = cfg, data_dir
        self.model = None
        self.text_vecs: dict[str, np.ndarray] = {}
        self.view_vecs: dict[tuple, np.ndarray] = {}
        self.store = self.images = None

    def _load(self):
        if self.model is not None:
            return
        from ..models.weights import embedders

        cfg = self.cfg
        if cfg.mode == "text":
            from ..text.captions import CaptionStore

            self.store = CaptionStore.open(cfg.captions, data_dir=self.data_dir)
            self.model = embedders.SentenceEmbedder(cfg.model_path, cfg.device, cfg.batch_size)
        elif cfg.mode == "image":
            from .caption import PanoramaImages

            if not cfg.images or not cfg.model_path:
                raise NavcotError("image mode needs --images DIR and --model (a CLIP folder or checkpoint)")
            self.images = PanoramaImages(cfg.images, cfg.image_layout, self.data_dir)
            if cfg.clip == "open_clip":
                self.model = embedders.OpenClipEmbedder(cfg.clip_arch, cfg.model_path, cfg.device, cfg.batch_size)
            else:
                self.model = embedders.HFClipEmbedder(cfg.model_path, cfg.device, cfg.batch_size)
        else:
            raise NavcotError(f"unknown label mode {cfg.mode!r} (text or image)")

    def prepare(self, landmarks: set[str], views: set[tuple]) -> None:
        self._load()
        new_t = sorted(t for t in landmarks if t not in self.text_vecs)
        if new_t:
            self.text_vecs.update(zip(new_t, self.model.encode_text(new_t)))
        new_v = sorted(v for v in views if v not in self.view_vecs)
        if not new_v:
            return
        if self.cfg.mode == "text":
            caps = [self.store.caption(*v) for v in new_v]
            uniq = sorted(set(caps))  # many views share a caption: embed each text once
            vec = dict(zip(uniq, self.model.encode_text(uniq)))
            self.view_vecs.update((v, vec[c]) for v, c in zip(new_v, caps))
        else:
            self.view_vecs.update(zip(new_v, self.model.encode_images([self.images.load(*v) for v in new_v])))

    def scores(self, landmarks: list[str], view: tuple) -> dict[str, float]:
        v = self.view_vecs[view]
        return {lm: round(float(self.text_vecs[lm] @ v), 4) for lm in landmarks}


def label_settings(
    cfg: LabelConfig, episodes: list, landmarks_path: Path, data_dir: Path, landmarks: dict | None = None
) -> dict:
    """What decides the labels: the split's episodes, the landmarks file, the embedder (by content)
    and what it embeds. (Not --limit, --batch-size, --chunk or --quiet.)"""
    from ..files import fingerprint as fp

    s = {
        "stage": "label-imagination",
        "dataset": cfg.dataset,
        "split": cfg.split,
        "episodes": fp.records_hash(episodes),
        "mode": cfg.mode,
        # standard input has no file to hash: hash the landmark records read from it
        "landmarks": fp.records_hash(sorted(landmarks.items()))
        if is_stdio(landmarks_path)
        else fp.content_hash(landmarks_path),
    }
    if cfg.mode == "text":
        from ..models.weights.embedders import default_sentence_model
        from ..text.captions import caption_source_path

        s.update(
            captions=cfg.captions,
            captions_content=fp.content_hash(caption_source_path(cfg.captions, data_dir)),
            model=fp.model_ref(cfg.model_path or default_sentence_model()),
        )
    else:
        s.update(
            model=fp.model_ref(cfg.model_path),
            clip=cfg.clip,
            clip_arch=cfg.clip_arch,
            images=str(Path(cfg.images).resolve()) if cfg.images else None,
            image_layout=cfg.image_layout,
        )
    s.update(device=cfg.device)
    return s


def label_imagination(data_dir: Path, landmarks_path: Path, out_path: Path, cfg: LabelConfig) -> dict:
    """Write one label line per (instr_id, step) of `cfg.dataset/cfg.split`; resume if `out_path` exists."""
    from ..datasets import load_episodes
    from ..env import NavGraphs

    data_dir = Path(data_dir)
    records = {r.instr_id: (line, r) for line, r in read_records(landmarks_path, Landmarks)}
    lm_of = {k: list(r.landmarks) for k, (_, r) in records.items()}
    all_episodes = load_episodes(data_dir, cfg.dataset, cfg.split, version=cfg.version)
    known = {e.instr_id for e in all_episodes}
    for iid, (line, _) in records.items():  # landmarks of another split (or version) label nothing here
        if iid not in known:
            raise NavcotError(
                f"{where(display(landmarks_path), line, 'instr_id')}: {iid!r} is not an instruction of "
                f"{cfg.dataset} {cfg.split} (landmarks of another split?)"
            )
    episodes = [e for e in all_episodes if e.has_ground_truth]
    if cfg.limit is not None:
        episodes = episodes[: cfg.limit]
    missing = [e.instr_id for e in episodes if e.instr_id not in lm_of]
    if missing:
        raise NavcotError(
            f"{display(landmarks_path)}: no landmarks for {len(missing)} instructions (first: {missing[0]})"
        )
    for e in episodes:  # landmarks of another text under the same id (another version of the split) label nothing
        line, r = records[e.instr_id]
        if r.instruction is not None and " ".join(r.instruction.split()) != " ".join(e.instruction.split()):
            raise NavcotError(
                f"{where(display(landmarks_path), line, 'instruction')}: instr_id {e.instr_id}: not the "
                f"instruction of {cfg.dataset} {cfg.split} ({e.instruction[:60]!r}...); extract the "
                "landmarks from this split again"
            )
    if cfg.mode not in ("text", "image"):
        raise NavcotError(f"unknown label mode {cfg.mode!r} (text or image)")
    if cfg.mode == "image" and (not cfg.images or not cfg.model_path):
        raise NavcotError("image mode needs --images DIR and --model (a CLIP folder or checkpoint)")
    settings = label_settings(cfg, all_episodes, landmarks_path, data_dir, lm_of)
    graphs = NavGraphs.from_data_dir(data_dir)
    writer = RecordWriter(
        out_path, ImaginationLabel, key=lambda r: (r.instr_id, r.step), settings=settings, overwrite=cfg.overwrite
    )
    todo = [e for e in episodes if any((e.instr_id, t) not in writer.done for t in range(len(e.path)))]
    stats = {"episodes": len(episodes), "resumed": len(episodes) - len(todo), "steps_written": 0, "model_loaded": False}
    scorer = _Scorer(cfg, data_dir)
    if cfg.quiet:
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()
    with writer, progress(len(todo), f"labels {cfg.split} ({cfg.mode})", cfg.quiet) as advance:
        for i in range(0, len(todo), cfg.chunk):
            chunk = todo[i : i + cfg.chunk]
            steps = {e.instr_id: expert_steps(graphs[e.scan], e) for e in chunk}
            views = {(e.scan, vp, v) for e in chunk for vp, v in steps[e.instr_id] if v is not None}
            scorer.prepare({lm for e in chunk for lm in lm_of[e.instr_id]}, views)
            for e in chunk:
                lms = lm_of[e.instr_id]
                for t, (vp, view) in enumerate(steps[e.instr_id]):
                    if (e.instr_id, t) in writer.done:
                        continue
                    if view is None:
                        rec = ImaginationLabel(e.instr_id, t, "stop", {}, None)
                    else:
                        sc = scorer.scores(lms, (e.scan, vp, view))
                        best = max(lms, key=lambda lm: sc[lm]) if lms else None  # first of ties
                        rec = ImaginationLabel(e.instr_id, t, best, sc, view)
                        if best is None and scorer.store is not None:
                            rec = ImaginationLabel(
                                e.instr_id, t, scorer.store.caption(e.scan, vp, view), sc, view, fallback="caption"
                            )
                    writer.write(rec)
                    stats["steps_written"] += 1
                advance()
    stats["model_loaded"] = scorer.model is not None
    return stats


def label_distribution(path: Path, top: int = 20) -> dict:
    """Counts of labels in an imagination file (for reports)."""
    from collections import Counter

    c = Counter(rec.label for _, rec in read_records(path, ImaginationLabel))
    return {"steps": sum(c.values()), "distinct": len(c), "top": c.most_common(top)}
