"""`navcot build-sft`: the instruction-following (SFT) records the navigator LLM is finetuned on."""

from __future__ import annotations

import json
from types import SimpleNamespace

import typer

from . import app
from .options import DataDir, Dataset, DatasetName, HistoryMode, Seed, Split, Style, TemplateName, split_list
from .options_data import (
    Captions,
    DirectionStyle,
    ExtraEpisodes,
    History,
    ImageSize,
    Labels,
    NPaths,
    NScans,
    Observations,
    ReleasedStartBug,
    ReverieVersion,
    Tasks,
    Template,
    Views,
    caption_file,
)
from .options_outputs import HfDatasetOut, Json, OverwriteFileOrFolder, Quiet, SftOut
from .options_training import Tokenizer


@app.command("build-sft")
def build_sft_cmd(
    out: SftOut,
    split: Split = "train",
    dataset: Dataset = DatasetName.r2r,
    version: ReverieVersion = None,
    data_dir: DataDir = None,
    tasks: Tasks = "cot",
    labels: Labels = None,
    captions: Captions = "langnav",
    template: Template = TemplateName.navcot,
    style: DirectionStyle = Style.navcot,
    history: History = HistoryMode.last,
    released_start_bug: ReleasedStartBug = False,
    observations: Observations = "captions",
    image_size: ImageSize = 224,
    views: Views = None,
    extra_episodes: ExtraEpisodes = None,
    n_paths: NPaths = None,
    n_scans: NScans = None,
    seed: Seed = 0,
    tokenizer: Tokenizer = None,
    hf_dataset: HfDatasetOut = None,
    overwrite: OverwriteFileOrFolder = False,
    json_out: Json = False,
    quiet: Quiet = False,
) -> None:
    """Write instruction-following (SFT) data from a split's expert paths.

    Teacher forcing: at each step the agent stands on the next viewpoint
    of the expert path, facing the way it came; the target is the option
    leading to the following viewpoint, `A. stop` at the last one.

    Reads the split's episodes (and --extra-episodes), connectivity/, the
    captions and, for cot/fi/vif/ap, the imagination labels.

    Writes --out, one JSON line per step and task:
    {id, instr_id, step, task, prompt, completion}, and OUT.run.json with
    the settings (the prompt flags finetune carries into its run card, so
    rollout can refuse other prompts). With --observations images|both each
    option's view is a <|view:SCAN/VIEWPOINT/VIEW|> marker in the prompt and
    the record's `images` lists them (never pixels); every image must be in
    --views before anything is written. With --hf-dataset also a `datasets`
    folder. Prints counts, prompt lengths and how varied the imagination labels are
    (distinct, entropy, top-5 share; a table, or one JSON object
    with --json).

    Example: navcot build-sft --split train --tasks cot
    --labels labels.jsonl --out sft.jsonl
    """
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    from ..datadir import resolve_data_dir
    from ..training.build_sft import build_sft

    cfg = build_sft_config(options)
    data = resolve_data_dir(data_dir)
    check_build_sft_files(options, data)
    stats = build_sft(data, out, cfg, hf_dataset=hf_dataset)
    print_build_sft_stats(options, stats)


def build_sft_config(o: SimpleNamespace):
    """The stage's `BuildSFTConfig` from the options."""
    from ..training.build_sft import BuildSFTConfig

    return BuildSFTConfig(
        dataset=o.dataset.value,
        split=o.split,
        version=o.version,
        tasks=split_list(o.tasks),
        captions=o.captions,
        labels=o.labels,
        template=o.template.value if o.template else "navcot",
        style=o.style.value,
        history=o.history.value,
        released_start_bug=o.released_start_bug,
        extra_episodes=o.extra_episodes,
        n_paths=o.n_paths,
        n_scans=o.n_scans,
        seed=o.seed,
        tokenizer=o.tokenizer,
        quiet=o.quiet or o.json_out,
        observations=o.observations,
        image_size=o.image_size,
        views=o.views,
    )


def check_build_sft_files(o: SimpleNamespace, data_dir) -> None:
    """The tokenizer folder is there, and the outputs are free and overwrite no input."""
    from ..files.guard import check_inputs, check_outputs
    from ..models.weights.model_files import check_tokenizer
    from ..training.build_sft import sft_card_path

    check_tokenizer(o.tokenizer)
    check_views_flags(o)
    check_inputs(folders=[o.views] if o.observations != "captions" else [])
    check_outputs(
        files=[o.out, sft_card_path(o.out)],
        folders=[o.hf_dataset],
        folder_flag="--hf-dataset",
        overwrite=o.overwrite,
        replaces=[o.out],
        inputs=[o.labels, o.extra_episodes, caption_file(o.captions), o.tokenizer],
        data_dir=data_dir,
    )


def check_views_flags(o: SimpleNamespace) -> None:
    """--views and --image-size say how views are shown: under captions they were ignored without a word."""
    from ..errors import NavcotError
    from ..files.locks import command_context

    if o.observations != "captions":
        return
    ctx = command_context()
    size_given = ctx is not None and ctx.get_parameter_source("image_size").name != "DEFAULT"
    for flag, given in (("--views", o.views is not None), ("--image-size", size_given)):
        if given:
            raise NavcotError(
                f"{flag} is read only with --observations images|both (these prompts show captions); "
                f"drop {flag} or pass --observations images"
            )


def print_build_sft_stats(o: SimpleNamespace, stats: dict) -> None:
    """One JSON object (--json), or the samples per task, prompt lengths and imagination labels' variety."""
    err = str(o.out) == "-"  # the samples went to stdout: counts go to stderr
    if o.json_out:
        typer.echo(json.dumps(stats), err=err)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"build-sft {o.dataset.value} {o.split}: {stats['episodes']} episodes, {stats['steps']} steps -> "
        f"{stats['out']}"
    )
    for col in ("task", "samples", "prompt chars min/p50/p95/max"):
        table.add_column(col, justify="right")
    pc = stats["prompt_chars"]
    fmt = lambda c: f"{c.get('min')}/{c.get('p50')}/{c.get('p95')}/{c.get('max')}"  # noqa: E731
    for task, n in stats["per_task"].items():
        table.add_row(task, str(n), fmt(stats["prompt_chars_per_task"][task]))
    table.add_row("all", str(stats["samples"]), fmt(pc))
    Console(stderr=err).print(table)
    if "imagination_labels" in stats:
        from ..text.imagination import describe

        il = stats["imagination_labels"]
        top = ", ".join(f"{k} {c}" for k, c in il["top"])
        Console(stderr=err).print(
            f"imagination labels of the {il['steps']} moves: {describe(il)}; entropy "
            f"{il['entropy_bits']} bits, top 5 {100 * il['top5_share']:.0f}% ({top})"
        )
    for task, rule in stats.get("direction_rule", {}).items():
        Console(stderr=err).print(
            f"{task}: the options' direction words alone name {100 * rule['rule']:.0f}% of the {rule['moves']} moves' "
            f"letters (chance {100 * rule['chance']:.0f}%; a backbone that reads no option gets that far)"
        )
    if "prompt_tokens" in stats:
        pt = stats["prompt_tokens"]
        Console(stderr=err).print(
            f"prompt tokens min/p50/p95/max: {pt['min']}/{pt['p50']}/{pt['p95']}/{pt['max']} (mean {pt['mean']})"
        )
    Console(stderr=True).print(f"wall time {stats['wall_s']} s")
