"""`navcot label-imagination` (alias `navcot label`): the imagination label of every expert step."""

from __future__ import annotations

from types import SimpleNamespace

from . import app
from .options import ClipKind, DataDir, Dataset, DatasetName, ImageLayout, LabelMode, Limit, Split
from .options_data import LabelCaptions, LabelImages, LabelViewLayout, LandmarksIn, ReverieVersion, caption_file
from .options_models import BatchSize, ClipArch, ClipLibrary, Device, EmbedderModel, LabelMatch
from .options_outputs import Json, OutJsonl, Overwrite, Quiet
from .tables import print_counts


def label_cmd(
    landmarks: LandmarksIn,
    out: OutJsonl,
    mode: LabelMatch = LabelMode.text,
    captions: LabelCaptions = "langnav",
    model: EmbedderModel = None,
    clip: ClipLibrary = ClipKind.hf,
    clip_arch: ClipArch = "ViT-B-32",
    images: LabelImages = None,
    layout: LabelViewLayout = ImageLayout.views,
    dataset: Dataset = DatasetName.r2r,
    split: Split = "val_unseen",
    version: ReverieVersion = None,
    batch_size: BatchSize = 64,
    device: Device = "auto",
    limit: Limit = None,
    data_dir: DataDir = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    as_json: Json = False,
):
    """Label every expert step with the landmark most similar to the ground-truth next view.

    Reads the dataset split, the landmarks JSONL and captions (text mode) or images (image mode); writes JSONL,
    one line per (instr_id, step) {"instr_id","step","label","scores","view"}; the last step is "stop". Resumes
    after a kill.

    Example: navcot label-imagination --landmarks labels/landmarks_val_unseen.jsonl --captions langnav
    --split val_unseen --out labels/imagination_val_unseen.jsonl

    As a pipe: navcot extract-landmarks --split val_unseen -o - | navcot label --landmarks - --split val_unseen
    -o labels.jsonl
    """
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    from ..datadir import resolve_data_dir
    from ..files.guard import check_inputs, check_outputs
    from ..labelling.label import label_distribution, label_imagination

    cfg = label_config(options)
    data = resolve_data_dir(data_dir)
    check_inputs(files=[landmarks, caption_file(captions)])
    check_embedder(model, mode.value, clip.value)
    check_outputs(files=[out], inputs=[landmarks, caption_file(captions), model], data_dir=data)
    stats = label_imagination(data, landmarks, out, cfg)
    if str(out) != "-":  # standard output cannot be read back
        dist = label_distribution(out, top=10)
        stats.update(steps_in_file=dist["steps"], distinct_labels=dist["distinct"], top_labels=dist["top"])
    print_counts("label-imagination", stats, as_json, out)


def label_config(o: SimpleNamespace):
    """The stage's `LabelConfig` from the options."""
    from ..labelling.label import LabelConfig

    return LabelConfig(
        dataset=o.dataset.value,
        split=o.split,
        version=o.version,
        mode=o.mode.value,
        captions=o.captions,
        model_path=o.model,
        clip=o.clip.value,
        clip_arch=o.clip_arch,
        images=o.images,
        image_layout=o.layout.value,
        batch_size=o.batch_size,
        device=o.device,
        limit=o.limit,
        quiet=o.quiet,
        overwrite=o.overwrite,
    )


def check_embedder(model: str | None, mode: str, clip: str) -> None:
    """--model is a whole sentence-transformers or CLIP folder (an open_clip checkpoint is one file: not checked)."""
    if model and (mode == "text" or clip == "hf"):
        from ..models.weights.embedders import check_embedder_folder
        from ..models.weights.hub import resolve_model
        from ..models.weights.model_files import check_model

        check_model(model)
        check_embedder_folder(resolve_model(model), "sentence" if mode == "text" else "clip")


app.command("label-imagination")(label_cmd)
app.command("label", help="Alias of label-imagination. " + (label_cmd.__doc__ or ""))(label_cmd)
