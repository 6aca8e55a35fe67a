"""Several processes: `run_rollout` spread over the ranks of `accelerate launch`, each rolling out its
shard into its own work file, and the shards' records joined into one rollout (`merge_rollouts`)."""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

from ..errors import NavcotError
from ..files.locks import launched_rank
from ..records import RolloutEpisode, read_records
from .loop import (
    RolloutResult,
    finish_rollout,
    run_rollout,
    select_episodes,
    verifier_summary,
    work_path,
    write_outputs,
)
from .rollout import RolloutConfig


def shard_path(path: Path, rank: int, world: int) -> Path:
    path = Path(path)
    return path.with_name(f"{path.stem}.rank{rank}of{world}{path.suffix}")


def _shard_done(data_dir: Path, cfg: RolloutConfig, part: Path) -> bool:
    """Does this shard's work file hold every episode of its shard (its predictions may follow)?"""
    wanted = {e.instr_id for _, e in select_episodes(data_dir, cfg)}
    w = work_path(part)
    return w.exists() and wanted <= _ids_in(w)


def _ids_in(work_file: Path) -> set[str]:
    """The instr_ids a work file holds now (a line being written is skipped)."""
    have: set[str] = set()
    if work_file.exists():
        for line in work_file.read_text().splitlines():
            try:
                have.add(json.loads(line)["instr_id"])
            except (ValueError, KeyError, TypeError):
                continue
    return have


def run_rollout_launched(
    data_dir: Path,
    out: Path,
    cfg: RolloutConfig,
    backend,
    reasoning: Path | None = None,
    poll_s: float = 0.5,
    verifier=None,
) -> RolloutResult | None:
    """`run_rollout`, spread over the processes of `accelerate launch --num_processes N`.

    Process `rank` rolls out shard rank/N into `OUT.rank{r}of{N}.json` (its own work file, so a
    rerun resumes each shard); rank 0 then waits until every shard's work file is complete and
    writes the merged predictions and reasoning to OUT (`merge_rollouts`) and scores them. The
    other ranks return None. One process: `run_rollout` itself. `verifier`: as `run_rollout`'s.
    """
    rank, world = launched_rank()
    if world <= 1:
        return run_rollout(data_dir, out, cfg, backend, reasoning, verifier)
    if tuple(cfg.shard) != (0, 1):
        raise NavcotError(
            f"--shard {cfg.shard[0]}/{cfg.shard[1]} and a launch of {world} processes both split the "
            "episodes; use one of them"
        )
    data_dir, out = Path(data_dir), Path(out)
    mine = replace(cfg, shard=(rank, world))
    part = shard_path(out, rank, world)
    parts = [shard_path(out, r, world) for r in range(world)]
    # what the rank files held before this launch (the summary counts what was rolled out now over all ranks)
    before = set().union(*(_ids_in(work_path(p)) for p in parts)) if rank == 0 else set()
    result = run_rollout(
        data_dir, part, mine, backend, shard_path(reasoning, rank, world) if reasoning else None, verifier
    )
    if rank != 0:
        return None
    t0 = time.perf_counter()
    for r, p in enumerate(parts):  # the launcher ends every process when one fails, so this wait ends
        while not _shard_done(data_dir, replace(cfg, shard=(r, world)), p):
            time.sleep(poll_s)
    selected = select_episodes(data_dir, cfg.resolved())
    # the rank files may also hold episodes of an earlier, wider run: merge and score this one's only
    records = read_shards(parts, keep={e.instr_id for _, e in selected})
    now = [rec for rec in records if rec.instr_id not in before]  # every count over the merged rollout, not rank 0's
    summary = finish_rollout(
        data_dir,
        cfg,
        selected,
        records,
        out,
        reasoning,
        ran=len(now),
        decisions=sum(1 for rec in now for st in rec.steps if st.resolution != "forced_stop"),
        seconds=result.seconds,
        work_file=", ".join(str(work_path(p)) for p in parts),
        truncated_prompts=result.truncated_prompts,
        verifier=verifier_summary(verifier),
    )
    return replace(summary, seconds=result.seconds + (time.perf_counter() - t0))  # the wait and the merge count too


def read_shards(
    parts: Sequence[Path], keep: set[str] | None = None, per_part: list | None = None
) -> list[RolloutEpisode]:
    """The episode records of shard work files (or of the predictions files beside them), all made
    with one rollout's settings (`keep`: only these instr_ids; `per_part` gets each part's records)."""
    records = []
    for part in parts:
        part = Path(part)
        w = part if part.name.endswith(".episodes.jsonl") else work_path(part)
        if not w.exists():
            raise NavcotError(f"{part}: no rollout records found ({w} is missing)")
        mine = [rec for _, rec in read_records(w, RolloutEpisode) if keep is None or rec.instr_id in keep]
        records += mine
        if per_part is not None:
            per_part.append(mine)
    fps = sorted({str(r.fingerprint) for r in records})
    if len(fps) > 1:
        raise NavcotError(
            f"the shards were made with different settings (fingerprints {', '.join(fps)}); "
            "merge only shards of one rollout"
        )
    return records


def missing_shards(per_part: list[list[RolloutEpisode]]) -> tuple[int, list[int]] | None:
    """(n, the shards i of `--shard i/n` that none of the parts is), when the parts look like shards of
    one n-way split (each part's split indices i, i+n, ...) and some are missing; else None."""
    from functools import reduce
    from math import gcd

    steps = set()
    for recs in per_part:
        idx = sorted(r.index for r in recs)
        if len(idx) >= 2:
            steps.add(reduce(gcd, (b - idx[0] for b in idx[1:])))
    if len(steps) != 1 or (n := steps.pop()) < 2:
        return None
    missing = sorted(set(range(n)) - {r.index % n for recs in per_part for r in recs})
    return (n, missing) if missing else None


def merge_rollouts(parts: Sequence[Path], out: Path, reasoning: Path | None = None) -> dict:
    """Join shard work files (or the predictions files beside them) into one predictions file;
    `missing_shards` in the result when the parts look like some of the shards of a rollout."""
    per_part: list = []
    records = read_shards(parts, per_part=per_part)
    stats = {"episodes": len(records), **write_outputs(records, out, reasoning)}
    if (gap := missing_shards(per_part)) is not None:
        stats["missing_shards"] = [f"{i}/{gap[0]}" for i in gap[1]]
    return stats
