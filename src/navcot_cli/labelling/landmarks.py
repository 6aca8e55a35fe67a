"""`navcot extract-landmarks`: the objects and places each instruction mentions, in order.

Two ways to get them:

* an LLM (any backend of `navcot_cli.models`: a local transformers model, or an
  OpenAI-compatible server) with NavCoT's landmark prompt and one task example;
  answers are cached by a hash of the request, so a rerun asks nothing twice;
* `offline`: no model. A phrase matcher over real vocabularies (Matterport3D's object
  and region names, the COCO classes): see `offline_landmarks`.

Output: JSONL of `records.Landmarks`, one line per instr_id `{"instr_id", "instruction", "landmarks"}`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from ..errors import NavcotError
from ..models.spec import BackendSpec
from ..progress import progress
from ..records import Landmarks, RecordWriter, is_stdio
from .offline_landmarks import OfflineExtractor

# -- the LLM prompt (NavCoT's landmark extraction with a task example)
PROMPT = (
    "You are given a navigation instruction. List the landmarks it mentions (objects and places, "
    "such as rooms, furniture, doors and stairs) in the order the instruction mentions them, "
    "separated by commas. Do not list directions or actions.\n\n"
    "Instruction: Walk out of the bathroom and turn left. Walk past the bed and stop in front of "
    "the wooden dresser next to the window.\n"
    "Landmarks: bathroom, bed, wooden dresser, window\n\n"
    "Instruction: {instruction}\n"
    "Landmarks:"
)
STOP = ["\n"]


@dataclass(frozen=True)
class LandmarkConfig:
    dataset: str = "r2r"
    split: str = "val_unseen"
    version: str | None = None  # REVERIE v1/v2 (default v2); the episodes' hash records which
    # "offline" (no model: the vocabulary), "fake" (tests) or the LLM to ask, a models.spec.BackendSpec (hf, openai)
    backend: BackendSpec | str = "offline"
    batch_size: int = 8
    max_new_tokens: int = 64
    limit: int | None = None  # first N episodes only
    quiet: bool = False
    overwrite: bool = False  # start the output (and the answer cache) again instead of resuming

    def __post_init__(self):
        """Options that cannot work together fail here, before any data or model is read."""
        if isinstance(self.backend, str) and self.backend not in ("offline", "fake"):
            raise NavcotError(f"unknown landmark backend {self.backend!r} (offline, or a BackendSpec of hf or openai)")
        if self.batch_size < 1 or self.max_new_tokens < 1:
            raise NavcotError("--batch-size and --max-new-tokens must be >= 1")
        if self.limit is not None and self.limit < 1:
            raise NavcotError(f"--limit must be >= 1, got {self.limit}")

    @property
    def backend_name(self) -> str:
        """offline, fake, hf or openai."""
        return self.backend if isinstance(self.backend, str) else self.backend.kind


def parse_landmarks(text: str) -> list[str]:
    """An LLM answer 'a, b, c' -> ['a', 'b', 'c'] (lower-case, stripped, no repeats)."""
    out: list[str] = []
    for part in re.split(r"[,;\n]", text):
        p = part.strip().strip(".").strip().lower()
        p = re.sub(r"^(\d+[.)]|-|\*)\s*", "", p)
        if p and p not in out and p != "none":
            out.append(p)
    return out


# extract-landmarks fingerprints a local model by these alone, as it always has (it sets nothing else of it),
# so its outputs and answer caches made before still resume
LOCAL_MODEL_SETTINGS = ("backend", "model_path", "device", "dtype")


class _Model(NamedTuple):
    make: Callable[[], object]  # the backend, loaded when called (on the first answer not in the cache)
    settings: dict  # its fingerprint
    cache_name: str  # its name in the answer cache's request keys


def _model(cfg: LandmarkConfig) -> _Model:
    """cfg's LLM, nothing loaded: its fingerprint and cache name come from the spec (a server's: from what it
    says it serves, asked once here)."""
    if cfg.backend == "fake":
        from .. import models

        return _Model(lambda: models.get_backend("fake"), {"backend": "fake"}, "fake")
    from ..files.fingerprint import digest
    from ..models.spec import build_backend
    from ..models.weights.hub import model_label

    lm = build_backend(cfg.backend)
    if cfg.backend.kind == "hf":
        return _Model(
            lm.load, {k: lm.settings[k] for k in LOCAL_MODEL_SETTINGS}, f"hf:{model_label(cfg.backend.model)}"
        )
    # the cache key names what decides the answer: what the server serves, not its address (never the key)
    return _Model(lm.load, lm.settings, f"openai:{digest(lm.settings)}")


def _cached(model: _Model, cache_path: Path | None, overwrite: bool):
    """The model behind an answer cache at `cache_path` (None: no cache, for output to stdout)."""
    from ..models.backends.cache import CachingBackend

    if cache_path is None:
        return model.make()
    return CachingBackend(
        model.make, name=model.cache_name, cache_path=cache_path, settings=model.settings, overwrite=overwrite
    )


def landmark_settings(cfg: LandmarkConfig, episodes: list, data_dir: Path, model_settings: dict | None) -> dict:
    """What decides the landmarks file: the split's episodes, the extractor or the model (`model_settings`, its
    fingerprint; None: the offline extractor) and its decoding, the prompt. (Not --limit, --batch-size or
    --quiet: they change what is done, not how.)"""
    from ..files import fingerprint as fp

    s = {
        "stage": "extract-landmarks",
        "dataset": cfg.dataset,
        "split": cfg.split,
        "episodes": fp.records_hash(episodes),
    }
    if model_settings is None:
        bbox = Path(data_dir) / "REVERIE" / "BBox.tar.gz"
        s.update(
            backend="offline",
            extractor=OfflineExtractor.name,
            vocabulary=fp.content_hash(bbox) if bbox.exists() else None,
        )
        return s
    s.update(model_settings)
    s.update(max_new_tokens=cfg.max_new_tokens, prompt=fp.text_hash(PROMPT + "\0" + "\0".join(STOP)))
    return s


def extract_landmarks(
    data_dir: Path, out_path: Path, cfg: LandmarkConfig, cache_path: Path | None = None, backend=None
) -> dict:
    """Write one landmarks line per instruction of `cfg.dataset/cfg.split`; resume if `out_path` exists.

    `backend` overrides cfg.backend with a ready Backend (tests); `cache_path`
    defaults to `<out_path>.cache.jsonl` (none when `out_path` is '-', standard output, which is
    never resumed). A resume with other settings (see `landmark_settings`) is refused unless
    cfg.overwrite. Returns counts.
    """
    from ..datasets import load_episodes
    from ..files.fingerprint import settings_of

    episodes = load_episodes(data_dir, cfg.dataset, cfg.split, version=cfg.version)
    offline = backend is None and cfg.backend == "offline"
    model = _model(cfg) if backend is None and not offline else None  # a server is asked what it serves here
    model_settings = settings_of(backend) if backend is not None else model.settings if model else None
    settings = landmark_settings(cfg, episodes, data_dir, model_settings)
    if cfg.limit is not None:
        episodes = episodes[: cfg.limit]
    out_path = Path(out_path)
    if cache_path is None and not is_stdio(out_path):
        cache_path = out_path.with_name(out_path.name + ".cache.jsonl")
    with RecordWriter(
        out_path, Landmarks, key=lambda r: r.instr_id, settings=settings, overwrite=cfg.overwrite
    ) as writer:
        todo = [e for e in episodes if e.instr_id not in writer.done]
        stats = {
            "episodes": len(episodes),
            "resumed": len(episodes) - len(todo),
            "written": 0,
            "backend": cfg.backend_name,
            "model_calls": 0,
        }
        if not todo:
            return stats
        extractor = OfflineExtractor.from_data_dir(data_dir) if offline else None
        lm = None if offline else (backend or _cached(model, cache_path, cfg.overwrite))
        try:
            with progress(len(todo), f"landmarks {cfg.split}", cfg.quiet) as advance:
                step = 1 if offline else cfg.batch_size
                for i in range(0, len(todo), step):
                    batch = todo[i : i + step]
                    if offline:
                        lists = [extractor.extract(e.instruction) for e in batch]
                    else:
                        prompts = [PROMPT.format(instruction=" ".join(e.instruction.split())) for e in batch]
                        lists = [parse_landmarks(g.text) for g in lm.generate(prompts, cfg.max_new_tokens, STOP)]
                    for e, lms in zip(batch, lists):
                        writer.write(Landmarks(e.instr_id, tuple(lms), instruction=e.instruction))
                        stats["written"] += 1
                    advance(len(batch))
        finally:
            if lm is not None and hasattr(lm, "close"):
                stats["model_calls"] = getattr(lm, "misses", 0)
                lm.close()
    return stats
