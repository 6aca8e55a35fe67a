"""A model folder's files judged from their headers, before anything loads: which names are weights or a
vocabulary, whether a safetensors file is whole, and the one-line refusals of a model argument that cannot
load (`check_model`, `check_model_files`, `check_tokenizer`, `check_new_tokens`)."""

from __future__ import annotations

import os
from pathlib import Path

from ...errors import NavcotError

PathLike = str | os.PathLike

WEIGHT_FILES = (
    "model.safetensors",
    "model.safetensors.index.json",
    "pytorch_model.bin",
    "pytorch_model.bin.index.json",
    "adapter_model.safetensors",
    "adapter_model.bin",
)


def is_vocab_file(name: str) -> bool:
    return (
        name in ("tokenizer.json", "vocab.json", "vocab.txt", "merges.txt")
        or name.endswith((".model", ".tiktoken"))
        or name.startswith(("spiece", "sentencepiece"))
    )


def safetensors_problem(path: Path) -> str | None:
    """Why `path` is not a whole safetensors file (one phrase), or None; reads only its header."""
    import json
    import struct

    try:
        size = path.stat().st_size
        with open(path, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                return f"not a safetensors file ({size} bytes: cut short or empty)"
            (n,) = struct.unpack("<Q", head)
            if n < 2 or n > min(size - 8, 100_000_000):
                return (
                    "not a safetensors file (its header length does not fit the file: cut short, "
                    "or other bytes under this name)"
                )
            header = json.loads(f.read(n))
    except OSError as e:
        return f"cannot be read ({e.strerror or e})"
    except (ValueError, UnicodeDecodeError):
        return "not a safetensors file (its header is not JSON: cut short, or other bytes under this name)"
    if not isinstance(header, dict):
        return "not a safetensors file (its header is not a JSON object)"
    end = 0
    for name, t in header.items():
        if name == "__metadata__":
            continue
        try:
            end = max(end, int(t["data_offsets"][1]))
        except (TypeError, KeyError, IndexError, ValueError):
            return f"not a safetensors file (tensor {name!r} has no data_offsets)"
    if 8 + n + end > size:
        return f"cut short: its tensors need {8 + n + end} bytes, the file has {size}"
    return None


def check_model(model: PathLike, flag: str = "--model", weights: bool = False, tokenizer: bool = False) -> Path | None:
    """A model argument is a folder holding config.json, or (when no such path exists) a hub id `org/name`.

    Every `*.safetensors` file in it must be whole (its header read, its tensors within the file: a
    truncated or garbage file was a safetensors traceback once loading began). With `weights`, a folder
    with a config.json must hold weights too; with `tokenizer`, a vocabulary (tokenizer.json,
    tokenizer.model, vocab.json, ...) that parses. All from the file headers, before anything loads.
    Returns the local folder (None for a hub id with no local copy)."""
    p = Path(model)
    if p.exists():
        if not p.is_dir():
            raise NavcotError(f"{flag} {p}: is a file, expected a model folder")
        if not (p / "config.json").is_file() and not (p / "adapter_config.json").is_file():
            raise NavcotError(f"{flag} {p}: not a model folder (no config.json in it)")
        folder = p
    else:  # a hub id must be cached (offline) or fetchable: one line naming both tries otherwise
        from .hub import resolve_model

        folder = resolve_model(str(model), flag)
        if not folder.is_dir():
            return None
    check_model_files(folder, f"{flag} {model}", weights=weights, tokenizer=tokenizer)
    return folder


def check_model_files(folder: Path, what: str, weights: bool = False, tokenizer: bool = False) -> None:
    """One line for a model folder whose files cannot load: a cut or garbage safetensors file, no
    weights (a config-only folder), no tokenizer or a tokenizer.json that is not JSON."""
    import json

    names = {e.name for e in folder.iterdir()}
    for name in sorted(n for n in names if n.endswith(".safetensors")):
        problem = safetensors_problem(folder / name)
        if problem:
            raise NavcotError(f"{what}: {name}: {problem}")
    index = next((n for n in ("model.safetensors.index.json", "pytorch_model.bin.index.json") if n in names), None)
    if index:
        try:
            shards = sorted(set(json.loads((folder / index).read_text(encoding="utf-8"))["weight_map"].values()))
        except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError):
            raise NavcotError(f"{what}: {index}: not a weight index (JSON with a 'weight_map')") from None
        missing = [s for s in shards if not (folder / s).is_file()]
        if missing:
            raise NavcotError(
                f"{what}: {index} names {missing[0]}, which is not in the folder"
                f"{f' ({len(missing)} of {len(shards)} shards missing)' if len(missing) > 1 else ''}"
            )
    is_model = "config.json" in names
    if (
        weights
        and is_model
        and not (names & set(WEIGHT_FILES))
        and not any(n.endswith((".safetensors", ".bin")) for n in names)
    ):
        raise NavcotError(
            f"{what}: holds no weights (config.json but no model.safetensors or pytorch_model.bin): "
            "a config-only folder; give the folder the weights were saved to"
        )
    if tokenizer and is_model:
        check_tokenizer_files(folder, names, what)


def check_new_tokens(folder: Path, max_new_tokens: int | None, flag: str = "--max-new-tokens") -> None:
    """A token budget the model's context can hold beside a prompt, judged from its config.json (10000000
    was a reshape traceback once decoding began)."""
    import json

    try:
        config = json.loads((folder / "config.json").read_bytes())
    except (OSError, ValueError):
        return  # a folder of another kind (an adapter): the loader's checks speak for it
    text = config.get("text_config") if isinstance(config.get("text_config"), dict) else config
    context = text.get("max_position_embeddings") or text.get("n_positions")
    if isinstance(context, int) and max_new_tokens is not None and max_new_tokens >= context:
        raise NavcotError(
            f"{flag} {max_new_tokens}: the model's context holds {context} tokens ({folder / 'config.json'}), "
            f"prompt and answer together; give fewer than {context}"
        )


def check_tokenizer_files(folder: Path, names: set[str], what: str) -> None:
    """A tokenizer's folder holds a vocabulary, and its tokenizer.json (when there is one) parses."""
    import json

    if not any(is_vocab_file(n) for n in names):
        raise NavcotError(
            f"{what}: holds no tokenizer (no tokenizer.json, tokenizer.model or vocab file): "
            "copy the tokenizer files of the model it came from into it"
        )
    if "tokenizer.json" in names:
        try:
            json.loads((folder / "tokenizer.json").read_bytes())
        except (ValueError, UnicodeDecodeError) as e:
            raise NavcotError(
                f"{what}: tokenizer.json is not valid JSON (cut short or overwritten?): {str(e).splitlines()[0][:120]}"
            ) from None


def check_tokenizer(folder: PathLike | None, flag: str = "--tokenizer") -> None:
    """A local tokenizer folder (build-sft --tokenizer): there, a folder, and holding a tokenizer."""
    if folder is None:
        return
    p = Path(folder)
    if not p.is_dir():
        raise NavcotError(
            f"{flag} {p}: {'is a file, expected' if p.exists() else 'not found; give'} a tokenizer folder"
        )
    check_tokenizer_files(p, {e.name for e in p.iterdir()}, f"{flag} {p}")


def read_model_type(model_dir: Path) -> str:
    """The config's model_type, read without loading anything."""
    import json

    f = Path(model_dir) / "config.json"
    if not f.exists():
        raise NavcotError(f"{model_dir}: not a transformers model folder (no config.json)")
    try:
        return json.loads(f.read_text()).get("model_type", "?")
    except ValueError as e:
        raise NavcotError(f"{f}: not JSON ({e})") from None
