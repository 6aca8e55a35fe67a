"""The rollout's settings: `RolloutConfig` (mode, template, step limit, sampling and selection, what decides
the trajectories for the run card) and the check that a finetuned model gets the prompts it was trained on.
The backend comes from `models.spec.build_backend`.

The rollout itself: `loop.run_rollout` (batched, resumable, never random), its steps (`agent`), its
decisions (`decision`), several processes and shards (`launch`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

from ..env.graph import NavGraphs
from ..errors import NavcotError

MAX_MOVES = {"r2r": 15, "r4r": 30, "rxr": 20, "reverie": 15}
MODES = {"navcot": "navcot", "dap": "dap", "zero-shot": "zero-shot-cot", "llm-clip": "navcot"}  # mode -> template
DEFAULT_NEW_TOKENS = {"navcot": 64, "dap": 8, "zero-shot": 128, "llm-clip": 64}


@dataclass(frozen=True)
class RolloutConfig:
    split: str = "val_unseen"
    dataset: str = "r2r"
    mode: str = "navcot"
    template: str | None = None  # prompt template; default from the mode
    captions: str = "langnav"  # caption source (see text.captions.CaptionStore.open)
    style: str = "navcot"  # direction wording
    history: str = "last"  # "last" (released code) or "full"
    released_start_bug: bool = False  # step 0 directions from heading 0, as the released code
    batch_size: int | None = None  # episodes in flight (None: the backend's memory budget, else 64)
    max_new_tokens: int | None = None  # default per mode
    max_moves: int | None = None  # moves before a forced stop; default per dataset
    subset: str | None = None  # only this published subset's episodes of the split (datasets.subsets)
    version: str | None = None  # REVERIE v1/v2 (default v2)
    shard: tuple[int, int] = (0, 1)
    limit: int | None = None  # only the first N episodes of the split or subset (before sharding)
    quiet: bool = False
    sim_model: str | None = None  # llm-clip: sentence-embedding model folder (default: the MiniLM package)
    overwrite: bool = False  # start the work file again instead of resuming it
    # generate, then select (navigation.sampled): K chains per decision drawn at temperature/top-p from
    # generators seeded by `seed`, one action chosen by vote or verify; temperature 0 is greedy
    samples: int = 1
    temperature: float = 0.0
    top_p: float = 1.0
    select: str | None = None  # greedy | vote | verify (default: greedy at temperature 0, else vote)
    seed: int = 0
    landmarks: Path | None = None  # verify: extract-landmarks JSONL, the entities MEV masks
    observations: str = "captions"  # what an option shows: captions | images | both (text.observations)
    image_size: int = 224  # images: a view's longer side in pixels
    views: Path | None = None  # images: the folder of views (env.views); the CLI defaults it to DATA/views

    @property
    def sampled(self) -> bool:
        return self.temperature > 0

    def resolved(self) -> RolloutConfig:
        if self.mode not in MODES:
            raise NavcotError(f"unknown mode {self.mode!r} (choose from {', '.join(MODES)})")
        i, n = self.shard
        if not (n >= 1 and 0 <= i < n):
            raise NavcotError(f"--shard {i}/{n}: expected i/n with 0 <= i < n")
        if self.batch_size is not None and self.batch_size < 1:
            raise NavcotError(f"--batch-size must be >= 1, got {self.batch_size}")
        if self.limit is not None and self.limit < 1:
            raise NavcotError(f"--limit must be >= 1, got {self.limit}")
        if self.max_moves is not None and self.max_moves < 1:
            raise NavcotError(f"--max-moves must be >= 1, got {self.max_moves}")
        if self.max_new_tokens is not None and self.max_new_tokens < 1:
            raise NavcotError(f"--max-new-tokens must be >= 1, got {self.max_new_tokens}")
        if self.sim_model and self.mode != "llm-clip":
            raise NavcotError("--sim-model needs --mode llm-clip (the only mode that compares texts)")
        select = self._check_sampling()
        from ..text.observations import check_observations

        check_observations(self.observations, self.image_size)
        if self.observations != "captions" and self.mode == "llm-clip":  # it compares the imagination with captions
            raise NavcotError(
                f"--observations {self.observations} needs --mode navcot, dap or zero-shot (not llm-clip)"
            )
        steps = self.max_moves or MAX_MOVES.get(self.dataset.lower(), 15)
        from dataclasses import replace

        return replace(
            self,
            template=self.template or MODES[self.mode],
            max_moves=steps,
            max_new_tokens=self.max_new_tokens or DEFAULT_NEW_TOKENS[self.mode],
            select=select,
        )

    def _check_sampling(self) -> str:
        """The --select that applies, after the sampling flags are checked against each other."""
        if not (self.temperature >= 0) or self.temperature == float("inf"):
            raise NavcotError(f"--temperature must be >= 0 (0: greedy), got {self.temperature}")
        if not 0 < self.top_p <= 1:
            raise NavcotError(f"--top-p must be in (0, 1], got {self.top_p}")
        if self.samples < 1:
            raise NavcotError(f"--samples must be >= 1, got {self.samples}")
        select = self.select or ("vote" if self.sampled else "greedy")
        if select not in ("greedy", "vote", "verify"):
            raise NavcotError(f"unknown --select {select!r} (choose greedy, vote or verify)")
        if self.samples > 1 and not self.sampled:
            raise NavcotError(f"--samples {self.samples} at --temperature 0 draws the same greedy chain each time")
        if select == "greedy" and self.sampled:
            raise NavcotError("--select greedy decodes greedily: use --temperature 0, or --select vote|verify")
        if select != "greedy" and not self.sampled:
            raise NavcotError(f"--select {select} chooses among sampled chains: set --temperature > 0")
        if self.sampled and self.mode == "llm-clip":
            raise NavcotError("--mode llm-clip picks by similarity, not among sampled chains: use --temperature 0")
        if self.landmarks is not None and select != "verify":
            raise NavcotError("--landmarks (the entities MEV masks) needs --select verify")
        return select

    def settings(self, backend, episodes: list, data_dir: Path, verifier=None, graphs=None) -> dict:
        """What decides the trajectories, for the work file's run card: the prompt and decoding settings,
        the backend's own settings (model and adapter by content hash, dtype, device, lookahead,
        prefix-cache size, ...), the split's episodes and the captions by content, and a separate verifier
        backend's settings as `verifier` (absent without one). Not which episodes run (--subset, --limit,
        sharding), batching, progress display or --overwrite. `graphs`: the split's, if the caller loaded them."""
        from ..files import fingerprint as fp
        from ..text.captions import caption_source_path

        # version: the episodes' hash below already says which REVERIE release they are
        skip = ("subset", "version", "shard", "limit", "quiet", "batch_size", "overwrite", "sim_model")
        if not self.sampled:  # greedy: the sampling settings decide nothing (and older runs lack them)
            skip += ("samples", "temperature", "top_p", "select", "seed", "landmarks")
        if self.observations == "captions":  # caption runs: the settings they always had
            skip += ("observations", "image_size", "views")
        s = {"stage": "rollout", **{k: v for k, v in asdict(self).items() if k not in skip}}
        if self.sampled and self.landmarks is not None:
            s["landmarks"] = fp.content_hash(self.landmarks)
        s["episodes"] = fp.records_hash(episodes)
        if self.observations != "images":  # images alone read no caption
            s["captions_content"] = fp.content_hash(caption_source_path(self.captions, data_dir))
        if self.observations != "captions":  # the images by content: a resume after they changed is refused
            views = self.views or Path(data_dir) / "views"
            s["views_content"] = _views_content(views, graphs or NavGraphs.from_data_dir(data_dir), episodes)
        if self.mode == "llm-clip":
            from ..models.weights.embedders import default_sentence_model

            s["sim_model"] = fp.model_ref(self.sim_model or default_sentence_model())
        s.update(fp.settings_of(backend))
        if verifier is not None:  # --verifier-model/--verifier-adapter: TFV and MEV answer from this backend
            s["verifier"] = fp.settings_of(verifier)
        return s


