"""`accelerate launch --num_processes 2 navcot rollout` on CPU = the single-process rollout.

Each process takes its shard (RANK / WORLD_SIZE from the launcher) and rank 0 merges. Marked
`servers` (make test-servers): two launched processes each load torch, tens of seconds here.
On a CPU-only machine accelerate needs `--multi_gpu` to start N processes (its torchrun launcher;
without it `accelerate launch` starts one) and ACCELERATE_USE_CPU keeps them off CUDA.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.servers
REPO = Path(__file__).resolve().parents[2]


def test_two_processes_equal_one(tmp_path):
    from navcot_cli.datasets import load_episodes
    from navcot_cli.datasets.synthetic import make_synthetic_world
    from navcot_cli.models.weights.tiny import make_tiny_llama

    world = tmp_path / "world"
    make_synthetic_world(world, scans=4, train_paths=10, val_paths=3, seed=0)
    texts = [e.instruction for e in load_episodes(world, "r2r", "train")] + [
        "Imagination: kitchen. Filtered observation: B matches the imagination. Action: B."
    ] * 10
    model = make_tiny_llama(tmp_path / "m", texts, vocab_size=300, hidden_size=32, num_layers=1, seed=0)
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "ACCELERATE_USE_CPU": "1", "OMP_NUM_THREADS": "1"}
    common = [
        "rollout",
        "--split",
        "val_unseen",
        "--data-dir",
        str(world),
        "--model",
        str(model),
        "--threads",
        "1",
        "--max-moves",
        "3",
        "--quiet",
    ]
    one = tmp_path / "one.json"
    subprocess.run(
        [sys.executable, "-m", "navcot_cli", *common, "--out", str(one), "--reasoning", str(tmp_path / "one.steps")],
        check=True,
        env=env,
        cwd=REPO,
    )
    accelerate = shutil.which("accelerate", path=str(Path(sys.executable).parent)) or "accelerate"
    two = tmp_path / "two.json"
    r = subprocess.run(
        [
            accelerate,
            "launch",
            "--multi_gpu",
            "--num_processes",
            "2",
            "--num_machines",
            "1",
            "--mixed_precision",
            "no",
            "--dynamo_backend",
            "no",
            "-m",
            "navcot_cli",
            *common,
            "--out",
            str(two),
            "--reasoning",
            str(tmp_path / "two.steps"),
            "--json",
        ],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(two.read_text()) == json.loads(one.read_text())  # merged by rank 0, split order
    assert (tmp_path / "two.steps").read_text() == (tmp_path / "one.steps").read_text()
    shards = sorted(p.name for p in tmp_path.glob("two.rank*of2.json"))
    assert shards == ["two.rank0of2.json", "two.rank1of2.json"]
    eps = [json.loads(p.read_text()) for p in sorted(tmp_path.glob("two.rank*of2.json"))]
    assert len(eps[0]) + len(eps[1]) == len(json.loads(one.read_text())) and eps[1]  # both ranks did work
    summary = json.loads(r.stdout.strip().splitlines()[-1])  # rank 0 alone reports, the merged rollout
    assert summary["episodes"] == len(json.loads(one.read_text()))
