"""Check a command's inputs and outputs before any work: no command writes onto one of its inputs.

Every command calls `check_outputs` once, right after parsing and before it loads a model or
creates a file. It refuses, in one line:
- an output that is a directory where a file is expected (or a file where a folder is expected),
  or that sits under a file, or whose folder cannot be written;
- an output that is the same file as an input (compared by resolved path and by inode, so a
  symlink or a hard link to the input is caught too), including the split, connectivity and
  caption files of the data folder when the command reads that folder;
- an output file inside a folder the command reads (a model, an adapter: its hash would change);
- two outputs of one command that are the same file;
- a folder output (navcot builds it beside and swaps it in whole) that is `.`, the current folder or
  one above it, an input or a folder holding one, the data folder, one above it or one of its
  folders that holds its files, or a folder that is not navcot's to replace (`navcot_folders.folder_problem`:
  it must be absent, empty, or made by navcot and --overwrite given).
An input that is a directory where a file is expected is refused too (`check_inputs`).

Then every output is locked for the rest of the command (`output_locks.lock_output`): a second navcot
process on the same output fails at once. The checks create nothing (the lock lives in a per-user
folder, not beside the output): folders are made by the writers, after the checks passed.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

from .errors import NavcotError
from .model_files import WEIGHT_FILES, is_vocab_file, safetensors_problem

# The data folder's files that stages read (official layout); one level deep is enough for
# the splits and connectivity, two for captions/<source>/<scan>.json.
DATA_SUBDIRS = ("connectivity", "R2R", "R4R", "RxR", "REVERIE", "captions")

PathLike = str | os.PathLike


def _paths(items: Iterable[PathLike | None]) -> list[Path]:
    return [Path(p) for p in items if p is not None and str(p) != "-"]


def _first_existing_parent(p: Path) -> Path:
    q = p.absolute().parent
    while not q.exists():
        q = q.parent
    return q


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _check_writable(p: Path, flag: str, folder: bool) -> None:
    if p.is_symlink() and not p.exists():  # a loop, or a link to nothing: writing would replace the link
        from .checked_reads import path_problem

        raise NavcotError(f"{flag} {path_problem(p)}; give another path or remove the link")
    if p.exists():
        if folder and not p.is_dir():
            raise NavcotError(f"{flag} {p}: is a file, expected a folder")
        if not folder and p.is_dir():
            raise NavcotError(f"{flag} {p}: is a directory, expected a file")
        if not os.access(p, os.W_OK):
            raise NavcotError(f"{flag} {p}: not writable")
        return
    parent = _first_existing_parent(p)
    if not parent.is_dir():
        raise NavcotError(f"{flag} {p}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise NavcotError(f"{flag} {p}: cannot create it, {parent} is not writable")


def data_files(data_dir: PathLike) -> list[Path]:
    """The files a stage may read from the data folder (splits, connectivity, captions)."""
    root = Path(data_dir)
    out = []
    for sub in DATA_SUBDIRS:
        d = root / sub
        if not d.is_dir():
            continue
        for p in d.iterdir():
            if p.is_file():
                out.append(p)
            elif sub == "captions" and p.is_dir():
                out.extend(q for q in p.iterdir() if q.is_file())
    return out


def check_inputs(files: Iterable[PathLike | None] = (), folders: Iterable[PathLike | None] = ()) -> None:
    """Inputs that exist must be of the right kind (a file, a folder). Missing ones are the stage's to report."""
    for p in _paths(files):
        if p.is_dir():
            raise NavcotError(f"{p}: is a directory, expected a file")
    for p in _paths(folders):
        if p.exists() and not p.is_dir():
            raise NavcotError(f"{p}: is a file, expected a folder")


