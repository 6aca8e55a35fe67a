"""`navcot score` vs a plain networkx script on all 2,349 R2R val_unseen episodes.

Both start from the shell (interpreter start, imports, graph loading and all
metrics included) and score the simulator's shortest-path agent log, turns in
place included (a repeated viewpoint is one more DTW row, as in HAMT). The
naive side is what the HAMT/DUET evaluation does: networkx graphs of the
split's scans, all-pairs Dijkstra per scan, then per-episode TL/NE/OSR/SR/SPL/
nDTW/SDTW/CLS in plain Python. Prints best-of-N wall times side by side, their
ratio (target <= 1.0), whether the numbers agree, and whether the scorer's
import pulls in torch, transformers or scipy (it must not).

    python bench/bench_score.py [--data-dir ../shared/data] [--repeats 5]

It scores with this checkout's sources (PYTHONPATH=src), whatever is installed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path


def naive(data_dir: Path, preds_file: Path, split: str) -> dict:
    import networkx as nx
    import numpy as np

    gt = {}
    for item in json.loads((data_dir / "R2R" / f"R2R_{split}.json").read_text()):
        for j in range(len(item["instructions"])):
            gt[f"{item['path_id']}_{j}"] = (item["scan"], item["path"])
    dist = {}
    for scan in sorted({s for s, _ in gt.values()}):
        data = json.loads((data_dir / "connectivity" / f"{scan}_connectivity.json").read_text())
        G = nx.Graph()
        for item in data:
            if item["included"]:
                for j, conn in enumerate(item["unobstructed"]):
                    if conn and data[j]["included"]:
                        p, q = item["pose"], data[j]["pose"]
                        w = math.dist((p[3], p[7], p[11]), (q[3], q[7], q[11]))
                        G.add_edge(item["image_id"], data[j]["image_id"], weight=w)
        dist[scan] = dict(nx.all_pairs_dijkstra_path_length(G))
    m = {k: [] for k in ("tl", "ne", "osr", "sr", "spl", "cls", "ndtw", "sdtw")}
    for item in json.loads(Path(preds_file).read_text()):
        scan, ref = gt[item["instr_id"]]
        d = dist[scan]
        path = [s[0] for s in item["trajectory"]]  # as logged: HAMT's eval_metrics does not collapse turns
        tl = sum(d[a][b] for a, b in zip(path[:-1], path[1:]))
        ref_len = sum(d[a][b] for a, b in zip(ref[:-1], ref[1:]))
        ne = d[path[-1]][ref[-1]]
        sr = float(ne < 3.0)
        dtw = np.inf * np.ones((len(path) + 1, len(ref) + 1))
        dtw[0][0] = 0
        for i in range(1, len(path) + 1):
            for j in range(1, len(ref) + 1):
                dtw[i][j] = d[path[i - 1]][ref[j - 1]] + min(dtw[i - 1][j], dtw[i][j - 1], dtw[i - 1][j - 1])
        ndtw = np.exp(-dtw[len(path)][len(ref)] / (3.0 * len(ref)))
        cov = np.mean([np.exp(-np.min([d[u][v] for v in path]) / 3.0) for u in ref])
        exp_len = cov * ref_len
        m["tl"].append(tl)
        m["ne"].append(ne)
        m["osr"].append(float(min(d[v][ref[-1]] for v in path) < 3.0))
        m["sr"].append(sr)
        m["spl"].append(sr * ref_len / max(tl, ref_len, 0.01))
        m["cls"].append(cov * exp_len / (exp_len + abs(exp_len - tl)))
        m["ndtw"].append(ndtw)
        m["sdtw"].append(sr * ndtw)
    out = {k: float(np.mean(v)) * (1 if k in ("tl", "ne") else 100) for k, v in m.items()}
    out["episodes"] = len(m["tl"])
    return out


SRC = Path(__file__).resolve().parents[1] / "src"
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), *filter(None, [os.environ.get("PYTHONPATH")])])}


def timed(cmd: list[str]) -> tuple[float, str]:
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, check=True, env=ENV)
    return time.perf_counter() - t, r.stdout


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data-dir", type=Path, default=None, help="default: $NAVCOT_DATA, else ../shared/data")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--naive", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.data_dir is None:
        sys.path.insert(0, str(SRC))
        from navcot_cli.datadir import find_data_dir

        args.data_dir = find_data_dir(SRC.parent, need=("connectivity", "R2R"))
        if args.data_dir is None:
            sys.exit("no data folder: set --data-dir or $NAVCOT_DATA")
    preds = args.data_dir / "R2R" / "agents" / "val_unseen_shortest_agent.json"
    if args.naive:
        print(json.dumps(naive(args.data_dir, preds, "val_unseen")))
        return

    # What the `navcot` console script runs, on this checkout's sources.
    ours_cmd = [
        sys.executable,
        "-c",
        "from navcot_cli.cli import main; main()",
        "score",
        str(preds),
        "--split",
        "val_unseen",
        "--data-dir",
        str(args.data_dir),
        "--json",
    ]
    naive_cmd = [sys.executable, __file__, "--naive", "--data-dir", str(args.data_dir)]
    ours_t, naive_t = [], []
    for _ in range(args.repeats):  # interleaved so machine load hits both alike
        t, ours_out = timed(ours_cmd)
        ours_t.append(t)
        t, naive_out = timed(naive_cmd)
        naive_t.append(t)
    a, b = json.loads(ours_out), json.loads(naive_out)
    agree = all(math.isclose(a[k], b[k], rel_tol=1e-9, abs_tol=1e-9) for k in b)

    imp = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import navcot_cli.cli.score, navcot_cli.evaluation.scorer"],
        capture_output=True,
        text=True,
        env=ENV,
    ).stderr
    heavy = sorted(
        {
            ln.split("|")[-1].strip().split(".")[0]
            for ln in imp.splitlines()
            if ln.split("|")[-1].strip().split(".")[0] in ("torch", "transformers", "scipy")
        }
    )

    print(f"{'':24}{'navcot score':>14}{'networkx script':>18}")
    print(f"{'best wall time (s)':24}{min(ours_t):>14.3f}{min(naive_t):>18.3f}")
    print(
        f"{'median wall time (s)':24}{sorted(ours_t)[len(ours_t) // 2]:>14.3f}"
        f"{sorted(naive_t)[len(naive_t) // 2]:>18.3f}"
    )
    print(f"ratio ours / naive (best): {min(ours_t) / min(naive_t):.2f}x   (target <= 1.0x)")
    print(f"ratio ours / naive (median): {sorted(ours_t)[len(ours_t) // 2] / sorted(naive_t)[len(naive_t) // 2]:.2f}x")
    print(
        f"episodes: {a['episodes']}   metrics agree: {agree}   SR {a['sr']:.1f} SPL {a['spl']:.1f} nDTW {a['ndtw']:.2f}"
    )
    print(f"torch/transformers/scipy imported by the CLI + scorer: {heavy or 'none'}")


if __name__ == "__main__":
    main()
