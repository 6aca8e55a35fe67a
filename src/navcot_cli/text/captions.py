"""Caption stores: one text caption per discretized view (scan, viewpoint, view 0..35).

API (stable; other stages rely on it)::

    store = CaptionStore.open(source, data_dir=None)
    store.caption(scan, viewpoint, view) -> str      # NavcotError naming scan/viewpoint/view if missing
    store.has(scan, viewpoint, view) -> bool
    store.preload(scans)                             # load these scans now (otherwise lazily)
    store.records(scans=None) -> Iterator[Caption]   # canonical records
    import_captions(source, fmt, out, data_dir=None, scans=None) -> dict   # stats

`source` is one of
  * a canonical captions JSONL file (`records.Caption`): one line per view
    `{"scan", "viewpoint", "view" (0..35), "caption"}` (.jsonl or .jsonl.gz);
  * "langnav": LangNav's BLIP captions, `data_dir/captions/langnav/{scan}.json` =
    `{vp: {"0".."35": {"global_cap": str, "dense_cap": [...]}}}` (we use `global_cap`);
  * "navgpt": NavGPT's `data_dir/navgpt/observations_list/{scan}.json` (see below);
  * "navcot:DIR": NavCoT's released caption tree `DIR/{scan}/{vp}/{scan}_{vp}.json` =
    `{"{scan}_{vp}_{ix}": caption}`;
  * "langnav:DIR" / "navgpt:DIR": the same formats in another folder.

NavGPT stores 8 strings per viewpoint, one per 45 degree sector, each
"down: ...\\nmiddle: ...\\ntop: ...". Sector k covers absolute headings
(45k - 22.5, 45k + 22.5] degrees (NavGPT's `range_idx = int((heading - 22.5) // 45) + 1`),
so view (row r, column c) -- heading 30c degrees -- takes sector floor((30c + 22.5) / 45) mod 8
and the part for its row: row 0 (looking down, -30 deg) = "down", 1 = "middle", 2 = "top".
Columns 0..11 map to sectors 0,1,1,2,3,3,4,5,5,6,7,7.

Per-scan formats are read lazily, one scan file the first time a caption of that scan is
asked for; a canonical JSONL is read whole at open (one pass, ~0.5 s per 100k lines).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

from ..errors import NavcotError
from ..records import Caption, read_records, write_records

N_VIEWS = 36
NAVGPT_PARTS = ("down", "middle", "top")  # rows 0, 1, 2
FORMATS = ("jsonl", "langnav", "navgpt", "navcot")


def navgpt_sector(view: int) -> int:
    """NavGPT's 45 degree sector (0..7) that holds discretized view `view`'s heading."""
    col = view % 12
    return int((30 * col + 22.5) // 45) % 8


def _split_navgpt(text: str, source: str) -> dict[str, str]:
    parts = {}
    for line in text.split("\n"):
        key, sep, val = line.partition(":")
        if sep and key.strip() in NAVGPT_PARTS:
            parts[key.strip()] = val.strip()
    missing = [p for p in NAVGPT_PARTS if p not in parts]
    if missing:
        raise NavcotError(f"{source}: expected 'down:/middle:/top:' lines, missing {', '.join(missing)}")
    return parts


# ---------------------------------------------------------------- per-scan readers
# Each returns {viewpoint: [caption or None] * 36} for one scan file.


def _read_langnav_scan(path: Path) -> dict[str, list]:
    data = _load(path)
    out = {}
    for vp, views in data.items():
        if not isinstance(views, dict):
            raise NavcotError(f"{path}: viewpoint {vp}: expected an object of views")
        caps = [None] * N_VIEWS
        for k, v in views.items():
            ix = _view_ix(k, path, vp)
            cap = v.get("global_cap") if isinstance(v, dict) else v
            if not isinstance(cap, str):
                raise NavcotError(f"{path}: viewpoint {vp} view {k}: field 'global_cap' is missing or not text")
            caps[ix] = cap
        out[vp] = caps
    return out


def _read_navgpt_scan(path: Path) -> dict[str, list]:
    data = _load(path)
    out = {}
    for vp, sectors in data.items():
        if not isinstance(sectors, list) or len(sectors) != 8:
            raise NavcotError(f"{path}: viewpoint {vp}: expected a list of 8 sector strings")
        split = [_split_navgpt(s, f"{path}: viewpoint {vp} sector {k}") for k, s in enumerate(sectors)]
        out[vp] = [split[navgpt_sector(ix)][NAVGPT_PARTS[ix // 12]] for ix in range(N_VIEWS)]
    return out


def _read_navcot_scan(scan_dir: Path) -> dict[str, list]:
    scan = scan_dir.name
    out = {}
    for vp_dir in sorted(p for p in scan_dir.iterdir() if p.is_dir()):
        path = vp_dir / f"{scan}_{vp_dir.name}.json"
        if not path.exists():
            continue
        caps = [None] * N_VIEWS
        for key, cap in _load(path).items():
            prefix, _, ix = key.rpartition("_")
            if prefix != f"{scan}_{vp_dir.name}":
                raise NavcotError(f"{path}: key {key!r} is not '{scan}_{vp_dir.name}_<view>'")
            if not isinstance(cap, str):
                raise NavcotError(f"{path}: key {key!r}: caption is not text")
            caps[_view_ix(ix, path, vp_dir.name)] = cap
        out[vp_dir.name] = caps
    return out


def _load(path: Path):
    from ..files.reads import parse_json

    with open(path, encoding="utf-8") as f:
        return parse_json(f.read(), path)


def _view_ix(k, path, vp) -> int:
    try:
        ix = int(k)
    except (TypeError, ValueError):
        raise NavcotError(f"{path}: viewpoint {vp}: view {k!r} is not an integer 0..35") from None
    if not 0 <= ix < N_VIEWS:
        raise NavcotError(f"{path}: viewpoint {vp}: view {ix} is out of range 0..35")
    return ix


# ---------------------------------------------------------------- the store


class CaptionStore:
    """Captions for views, `{scan: {viewpoint: [caption|None] * 36}}`, filled per scan."""

    def __init__(self, fmt: str, root: Path | None, name: str):
        self.fmt = fmt
        self.root = root
        self.name = name  # for error messages
        self._scans: dict[str, dict[str, list]] = {}

    # -- construction
    @classmethod
    def open(cls, source: str | os.PathLike, data_dir: str | os.PathLike | None = None) -> CaptionStore:
        """A store for a source: 'langnav' / 'navgpt' (under the data folder), 'navcot:DIR', or a JSONL file
        (the folder or file `caption_source_path` names)."""
        path = caption_source_path(source, data_dir)
        fmt = str(source).partition(":")[0]
        if fmt in ("langnav", "navgpt", "navcot"):
            return cls(fmt, path, str(path))
        store = cls("jsonl", None, str(path))
        store._load_jsonl(path)
        return store

    def _load_jsonl(self, path) -> None:
        for _, rec in read_records(path, Caption):
            self._add(rec)

    def _add(self, rec: Caption) -> None:
        scan, vp, view, cap = rec.scan, rec.viewpoint, rec.view, rec.caption
        vps = self._scans.setdefault(scan, {})
        caps = vps.get(vp)
        if caps is None:
            caps = vps[vp] = [None] * N_VIEWS
        caps[view] = cap

    # -- per-scan loading
    def _scan(self, scan: str) -> dict[str, list]:
        got = self._scans.get(scan)
        if got is not None:
            return got
        if self.fmt == "jsonl":
            got = {}
        elif self.fmt == "navcot":
            d = self.root / scan
            got = _read_navcot_scan(d) if d.is_dir() else {}
        else:
            p = self.root / f"{scan}.json"
            got = {} if not p.exists() else (_read_langnav_scan(p) if self.fmt == "langnav" else _read_navgpt_scan(p))
        self._scans[scan] = got
        return got

    def preload(self, scans: Iterable[str]) -> CaptionStore:
        for s in sorted(set(scans)):
            self._scan(s)
        return self

    def scans(self) -> list[str]:
        """Scans this store can serve (for per-scan formats: the files present)."""
        if self.fmt == "jsonl":
            return sorted(self._scans)
        if self.fmt == "navcot":
            return sorted(p.name for p in self.root.iterdir() if p.is_dir())
        return sorted(p.stem for p in self.root.glob("*.json"))

    # -- lookups
    def has(self, scan: str, viewpoint: str, view: int) -> bool:
        caps = self._scan(scan).get(viewpoint)
        return caps is not None and 0 <= view < N_VIEWS and caps[view] is not None

    def caption(self, scan: str, viewpoint: str, view: int) -> str:
        caps = self._scan(scan).get(viewpoint)
        cap = caps[view] if caps is not None and 0 <= view < N_VIEWS else None
        if cap is None:
            what = "viewpoint" if caps is None else "view"
            raise NavcotError(
                f"{self.name}: no caption for scan {scan} viewpoint {viewpoint} view {view} "
                f"(this {what} is not in the captions)"
            )
        return cap

    def records(self, scans: Iterable[str] | None = None) -> Iterator[Caption]:
        for scan in sorted(scans) if scans is not None else self.scans():
            vps = self._scan(scan)
            for vp in sorted(vps):
                for ix, cap in enumerate(vps[vp]):
                    if cap is not None:
                        yield Caption(scan, vp, ix, cap)


def import_captions(
    source: str | os.PathLike,
    fmt: str,
    out: str | os.PathLike,
    data_dir: str | os.PathLike | None = None,
    scans: Iterable[str] | None = None,
) -> dict:
    """Convert captions in `fmt` (langnav | navgpt | navcot | jsonl) at `source` to a canonical JSONL.

    `source` is the format's folder (or, for langnav/navgpt, empty to use `data_dir`'s copy).
    With `data_dir`, every scan and viewpoint must be one of its navigation graphs.
    Returns {"out", "scans", "viewpoints", "views", "incomplete_viewpoints"}.
    """
    if fmt not in FORMATS:
        raise NavcotError(f"unknown caption format {fmt!r} (choose from {', '.join(FORMATS)})")
    spec = str(source) if fmt == "jsonl" else (f"{fmt}:{source}" if source else fmt)
    store = CaptionStore.open(spec, data_dir=data_dir)
    scan_list = sorted(set(scans)) if scans is not None else store.scans()
    if not scan_list:  # a wrong folder converted to an empty file and ended 0
        found = {"navcot": "no scan folders", "jsonl": "no caption lines"}.get(fmt, "no scan files")
        raise NavcotError(f"{spec}: no captions in it ({found})")
    graphs = _known_scans(scan_list, spec, data_dir) if data_dir is not None else None
    vps, incomplete = set(), set()

    def counted():
        for rec in store.records(scan_list):
            if graphs is not None and rec.viewpoint not in graphs[rec.scan]:
                raise NavcotError(
                    f"{spec}: viewpoint {rec.viewpoint!r} (view {rec.view}) is not in scan {rec.scan} of "
                    f"{data_dir}: captions of another version of the scans?"
                )
            vps.add((rec.scan, rec.viewpoint))
            yield rec

    n_views = write_records(out, counted())  # '-': standard output
    for scan in scan_list:
        for vp, caps in store._scan(scan).items():
            if any(c is None for c in caps):
                incomplete.add((scan, vp))
    return {
        "out": str(out),
        "scans": len(scan_list),
        "viewpoints": len(vps),
        "views": n_views,
        "incomplete_viewpoints": len(incomplete),
    }


def _known_scans(scans: list[str], spec: str, data_dir):
    """The data folder's graphs, once every scan of the captions is one of them."""
    from ..env.graph import NavGraphs

    graphs = NavGraphs.from_data_dir(data_dir)
    known = set(graphs.scans())
    unknown = [s for s in scans if s not in known]
    if unknown:
        raise NavcotError(
            f"{spec}: {len(unknown)} of {len(scans)} scans have no connectivity file in "
            f"{Path(data_dir) / 'connectivity'} (first: {unknown[0]!r}): captions of another dataset, or --data-dir "
            "of another one?"
        )
    return graphs


def caption_source_path(source: str | os.PathLike, data_dir: str | os.PathLike | None = None) -> Path:
    """The folder or file a caption source reads (for fingerprints), checked as `CaptionStore.open` checks it."""
    src = str(source)
    fmt, _, folder = src.partition(":")
    if fmt == "navcot" and not folder:
        raise NavcotError("caption source 'navcot' needs its folder: navcot:DIR")
    if fmt in ("langnav", "navgpt", "navcot"):
        if folder:
            root = Path(folder)
        else:
            if data_dir is None:
                raise NavcotError(f"caption source {fmt!r} needs a data folder (--data-dir)")
            sub = {"langnav": ("captions", "langnav"), "navgpt": ("navgpt", "observations_list")}[fmt]
            root = Path(data_dir).joinpath(*sub)
        if not root.is_dir():
            raise NavcotError(f"{root}: {fmt} caption folder not found")
        return root
    path = Path(src)
    if not path.is_file():
        raise NavcotError(
            f"{path}: captions file not found (give a captions JSONL, 'langnav', 'navgpt', or 'navcot:DIR')"
        )
    return path