def _views_content(views: Path, graphs, episodes: list) -> str:
    """The content hash of the views an agent can be shown in the split's scans (each option's view) that the
    folder holds: the same on a resume with another --limit or shard; a scan without views is left out (the
    views the run's own episodes show are checked, one line for a missing one, by `loop.check_shown_views`)."""
    from ..env.geometry import option_views
    from ..env.views import views_hash

    if not Path(views).is_dir():
        return "no views folder"
    return views_hash(views, option_views(graphs, {e.scan for e in episodes}), check=False)


def trained_prompt_settings(*folders) -> tuple[Path, dict] | None:
    """(run card, its prompt settings) of the finetune run a model or adapter folder came from, if any (an
    exported folder's navcot_export.json holds its run's)."""
    from ..files.reads import load_json

    for folder in folders:
        if folder is None:
            continue
        folder = Path(folder)
        cards = [folder / "run_card.json", folder / "navcot_export.json"] + (
            [folder.parent / "run_card.json"] if folder.name in ("adapter", "model") else []
        )
        for card in cards:
            if card.is_file():
                obj = load_json(card)
                prompt = obj.get("prompt") if isinstance(obj, dict) else None
                return (card, prompt) if isinstance(prompt, dict) else None
    return None


def check_prompts_match_training(cfg: RolloutConfig, model_path=None, adapter=None) -> None:
    """Refuse a finetuned model whose run card says it was trained on other prompt settings."""
    from ..text.prompts import prompt_mismatch, prompt_settings

    found = trained_prompt_settings(adapter, model_path)
    if found is None:
        return
    card, trained = found
    hint = prompt_mismatch(trained, prompt_settings(cfg.resolved()), tuple(trained.get("tasks") or ()))
    if hint:
        raise NavcotError(
            f"{card}: field 'prompt': the model was trained on other prompts ({hint}); "
            "give rollout the prompt flags build-sft had"
        )


