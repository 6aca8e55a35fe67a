"""What `navcot rollout` checks before a model loads: its outputs, the agent's model folder and run, and the
separate verifier of --select verify (--verifier-model, --verifier-adapter), made into its own BackendSpec.

With --observations images|both the agent's own VLM verifies (its TFV and MEV prompts show the views); a separate
verifier is refused there, and a vision-language --verifier-model everywhere (not offered yet).
The verifier is built exactly as the agent is (`models.spec.BackendSpec`, the same device, dtype, threads,
prefix cache and lookahead), from its own model folder (its own tokenizer) and adapter. With --backend openai,
--verifier-model NAME is another model the same server serves; a server takes no adapter.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import typer

from ..errors import NavcotError
from .options_data import caption_file

VERIFIER_FLAGS = "--verifier-model/--verifier-adapter (the backend TFV and MEV ask)"


def verifier_spec(o: SimpleNamespace, spec, verify: bool):
    """The verifier's checked BackendSpec: the agent's `spec` with --verifier-model (default: --model) and
    --verifier-adapter (default: none) in its place; None without either flag."""
    if not (o.verifier_model or o.verifier_adapter):
        return None
    if not verify:
        raise NavcotError(f"{VERIFIER_FLAGS} needs --select verify")
    if spec.kind == "openai":
        if o.verifier_adapter:
            raise NavcotError(
                "--verifier-adapter needs --backend hf (a server's verifier is another model it serves: "
                "--verifier-model NAME)"
            )
        return replace(spec, served_model=o.verifier_model)
    if spec.views is not None:  # the verifier prompts show the candidates' views, as the agent's do
        raise NavcotError(
            f"{VERIFIER_FLAGS} with --observations images|both: the verifier prompts show views, and a separate "
            "vision verifier is not offered yet (without them the agent's own model verifies)"
        )
    from ..models.weights.hub import resolve_model

    # resolved here, so a missing folder is named by its own flag
    model = resolve_model(o.verifier_model, "--verifier-model") if o.verifier_model else spec.model
    adapter = resolve_model(o.verifier_adapter, "--verifier-adapter") if o.verifier_adapter else None
    vspec = replace(spec, model=model, adapter=adapter, views=None)
    if vspec.vision:
        raise NavcotError(
            f"--verifier-model {o.verifier_model}: a vision-language model; the verifier prompts are text "
            "(give a text model)"
        )
    return vspec


def check_rollout_files(o: SimpleNamespace, spec, cfg, data_dir: Path, vspec=None) -> None:
    """The outputs are free, the model folders are whole, and the models were trained on these prompts (the
    verifier `vspec`, when there is one, on TFV or MEV)."""
    from ..files.guard import check_outputs
    from ..models.weights.model_files import check_model
    from ..navigation.loop import work_path
    from ..navigation.rollout import check_prompts_match_training

    folder = check_model(spec.model, "--model") if spec.kind == "hf" else None
    verifier = [vspec.model, vspec.adapter] if vspec is not None and vspec.kind == "hf" else []
    check_outputs(
        files=[o.out, work_path(o.out), ("--reasoning", o.reasoning)],
        inputs=[caption_file(o.captions), o.adapter, o.model, o.landmarks, *verifier],
        data_dir=data_dir,
        overwrite=o.overwrite,
        replaces=[o.out],  # (--reasoning is rebuilt whole from the work file at every end)
    )
    if folder:  # weights and tokenizer present and whole; the tokenizer comes from --adapter when it holds one
        check_model_parts(folder, f"--model {o.model}", o.adapter, o.max_new_tokens)
    _check_runs(o.model if o.backend.value == "hf" else None, o.adapter, ("--model", "--adapter"))
    check_prompts_match_training(cfg, model_path=o.model, adapter=o.adapter)
    if vspec is not None and vspec.kind == "hf":
        check_verifier_files(o, vspec, cfg)


def check_landmarks_cover(landmarks: Path, data_dir: Path, cfg) -> None:
    """--landmarks (what MEV masks) must be whole and name instructions of this split: another split's file,
    or an empty one, turned MEV off without a word (0 of 21 checks asked it)."""
    from ..navigation.loop import split_episodes
    from ..records import Landmarks, read_records

    have = {r.instr_id for _, r in read_records(landmarks, Landmarks)}
    eps = split_episodes(data_dir, cfg)
    if eps and not any(e.instr_id in have for e in eps):
        raise NavcotError(
            f"--landmarks {landmarks}: names none of the {len(eps)} instructions of {cfg.dataset} {cfg.split} "
            f"({'it is empty' if not have else 'of another split?'}): MEV would check nothing; give the "
            "`navcot extract-landmarks` output of this split"
        )


def check_verifier_files(o: SimpleNamespace, vspec, cfg) -> None:
    """The verifier's model folder is whole, its run finished and on its base, and it learnt TFV or MEV."""
    from ..models.weights.model_files import check_model
    from ..navigation.rollout import check_verifier_training

    model_flag = "--verifier-model" if o.verifier_model else "--model"
    folder = check_model(vspec.model, model_flag) if o.verifier_model else None
    if folder:
        check_model_parts(folder, f"--verifier-model {o.verifier_model}", o.verifier_adapter, None)
    _check_runs(vspec.model, vspec.adapter, (model_flag, "--verifier-adapter"))
    check_verifier_training(cfg, model_path=o.verifier_model, adapter=o.verifier_adapter)


def check_model_parts(folder: Path, what: str, adapter, max_new_tokens) -> None:
    """Weights and tokenizer present and whole (the tokenizer may come from the adapter), and the new tokens fit."""
    from ..models.weights.model_files import check_model_files, check_new_tokens

    own_tokenizer = adapter and Path(adapter).is_dir() and any(Path(adapter).glob("tokenizer*"))
    check_model_files(folder, what, weights=True, tokenizer=not own_tokenizer)
    check_new_tokens(folder, max_new_tokens)


def _check_runs(model, adapter, flags: tuple[str, str]) -> None:
    from ..models.weights.trained_runs import check_trained_runs

    for note in check_trained_runs(model, adapter, flags):
        typer.echo(f"Warning: {note}", err=True)


def check_server_verifiers(spec, backends) -> None:
    """--select verify on a server of --server auto: each backend's route gives the logprobs TFV reads (known
    once /v1/models said who serves)."""
    from ..models.backends.server_sampling import check_verifier

    if spec.kind == "openai" and spec.flavour == "auto":
        for b in backends:
            check_verifier(b.load().flavour, spec.api)
