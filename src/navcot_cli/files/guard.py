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
  folders that holds its files, or a folder that is not navcot's to replace (`folders.folder_problem`:
  it must be absent, empty, or made by navcot and --overwrite given).
An input that is a directory where a file is expected is refused too (`check_inputs`).

Then every output is locked for the rest of the command (`locks.lock_output`): a second navcot
process on the same output fails at once. The checks create nothing (the lock lives in a per-user
folder, not beside the output): folders are made by the writers, after the checks passed.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from ..errors import NavcotError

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
        from .reads import path_problem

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
    from .reads import is_pipe, link_problem

    for p in _paths([*files, *folders]):  # a link loop was a traceback where the path was first resolved
        why = link_problem(p) if p.is_symlink() and not is_pipe(p) else None
        if why:
            raise NavcotError(why)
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
    from .locks import current_stage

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
    from .locks import command_context, current_stage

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
        from .atomic import write_json
        from .fingerprint import card_path, make_card

        for p, was in before.items():
            now = stamp(p)
            if now is None or now == was or written_by(p) == stage:
                continue
            try:
                write_json(card_path(p), make_card({"stage": stage}), indent=1)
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
    from .folders import folder_problem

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


def _lock_and_grant(
    out_files: list[Path], out_folders: list[Path], flag_of: dict[Path, str], fflag: str, overwrite: bool
) -> None:
    from .locks import grant_replace, launched_rank, lock_output, release_outputs

    if launched_rank()[0] != 0:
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
    from .locks import command_context

    ctx = command_context()
    if ctx is not None:
        ctx.call_on_close(release)
        return
    import atexit

    atexit.register(release)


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
