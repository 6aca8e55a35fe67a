"""`navcot caption`: captions of the 36 discretized views of each viewpoint, by BLIP or a vision-language model."""

from __future__ import annotations

from types import SimpleNamespace

from . import app
from .options import DataDir, Dataset, DatasetName, ImageLayout, LMBackend, split_list
from .options_data import (
    CaptionImageSize,
    CaptionPrompt,
    CaptionSplits,
    Images,
    OnlyCandidateViews,
    Scans,
    ViewLayout,
)
from .options_models import (
    BaseUrl,
    BatchSize,
    CaptionBackend,
    CaptionModel,
    Concurrency,
    Device,
    MaxNewTokens,
    MaxRequestMb,
    ServedModel,
    Server,
    ServerFlavour,
    ServerTimeout,
)
from .options_outputs import Json, OutJsonl, Overwrite, Quiet
from .tables import print_counts


@app.command("caption")
def caption_cmd(
    images: Images,
    out: OutJsonl,
    model: CaptionModel = None,
    backend: CaptionBackend = LMBackend.hf,
    layout: ViewLayout = ImageLayout.views,
    scans: Scans = None,
    only_candidate_views: OnlyCandidateViews = False,
    dataset: Dataset = DatasetName.r2r,
    split: CaptionSplits = "",
    prompt: CaptionPrompt = "",
    max_new_tokens: MaxNewTokens = 30,
    batch_size: BatchSize = 16,
    image_size: CaptionImageSize = 224,
    device: Device = "auto",
    base_url: BaseUrl = None,
    served_model: ServedModel = None,
    server: Server = ServerFlavour.auto,
    concurrency: Concurrency = 8,
    server_timeout: ServerTimeout = None,
    max_request_mb: MaxRequestMb = None,
    data_dir: DataDir = None,
    overwrite: Overwrite = False,
    quiet: Quiet = False,
    as_json: Json = False,
):
    """Caption the 36 discretized views of each viewpoint with BLIP or a vision-language model.

    Reads view images (or skyboxes, rendered with the simulator's camera: 60 deg vertical FOV, 640x480,
    headings k*30 deg, elevations -30/0/+30 deg) and writes canonical captions JSONL, one line per view
    {"scan","viewpoint","view","caption"}. Resumes after a kill; a rerun with everything done loads no model.
    --model is BLIP (--prompt: the prefix its captions start with) or any vision-language model (--prompt: the
    instruction, asked through its chat template; greedy); --backend openai asks one served by an
    OpenAI-compatible server instead, the key from $OPENAI_API_KEY.

    Example: navcot caption --images mp3d/v1/scans --layout skybox --model blip-large --only-candidate-views
    --split val_unseen --device cuda --out captions.jsonl

    Example: navcot caption --images DATA/views --backend openai --base-url http://127.0.0.1:8000/v1
    --only-candidate-views --split val_unseen --data-dir DATA --out captions.jsonl
    """
    options = SimpleNamespace(**locals())  # the parsed options by name, for the plain functions below
    from ..datadir import resolve_data_dir
    from ..files.guard import check_inputs, check_outputs
    from ..labelling.caption import caption_views
    from ..models.weights.model_files import check_model

    cfg = caption_config(options)
    need_data = only_candidate_views or layout.value == "skybox" or bool(split)
    data = resolve_data_dir(data_dir) if need_data else data_dir
    check_inputs(folders=[images])
    if model is not None:
        check_model(model)
    check_outputs(files=[out], inputs=[images, model], data_dir=data)
    stats = caption_views(images, model, out, cfg, data_dir=data)
    print_counts("caption", stats, as_json, out)


def caption_server(o: SimpleNamespace):
    """--backend openai: the checked `BackendSpec` (chat: images go as image_url parts); hf: None, its
    server options refused in one line."""
    from ..errors import NavcotError
    from .backend import backend_spec

    if o.backend.value == "openai":
        return backend_spec(
            "openai",
            model=o.model,
            base_url=o.base_url,
            served_model=o.served_model,
            flavour=o.server.value,
            api="chat",
            concurrency=o.concurrency,
            server_timeout=o.server_timeout,
            max_request_mb=o.max_request_mb,
        )
    if o.model is None:
        raise NavcotError("--backend hf needs --model (BLIP or a vision-language model: a folder or a hub id)")
    backend_spec("none", base_url=o.base_url, served_model=o.served_model, max_request_mb=o.max_request_mb)
    return None


def caption_config(o: SimpleNamespace):
    """The stage's `CaptionConfig` from the options."""
    from ..labelling.caption import CaptionConfig

    return CaptionConfig(
        layout=o.layout.value,
        scans=split_list(o.scans),
        only_candidate_views=o.only_candidate_views,
        dataset=o.dataset.value,
        splits=split_list(o.split),
        prompt=o.prompt,
        max_new_tokens=o.max_new_tokens,
        batch_size=o.batch_size,
        device=o.device,
        image_size=o.image_size,
        server=caption_server(o),
        quiet=o.quiet,
        overwrite=o.overwrite,
    )
