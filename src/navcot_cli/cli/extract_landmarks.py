"""`navcot extract-landmarks`: the landmarks each instruction mentions, in order."""

from __future__ import annotations

from types import SimpleNamespace

from . import app
from .options import ApiKind, DataDir, Dataset, DatasetName, LandmarkBackend, Limit, Split
from .options_data import ReverieVersion
from .options_models import (
    Api,
    BaseUrl,
    BatchSize,
    Concurrency,
    Device,
    LandmarkExtractor,
    LandmarkModel,
    MaxNewTokens,
    MaxRequestMb,
    RequestCache,
    ServedModel,
    Server,
    ServerFlavour,
    ServerTimeout,
    SystemPrompt,
)
from .options_outputs import Json, OutJsonl, Overwrite, Quiet
from .tables import print_counts


@app.command("extract-landmarks")
def landmarks_cmd(
    out: OutJsonl,
    backend: LandmarkExtractor = LandmarkBackend.offline,
    model: LandmarkModel = None,
    served_model: ServedModel = None,
    base_url: BaseUrl = None,
    server: Server = ServerFlavour.auto,
    api: Api = ApiKind.chat,
    system_prompt: SystemPrompt = None,
    server_timeout: ServerTimeout = None,
    max_request_mb: MaxRequestMb = None,
    concurrency: Concurrency = 8,
    cache: RequestCache = None,
    dataset: Dataset = DatasetName.r2r,
    split: Split = "val_unseen",
    version: ReverieVersion = None,
    batch_size: BatchSize = 8,
    max_new_tokens: MaxNewTokens = 64,
    device: Device = "auto",
    limit: Limit = None,
    data_dir: DataDir = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    as_json: Json = False,
):
    """Extract the landmarks each instruction mentions, in order.

    Reads the dataset split; writes JSONL, one line per instruction {"instr_id","instruction","landmarks"}.
    LLM answers are cached by request hash. The offline backend matches Matterport object names (REVERIE
    BBox), Matterport region names and COCO classes; it needs no model.

    Example: navcot extract-landmarks --split train --out labels/landmarks_train.jsonl
    """
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    from ..datadir import resolve_data_dir
    from ..files.guard import check_outputs
    from ..labelling.landmarks import extract_landmarks
    from ..models.weights.model_files import check_model

    spec = landmark_backend_spec(options)  # None: offline
    cfg = landmark_config(options, spec)
    if spec is not None and spec.kind == "hf":
        check_model(spec.model)
    data = resolve_data_dir(data_dir)
    own_cache = None if spec is None or str(out) == "-" else out.with_name(out.name + ".cache.jsonl")
    check_outputs(files=[out, ("--cache", cache) if cache else own_cache], data_dir=data)
    stats = extract_landmarks(data, out, cfg, cache_path=cache)
    print_counts("extract-landmarks", stats, as_json, out)


def landmark_backend_spec(o: SimpleNamespace):
    """The checked `BackendSpec` of --backend hf|openai and its options; None for the offline matcher."""
    from .backend import backend_spec, server_options

    return backend_spec(
        o.backend.value,
        model=o.model,
        device=o.device,
        batch_size=o.batch_size,
        **server_options(o),
    )


def landmark_config(o: SimpleNamespace, spec):
    """The stage's `LandmarkConfig`: the split, and the backend (its spec, or the name `offline`)."""
    from ..labelling.landmarks import LandmarkConfig

    return LandmarkConfig(
        dataset=o.dataset.value,
        split=o.split,
        version=o.version,
        backend=spec or o.backend.value,
        batch_size=o.batch_size,
        max_new_tokens=o.max_new_tokens,
        limit=o.limit,
        quiet=o.quiet,
        overwrite=o.overwrite,
    )
