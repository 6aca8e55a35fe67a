"""A small synthetic world in the official data layout, for tests and for the demo without data.

`make_synthetic_world(out_dir)` writes, like the real downloads:

    connectivity/{scan}_connectivity.json   one entry per viewpoint: image_id, pose (row-major 4x4,
                                            camera at pose[3], pose[7], pose[11]), included,
                                            visible[N], unobstructed[N], height
    connectivity/scans.txt
    R2R/R2R_{train,val_seen,val_unseen,test}.json   {scan, path_id, path, heading, distance,
                                            instructions: [3 strings]}
    captions/langnav/{scan}.json            {vp: {"0".."35": {"global_cap", "dense_cap": []}}}
    REVERIE/BBox.tar.gz                     BBox/{scan}_{vp}.json: each viewpoint's object (names only)
    RxR/rxr_{train,val_seen,val_unseen}_guide.jsonl.gz   RxR guide lines {instruction_id, path_id, scan,
                                            path, heading, instruction, language, ...}: walks that are
                                            not shortest paths, each path in en-US, en-IN and one of
                                            hi-IN / te-IN (the non-English lines the RxR loader drops)
    SYNTHETIC.md                            says what this is
    views/{scan}/{vp}/{view}.png            with `views=True` only: the image of every view that looks at a
                                            neighbour (`synthetic_views`: room colour + object shape), the
                                            folder-of-views layout of `env.views`

Each scan is a jittered grid of rooms (a random spanning tree of the 4-neighbour grid plus a
few extra doors, so every viewpoint is reachable). Every viewpoint is a room type with one
object (objects differ within a scan while there are enough of them; no two viewpoints alike
in both). The caption of the view that looks at a neighbour names the neighbour's room and
object; other views show the walls, floor or ceiling of the room itself. Paths are shortest
paths of 3-6 moves; instructions name every place the path enters, in order, by its object (one
landmark per move), so an agent that reads captions can follow them move by move (tests/navigation/
test_learnability.py: a reader of the prompt text alone gets every step right). Train and
val_seen use the first scans, val_unseen the rest.
RxR paths are drawn from their own random stream, so the R2R files do not depend on them.
Same arguments and seed -> byte-identical files.
"""

from __future__ import annotations

import hashlib
import json
import math
import random
from pathlib import Path

from .synthetic_views import write_views
from .synthetic_words import OBJECTS, ROOMS


def _vp_id(scan: str, i: int) -> str:
    return hashlib.md5(f"{scan}/{i}".encode()).hexdigest()  # 32 hex digits, like Matterport ids


def _scan_layout(rng: random.Random, rows: int, cols: int, spacing: float = 2.5):
    n = rows * cols
    pos = [
        (c * spacing + rng.uniform(-0.4, 0.4), r * spacing + rng.uniform(-0.4, 0.4), 1.5)
        for r in range(rows)
        for c in range(cols)
    ]
    grid = [(a, b) for a in range(n) for b in range(a + 1, n) if (b == a + 1 and b % cols) or b == a + cols]
    rng.shuffle(grid)
    parent = list(range(n))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    edges = set()
    for a, b in grid:  # Kruskal on random order: a spanning tree
        ra, rb = find(a), find(b)
        if ra != rb:
            parent[ra] = rb
            edges.add((a, b))
    for a, b in grid:  # a few extra doors make loops
        if (a, b) not in edges and rng.random() < 0.3:
            edges.add((a, b))
    return pos, sorted(edges)