def check_outputs(
    files: Iterable[PathLike | None] = (),
    folders: Iterable[PathLike | None] = (),
    inputs: Iterable[PathLike | None] = (),
    data_dir: PathLike | None = None,
    flag: str = "--out",
    folder_flag: str | None = None,
    overwrite: bool = False,
    resume: bool = False,
    lock: bool = True,
    replaces: Iterable[PathLike | None] = (),
) -> None:
    """Refuse outputs that cannot be written or that are one of the inputs (see the module docstring),
    then lock them all for the rest of the command.

    `files` are output files (for a folder output, name the files it will write there too; a
    `(flag, path)` pair is a file another option names, and its errors name that option),
    `folders` output folders (named `folder_flag`, default `flag`; a file output under a folder output
    of another flag is refused, the folder would take it away); `inputs` the files and folders the
    command reads; `data_dir` the data folder it reads, whose split, connectivity and caption files then
    count as inputs. `overwrite`: the user allows replacing a folder navcot made (and a file of `replaces`
    this stage did not write); `resume`: the command continues its own folder (finetune --resume).
    `replaces`: the files of `files` the command writes whole (see `whole_file_problem`).
    """
    named = [x if isinstance(x, tuple) else (flag, x) for x in files]  # (flag, path): a file of another option
    flag_of = {Path(p): f for f, p in named if p is not None and str(p) != "-"}
    out_files, out_folders = _paths(p for _, p in named), _paths(folders)
    ins = _paths(inputs)
    fflag = folder_flag or flag
    for p in out_folders:  # first, so a folder that is a file is named as such
        _check_writable(p, fflag, folder=True)
        _check_folder(p, fflag, ins, data_dir, overwrite, resume)
        if folder_flag and folder_flag != flag:
            for f in out_files:
                if _inside(f, p):
                    raise NavcotError(
                        f"{fflag} {p}: holds {flag_of[f]} {f}, another output of this command; choose another folder"
                    )
    for p in out_files:
        _check_writable(p, flag_of[p], folder=False)
    check_inputs(files=[p for p in ins if not p.is_dir()])

    for i, a in enumerate(out_files):
        for b in out_files[i + 1 :]:
            if _same(a, b):
                raise NavcotError(
                    f"{flag_of[b]} {b}: the same file as another output of this command ({a})"
                    if flag_of[b] != flag_of[a]
                    else f"{flag_of[a]} {a}: the same file as another output of this command ({b})"
                )

    for out in out_files:  # its own writes would change a folder it reads (a rollout could never resume)
        for inp in ins:
            if inp.is_dir() and _inside(out, inp):
                raise NavcotError(
                    f"{flag_of[out]} {out}: inside {inp}, a folder this command reads (writing there changes "
                    "what it reads); choose a file outside it"
                )
    existing = [p for p in out_files if p.exists()]
    candidates = list(ins)
    if data_dir is not None and Path(data_dir).is_dir():
        candidates += data_files(data_dir)
    for out in existing:  # a file that does not exist yet cannot be an input
        for inp in candidates:
            if inp.is_file() and _same(out, inp):
                what = "an input of this command" if inp in ins else "a file of the data folder this command reads"
                raise NavcotError(f"{flag_of[out]} {out}: is {what} ({inp}); choose another output file")
    whole = _paths(replaces)
    for p in whole:  # after the checks above: an input named as output is refused as such, not "--overwrite"
        why = whole_file_problem(p, flag_of.get(p, flag), overwrite)
        if why:
            raise NavcotError(why)
    if lock:
        _lock_and_grant(out_files, out_folders, flag_of, fflag, overwrite)
    _card_when_written(whole)


def written_by(path: Path) -> str | None:
    """The stage its settings card (`<path>.run.json`) names as the writer of file `path`, if any; a file
    written whole from work files beside it (rollout's predictions: `<path>.episodes.jsonl`, or a launched
    run's `<stem>.rankRofN<suffix>.episodes.jsonl`) is their stage's, so the predictions of a navcot from
    before these cards resume as before."""
    import json

    from .fingerprint import card_path

    path = Path(path)
    work = [card_path(Path(str(path) + ".episodes.jsonl"))]
    work += sorted(path.parent.glob(f"{path.stem}.rank*of*{path.suffix}.episodes.jsonl.run.json"))
    for card in (card_path(path), *work):
        try:
            settings = json.loads(card.read_text(encoding="utf-8")).get("settings")
        except (OSError, ValueError, AttributeError, RecursionError):
            continue
        stage = settings.get("stage") if isinstance(settings, dict) else None
        if isinstance(stage, str):
            return stage
    return None


def whole_file_problem(p: Path, flag: str, overwrite: bool) -> str | None:
    """Why the running stage may not replace the file at `p` whole (one line), or None: a file that
    holds something (a user's notes, another stage's output: an LLM's landmarks) is replaced only when
    its settings card names this stage as its writer, or with --overwrite. Outside a CLI command (navcot
    called from Python) the caller decides."""
    from .fingerprint import card_path
    from .output_locks import current_stage

    stage = current_stage()
    if stage is None or overwrite or not p.is_file() or p.stat().st_size == 0:
        return None
    made_by = written_by(p)
    if made_by == stage:
        return None
    if made_by:
        return (
            f"{flag} {p}: holds the output of `navcot {made_by}` (its {card_path(p).name}), which `navcot {stage}` "
            "replaces only with --overwrite; choose another file or pass --overwrite"
        )
    return (
        f"{flag} {p}: holds a file no settings card ({card_path(p).name}) says `navcot {stage}` wrote; choose "
        "another file, or pass --overwrite to replace it"
    )


