"""`navcot rollout` and `navcot merge-rollouts`: run the navigator over a split.

The commands only parse; the plain functions below check the options, build the stage's
config and backend, and print what the rollout did.
"""

from __future__ import annotations

import json
from dataclasses import replace
from types import SimpleNamespace

import typer

from ..errors import NavcotError
from . import app
from .options import (
    ApiKind,
    DataDir,
    Dataset,
    DatasetName,
    Dtype,
    HistoryMode,
    Limit,
    LMBackend,
    Mode,
    Seed,
    Split,
    Style,
    value,
)
from .options_data import (
    Captions,
    DirectionStyle,
    History,
    ImageSize,
    Observations,
    ReleasedStartBug,
    ReverieVersion,
    RolloutParts,
    Subset,
    Template,
    Views,
)
from .options_models import (
    Adapter,
    Api,
    BaseUrl,
    Concurrency,
    Device,
    Lookahead,
    MaxMoves,
    MaxRequestMb,
    MemoryGb,
    ModelDtype,
    PrefixCacheMb,
    RolloutBackend,
    RolloutBatchSize,
    RolloutDryRun,
    RolloutMode,
    RolloutModel,
    Samples,
    Select,
    ServedModel,
    Server,
    ServerFlavour,
    ServerTimeout,
    Shard,
    SimModel,
    StepTokens,
    SystemPrompt,
    Temperature,
    Threads,
    TopP,
    VerifierAdapter,
    VerifierModel,
    VerifyLandmarks,
)
from .options_outputs import (
    Json,
    MergedReasoning,
    OutPredictions,
    Overwrite,
    OverwriteFile,
    Quiet,
    Reasoning,
    RolloutOut,
)
from .tables import print_metrics, print_plan

ROLLOUT_HELP = (
    "Run an LLM navigation agent over a split, batched and resumable; score it if the split has ground truth.\n"
    "\n"
    "Reads the split's episodes, connectivity/ and captions from the data folder and the model\n"
    "(--model [--adapter], or an OpenAI-compatible server with --backend openai --base-url).\n"
    "The prompt flags (--template, --style, --history, --released-start-bug) are build-sft's: a\n"
    "finetuned model whose run card names other prompt settings is refused.\n"
    "Writes OUT (R2R submission format: a JSON list of {instr_id, trajectory}, each step (viewpoint, heading, "
    "elevation)),\n"
    "OUT.episodes.jsonl (one line per finished episode: a rerun skips those) and, with --reasoning,\n"
    "one JSON line per step. Decoding is greedy; the action is always one of the offered options\n"
    "(parse failures are resolved by constraining or scoring the letters, and counted).\n"
    "\n"
    "Generate, then select: --temperature T --samples K draws K chains per decision (seeded by\n"
    "--seed: the same seed, the same rollout), and --select vote|verify picks the action (DV-VLN's TFV and MEV\n"
    "verifiers ask the same model, train them with build-sft --tasks cot,tfv,mev; or another, --verifier-model\n"
    "[--verifier-adapter]). Each step line keeps the samples and the selection. A server (--backend openai)\n"
    "samples with its own sampler: temperature, top_p and a seed per sample, K samples in one request where it\n"
    "takes n (docs/guide/generate-then-verify.md: which servers repeat a seed).\n"
    "\n"
    "Servers (--backend openai): greedy with every sampling knob of the --server flavour, the\n"
    'letter after "Action:" constrained by the server itself (each flavour\'s own field: vLLM\n'
    "structured_outputs, SGLang regex, ...); unreachable servers are retried up to --server-timeout,\n"
    "then the run stops and a rerun resumes. Under "
    "`accelerate launch --num_processes N $(which navcot) rollout ...`\n"
    "each process rolls out its shard and rank 0 writes the merged OUT.\n"
    "\n"
    "Example: navcot rollout --split val_unseen --model runs/tiny --adapter runs/ft --out preds.json "
    "--reasoning steps.jsonl\n"
    "\n"
    "Plan it: navcot rollout --split val_unseen --model meta-llama/Llama-2-7b-hf --device cuda --dry-run"
)


