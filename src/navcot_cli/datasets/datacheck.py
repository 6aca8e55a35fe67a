"""What a data folder holds and whether it is usable: `navcot data check`.

Checks the navigation graphs, every split file it finds (R2R, R4R, RxR,
REVERIE v1/v2) against them (scans present, every path viewpoint known), and
the caption sources' coverage. A split the user names must be loadable and
fully covered, otherwise the check fails.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..datasets import load_episodes
from ..env.graph import NavGraphs
from ..errors import NavcotError


@dataclass
class Row:
    what: str
    status: str  # "ok" | "missing" | "invalid" | "info"
    detail: str


@dataclass
class CheckReport:
    rows: list[Row] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)  # reasons the check fails

    def add(self, what: str, status: str, detail: str, fatal: bool = False) -> None:
        self.rows.append(Row(what, status, detail))
        if fatal:
            self.failed.append(f"{what}: {detail}")


def _split_names(data_dir: Path) -> list[tuple[str, str]]:
    found = []
    for p in sorted((data_dir / "R2R").glob("R2R_*.json")):
        found.append(("r2r", p.stem[len("R2R_") :]))
    for p in sorted((data_dir / "R4R").glob("R4R_*.json")):
        found.append(("r4r", p.stem[len("R4R_") :]))
    for p in sorted((data_dir / "RxR").glob("rxr_*_guide.jsonl.gz")):
        found.append(("rxr", p.name[len("rxr_") : -len("_guide.jsonl.gz")]))
    for v in ("v1", "v2"):
        for p in sorted((data_dir / "REVERIE" / v).glob("REVERIE_*.json")):
            found.append(("reverie", f"{v}/{p.stem[len('REVERIE_') :]}"))
    return found


def _check_split(
    report: CheckReport, graphs: NavGraphs, scans: set[str], data_dir: Path, ds: str, split: str, named: bool
):
    what = f"{ds} {split}"
    version = None
    if ds == "reverie" and "/" in split:  # "v1/val_seen": a row label here, --version on the command line
        version, split = split.split("/", 1)
    try:
        episodes = load_episodes(data_dir, ds, split, version=version)
    except NavcotError as e:
        report.add(what, "missing" if "not found" in str(e) else "invalid", str(e), fatal=named)
        return
    ep_scans = {e.scan for e in episodes}
    bad_scans = sorted(ep_scans - scans)
    unknown = sum(1 for e in episodes if e.scan in scans for v in (e.path or []) if v not in graphs[e.scan])
    # the rule score applies to a trajectory (ScanGraph.first_jump): an annotated path moves along edges
    jumps = [
        (e, j) for e in episodes if e.scan in scans and e.path and (j := graphs[e.scan].first_jump(e.path)) is not None
    ]
    # One annotated entry per path_id (R2R/R4R) or id (REVERIE, several objects share a path_id).
    entries = len({str(e.path_id) if ds == "rxr" else e.instr_id.rsplit("_", 1)[0] for e in episodes})
    detail = f"{entries} {'paths' if ds != 'reverie' else 'entries'}, {len(episodes)} episodes, {len(ep_scans)} scans"
    if not any(e.has_ground_truth for e in episodes):
        detail += " (no ground truth)"
    if bad_scans or unknown or jumps:
        problems = []
        if bad_scans or unknown:
            problems.append(
                f"{len(bad_scans)} scans missing from connectivity/ ({', '.join(bad_scans[:3])}), "
                f"{unknown} unknown viewpoints"
            )
        if jumps:
            (e, (a, b)) = jumps[0]
            n = len({x.instr_id.rsplit("_", 1)[0] for x, _ in jumps})  # a path's instructions share it
            problems.append(
                f"{n} path{'s' if n > 1 else ''} jumping between viewpoints that are not adjacent "
                f"(instr_id {e.instr_id}: {a} to {b})"
            )
        report.add(what, "invalid", f"{detail}; {'; '.join(problems)}", fatal=True)
    else:
        report.add(what, "ok", detail)


def check_data(data_dir: Path, named: list[tuple[str, str]] = (), deep_captions: bool = False) -> CheckReport:
    data_dir = Path(data_dir)
    report = CheckReport()
    if not data_dir.is_dir():
        report.add("data folder", "missing", f"{data_dir} not found (set --data-dir or $NAVCOT_DATA)", fatal=True)
        return report
    try:
        graphs = NavGraphs.from_data_dir(data_dir)
    except NavcotError as e:
        report.add("connectivity", "missing", str(e), fatal=True)
        return report
    scans = set(graphs.scans())
    n_vps = sum(len(graphs[s].ids) for s in sorted(scans))
    report.add(
        "connectivity",
        "ok" if scans else "missing",
        f"{len(scans)} scans, {n_vps} included viewpoints",
        fatal=not scans,
    )

    named = [(d.lower(), s) for d, s in named]
    for ds, split in sorted(set(_split_names(data_dir)) | set(named)):
        _check_split(report, graphs, scans, data_dir, ds, split, (ds, split) in named)
    if not (data_dir / "R4R").is_dir():
        report.add("r4r", "info", "no R4R/ folder: R4R splits are generated from R2R on demand")
    bbox = data_dir / "REVERIE" / "BBox.tar.gz"
    if (data_dir / "REVERIE").is_dir():
        report.add("REVERIE BBox", "ok" if bbox.exists() else "missing", str(bbox), fatal=not bbox.exists())

    _check_captions(report, data_dir, scans, deep_captions)
    if (data_dir / "views").is_dir():
        _check_views(report, data_dir / "views", graphs)
    return report


def _check_views(report: CheckReport, root: Path, graphs) -> None:
    """DATA/views (what --observations images shows): the option views of every viewpoint, by file name (each
    stage reads the images it shows, before it writes)."""
    from ..env.geometry import option_views
    from ..env.views import view_path

    refs = list(option_views(graphs, graphs.scans()))
    gaps = [r for r in refs if view_path(root, *r) is None]
    detail = f"{len(refs) - len(gaps)}/{len(refs)} option views of {len(graphs.scans())} scans"
    if gaps:
        scan, vp, view = gaps[0]
        detail += f"; missing {len(gaps)}, the first {root / scan / vp / f'{view}.png'}"
    report.add("views", "missing" if gaps else "ok", detail)


def _check_captions(report: CheckReport, data_dir: Path, scans: set[str], deep: bool) -> None:
    root = data_dir / "captions"
    if not root.is_dir():
        report.add("captions", "missing", f"{root} not found (no caption source)")
        return
    langnav = root / "langnav"
    if langnav.is_dir():
        have = {p.stem for p in langnav.glob("*.json")} & scans
        detail = f"{len(have)}/{len(scans)} scans"
        if deep:  # read every file: views with a caption out of 36 per viewpoint
            n_views = total = 0
            for s in sorted(have):
                with open(langnav / f"{s}.json", encoding="utf-8") as f:
                    caps = json.load(f)
                total += 36 * len(NavGraphs.from_data_dir(data_dir)[s].ids)
                n_views += sum(1 for vp in caps.values() for c in vp.values() if c.get("global_cap"))
            detail += f", {n_views}/{total} views captioned"
        report.add("captions langnav", "ok" if have else "missing", detail)
    for p in sorted(root.glob("*.jsonl")):
        n, covered = 0, set()
        with open(p, encoding="utf-8") as f:
            for line in f:
                if line.strip():
                    n += 1
                    try:
                        covered.add(json.loads(line).get("scan"))
                    except (json.JSONDecodeError, AttributeError, RecursionError):
                        report.add(f"captions {p.name}", "invalid", f"{p}:{n}: not a JSON object")
                        break
        report.add(f"captions {p.name}", "ok", f"{n} views, {len(covered & scans)}/{len(scans)} scans")
