"""Where a model comes from: a local folder, or a Hugging Face hub id through the standard cache.

Every `--model`-like option (rollout's --model / --adapter / --sim-model, finetune's --model and
--init-from, extract-landmarks, label-imagination's CLIP / sentence model, caption's BLIP) goes
through `resolve_model`, so they all accept the same three spellings:

    runs/small                       a folder (or a file, for an open_clip checkpoint)
    meta-llama/Llama-2-7b-hf         a hub id: the cached snapshot of `main`
    meta-llama/Llama-2-7b-hf@6fdf2e  ... of a branch, tag or commit

A hub id is looked up in the cache the usual way (`HF_HUB_CACHE`, else `HF_HOME`/hub, else
~/.cache/huggingface/hub), read from the environment at call time; with `HF_HUB_OFFLINE=1` only the
cache is consulted, otherwise a missing snapshot is downloaded (weights as safetensors where the
repo has them; never the `original/` consolidated checkpoints or other frameworks' weights).
Neither a folder nor an id that resolves -> one NavcotError line that says both were tried.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from ...errors import NavcotError

HUB_ID = re.compile(r"^(?P<repo>[A-Za-z0-9][\w.-]*/[\w.-]+?)(?:@(?P<rev>[\w./-]+))?$")
# files a transformers/peft/sentence-transformers load never reads
SKIP = ["original/*", "*.pth", "*.gguf", "*.onnx", "onnx/*", "openvino/*", "*.msgpack", "*.h5", "*.ot", "*.tflite"]


def hub_cache_dir() -> Path:
    """The hub cache this process would use (the environment as it is now)."""
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    home = os.environ.get("HF_HOME") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"), "huggingface")
    return Path(home).expanduser() / "hub"


def hub_offline() -> bool:
    return any(
        os.environ.get(v, "").strip().lower() in ("1", "true", "yes", "on")
        for v in ("HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE")
    )


def parse_hub_id(spec: str) -> tuple[str, str | None] | None:
    """("org/name", revision or None) when `spec` is spelled like a hub id, else None."""
    m = HUB_ID.match(spec)
    return (m.group("repo"), m.group("rev")) if m else None


def looks_like_a_path(spec: str) -> bool:
    """An `org/name` whose `org` is a folder here names a path (`runs/tiny`), not a hub repository."""
    org = spec.split("/", 1)[0]
    return Path(org).is_dir()


def resolve_model(spec: str | Path, option: str = "--model") -> Path:
    """A local path for `spec`: the folder/file itself, else the hub id's snapshot folder."""
    spec = str(spec)
    path = Path(spec).expanduser()
    if path.exists():
        return path
    hub = parse_hub_id(spec)
    cache = hub_cache_dir()
    if hub is None:
        raise NavcotError(f"{option} {spec}: no such folder, and not a hub id (org/name or org/name@revision)")
    repo, rev = hub
    cached = (cache / f"models--{repo.replace('/', '--')}").is_dir()
    if not cached and looks_like_a_path(spec):  # `runs/tiny` before it was made: the hub was asked, 30 s
        raise NavcotError(
            f"{option} {spec}: no such folder ({Path(spec.split('/')[0]).resolve()} is a local folder, so this "
            "names a path, not a hub id); give the folder it was written to"
        )
    snaps = cache / f"models--{repo.replace('/', '--')}" / "snapshots"
    if rev and (snaps / rev).is_dir():  # a snapshot named by its folder: no refs needed
        return snaps / rev
    try:
        snap = _snapshot(repo, rev, cache)
    except Exception as e:  # noqa: BLE001 - huggingface_hub raises a dozen kinds; all mean "not available"
        raise NavcotError(_not_available(option, spec, repo, rev, cache, e)) from None
    return Path(snap)


def _first_sentence(text: str, limit: int = 200) -> str:
    """The first sentence of a library's message, whole (never cut mid-word)."""
    text = " ".join(str(text).split())
    m = re.match(r"(.+?[.!?])(\s|$)", text)
    first = m.group(1) if m else text
    return first if len(first) <= limit else first[: first.rfind(" ", 0, limit)] + " ..."


def _not_available(option: str, spec: str, repo: str, rev: str | None, cache: Path, e: Exception) -> str:
    """One whole line: what was tried (the folder, the cache and what it holds, the hub or not) and what to give."""
    import difflib

    head = f"{option} {spec}: no such folder, and"
    folder = cache / f"models--{repo.replace('/', '--')}"
    online = "" if hub_offline() else f"; the hub did not give it either ({_first_sentence(e) or type(e).__name__})"
    offline = " (HF_HUB_OFFLINE=1: the hub was not asked)" if hub_offline() else ""
    if folder.is_dir():
        snaps = sorted(p.name for p in (folder / "snapshots").glob("*") if p.is_dir())
        ref = rev or "main"
        if snaps:
            return (
                f"{head} the cache {cache} holds {repo} snapshot{'s' if len(snaps) > 1 else ''} "
                f"{', '.join(s[:12] for s in snaps[:4])} but no refs/{ref} saying which is {ref}{offline}{online}; "
                f"give {repo}@{snaps[-1]} (a snapshot's folder name) or the folder itself"
            )
        return f"{head} the cache {cache} has an empty {folder.name} (no snapshots){offline}{online}"
    cached = (
        [p.name[len("models--") :].replace("--", "/", 1) for p in cache.glob("models--*")] if cache.is_dir() else []
    )
    near = difflib.get_close_matches(repo, cached, n=1, cutoff=0.6)
    hint = f"; did you mean {near[0]}?" if near else ""
    return f"{head} hub id {repo} is not in the cache {cache}{offline}{online}{hint}"


def _snapshot(repo: str, rev: str | None, cache: Path) -> str:
    from huggingface_hub import snapshot_download

    offline = hub_offline()
    skip = list(SKIP)
    if not offline:
        skip += _redundant_bin(repo, rev)
    return snapshot_download(repo, revision=rev, cache_dir=str(cache), local_files_only=offline, ignore_patterns=skip)


def _redundant_bin(repo: str, rev: str | None) -> list[str]:
    """`*.bin` when the repo also has safetensors (otherwise a 7B would be fetched twice)."""
    from huggingface_hub import list_repo_files

    try:
        files = list_repo_files(repo, revision=rev)
    except Exception:  # noqa: BLE001 - snapshot_download reports the real error next
        return []
    return ["*.bin"] if any(f.endswith(".safetensors") for f in files) else []


def model_label(path: str | Path) -> str:
    """How a resolved model is named in fingerprints and cache keys: a hub snapshot as org/name@commit
    (so `main` moving on is a different model), anything else as its absolute path."""
    path = Path(path).expanduser().resolve()
    parts = path.parts
    for i in range(len(parts) - 2):
        if parts[i].startswith("models--") and parts[i + 1] == "snapshots":
            return (
                parts[i][len("models--") :].replace("--", "/", 1)
                + "@"
                + parts[i + 2]
                + "".join("/" + q for q in parts[i + 3 :])
            )
    return str(path)
