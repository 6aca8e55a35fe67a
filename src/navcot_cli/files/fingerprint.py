"""Settings fingerprints: what decides an appending stage's output, written into its run card.

A stage that appends and resumes (caption, extract-landmarks, label-imagination, rollout,
the model-answer cache, finetune --resume) describes what decides its output as a flat,
ordered dict of settings, e.g.

    {"stage": "extract-landmarks", "episodes": "sha256:…", "backend": "hf",
     "model_path": "sha256:…", "dtype": "float32", "device": "cpu", "max_new_tokens": 64,
     "prompt": "sha256:…"}

Models, adapters and input files enter by CONTENT hash (`content_hash`), never by path: a new
adapter trained into the same folder is a new setting, a copied model folder is the same one.
A rerun compares its settings with the ones in the run card and refuses at the first one that
differs (`refusal`); `--overwrite` starts again. Adding a setting to a stage is one more key in
its dict; a backend's constructor arguments enter through `backend_settings`, so a new
argument of a backend is fingerprinted without touching any stage (each backend class names
the arguments that change no answer in its `NOT_DECIDING`).

Hashing a 13 GB model takes a while once: file hashes are cached by (path, size, mtime,
ctime, inode) in $NAVCOT_CACHE_DIR/file-hashes.json (default ~/.cache/navcot), so a rerun
costs one `stat` per file.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

# A run card's file name: the appended file's name + this (one convention for every stage).
CARD_SUFFIX = ".run.json"

# Constructor arguments that name a local model, adapter or file: fingerprinted by content.
PATH_ARGS = {"model_path", "adapter", "checkpoint", "path", "model_dir"}
# Files in a model folder that do not decide its answers (a run's logs, plots, checkpoints).
IGNORED_IN_MODELS = {"run_card.json", "loss_curve.png", "README.md", ".gitattributes"}
IGNORED_DIRS = {"checkpoints", ".git", "__pycache__", ".cache", "logs"}  # logs: finetune --report-to's


def card_path(path: str | os.PathLike) -> Path:
    """The run card beside an appended file: `<path>.run.json`."""
    return Path(str(path) + CARD_SUFFIX)


# --------------------------------------------------------------------------- content hashes
_memo: dict[str, str] = {}


def _hash_cache_file() -> Path:
    root = os.environ.get("NAVCOT_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "navcot")
    return Path(root) / "file-hashes.json"


def _load_disk_cache() -> dict:
    try:
        with open(_hash_cache_file(), encoding="utf-8") as f:
            d = json.load(f)
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}


def _save_disk_cache(new: dict) -> None:
    """Merge `new` entries into the on-disk cache (best effort: a read-only home just skips it)."""
    import tempfile

    path = _hash_cache_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        d = _load_disk_cache()
        d = {k: v for k, v in d.items() if os.path.exists(k.split("|", 1)[0])}  # forget deleted files
        d.update(new)
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(d, f)
        os.replace(tmp, path)
    except OSError:
        pass


def _stat_key(path: Path) -> str:
    st = path.stat()
    return f"{path}|{st.st_size}|{st.st_mtime_ns}|{st.st_ctime_ns}|{st.st_ino}"


def file_sha256(path: str | os.PathLike, _new: dict | None = None) -> str:
    """sha256 of a file's bytes, cached by (resolved path, size, mtime, ctime, inode).

    New big entries are saved to the disk cache at once, or collected into `_new` for the
    caller to save in one go (a folder of many files)."""
    path = Path(path).resolve()
    key = _stat_key(path)
    if key in _memo:
        return _memo[key]
    if not _memo.get("_disk_loaded"):
        _memo.update(_load_disk_cache())
        _memo["_disk_loaded"] = "1"
        if key in _memo:
            return _memo[key]
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    _memo[key] = h.hexdigest()
    if path.stat().st_size >= 1 << 20:  # only big files are worth a disk entry
        if _new is None:
            _save_disk_cache({key: _memo[key]})
        else:
            _new[key] = _memo[key]
    return _memo[key]


def _model_files(folder: Path) -> list[Path]:
    out = []
    for root, dirs, files in os.walk(folder, followlinks=True):
        dirs[:] = sorted(d for d in dirs if d not in IGNORED_DIRS)
        for name in sorted(files):
            if name in IGNORED_IN_MODELS or name.endswith(".tmp") or name.endswith(".lock"):
                continue
            out.append(Path(root) / name)
    return out


def content_hash(path: str | os.PathLike) -> str:
    """ "sha256:<hex>" of a file, or of a folder (every file's relative name and bytes hash)."""
    path = Path(path)
    if path.is_dir():
        h, new = hashlib.sha256(), {}
        for f in _model_files(path):
            h.update(f"{f.relative_to(path).as_posix()}\0{file_sha256(f, new)}\n".encode())
        if new:
            _save_disk_cache(new)
        return "sha256:" + h.hexdigest()
    return "sha256:" + file_sha256(path)


def model_ref(ref: str | os.PathLike | None) -> str | None:
    """A model or adapter as it enters a fingerprint: its content hash when it is a local file or
    folder, else the hub id as given ("hub:<id>"); None stays None."""
    if ref is None or ref == "":
        return None
    p = Path(ref).expanduser()
    if p.exists():
        return content_hash(p)
    return f"hub:{ref}"


def text_hash(text: str) -> str:
    """A prompt template or other long text, shortened to its hash."""
    return "sha256:" + hashlib.sha256(text.encode("utf-8")).hexdigest()


def records_hash(items: Iterable[Any]) -> str:
    """Hash of an ordered list of records (e.g. a split's episodes, whatever file they came from)."""
    h = hashlib.sha256()
    for it in items:
        h.update(repr(it).encode("utf-8"))
        h.update(b"\n")
    return "sha256:" + h.hexdigest()


def backend_settings(name: str, kwargs: dict, not_deciding: Iterable[str]) -> dict:
    """A backend's part of a fingerprint from the arguments it is (or would be) built with:
    local models and adapters by content, the arguments that change no answer (`not_deciding`,
    the backend class's `NOT_DECIDING`: the API key among them, it is never written anywhere) dropped."""
    out: dict[str, Any] = {"backend": name}
    for k, v in kwargs.items():
        if k in not_deciding:
            continue
        if k in PATH_ARGS:
            v = model_ref(v)
        elif isinstance(v, Path):
            v = str(v)
        out[k] = v
    return out


def settings_of(backend) -> dict:
    """A ready backend's settings (`backend.settings`, set by every backend class), or its name."""
    s = getattr(backend, "settings", None)
    return dict(s) if isinstance(s, dict) else {"backend": getattr(backend, "name", type(backend).__name__)}


def digest(settings: dict) -> str:
    """A short stable hash of a settings dict (for records that carry their run's fingerprint)."""
    blob = json.dumps(settings, sort_keys=True, ensure_ascii=False, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# --------------------------------------------------------------------------- comparing
def _show(v: Any) -> str:
    s = json.dumps(v, ensure_ascii=False, default=str)
    if isinstance(v, str) and v.startswith("sha256:"):
        s = json.dumps(v[:19] + "…")
    return s if len(s) <= 60 else s[:57] + "…"


def first_difference(old: dict, new: dict, _at: str = "") -> str | None:
    """The first setting (in `new`'s order, then `old`'s) whose value differs, or None; inside a setting that
    is itself a dict (a server's `served` model), the first key that differs (`served.root`)."""
    for k in list(new) + [k for k in old if k not in new]:
        name = f"{_at}{k}"
        if k not in old:
            return f"{name} is {_show(new[k])} now and was not recorded"
        if k not in new:
            return f"{name} was {_show(old[k])} and is not set now"
        if json.dumps(old[k], sort_keys=True, default=str) != json.dumps(new[k], sort_keys=True, default=str):
            if isinstance(old[k], dict) and isinstance(new[k], dict):
                return first_difference(old[k], new[k], f"{name}.")
            return f"{name} is {_show(new[k])} now, was {_show(old[k])}"
    return None


def normalise(settings: dict) -> dict:
    """Settings as they read back from a JSON card (tuples become lists, paths strings)."""
    return json.loads(json.dumps(settings, ensure_ascii=False, default=str))


def refusal(out: str | os.PathLike, card: dict | None, settings: dict) -> str | None:
    """Why `out` (which holds records) must not be resumed with `settings`, or None if it may."""
    cp = card_path(out)
    if card is None:
        return (
            f"{out}: holds records but no run card ({cp.name}), so its settings fingerprint is unknown; "
            "rerun with --overwrite to start again, or choose another --out"
        )
    old = card.get("settings") if isinstance(card, dict) else None
    if not isinstance(old, dict):
        return f"{cp}: not a navcot run card (no 'settings'); rerun with --overwrite to start again"
    diff = first_difference(old, normalise(settings))
    if diff is None:
        return None
    return (
        f"{out}: made with other settings (fingerprint in {cp.name}): {diff}; "
        "rerun with --overwrite to start again, or choose another --out"
    )


def make_card(settings: dict) -> dict:
    """A settings card; inside a command it also holds the options the command was given (`options`: what
    `--config` reads back to replay the run)."""
    from .. import __version__
    from .locks import command_config

    card = {"navcot": __version__, "fingerprint": digest(normalise(settings)), "settings": normalise(settings)}
    options = command_config()
    return {**card, "options": options} if options is not None else card