@app.command("rollout", help=ROLLOUT_HELP)
def rollout(
    split: Split,
    out: RolloutOut = None,
    model: RolloutModel = None,
    adapter: Adapter = None,
    reasoning: Reasoning = None,
    mode: RolloutMode = Mode.navcot,
    dataset: Dataset = DatasetName.r2r,
    data_dir: DataDir = None,
    captions: Captions = "langnav",
    template: Template = None,
    style: DirectionStyle = Style.navcot,
    history: History = HistoryMode.last,
    released_start_bug: ReleasedStartBug = False,
    observations: Observations = "captions",
    image_size: ImageSize = 224,
    views: Views = None,
    batch_size: RolloutBatchSize = None,
    max_new_tokens: StepTokens = None,
    max_moves: MaxMoves = None,
    subset: Subset = None,
    version: ReverieVersion = None,
    shard: Shard = "0/1",
    limit: Limit = None,
    backend: RolloutBackend = LMBackend.hf,
    base_url: BaseUrl = None,
    served_model: ServedModel = None,
    server: Server = ServerFlavour.auto,
    api: Api = ApiKind.completions,
    system_prompt: SystemPrompt = None,
    server_timeout: ServerTimeout = None,
    max_request_mb: MaxRequestMb = None,
    concurrency: Concurrency = 8,
    dtype: ModelDtype = Dtype.auto,
    device: Device = "auto",
    threads: Threads = None,
    prefix_cache_mb: PrefixCacheMb = 1024,
    lookahead: Lookahead = 8,
    sim_model: SimModel = None,
    dry_run: RolloutDryRun = False,
    memory_gb: MemoryGb = None,
    samples: Samples = 1,
    temperature: Temperature = 0.0,
    top_p: TopP = 1.0,
    select: Select = None,
    landmarks: VerifyLandmarks = None,
    verifier_model: VerifierModel = None,
    verifier_adapter: VerifierAdapter = None,
    seed: Seed = 0,
    overwrite: Overwrite = False,
    json_out: Json = False,
    quiet: Quiet = False,
) -> None:
    """Plan the rollout (--dry-run), or check everything, run it and say what it did (help: ROLLOUT_HELP)."""
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    if dry_run:
        print_rollout_plan(options)
    else:
        run_rollout_command(options)


def print_rollout_plan(o: SimpleNamespace) -> None:
    """--dry-run: the memory plan of the transformers backend, from --model's config alone."""
    from ..models.weights.plan import rollout_plan
    from ..navigation.rollout import DEFAULT_NEW_TOKENS

    if not o.model:
        raise NavcotError("--dry-run plans the transformers backend: give --model")
    plan = rollout_plan(
        o.model,
        o.device,
        getattr(o.dtype, "value", o.dtype),
        o.max_new_tokens or DEFAULT_NEW_TOKENS.get(o.mode, 64),
        lookahead=o.lookahead,
        prefix_cache_mb=o.prefix_cache_mb,
        batch_size=o.batch_size,
        memory_gb=o.memory_gb,
        image_size=o.image_size if o.observations != "captions" else None,  # a VLM's views: their image tokens
    )
    print_plan(f"rollout --dry-run: {o.model}", plan, o.json_out)


def run_rollout_command(o: SimpleNamespace) -> None:
    """Check the options and every input and output before a model loads, then roll out and report."""
    if o.out is None:
        raise NavcotError("--out is required (the predictions file to write)")
    import torch

    from ..datadir import resolve_data_dir
    from ..files.guard import check_inputs, check_threads
    from ..models.backends.flavours import flavour_named
    from ..models.backends.server_sampling import check_verifier
    from ..models.spec import build_backend
    from ..navigation.launch import run_rollout_launched
    from .rollout_checks import check_landmarks_cover, check_rollout_files, check_server_verifiers, verifier_spec

    cfg = rollout_config(o)
    verify = cfg.resolved().select == "verify"  # check options before loading a model
    data_dir = resolve_data_dir(o.data_dir)
    if o.landmarks is not None:  # read whole now: a bad line is one error before anything loads
        check_landmarks_cover(o.landmarks, data_dir, cfg)
    if cfg.observations != "captions":  # the folder of views: --views, else DATA/views
        from ..env.views import resolved_views

        cfg = replace(cfg, views=resolved_views(o.views or data_dir / "views"))
    verifier_folders = [o.verifier_model, o.verifier_adapter] if o.backend.value == "hf" else []  # a server's: a name
    check_inputs(files=[o.landmarks], folders=[o.adapter, o.sim_model, *verifier_folders])
    check_threads(o.threads)
    spec = rollout_backend_spec(o, cfg)  # checked, and the model folder and device resolved, once
    vspec = verifier_spec(o, spec, verify)  # None: TFV and MEV ask the agent's backend
    if verify and spec.kind == "openai" and spec.flavour != "auto":  # TFV's logprobs: before connecting
        check_verifier(flavour_named(spec.flavour), spec.api)
    check_rollout_files(o, spec, cfg, data_dir, vspec)
    backend = build_backend(spec)
    # the agent's own model named as verifier is no other verifier: the same run, the same work file to resume
    verifier = None if vspec in (None, spec) else build_backend(vspec)
    if verify:
        check_server_verifiers(spec, [backend] + ([verifier] if verifier is not None else []))
    torch.manual_seed(o.seed)  # greedy decoding needs no seed; this pins anything a backend might sample
    result = run_rollout_launched(data_dir, o.out, cfg, backend, reasoning=o.reasoning, verifier=verifier)
    if result is None:  # a non-zero rank of `accelerate launch`: rank 0 reports the merged rollout
        return
    print_rollout_result(o, result, backend)