def _places(rng: random.Random, n: int) -> tuple[list[str], list[str]]:
    """Each viewpoint's room and object. Rooms repeat (a flat has two bedrooms); objects repeat only
    when a scan has more viewpoints than there are objects, and no two viewpoints share both: every
    caption, and every place an instruction names, is one viewpoint (two identical options could not
    be told apart by any agent)."""
    objs = [o for _ in range(-(-n // len(OBJECTS))) for o in rng.sample(OBJECTS, len(OBJECTS))][:n]
    rooms: list[str] = []
    for o in objs:
        taken = {r for r, o2 in zip(rooms, objs) if o2 == o}
        rooms.append(rng.choice([r for r in ROOMS if r not in taken] or ROOMS))  # > 192 viewpoints: pairs repeat
    return rooms, objs


def _caption_views(scan: str, ids, pos, nbrs, rooms, objs):
    """36 captions per viewpoint: the view that looks at a neighbour describes that neighbour."""
    import numpy as np

    from ..env.geometry import candidates, start_state
    from ..env.graph import ScanGraph

    g = ScanGraph(scan=scan, ids=ids, positions=np.array(pos), neighbors=nbrs, heights=np.full(len(ids), 1.5))
    out = {}
    for i, vp in enumerate(ids):
        views = {}
        for v in range(36):
            row = v // 12
            part = {0: "the floor of", 1: "a wall of", 2: "the ceiling of"}[row]
            views[v] = f"{part} a {rooms[i]} with a {objs[i]}" if row == 1 else f"{part} a {rooms[i]}"
        for c in candidates(g, start_state(scan, vp, 0.0)):
            j = g.ix(c.viewpoint)
            views[c.view_index] = f"a {rooms[j]} with a {objs[j]}"
        out[vp] = {str(v): {"global_cap": views[v], "dense_cap": []} for v in range(36)}
    return out, g


def _instruction(rng: random.Random, g, path, rooms, objs, variant: int) -> str:
    """Name every place the path enters, in order, by its object alone (objects differ within a scan),
    so each move can be read off the instruction and the options, and each move has one landmark.

    Two landmarks per move (the first version of this world named "the bedroom with the table") left the
    imagination label to a coin flip: the landmark most similar to the next view was the room 58% of the
    time and the object 42%, by quirks of the sentence model, and the trained agent wrote a prior instead.
    An instruction that skips places (the version before named 3 of up to 6) leaves the skipped moves to
    chance: no agent can learn them. The captions still name room and object.
    """
    idx = [g.ix(v) for v in path]
    *via, last = idx[1:]
    verbs = ["walk", "go", "head"]
    verb = verbs[rng.randrange(3)]
    if variant == 0:
        steps = [f"{verb} to the {objs[via[0]]}"] if via else []
        steps += [f"go past the {objs[i]}" for i in via[1:]]
        text = ", ".join(steps + [f"stop next to the {objs[last]}."])
        return text[0].upper() + text[1:]
    if variant == 1:
        steps = [
            f"{'Starting at the ' + objs[idx[0]] + ', ' if k == 0 else ''}pass the {objs[i]}" for k, i in enumerate(via)
        ]
        return ", ".join(steps + [f"and wait by the {objs[last]}."])
    steps = [f"{verb.capitalize()} to the {objs[i]}." if k == 0 else f"Then the {objs[i]}." for k, i in enumerate(via)]
    return " ".join(steps + [f"Stop at the {objs[last]}."])


# Not real translations: enough that a language filter has something to drop.
_NON_ENGLISH = {"hi-IN": "{room} की ओर चलिए, {obj} के पास रुकिए।", "te-IN": "{room} వైపు నడవండి, {obj} దగ్గర ఆగండి."}


def _rxr_walk(rng: random.Random, g, moves: int) -> list[str]:
    """A walk of `moves` steps that never steps straight back (RxR paths are not shortest paths)."""
    path = [rng.choice(g.ids)]
    while len(path) <= moves:
        options = [v for v in g.adjacent(path[-1]) if len(path) < 2 or v != path[-2]] or g.adjacent(path[-1])
        path.append(rng.choice(options))
    return path


def _write_rxr(out: Path, world: dict, seen: list[str], unseen: list[str], npaths: dict, seed: int) -> dict:
    """RxR guide files, gzip'd JSON lines as Google ships them (mtime 0: byte-stable)."""
    import gzip

    rng = random.Random(f"rxr/{seed}")
    counts = {}
    iid, pid = 0, 0
    for split, pool in (("train", seen), ("val_seen", seen), ("val_unseen", unseen)):
        lines = []
        for _ in range(npaths[split]):
            scan = rng.choice(pool)
            g, rooms, objs = world[scan]
            path = _rxr_walk(rng, g, rng.randint(4, 8))
            heading = round(rng.uniform(0, 2 * math.pi), 4)
            last = g.ix(path[-1])
            other = rng.choice(sorted(_NON_ENGLISH))
            for lang in ("en-US", "en-IN", other):
                text = (
                    _instruction(rng, g, path, rooms, objs, 0 if lang == "en-US" else 1)
                    if lang.startswith("en")
                    else _NON_ENGLISH[lang].format(room=rooms[last], obj=objs[last])
                )
                lines.append(
                    {
                        "instruction_id": iid,
                        "path_id": pid,
                        "scan": scan,
                        "path": path,
                        "heading": heading,
                        "instruction": text,
                        "language": lang,
                        "annotator_id": iid % 7,
                        "edit_distance": 0.0,
                    }
                )
                iid += 1
            pid += 1
        p = out / "RxR" / f"rxr_{split}_guide.jsonl.gz"
        p.parent.mkdir(parents=True, exist_ok=True)
        with open(p, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz:
            gz.write("".join(json.dumps(x, ensure_ascii=False) + "\n" for x in lines).encode("utf-8"))
        counts[split] = len(lines)
    return counts


def _write_bbox(path: Path, world: dict) -> None:
    """REVERIE-style object annotations `BBox/{scan}_{vp}.json` = {vp: {objId: {name, visible_pos, bbox2d}}}
    (the offline landmark extractor reads its object names from here). Byte-stable: mtimes are 0."""
    import gzip
    import io
    import tarfile

    path.parent.mkdir(parents=True, exist_ok=True)
    with (
        open(path, "wb") as raw,
        gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as gz,
        tarfile.open(fileobj=gz, mode="w") as tf,
    ):
        for scan, (g, _rooms, objs) in world.items():
            for i, vp in enumerate(g.ids):
                data = json.dumps(
                    {
                        vp: {
                            str(i): {
                                "name": objs[i],
                                "visible_pos": list(range(12, 24)),
                                "bbox2d": [[100, 100, 50, 50]] * 12,
                            }
                        }
                    }
                ).encode()
                info = tarfile.TarInfo(f"BBox/{scan}_{vp}.json")
                info.size, info.mtime = len(data), 0
                tf.addfile(info, io.BytesIO(data))


def make_synthetic_world(
    out_dir: str | Path,
    scans: int = 6,
    unseen_scans: int = 2,
    rows: int = 4,
    cols: int = 4,
    train_paths: int = 40,
    val_paths: int = 10,
    seed: int = 0,
    views: bool = False,
) -> dict:
    """Write the world under `out_dir` (with `views`, also its view images); return counts."""
    rng = random.Random(seed)  # one stream for the whole world, drawn in this order: scans, then splits
    out = Path(out_dir)
    names = [f"synth{k:02d}x{seed:04d}" for k in range(scans)]
    world = {scan: _write_scan(rng, out, scan, rows, cols) for scan in names}
    (out / "connectivity" / "scans.txt").write_text("\n".join(names) + "\n")
    _write_bbox(out / "REVERIE" / "BBox.tar.gz", world)

    seen, unseen = names[: scans - unseen_scans], names[scans - unseen_scans :]
    splits = (
        ("train", seen, train_paths),
        ("val_seen", seen, val_paths),
        ("val_unseen", unseen, val_paths),
        ("test", unseen, val_paths),
    )
    counts = _write_r2r_splits(rng, out, world, splits, seed)
    rxr = _write_rxr(out, world, seen, unseen, counts, seed)
    images = {}
    if views:  # drawn from the world as it is, no random draws: every other file stays the same
        images = {"view_images": write_views(out / "views", world)}
    (out / "SYNTHETIC.md").write_text(
        "# A synthetic navcot world\n\nGenerated by `navcot_cli.datasets.synthetic.make_synthetic_world` "
        f"(seed {seed}): {scans} scans of {rows}x{cols} rooms, R2R-format splits {counts}, RxR guide lines {rxr} "
        "(a third of them not English). Not real data.\n"
    )
    return {
        "scans": scans,
        "viewpoints": scans * rows * cols,
        **{f"{k}_paths": v for k, v in counts.items()},
        **{f"rxr_{k}_guides": v for k, v in rxr.items()},
        **images,
    }


def _write_scan(rng: random.Random, out: Path, scan: str, rows: int, cols: int) -> tuple:
    """One scan's connectivity and captions written; returns (graph, rooms, objects) for its episodes."""
    from ..files.atomic import write_json

    pos, edges = _scan_layout(rng, rows, cols)
    n = len(pos)
    ids = [_vp_id(scan, i) for i in range(n)]
    nbrs = [sorted({b for a, b in edges if a == i} | {a for a, b in edges if b == i}) for i in range(n)]
    rooms, objs = _places(rng, n)
    conn = []
    for i in range(n):
        x, y, z = pos[i]
        pose = [1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, y, 0.0, 0.0, 1.0, z, 0.0, 0.0, 0.0, 1.0]
        unob = [j in nbrs[i] for j in range(n)]
        conn.append(
            {
                "image_id": ids[i],
                "pose": pose,
                "included": True,
                "visible": unob,
                "unobstructed": unob,
                "height": 1.5,
            }
        )
    write_json(out / "connectivity" / f"{scan}_connectivity.json", conn)
    caps, g = _caption_views(scan, ids, pos, nbrs, rooms, objs)
    write_json(out / "captions" / "langnav" / f"{scan}.json", caps)
    return g, rooms, objs


def _write_r2r_splits(rng: random.Random, out: Path, world: dict, splits: tuple, seed: int) -> dict[str, int]:
    """R2R/R2R_{split}.json for each (split, scans, paths) of `splits`: shortest paths of 4 to 7 viewpoints,
    three instructions each (test: the start only); returns the paths per split."""
    from ..files.atomic import write_json

    counts = {}
    pid = 1000 * (seed + 1)
    for split, pool, npaths in splits:
        entries = []
        while len(entries) < npaths:
            scan = rng.choice(pool)
            g, rooms, objs = world[scan]
            a, b = rng.sample(g.ids, 2)
            path = g.shortest_path(a, b)
            if not 4 <= len(path) <= 7:
                continue
            pid += 1
            entry = {
                "distance": round(g.path_length(path), 3),
                "scan": scan,
                "path_id": pid,
                "path": path if split != "test" else path[:1],
                "heading": round(rng.uniform(0, 2 * math.pi), 4),
                "instructions": [_instruction(rng, g, path, rooms, objs, v) for v in range(3)],
            }
            entries.append(entry)
        write_json(out / "R2R" / f"R2R_{split}.json", entries)
        counts[split] = len(entries)
    return counts
