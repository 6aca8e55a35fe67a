"""A folder of pre-rendered views: where the image of one discretized view (scan, viewpoint, view) lives.

    VIEWS/{scan}/{viewpoint}/{view}.png     (or .jpg: a simulator dump, `navcot caption`'s `views` layout)

`view` is the simulator's view index 0..35 (12 * row + column: row 0/1/2 looks 30 deg down / level / up,
column k has heading 30k deg). A viewpoint folder needs only the views an agent is ever shown: those that
look at a navigable neighbour (`navcot data synthetic --views` writes just these). `navcot build-sft` and
`navcot rollout --observations images` read from here; `check_views` finds a missing image before
anything is written or loaded.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from ..errors import NavcotError

SUFFIXES = (".png", ".jpg")


def view_path(root: str | Path, scan: str, viewpoint: str, view: int) -> Path | None:
    """The image file of this view, or None when the folder has none."""
    base = Path(root) / scan / viewpoint
    for suffix in SUFFIXES:
        p = base / f"{view}{suffix}"
        if p.is_file():
            return p
    return None


def resolved_views(root: str | Path) -> Path:
    """The folder of views as an absolute path; a symbolic link loop is one line (resolving it was a traceback)."""
    from ..files.reads import link_problem

    root = Path(root)
    why = link_problem(root) if root.is_symlink() else None
    if why:
        raise NavcotError(f"views folder {why}")
    return root.resolve()


def check_views(root: str | Path, refs: Iterable[tuple[str, str, int]]) -> None:
    """Every view of `refs` has a readable image under `root`; otherwise one line naming the first missing or
    unreadable one (0-byte, random bytes, text, truncated, a decompression bomb: found here, not mid-run)."""
    root = Path(root)
    if not root.is_dir():
        raise NavcotError(f"{root}: views folder not found (expected {root}/SCAN/VIEWPOINT/VIEW.png)")
    for scan, vp, view in refs:
        path = view_path(root, scan, vp, view)
        if path is None:
            raise _wrong_layout(root, scan, vp) or missing_view(root, scan, vp, view)
        open_image(path, f"scan {scan}, viewpoint {vp}, view {view}", decode=False)


def views_hash(root: str | Path, refs: Iterable[tuple[str, str, int]], check: bool = True) -> str:
    """ "sha256:..." of the views `refs` names, by name and bytes: what a resume fingerprint holds, so a run whose
    view images changed is not continued. `check`: each must be there and readable (one line otherwise); without
    it, the views the folder lacks are left out (a rollout checks the views its own episodes show)."""
    import hashlib

    from ..files.fingerprint import file_sha256

    refs = sorted(set(refs))
    if check:
        check_views(root, refs)
    h = hashlib.sha256()
    for ref in refs:
        path = view_path(root, *ref)
        if path is not None:
            h.update(f"{'/'.join(map(str, ref))}\0{file_sha256(path)}\n".encode())
    return "sha256:" + h.hexdigest()


def _wrong_layout(root: Path, scan: str, vp: str) -> NavcotError | None:
    """A folder of views laid out otherwise (no scan folders, or images straight in a scan's folder), in words."""
    layout = f"expected {root}/SCAN/VIEWPOINT/VIEW.png"
    if not (root / scan).is_dir():
        found = sorted(p.name for p in root.iterdir())[:1]
        return NavcotError(
            f"{root}: not a folder of views laid out by scan: no folder {scan} in it "
            f"({'it holds ' + found[0] if found else 'it is empty'}; {layout})"
        )
    if not (root / scan / vp).is_dir():
        loose = sorted(p.name for p in (root / scan).iterdir() if p.suffix in SUFFIXES)[:1]
        if loose:
            return NavcotError(
                f"{root / scan}: images straight in a scan's folder ({loose[0]}), not in viewpoint folders ({layout})"
            )
    return None


def missing_view(root: str | Path, scan: str, vp: str, view: int) -> NavcotError:
    return NavcotError(
        f"{Path(root) / scan / vp / f'{view}.png'} or {view}.jpg: view image missing "
        f"(scan {scan}, viewpoint {vp}, view {view})"
    )


def load_view(root: str | Path, scan: str, viewpoint: str, view: int, size: int | None = None):
    """The view as an RGB PIL image, its longer side resized to `size` pixels (None: as stored)."""
    path = view_path(root, scan, viewpoint, view)
    if path is None:
        raise missing_view(root, scan, viewpoint, view)
    return fit_longer_side(open_image(path, f"scan {scan}, viewpoint {viewpoint}, view {view}"), size)


def open_image(path: Path, what: str, decode: bool = True):
    """The image file at `path` decoded as RGB, or one NavcotError naming the file and `what` it shows: a
    truncated, empty or non-image file, or a decompression bomb (more pixels than PIL's guard allows; it
    was a traceback, or gigabytes decoded), as every command that reads a view meets it. `decode=False`
    checks the file without decoding its pixels (its header, and a PNG's chunks whole) and returns None."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            pixels = img.size[0] * img.size[1]
            if Image.MAX_IMAGE_PIXELS and pixels > Image.MAX_IMAGE_PIXELS:  # PIL only warns up to twice that
                raise Image.DecompressionBombError(f"{pixels} pixels, over {Image.MAX_IMAGE_PIXELS}")
            if not decode:
                img.verify()
                if img.format == "JPEG" and not _ends_with_eoi(path):  # verify reads a JPEG's header only
                    with Image.open(path) as again:  # padding after the marker is allowed: decode to decide
                        again.load()
                return None
            return img.convert("RGB")
    except Image.DecompressionBombError as e:
        why = f"more pixels than navcot decodes ({str(e).split('(')[0].strip() or type(e).__name__})"
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as e:  # SyntaxError: PIL's broken PNG chunks
        why = f"not a readable image ({str(e).splitlines()[0][:120] if str(e) else type(e).__name__})"
    raise NavcotError(f"{path}: {why} ({what})")


def _ends_with_eoi(path: Path) -> bool:
    """A JPEG ends with its end-of-image marker FF D9 (a few padding bytes after it are allowed)."""
    with open(path, "rb") as f:
        f.seek(0, 2)
        f.seek(max(0, f.tell() - 64))
        return b"\xff\xd9" in f.read()


def fit_longer_side(img, size: int | None):
    """`img` (PIL) with its longer side resized to `size` pixels, the aspect kept (None: as it is)."""
    from PIL import Image

    if size is None or max(img.size) == size:
        return img
    scale = size / max(img.size)
    return img.resize((max(1, round(img.width * scale)), max(1, round(img.height * scale))), Image.BICUBIC)