def rollout_config(o: SimpleNamespace):
    """The stage's `RolloutConfig` from the options."""
    from ..navigation.rollout import RolloutConfig

    return RolloutConfig(
        split=o.split,
        dataset=o.dataset.value,
        mode=o.mode.value,
        template=value(o.template),
        captions=o.captions,
        style=o.style.value,
        history=o.history.value,
        released_start_bug=o.released_start_bug,
        batch_size=o.batch_size,
        max_new_tokens=o.max_new_tokens,
        max_moves=o.max_moves,
        subset=o.subset,
        version=o.version,
        shard=parse_shard(o.shard),
        limit=o.limit,
        quiet=o.quiet,
        overwrite=o.overwrite,
        sim_model=str(o.sim_model) if o.sim_model else None,
        samples=o.samples,
        temperature=o.temperature,
        top_p=o.top_p,
        select=value(o.select),
        seed=o.seed,
        landmarks=o.landmarks,
        observations=o.observations,
        image_size=o.image_size,
        views=o.views,
    )


def parse_shard(text: str) -> tuple[int, int]:
    """--shard i/n -> (i, n)."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise NavcotError(f"--shard {text!r}: expected i/n, e.g. 0/4") from None
    return i, n


def rollout_backend_spec(o: SimpleNamespace, cfg):
    """The checked `BackendSpec` of --backend and its model and server options (and the config's views)."""
    from .backend import backend_spec, server_options

    return backend_spec(
        o.backend.value,
        model=o.model,
        adapter=o.adapter,
        dtype=o.dtype.value,
        device=o.device,
        threads=o.threads,
        prefix_cache_mb=o.prefix_cache_mb,
        lookahead=o.lookahead,
        **server_options(o),
        **({"views": cfg.views, "image_size": cfg.image_size} if cfg.views is not None else {}),
    )


def print_rollout_result(o: SimpleNamespace, result, backend) -> None:
    """One JSON object (--json), or the counts, resolutions, imaginations and scores on stderr."""
    from ..navigation.loop import parse_warning

    err = str(o.out) == "-"  # the predictions went to stdout
    answers = result.selection["chain_parse_status"] if result.selection else result.parse_status
    note = parse_warning(answers, o.adapter, api=o.api.value if o.backend.value == "openai" else None)
    if o.json_out:
        if note:
            typer.echo(f"Warning: {note}", err=True)
        payload = result.as_dict()
        if o.backend.value == "openai":  # the flavour --server auto found (also in the work file's run card)
            payload.update(server=backend.settings.get("server"), server_detected=o.server.value == "auto")
        typer.echo(json.dumps(payload), err=err)
        return
    d = result.as_dict()
    typer.echo(
        f"{result.episodes} episodes ({result.ran} rolled out now), {result.decisions} decisions in "
        f"{result.seconds:.1f} s ({d['decisions_per_s']:.1f}/s) -> {o.out}",
        err=True,
    )
    typer.echo(f"resolutions: {json.dumps(result.resolutions)}", err=True)
    if result.failures:
        typer.echo(f"parse failures -> resolution: {json.dumps(result.failures)}", err=True)
    im = result.imaginations
    if im and im["top"]:
        from ..text.imagination import describe

        typer.echo(
            f"imaginations: {describe(im)}"
            + (
                " (the agent writes one imagination whatever it sees: it learnt the format, not the task)"
                if im["collapsed"]
                else ""
            ),
            err=True,
        )
    if result.selection:
        sel = result.selection
        typer.echo(f"sampled decisions: {sel['sampled']}, verification overruled the vote {sel['overruled']}", err=True)
    if result.verifier:  # --verifier-model/--verifier-adapter: which model answered TFV and MEV
        v = result.verifier
        shown = " + ".join(str(x) for x in (v.get("model") or v.get("served_model"), v.get("adapter")) if x)
        typer.echo(f"verifier: {shown or v['name']}", err=True)
    if result.scores:
        title = f"{o.dataset.value} {o.split}: {result.scores['episodes']} episodes"
        print_metrics(title, [(o.mode.value, result.scores)], err=err)
    if note:
        typer.echo(f"Warning: {note}", err=True)


@app.command("merge-rollouts")
def merge(
    parts: RolloutParts,
    out: OutPredictions,
    reasoning: MergedReasoning = None,
    overwrite: OverwriteFile = False,
    json_out: Json = False,
) -> None:
    """Join the shards of a rollout (`navcot rollout --shard i/n`) into one predictions file, in split order.

    Reads each shard's OUT.episodes.jsonl; writes OUT (R2R submission format) and, with
    --reasoning, the per-step reasoning. Shards must come from the same settings.

    Example: navcot merge-rollouts shard0.json shard1.json --out preds.json --reasoning steps.jsonl
    """
    from ..files.guard import check_outputs
    from ..navigation.launch import merge_rollouts
    from ..navigation.loop import work_path

    inputs = [p for part in parts for p in (part, part if part.name.endswith(".episodes.jsonl") else work_path(part))]
    check_outputs(files=[out, ("--reasoning", reasoning)], inputs=inputs, overwrite=overwrite, replaces=[out])
    stats = merge_rollouts(parts, out, reasoning)
    if stats.get("missing_shards"):
        missing = stats["missing_shards"]
        typer.echo(
            f"Warning: merged {len(parts)} parts, but shard{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} of this rollout {'are' if len(missing) > 1 else 'is'} "
            "not among them: their episodes have no prediction",
            err=True,
        )
    typer.echo(json.dumps(stats) if json_out else f"{stats['episodes']} episodes -> {out}", err=str(out) == "-")
