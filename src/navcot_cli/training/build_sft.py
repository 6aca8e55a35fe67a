"""build-sft: expert trajectories + captions + imagination labels -> instruction-following JSONL.

Teacher forcing. The agent starts on path[0] facing the episode's start heading (snapped to
30 degrees, as the simulator does) and follows the expert path with `move_to`, so at step t it
stands on path[t] looking along the view in which it saw path[t] from path[t-1] ("facing the
way it came"). At each step t < len(path) - 1 the target is the option leading to path[t+1];
at the last step it is `A. stop`. The history holds the options taken before.

Tasks (one `records.SFTSample` per task per step; `id` = f"{instr_id}_{step}_{task}"; each sample
also carries the letters its prompt offers and the target's letter, so nobody parses a prompt):
  cot  prompt -> "Imagination: <label>. Filtered observation: C matches the imagination. Action: C."
  fi   prompt -> "Imagination: <label>."                                   (future imagination)
  vif  prompt + "Imagination: <label>. " -> "Filtered observation: C matches the imagination."
  vif_all  the filter step asked of every move option, not only the expert's: prompt + "Imagination: <w>. " ->
       "Filtered observation: <its letter> ...", w the label for the expert's option and, for another, the last
       word of its caption that no other option shows (ids ..._vif_all_<letter>; `action` stays the expert's).
       Every option is a target once, so the options' direction words say nothing of the letter: on the
       synthetic world they alone name the expert's letter on 71% of the moves, a shortcut a backbone from
       scratch takes instead of reading the options (docs/results/synthetic-world.md)
  ap   prompt + "Imagination: <label>. Filtered observation: C ... . " -> "Action: C."
  dap  DAP prompt (examples answer "Action: B.") -> "Action: C."
  tfv  DV-VLN's True-False Verification (`text.verify_prompts`): the expert's option as the candidate -> "True.",
       and one other option (picked by a generator seeded with the step's id) -> "False."; balanced, one of
       each per step with two or more options (ids ..._tfv and ..._tfv_false)
  mev  Masked-Entity Verification: the step's imagination label masked in the instruction, the expert's option
       as the candidate -> "<label>."; steps whose label is "stop" or not in the instruction have none
fi/vif/ap are the paper's three pretraining sub-tasks, each conditioned on the gold reasoning
before it (our reading of the paper; the released code ships only the finetuning data).

Imagination labels: `records.ImaginationLabel` JSONL from label-imagination ('-': standard input).
A label missing (or null) for a step t < last is an error naming the instr_id and step; the stop
step's label defaults to "stop" when absent (the labelling interface always writes "stop" there).
Output '-' is standard output (then no `--hf-dataset`).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

from ..datasets import Episode, load_episodes
from ..env.expert import walk_expert_path
from ..env.geometry import AgentState, Candidate, candidates
from ..errors import NavcotError, where
from ..files.atomic import atomic_dir, write_json
from ..records import SFT_TASKS, ImaginationLabel, SFTSample, display, is_stdio, open_output, read_records
from ..text.captions import CaptionStore
from ..text.observations import DEFAULT_IMAGE_SIZE, check_observations
from ..text.options import Option, history_text, options_from_candidates, reference_view_for_step, sorted_candidates
from ..text.prompts import (
    TEMPLATES,
)
from .sft_samples import ExpertStep, step_samples
from .sft_views import checked_views, with_views
from .shortcuts import direction_key, direction_rule_accuracy

LABEL_TASKS = {"cot", "fi", "vif", "vif_all", "ap", "mev"}
LETTER_TASKS = ("cot", "vif", "vif_all", "ap", "dap")  # a letter in the target: the direction shortcut is measured


@dataclass(frozen=True)
class BuildSFTConfig:
    dataset: str = "r2r"
    split: str = "train"
    version: str | None = None  # REVERIE v1/v2 (default v2)
    tasks: tuple[str, ...] = ("cot",)
    captions: str = "langnav"  # CaptionStore source
    labels: Path | None = None  # imagination labels JSONL (needed by cot/fi/vif/ap)
    template: str = "navcot"  # prompt template for cot/fi/vif/ap; dap uses prompts.dap_template of it
    style: str = "navcot"  # direction wording: navcot | mapgpt | navcot-released
    history: str = "last"  # last (released code) | full
    released_start_bug: bool = False  # measure step-0 directions from heading 0
    extra_episodes: Path | None = None  # augmentation data in R2R format
    n_paths: int | None = None  # low-resource: keep this many trajectories ...
    n_scans: int | None = None  # ... from this many scans
    seed: int = 0
    tokenizer: Path | None = None  # local tokenizer folder: also report prompt lengths in tokens
    quiet: bool = False
    observations: str = "captions"  # captions | images | both (text.observations)
    image_size: int = DEFAULT_IMAGE_SIZE  # images: the view's longer side, as finetune and rollout feed it
    views: Path | None = None  # images: the folder of views (env.views; default DATA/views)

    def __post_init__(self):
        _check_config(self)


# ------------------------------------------------------------------ teacher forcing


class TeacherForcing:
    """The options and target of every step along expert paths (`env.expert.walk_expert_path`),
    caching candidates per viewpoint (they don't depend on pose) and options per reference view."""

    def __init__(
        self,
        graphs,
        captions: CaptionStore,
        style: str = "navcot",
        history: str = "last",
        released_start_bug: bool = False,
        observations: str = "captions",
    ):
        self.graphs, self.captions = graphs, captions
        self.style, self.history_mode, self.bug, self.observations = style, history, released_start_bug, observations
        self._cands: dict[tuple[str, str], list[Candidate]] = {}
        self._opts: dict[tuple[str, str, int], list[Option]] = {}

    def candidates_at(self, scan: str, vp: str) -> list[Candidate]:
        key = (scan, vp)
        got = self._cands.get(key)
        if got is None:
            # view_index/heading of a candidate are absolute; only rel_* depend on the pose.
            got = self._cands[key] = sorted_candidates(candidates(self.graphs[scan], AgentState(scan, vp, 12)))
        return got

    def options(self, state: AgentState, step: int) -> list[Option]:
        ref = reference_view_for_step(state, step, self.bug)
        key = (state.scan, state.viewpoint, ref)
        got = self._opts.get(key)
        if got is None:
            cands = self.candidates_at(state.scan, state.viewpoint)
            got = self._opts[key] = options_from_candidates(
                cands, self.captions, state.scan, state.viewpoint, ref, self.style, self.observations
            )
        return got

    def expert_steps(self, ep: Episode) -> Iterator[ExpertStep]:
        taken: list[str] = []
        walk = walk_expert_path(self.graphs[ep.scan], ep, lambda st: self.candidates_at(st.scan, st.viewpoint))
        for move in walk:
            opts = self.options(move.state, move.step)
            if move.next is None:
                target = opts[0]  # stop
            else:
                target = next(o for o in opts if o.viewpoint == move.next.viewpoint)
            yield ExpertStep(move.step, move.state, opts, target, history_text(taken, self.history_mode))
            taken.append(target.text)


def load_labels(path, episodes: Iterable[Episode] = ()) -> dict[tuple[str, int], str]:
    """(instr_id, step) -> label of the labelled steps (null: missing); a step past its episode's path is refused."""
    steps = {e.instr_id: len(e.path) for e in episodes}
    labels = {}
    for line, r in read_records(path, ImaginationLabel):
        if r.instr_id in steps and r.step >= steps[r.instr_id]:  # labels of another version of the split
            n = steps[r.instr_id]
            raise NavcotError(
                f"{where(display(path), line, 'step')}: step {r.step} of {r.instr_id!r}, whose path "
                f"has steps 0 to {n - 1}: labels of another version of the split?"
            )
        if r.label is not None:
            labels[(r.instr_id, r.step)] = r.label
    return labels


def load_all_episodes(data_dir: Path, cfg: BuildSFTConfig) -> list[Episode]:
    eps = load_episodes(data_dir, cfg.dataset, cfg.split, version=cfg.version)
    if cfg.extra_episodes is not None:
        from ..datasets.r2r import expand_r2r_entries
        from ..files.reads import load_json

        extra = expand_r2r_entries(load_json(cfg.extra_episodes), Path(cfg.extra_episodes), dataset="aug")
        seen = {e.instr_id for e in eps}
        for e in extra:
            if e.instr_id in seen:
                raise NavcotError(f"{cfg.extra_episodes}: instr_id {e.instr_id} is also in {cfg.dataset} {cfg.split}")
        eps = eps + extra
    if cfg.n_paths is not None:
        from ..datasets.sampling import sample_low_resource

        eps = sample_low_resource(eps, cfg.n_paths, cfg.n_scans, cfg.seed)
    missing = [e.instr_id for e in eps if not e.has_ground_truth]
    if missing:
        raise NavcotError(f"{cfg.dataset} {cfg.split}: {len(missing)} episodes have no expert path (e.g. {missing[0]})")
    return eps


def _check_config(cfg: BuildSFTConfig) -> None:
    bad = [t for t in cfg.tasks if t not in SFT_TASKS]
    if bad or not cfg.tasks:
        raise NavcotError(f"unknown task(s) {', '.join(bad) or '(none)'} (choose from {', '.join(SFT_TASKS)})")
    if cfg.template not in TEMPLATES:
        raise NavcotError(f"unknown template {cfg.template!r} (choose from {', '.join(TEMPLATES)})")
    from ..text.options import STYLES

    if cfg.style not in STYLES:
        raise NavcotError(f"unknown direction style {cfg.style!r} (choose from {', '.join(STYLES)})")
    if cfg.history not in ("last", "full"):
        raise NavcotError(f"unknown history mode {cfg.history!r} (last or full)")
    if LABEL_TASKS & set(cfg.tasks) and cfg.labels is None:
        raise NavcotError(f"--tasks {','.join(cfg.tasks)} needs imagination labels (--labels FILE)")
    check_observations(cfg.observations, cfg.image_size)
    if cfg.n_scans is not None and cfg.n_paths is None:
        raise NavcotError("--n-scans needs --n-paths (how many trajectories to draw from those scans)")
    for flag, n in (("--n-paths", cfg.n_paths), ("--n-scans", cfg.n_scans)):
        if n is not None and n < 1:
            raise NavcotError(f"{flag} must be >= 1, got {n}")


def _length_stats(xs: list[int]) -> dict:
    if not xs:
        return {}
    s = sorted(xs)
    q = lambda p: s[min(len(s) - 1, int(p * len(s)))]  # noqa: E731
    return {"min": s[0], "mean": round(statistics.fmean(s), 1), "p50": q(0.5), "p95": q(0.95), "max": s[-1]}


def _step_label(labels: dict, cfg: BuildSFTConfig, instr_id: str, step: int, last: int) -> str:
    """A step's imagination label; the stop step's defaults to "stop", any other missing is an error."""
    label = labels.get((instr_id, step))
    if label is None and step != last:
        raise NavcotError(
            f"{cfg.labels}: no imagination label for instr_id {instr_id} step {step}"
            " (missing, or null because its instruction has no landmarks)"
        )
    return "stop" if label is None else label


def build_sft(data_dir: str | Path, out: str | Path, cfg: BuildSFTConfig, hf_dataset: str | Path | None = None) -> dict:
    """Write the SFT JSONL to `out` (atomically); return counts and prompt-length statistics."""
    from ..env.graph import NavGraphs

    t0 = time.perf_counter()
    _check_config(cfg)
    if is_stdio(out) and hf_dataset is not None:
        raise NavcotError("--hf-dataset needs --out to be a file, not '-' (standard output)")
    data_dir = Path(data_dir)
    eps = load_all_episodes(data_dir, cfg)
    labels = load_labels(cfg.labels, eps) if LABEL_TASKS & set(cfg.tasks) else {}
    captions = CaptionStore.open(cfg.captions, data_dir=data_dir) if cfg.observations != "images" else None
    graphs = NavGraphs.from_data_dir(data_dir)
    builder = TeacherForcing(graphs, captions, cfg.style, cfg.history, cfg.released_start_bug, cfg.observations)
    cfg = checked_views(cfg, data_dir, builder, eps)  # images: a missing one fails now, before anything is written
    tokenizer = load_tokenizer(cfg.tokenizer) if cfg.tokenizer is not None else None
    t_load = time.perf_counter() - t0

    counts = {t: 0 for t in cfg.tasks}
    chars: dict[str, list[int]] = {t: [] for t in cfg.tasks}
    prompts_for_tokens: list[str] = []
    step_labels: list[str] = []  # the imagination label of every step but the stop (the collapse check)
    direction_keys: dict[str, list] = {t: [] for t in cfg.tasks if t in LETTER_TASKS}  # the shortcut check
    n_steps = 0
    import jsonlines
    from rich.console import Console
    from rich.progress import Progress

    with (
        open_output(out) as f,
        jsonlines.Writer(f) as lines,
        Progress(disable=cfg.quiet, transient=True, console=Console(stderr=True)) as bar,
    ):
        task_bar = bar.add_task("build-sft", total=len(eps))
        for ep in eps:
            last = len(ep.path) - 1
            for st in builder.expert_steps(ep):
                n_steps += 1
                label = _step_label(labels, cfg, ep.instr_id, st.step, last) if LABEL_TASKS & set(cfg.tasks) else None
                if label is not None and st.step != last:
                    step_labels.append(label)
                for rec in step_samples(ep, st, cfg.tasks, label, cfg.template):
                    rec = with_views(rec) if cfg.observations != "captions" else rec
                    lines.write(rec.to_json())
                    counts[rec.task] += 1
                    chars[rec.task].append(len(rec.prompt))
                    if rec.task in direction_keys:
                        direction_keys[rec.task].append(direction_key(rec))
                    if cfg.tokenizer is not None:
                        prompts_for_tokens.append(rec.prompt)
            bar.advance(task_bar)
    stats = {
        "out": str(out),
        "episodes": len(eps),
        "steps": n_steps,
        "samples": sum(counts.values()),
        "per_task": counts,
        "prompt_chars": _length_stats([n for xs in chars.values() for n in xs]),
        "prompt_chars_per_task": {t: _length_stats(xs) for t, xs in chars.items()},
        "load_s": round(t_load, 2),
        "build_s": round(time.perf_counter() - t0, 2),
    }
    if step_labels:
        from ..text.imagination import imagination_distribution

        stats["imagination_labels"] = imagination_distribution(step_labels)
    stats["direction_rule"] = {
        t: dict(zip(("rule", "chance", "moves"), direction_rule_accuracy(k, k))) for t, k in direction_keys.items() if k
    }
    if tokenizer is not None:
        stats["prompt_tokens"] = _length_stats(count_tokens(tokenizer, prompts_for_tokens))
    if not is_stdio(out):  # the prompt settings finetune records; standard output has no beside
        write_json(sft_card_path(out), sft_card(cfg, stats), indent=1)
    if hf_dataset is not None:
        save_hf_dataset(out, hf_dataset, quiet=cfg.quiet)
        stats["hf_dataset"] = str(hf_dataset)
    stats["wall_s"] = round(time.perf_counter() - t0, 2)  # including tokens and the HF copy
    return stats


def sft_card_path(out: str | Path) -> Path:
    """The run card beside an SFT file: OUT.run.json, like every stage's."""
    from ..files.fingerprint import card_path

    return card_path(out)


def read_sft_card(train: str | Path | None) -> dict:
    """The run card build-sft wrote beside the SFT file `train` ({} where there is none: stdin, a
    --hf-dataset, a file written elsewhere)."""
    from ..files.reads import load_json

    card = sft_card_path(train) if train and str(train) != "-" else None
    obj = load_json(card) if card is not None and card.is_file() else {}
    return obj if isinstance(obj, dict) else {}


def sft_card(cfg: BuildSFTConfig, stats: dict) -> dict:
    """The SFT file's run card. Its `prompt` is what finetune carries into its own run card (rollout
    checks it); `settings` say where the data came from (another stage resuming onto this file sees
    a card of another stage and refuses)."""
    from ..files.fingerprint import make_card
    from ..text.prompts import prompt_settings

    settings = {
        "stage": "build-sft",
        "dataset": cfg.dataset,
        "split": cfg.split,
        **({"version": cfg.version} if cfg.version else {}),
        "tasks": list(cfg.tasks),
        "captions": cfg.captions,
        "labels": str(cfg.labels) if cfg.labels else None,
        "extra_episodes": str(cfg.extra_episodes) if cfg.extra_episodes else None,
        "n_paths": cfg.n_paths,
        "n_scans": cfg.n_scans,
        "seed": cfg.seed,
        **prompt_settings(cfg),
        **({"views": str(cfg.views)} if cfg.observations != "captions" else {}),
    }
    return {
        **make_card(settings),
        "prompt": {**prompt_settings(cfg), "tasks": list(cfg.tasks)},
        "samples": stats["samples"],
        "per_task": stats["per_task"],
    }


def load_tokenizer(tokenizer_dir: str | Path):
    """The --tokenizer folder's tokenizer, loaded before anything is written (it was a traceback after)."""
    from transformers import AutoTokenizer

    try:
        return AutoTokenizer.from_pretrained(str(tokenizer_dir), local_files_only=True)
    except (OSError, ValueError, TypeError, KeyError) as e:
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
        raise NavcotError(f"--tokenizer {tokenizer_dir}: not loadable as a tokenizer ({reason})") from None


def count_tokens(tok, texts: list[str]) -> list[int]:
    chunks = (texts[i : i + 2048] for i in range(0, len(texts), 2048))
    return [len(ids) for chunk in chunks for ids in tok(chunk, add_special_tokens=False)["input_ids"]]


def save_hf_dataset(jsonl: str | Path, out_dir: str | Path, quiet: bool = False) -> None:
    """Also save the JSONL as a `datasets` dataset (load with datasets.load_from_disk)."""
    from datasets import Dataset
    from datasets.utils.logging import disable_progress_bar

    if quiet:
        disable_progress_bar()
    out_dir = Path(out_dir)
    rows = [rec.to_json() for _, rec in read_records(jsonl, SFTSample)]
    with atomic_dir(out_dir) as tmp:  # built beside the target, then swapped in: a kill never leaves half a dataset
        Dataset.from_list(rows).save_to_disk(str(tmp))
