"""The report's analysis: each step of an episode judged against the ground truth (verdict, imagination
match, filtered observation vs action), and the summaries over episodes (metrics, bins, rates per step)."""

from __future__ import annotations

import bisect
import math
import re
from collections import defaultdict
from collections.abc import Callable

import numpy as np

from ..env.expert import expert_next
from ..evaluation.metrics import SUCCESS_M
from ..records import RolloutStep
from ..text.imagination import words
from ..text.parser import is_parse_failure

MAX_BINS = 7  # bars per binned chart; the edges follow the data (R2R's ~10 m paths, R4R's ~30 m ones)


# --- per-step analysis ----------------------------------------------------------------------


def _phrase_in(needle: str, hay: str) -> bool:
    return bool(needle) and f" {needle} " in f" {hay} "


def imagination_matches(imagination: str, landmarks: list[str]) -> bool:
    """Imagination names a landmark: same words (articles and punctuation aside), or one contains the other."""
    im = words(imagination)
    return bool(im) and any(_phrase_in(im, words(lm)) or _phrase_in(words(lm), im) for lm in landmarks if words(lm))


def filtered_letter(text: str, letters: list[str]) -> str | None:
    """The option a filtered observation points at, NavCoT's form being "C matches the imagination":
    a leading letter ("C ...", "(C)", "C.", "option C ..."), else None (unclear)."""
    m = re.match(r"^\s*(?i:option\s+)?\(?([A-Z])(?:[).:,]|\s|$)", text or "")
    if m and m.group(1) in letters:
        return m.group(1)
    return None


def _options_with_views(rec: RolloutStep) -> list[dict]:
    """The step's options; in a visual rollout each move also names the view its prompt showed for it.

    The rollout writes an option's view as a marker in the prompt only (the option's own text stays the
    caption or the bare direction), one per move in the options' order, stop having none."""
    from ..records.view_markers import prompt_views

    options = [o.to_json() for o in rec.options]
    moves = [o for o in options if o["viewpoint"] is not None]
    refs = prompt_views(rec.prompt or "")
    if refs and len(refs) == len(moves):
        for o, ref in zip(moves, refs):
            o["view"] = list(ref)
    return options


def _analyse_step(
    rec: RolloutStep, graph, gt: list[str], gt_set: set[str], goal: str, landmarks: list[str], instruction: str
) -> dict:
    vp, act_vp = rec.viewpoint, rec.action_viewpoint
    stop = rec.action is not None and act_vp is None
    expert = expert_next(graph, gt, vp, goal)  # next on the ground-truth path, else the shortest way to the goal
    letters = [o.letter for o in rec.options]
    expert_letter = next((o.letter for o in rec.options if o.viewpoint == expert), None)
    if stop:
        if vp == goal:
            verdict = "stops at goal"
        elif vp in graph and graph.distance(vp, goal) < SUCCESS_M:
            verdict = "stops near goal"  # within the success radius: not a mistake
        else:
            verdict = "stops early" if vp in gt_set else "stops off path"
    elif vp in gt_set:
        verdict = "on path" if act_vp in gt_set else "LEAVES path"
    else:
        verdict = "back on path" if act_vp in gt_set else "off path"
    parsed = rec.parsed
    imag = parsed.imagination or ""
    fo = parsed.filtered_observation or ""
    fo_letter = filtered_letter(fo, letters)
    has_imag = bool(words(imag)) and words(imag) != "stop"
    if landmarks:
        match = imagination_matches(imag, landmarks) if has_imag else None
    else:  # no landmarks file: does the imagination appear in the instruction itself?
        match = _phrase_in(words(imag), words(instruction)) if has_imag else None
    return {
        "step": rec.step,
        "viewpoint": vp,
        "options": _options_with_views(rec),
        "imagination": imag,
        "filtered_observation": fo,
        "fo_letter": fo_letter,
        "action": rec.action,
        "parsed_action": parsed.action,
        "status": parsed.status,
        "resolution": rec.resolution,
        "raw_output": rec.raw_output,
        "expert_letter": expert_letter,
        "verdict": verdict,
        "left_gt": verdict in ("LEAVES path", "stops early"),
        "parse_failed": is_parse_failure(parsed.status),  # the rollout's count, same rule
        "fo_disagrees": fo_letter is not None and rec.action is not None and fo_letter != rec.action,
        "imagination_match": match,
        "match_kind": "landmark" if landmarks else "instruction",
        "samples": [{"action": x.action, "imagination": x.parsed.imagination} for x in rec.samples or ()],
        "selection": rec.selection.to_json() if rec.selection is not None else None,
    }


