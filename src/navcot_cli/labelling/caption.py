"""`navcot caption`: captions of the 36 discretized views of each viewpoint, by BLIP or by a vision-language
model (local, or behind an OpenAI-compatible server: `captioners`).

Images come from one of two layouts under IMAGES:

* `views`:  IMAGES/{scan}/{viewpoint}/{view}.jpg (or .png), already rendered (any simulator dump;
  `navcot data synthetic --views`);
* `skybox`: IMAGES/{scan}/matterport_skybox_images/{vp}_skybox{0..5}_sami.jpg, the
  Matterport3D download; navcot renders the views itself (`env.skybox`, the
  simulator's camera: 60 deg vertical FOV, 640x480), with each viewpoint's pose
  from the connectivity file.

`only_candidate_views` keeps just the views that can become options: for every
viewpoint, the view of each navigable neighbour (on average ~4 of the 36), which
is all that build-sft and any rollout ever show. `splits` restricts the scans
to those with episodes in these splits. Output: canonical captions JSONL (`records.Caption`),
one line per view `{"scan","viewpoint","view","caption"}`, appended record by record; a rerun
skips what is there and, when nothing is left, loads no model ('-': standard output, no resume).
The file is the same whichever model wrote it; its run card (`caption_settings`) names the model (a folder
by content, a server by what it says it serves), the prompt and the decoding, so a resume with other
settings is refused. What the captioner is comes from the model folder's config.json (`captioner_kind`)
or `server` (`--backend openai`), before any file is made; every view left to caption has its image checked
before a model loads (a file the run made is removed again).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..env.views import fit_longer_side
from ..errors import NavcotError
from ..files.reads import load_json
from ..progress import progress
from ..records import Caption, RecordWriter
from .captioners import VLM_PROMPT, BlipCaptioner, ServerCaptioner, VisionCaptioner, captioner_kind

LAYOUTS = ("views", "skybox")
_SKYBOX = re.compile(r"^(?P<vp>[0-9a-f]+)_skybox0_sami\.jpg$")


@dataclass(frozen=True)
class CaptionConfig:
    layout: str = "views"
    scans: tuple[str, ...] = ()  # empty: every scan folder under IMAGES
    only_candidate_views: bool = False
    dataset: str = "r2r"
    splits: tuple[str, ...] = ()  # non-empty: only scans with episodes in these splits
    prompt: str = ""  # BLIP: the conditional prefix ("a photo of"); a VLM: the instruction ('': VLM_PROMPT)
    max_new_tokens: int = 30
    batch_size: int = 16
    device: str = "auto"
    size: tuple[int, int] = (640, 480)  # skybox renders (width, height): the simulator's camera
    image_size: int = 224  # a VLM's view: its longer side in pixels (BLIP's processor resizes on its own)
    server: object | None = None  # a models.spec.BackendSpec of kind openai: a VLM behind a server
    quiet: bool = False
    overwrite: bool = False  # start the output again instead of resuming


def scan_poses(data_dir: Path, scan: str) -> dict[str, np.ndarray]:
    """{viewpoint: 3x3 pose rotation} from connectivity/{scan}_connectivity.json."""
    path = Path(data_dir) / "connectivity" / f"{scan}_connectivity.json"
    out = {}
    for i, item in enumerate(load_json(path), 1):
        pose = item.get("pose")
        if not isinstance(pose, list) or len(pose) != 16:
            raise NavcotError(f"{path}: entry {i}: field 'pose' must be 16 numbers")
        out[item["image_id"]] = np.array(pose, dtype=np.float64).reshape(4, 4)[:3, :3]
    return out


class PanoramaImages:
    """PIL images of discretized views, from rendered views or from skyboxes."""

    def __init__(self, root: str | Path, layout: str, data_dir: Path | None = None, size: tuple[int, int] = (640, 480)):
        if layout not in LAYOUTS:
            raise NavcotError(f"unknown image layout {layout!r} (views or skybox)")
        if layout == "skybox" and data_dir is None:
            raise NavcotError("the skybox layout needs the data folder (connectivity poses)")
        self.root, self.layout, self.data_dir, self.size = Path(root), layout, data_dir, size
        if not self.root.is_dir():
            raise NavcotError(f"{self.root}: image folder not found")
        self._poses: dict[str, dict] = {}
        self._faces_key, self._faces = None, None

    def scans(self) -> list[str]:
        return sorted(p.name for p in self.root.iterdir() if p.is_dir())

    def viewpoints(self, scan: str) -> list[str]:
        d = self.root / scan
        if self.layout == "views":
            if (d / "matterport_skybox_images").is_dir():  # every "viewpoint" would be that one folder
                raise NavcotError(f"{d}: holds matterport_skybox_images, the skybox layout: pass --layout skybox")
            return sorted(p.name for p in d.iterdir() if p.is_dir()) if d.is_dir() else []
        sky = d / "matterport_skybox_images"
        if not sky.is_dir():
            return []
        return sorted(m["vp"] for p in sky.iterdir() if (m := _SKYBOX.match(p.name)))

    def _skybox_faces(self, scan: str, vp: str) -> np.ndarray:
        from ..env.views import open_image

        if self._faces_key != (scan, vp):  # the 36 views of a viewpoint come in a row
            faces = []
            for i in range(6):
                path = self.root / scan / "matterport_skybox_images" / f"{vp}_skybox{i}_sami.jpg"
                if not path.exists():
                    raise NavcotError(f"{path}: skybox face missing (scan {scan}, viewpoint {vp})")
                faces.append(np.asarray(open_image(path, f"skybox face {i} of scan {scan}, viewpoint {vp}")))
            if any(f.shape != faces[0].shape or f.shape[0] != f.shape[1] for f in faces):
                raise NavcotError(f"{self.root / scan}: skybox faces of {vp} are not six equal squares")
            from ..env.skybox import cube_stack

            self._faces_key, self._faces = (scan, vp), cube_stack(faces)
        return self._faces

    def check(self, keys: list[tuple[str, str, int]]) -> None:
        """Every view of `keys` can be read (its image, or its viewpoint's six faces and pose), else one line."""
        if self.layout == "views":
            from ..env.views import check_views

            return check_views(self.root, keys)
        for scan, vp in dict.fromkeys((scan, vp) for scan, vp, _ in keys):
            for i in range(6):
                path = self.root / scan / "matterport_skybox_images" / f"{vp}_skybox{i}_sami.jpg"
                if not path.is_file():
                    raise NavcotError(f"{path}: skybox face missing (scan {scan}, viewpoint {vp})")
            if scan not in self._poses:
                self._poses[scan] = scan_poses(self.data_dir, scan)
            if vp not in self._poses[scan]:
                raise NavcotError(f"viewpoint {vp} is not in connectivity/{scan}_connectivity.json")

    def load(self, scan: str, vp: str, view: int):
        from PIL import Image

        if self.layout == "views":  # {view}.jpg or .png (env.views: the folder-of-views layout)
            from ..env.views import load_view

            return load_view(self.root, scan, vp, view)
        from ..env.skybox import render_view

        if scan not in self._poses:
            self._poses[scan] = scan_poses(self.data_dir, scan)
        pose = self._poses[scan].get(vp)
        if pose is None:
            raise NavcotError(f"viewpoint {vp} is not in connectivity/{scan}_connectivity.json")
        return Image.fromarray(render_view(self._skybox_faces(scan, vp), pose, view, *self.size))


def _found(images: PanoramaImages, scans: list[str], cfg: CaptionConfig) -> str:
    """What the image folder holds, for the line that says it holds nothing to caption."""
    layout = {"views": "{scan}/{viewpoint}/{view}.jpg", "skybox": "{scan}/matterport_skybox_images/"}[images.layout]
    folders = images.scans()
    if not folders:
        return f"no scan folders in it; --layout {images.layout} reads {layout}"
    if not scans:
        return f"none of its {len(folders)} scan folders is a scan of --scans or of the --split episodes"
    return f"{len(scans)} scan folders, none with viewpoints as --layout {images.layout} reads them ({layout})"


def candidate_views(data_dir: Path, scans: list[str]) -> set[tuple[str, str, int]]:
    """(scan, viewpoint, view) of every navigable candidate's view, for every viewpoint of `scans`.

    These are the only views that ever become options (a candidate's view does not
    depend on where the agent looks), so they cover build-sft and any rollout.
    """
    from ..env import NavGraphs
    from ..env.geometry import AgentState, candidates

    graphs = NavGraphs.from_data_dir(data_dir)
    out = set()
    for scan in scans:
        g = graphs[scan]
        for vp in g.ids:
            out.update((scan, vp, c.view_index) for c in candidates(g, AgentState(scan, vp, 0)))
    return out


def episode_scans(data_dir: Path, dataset: str, splits: tuple[str, ...]) -> set[str]:
    from ..datasets import load_episodes

    return {e.scan for split in splits for e in load_episodes(data_dir, dataset, split)}


def caption_kind(model_path: Path | None, cfg: CaptionConfig) -> str:
    """blip, vlm (a local vision-language model) or openai (one behind a server)."""
    if cfg.server is not None:
        return "openai"
    from ..models.weights.hub import resolve_model

    return captioner_kind(resolve_model(model_path, "--model"))


def caption_prompt(kind: str, cfg: CaptionConfig) -> str:
    """What `--prompt` is for this captioner: BLIP's prefix as given, a VLM's instruction (VLM_PROMPT if '')."""
    return cfg.prompt if kind == "blip" else cfg.prompt or VLM_PROMPT


def caption_settings(cfg: CaptionConfig, images_root: Path, model_path: Path | None, kind="blip", server=None) -> dict:
    """What decides the captions: the model (by content; a server: what it serves), the images, the views
    chosen and the decoding. (Not --batch-size or --quiet.) BLIP's keys are what they were before VLMs."""
    from ..files import fingerprint as fp

    settings = {
        "stage": "caption",
        "model": server.settings if kind == "openai" else fp.model_ref(model_path),
        "images": str(Path(images_root).resolve()),
        "layout": cfg.layout,
        "scans": list(cfg.scans),
        "only_candidate_views": cfg.only_candidate_views,
        "dataset": cfg.dataset,
        "splits": list(cfg.splits),
        "prompt": caption_prompt(kind, cfg),
        "max_new_tokens": cfg.max_new_tokens,
        "size": list(cfg.size),
        "device": cfg.device,
    }
    if kind == "blip":
        return settings
    if kind == "openai":  # where the server runs decides nothing here
        del settings["device"]
    return {**settings, "captioner": kind, "image_size": cfg.image_size}


def build_captioner(kind: str, model_path: Path | None, cfg: CaptionConfig, server=None):
    if kind == "openai":
        return ServerCaptioner(server, cfg.image_size)
    if kind == "vlm":
        return VisionCaptioner(model_path, cfg.device)
    return BlipCaptioner(model_path, cfg.device)


def selected_views(images: PanoramaImages, cfg: CaptionConfig, data_dir: Path | None) -> list[tuple[str, str, int]]:
    """(scan, viewpoint, view) of every view to caption, in order."""
    scans = list(cfg.scans) or images.scans()
    if cfg.splits:  # only the scans some episode of these splits is in
        if data_dir is None:
            raise NavcotError("--split needs the data folder (episodes)")
        keep = episode_scans(data_dir, cfg.dataset, cfg.splits)
        scans = [s for s in scans if s in keep]
    if cfg.only_candidate_views:
        if data_dir is None:
            raise NavcotError("--only-candidate-views needs the data folder (navigation graphs)")
        items = sorted(candidate_views(data_dir, scans))
    else:
        items = [(s, vp, v) for s in scans for vp in images.viewpoints(s) for v in range(36)]
    if not items:  # an empty or mistyped --images folder wrote an empty file and ended 0
        raise NavcotError(f"{images.root}: no views to caption ({_found(images, scans, cfg)})")
    return items


def caption_views(
    images_root: Path, model_path: Path | None, out_path: Path, cfg: CaptionConfig, data_dir: Path | None = None
) -> dict:
    """Caption every selected view into `out_path` (resumable). Returns counts."""
    images = PanoramaImages(images_root, cfg.layout, data_dir, cfg.size)
    items = selected_views(images, cfg, data_dir)
    kind = caption_kind(model_path, cfg)
    server = None
    if kind == "openai":
        from ..models.spec import build_backend

        server = build_backend(cfg.server)  # its settings (what it serves) connect; nothing is written yet
    writer = RecordWriter(
        out_path,
        Caption,
        key=lambda r: (r.scan, r.viewpoint, r.view),
        settings=caption_settings(cfg, images_root, model_path, kind, server),
        overwrite=cfg.overwrite,
    )
    todo = [k for k in items if k not in writer.done]
    stats = {"views": len(items), "resumed": len(items) - len(todo), "written": 0, "model_loaded": False}
    with writer:
        if todo:
            images.check(todo)  # a missing image: one line before any model loads (the writer removes a new file)
            captioner = build_captioner(kind, model_path, cfg, server)
            stats["model_loaded"] = True
            prompt = caption_prompt(kind, cfg)
            fit = None if kind == "blip" else cfg.image_size  # BLIP's processor resizes to its own size

            with progress(len(todo), "caption", cfg.quiet) as advance:
                for i in range(0, len(todo), cfg.batch_size):
                    batch = todo[i : i + cfg.batch_size]
                    shown = [fit_longer_side(images.load(*k), fit) for k in batch]
                    caps = captioner(shown, prompt, cfg.max_new_tokens, batch)
                    for (scan, vp, view), cap in zip(batch, caps):
                        writer.write(Caption(scan, vp, view, cap))
                        stats["written"] += 1
                    advance(len(batch))
    return stats