def _card_when_written(files: list[Path]) -> None:
    """When the running command ends, give each of `files` it wrote whole a settings card naming its stage
    (unless the stage wrote its own): the next run of another stage then knows whose file it is."""
    from .output_locks import command_context, current_stage

    ctx, stage = command_context(), current_stage()
    if ctx is None or stage is None or not files:
        return

    def stamp(p: Path):
        try:
            st = p.lstat()
        except OSError:
            return None
        import stat as st_mode

        return (st.st_ino, st.st_mtime_ns, st.st_size) if st_mode.S_ISREG(st.st_mode) else None  # not /dev/stdout

    before = {p: stamp(p) for p in files}

    def card_the_written() -> None:
        from . import __version__
        from .fingerprint import card_path
        from .jsonl import write_json

        for p, was in before.items():
            now = stamp(p)
            if now is None or now == was or written_by(p) == stage:
                continue
            try:
                write_json(card_path(p), {"navcot": __version__, "settings": {"stage": stage}}, indent=1)
            except OSError:
                pass  # the output is written; only the card that names its stage is missing

    ctx.call_on_close(card_the_written)


def _inside(p: Path, folder: Path) -> bool:
    """Is `p` the folder itself or under it (resolved paths: `..` and symlinks count)?"""
    a, f = Path(os.path.realpath(p)), Path(os.path.realpath(folder))
    return a == f or f in a.parents


def _check_folder(
    p: Path, flag: str, ins: list[Path], data_dir: PathLike | None, overwrite: bool, resume: bool
) -> None:
    """A folder output is built beside and swapped in whole: it must not hold anything the user keeps."""
    from .navcot_folders import folder_problem

    cwd = Path.cwd()
    if _inside(cwd, p):
        where = "the current folder" if _same(p, cwd) else "a folder above the current one"
        raise NavcotError(f"{flag} {p}: is {where}; navcot writes a whole new folder there: choose a new folder")
    for inp in ins:
        if _inside(inp, p):
            what = "is an input of this command" if _same(inp, p) else f"holds {inp}, an input of this command"
            raise NavcotError(f"{flag} {p}: {what}; choose another folder")
    if data_dir is not None and Path(data_dir).exists():
        if _inside(data_dir, p):
            what = "is" if _same(p, data_dir) else "holds"
            raise NavcotError(
                f"{flag} {p}: {what} the data folder {data_dir} this command reads; choose another folder"
            )
        for f in data_files(data_dir):
            if _inside(f, p):
                raise NavcotError(
                    f"{flag} {p}: holds {f}, a file of the data folder this command reads; choose another folder"
                )
    why = folder_problem(p, overwrite, flag, resume=resume)
    if why:
        raise NavcotError(why)


def launched_rank() -> int:
    """This process's rank under `accelerate launch` / `torchrun` (0 otherwise): rank 0 holds the locks
    and writes the folders."""
    try:
        return int(os.environ.get("RANK", "0")) if int(os.environ.get("WORLD_SIZE", "1")) > 1 else 0
    except ValueError:
        return 0


def _lock_and_grant(
    out_files: list[Path], out_folders: list[Path], flag_of: dict[Path, str], fflag: str, overwrite: bool
) -> None:
    from .output_locks import grant_replace, lock_output, release_outputs

    if launched_rank() != 0:
        return
    # A folder's own files go with its lock; the rest are locked by their own path.
    own = [f for f in out_files if not any(_inside(f, d) for d in out_folders)]
    try:
        for d in out_folders:
            lock_output(d, fflag)
        for f in own:
            lock_output(f, flag_of[f])
    except BaseException:
        release_outputs()
        raise
    if overwrite:
        for d in out_folders:
            grant_replace(d)
    _release_with_command(release_outputs)


def _release_with_command(release) -> None:
    """Give the locks back when the running CLI command ends (also in-process, e.g. under a test
    runner), or at exit outside a command."""
    from .output_locks import command_context

    ctx = command_context()
    if ctx is not None:
        ctx.call_on_close(release)
        return
    import atexit

    atexit.register(release)


_HUB_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")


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
        from .models.hub import resolve_model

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


def check_threads(threads: int | None, flag: str = "--threads") -> None:
    """--threads is at most this machine's CPU count (100000 made torch's thread pool exhaust memory)."""
    if threads is None:
        return
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    if threads < 1 or threads > cpus:
        raise NavcotError(
            f"{flag} {threads}: this machine gives navcot {cpus} CPU{'s' if cpus != 1 else ''}; "
            f"give 1 to {cpus} (or leave it out for torch's choice)"
        )