def episode_row(ep, graph, logged: list[str], steps: list[RolloutStep], landmarks: list[str]) -> dict:
    from ..evaluation.metrics import score_episode
    from ..evaluation.scorer import collapse_turns

    # Scored as `navcot score` scores it (turns in place are DTW rows); drawn and counted as moves.
    ix = graph.ix
    goals = [ix(g) for g in ep.goals] if ep.goals else None
    scores = score_episode(graph.distances, [ix(v) for v in logged], [ix(v) for v in ep.path], goals)
    agent = collapse_turns(logged)
    gt_set, goal = set(ep.path), ep.path[-1]
    chain = [_analyse_step(r, graph, ep.path, gt_set, goal, landmarks, ep.instruction) for r in steps]
    left = next((s["step"] for s in chain if s["left_gt"]), None)
    return {
        "instr_id": ep.instr_id,
        "scan": ep.scan,
        "instruction": ep.instruction,
        **scores.as_dict(),
        "gt_length": graph.path_length(ep.path),
        "moves": len(agent) - 1,
        "steps": len(chain),
        "parse_failures": sum(s["parse_failed"] for s in chain),
        "fo_disagreements": sum(s["fo_disagrees"] for s in chain),
        "left_gt_at": left,
        "landmarks": landmarks,
        "agent_path": agent,
        "gt_path": list(ep.path),
        "chain": chain,
    }


# --- summaries ------------------------------------------------------------------------------


def _mean(xs) -> float | None:
    xs = list(xs)
    return sum(xs) / len(xs) if xs else None


def bin_edges(values: list[float], step_choices: tuple[float, ...], max_bins: int = MAX_BINS) -> list[float]:
    """Inner edges e1 < ... < e(k-1) of at most max_bins bins (-inf, e1), [e1, e2), ..., [e(k-1), inf):
    the smallest "nice" step whose grid from the 5th to the 95th percentile needs no more bins, so the
    bins follow the dataset and only its tails share the open-ended first and last bins."""
    if not values:
        return []
    lo, hi = (float(x) for x in np.quantile(values, [0.05, 0.95]))
    for step in step_choices:
        a, b = math.floor(lo / step) * step, math.ceil(hi / step) * step
        if (b - a) / step <= max_bins:
            break
    inner = [a + k * step for k in range(1, round((b - a) / step))]
    return inner


def _binned(rows: list[dict], key: str, edges: list[float], unit: str, integer: bool) -> list[dict]:
    """Rows grouped by value of `key` into the bins of `edges` (see bin_edges), with SR and nDTW per bin."""
    groups: dict[int, list[dict]] = defaultdict(list)
    for r in rows:
        groups[bisect.bisect_right(edges, r[key])].append(r)

    def num(x: float) -> str:
        return f"{x:g}"

    def label(k: int) -> str:
        if not edges:
            return "all"
        if k == 0:
            return f"≤{num(edges[0] - 1)}{unit}" if integer else f"<{num(edges[0])}{unit}"
        if k == len(edges):
            return f"≥{num(edges[-1])}{unit}"
        a, b = edges[k - 1], edges[k]
        if integer:  # [a, b) of whole numbers
            return f"{num(a)}{unit}" if b - a == 1 else f"{num(a)}–{num(b - 1)}{unit}"
        return f"{num(a)}–{num(b)}{unit}"

    return [
        {"label": label(k), "n": len(g), "sr": _mean(r["sr"] for r in g), "ndtw": _mean(r["ndtw"] for r in g)}
        for k, g in sorted(groups.items())
    ]


def length_bins(rows: list[dict]) -> list[dict]:
    """By ground-truth path length, metres."""
    edges = bin_edges([r["gt_length"] for r in rows], (1, 2, 2.5, 5, 10, 20, 50, 100))
    return _binned(rows, "gt_length", edges, " m", integer=False)


def moves_bins(rows: list[dict]) -> list[dict]:
    """By the agent's number of moves: one bar per count where that fits, else ranges."""
    moves = [r["moves"] for r in rows]
    if moves and max(moves) - min(moves) < MAX_BINS:
        groups: dict[int, list[dict]] = defaultdict(list)
        for r in rows:
            groups[r["moves"]].append(r)
        return [
            {"label": str(m), "n": len(g), "sr": _mean(r["sr"] for r in g), "ndtw": _mean(r["ndtw"] for r in g)}
            for m, g in sorted(groups.items())
        ]
    return _binned(rows, "moves", bin_edges(moves, (1, 2, 5, 10, 20, 50)), "", integer=True)