VERIFIER_TASKS = ("tfv", "mev")


def check_verifier_training(cfg: RolloutConfig, model_path=None, adapter=None) -> None:
    """Refuse a verifier (--verifier-model/--verifier-adapter) whose finetune run card says it learnt neither
    TFV nor MEV, or learnt them on other options or history (the verifier prompts hold both), or with its query's
    fields in another order (`*-observation-last`); the template's example is the agent's alone. A model with
    no run card (a base) is not checked."""
    from ..text.prompts import TEMPLATES, prompt_mismatch, prompt_settings

    found = trained_prompt_settings(adapter, model_path)
    if found is None:
        return
    card, trained = found
    tasks = [str(t) for t in trained.get("tasks") or ()]
    if tasks and not set(VERIFIER_TASKS) & set(tasks):
        raise NavcotError(
            f"{card}: field 'prompt.tasks': the verifier was trained on {', '.join(tasks)}, neither tfv nor mev; "
            "give --verifier-model/--verifier-adapter a run of build-sft --tasks tfv,mev (or leave them out)"
        )
    used = prompt_settings(cfg.resolved())
    trained_template = TEMPLATES.get(trained.get("template"))
    if trained_template and trained_template.observation_last != TEMPLATES[used["template"]].observation_last:
        # the verifier prompts keep the agent template's field order
        raise NavcotError(
            f"{card}: field 'prompt.template': the verifier was trained with --template {trained['template']}, "
            f"whose query orders its fields otherwise than --template {used['template']} here; "
            "give rollout a verifier built with the agent's field order"
        )
    shown = {k: v for k, v in trained.items() if k != "template"}
    hint = prompt_mismatch(shown, used, tuple(tasks))
    if hint:
        raise NavcotError(
            f"{card}: field 'prompt': the verifier was trained on other prompts ({hint}); "
            "give rollout the prompt flags build-sft had"
        )