def _by_step(rows: list[dict], per_step: Callable[[dict, dict], dict]) -> list[dict]:
    """Per step index: n steps, then the mean of each value per_step(row, step) gives (None = not counted)."""
    acc: dict[int, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for r in rows:
        for s in r["chain"]:
            acc[s["step"]]["_n"].append(1)
            for k, v in per_step(r, s).items():
                if v is not None:
                    acc[s["step"]][k].append(float(v))
    out = []
    for step in sorted(acc):
        d = {"step": step, "n": len(acc[step]["_n"])}
        d.update({k: _mean(v) for k, v in acc[step].items() if k != "_n"})
        out.append(d)
    return out


def _selection_summary(steps: list[dict]) -> dict:
    """--samples K: how often verification overruled the majority, and whether the overruling helped (the
    chosen letter was the expert's) or hurt (the majority's was); {} for a greedy rollout."""
    sel = [s for s in steps if s["selection"] is not None]
    if not sel:
        return {}
    over = [s for s in sel if s["selection"]["overruled"]]
    return {
        "sampled_steps": len(sel),
        "overruled": len(over),
        "overruled_to_expert": sum(s["action"] == s["expert_letter"] for s in over),
        "overruled_from_expert": sum(s["selection"]["majority"] == s["expert_letter"] for s in over),
    }


def summarize_rows(rows: list[dict], landmark_source: str) -> dict:
    from ..evaluation.metrics import METRIC_KEYS
    from ..text.imagination import imagination_distribution

    n = len(rows)
    metrics = {k: (_mean(r[k] for r in rows) or 0.0) * (1 if k in ("tl", "ne") else 100) for k in METRIC_KEYS}
    steps = [s for r in rows for s in r["chain"]]
    matched = [s["imagination_match"] for s in steps if s["imagination_match"] is not None]
    fo_known = [s for s in steps if s["fo_letter"] is not None and s["action"] is not None]
    resolutions: dict[str, int] = defaultdict(int)
    failures: dict[str, int] = defaultdict(int)  # "status -> resolution", as `navcot rollout` prints them
    for s in steps:
        resolutions[s["resolution"] or "?"] += 1
        if s["parse_failed"]:
            failures[f"{s['status'] or '?'} -> {s['resolution'] or '?'}"] += 1
    return {
        "episodes": n,
        "metrics": metrics,
        "steps": len(steps),
        "episodes_without_reasoning": sum(1 for r in rows if not r["chain"]),
        "parse_failures": sum(s["parse_failed"] for s in steps),
        "resolutions": dict(sorted(resolutions.items())),
        "failures": dict(sorted(failures.items())),
        "imagination_match_rate": _mean(matched),
        "imagination_match_source": landmark_source,
        # the collapse check: one imagination at every step means the model learnt the format, not the task
        "imaginations": imagination_distribution(
            s["imagination"] or None for s in steps if s["resolution"] != "forced_stop"
        ),
        **_selection_summary(steps),
        "fo_action_disagreements": sum(s["fo_disagrees"] for s in steps),
        "fo_action_checked": len(fo_known),
        # When they disagree, which of the two was right (the ground-truth / expert option)?
        "fo_disagree_fo_right": sum(s["fo_disagrees"] and s["fo_letter"] == s["expert_letter"] for s in steps),
        "fo_disagree_action_right": sum(s["fo_disagrees"] and s["action"] == s["expert_letter"] for s in steps),
        "left_gt_episodes": sum(1 for r in rows if r["left_gt_at"] is not None),
        "by_gt_length": length_bins(rows),
        "by_moves": moves_bins(rows),
        "imagination_by_step": _by_step(
            rows,
            lambda r, s: {
                "success": s["imagination_match"] if r["sr"] else None,
                "failure": s["imagination_match"] if not r["sr"] else None,
            },
        ),
        "fo_disagree_by_step": _by_step(
            rows,
            lambda r, s: {
                "disagree": s["fo_disagrees"] if s["fo_letter"] is not None else None,
                "left_gt": s["left_gt"],
            },
        ),
    }
