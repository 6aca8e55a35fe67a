"""What a text-generation backend is asked to be, checked once, and the one place it is built.

    spec = BackendSpec("hf", model="runs/tiny/model", adapter="runs/ft")   # or BackendSpec("openai", base_url=...)
    lm = build_backend(spec)         # nothing loads yet: lm.settings is its resume fingerprint
    lm.generate([...], 64)           # the model loads (a server: is asked what it serves) on the first call

A `BackendSpec` is made by the CLI (`cli.backend.backend_spec`, for rollout and extract-landmarks) and by tests.
Making one checks every option, in one NavcotError line, and resolves what a backend would resolve: the
model and adapter folders (a hub id becomes its cached snapshot), the device and the dtype. A resolved spec
stays resolved: `replace(spec, device=...)` keeps the dtype it had.

`build_backend` gives a `LazyBackend`. Its `settings` (the resume fingerprint) are the backend class's
constructor arguments, defaults included, less those the class declares `NOT_DECIDING`; for a local model they
are known before it loads, so a refused resume loads nothing. A server's settings name what it serves:
reading them connects (one GET of /v1/models; nothing loads).
"""

from __future__ import annotations

import importlib
import inspect
from dataclasses import dataclass
from pathlib import Path

from ..errors import NavcotError
from .backends.flavours import flavour_named
from .backends.http_guards import has_userinfo, without_userinfo
from .base import BACKENDS, Backend, Generation

KINDS = ("hf", "openai")
APIS = ("completions", "chat")
DEADLINE_S = 300.0  # seconds of retries before a server counts as gone, unless --server-timeout says otherwise


@dataclass(frozen=True)
class BackendSpec:
    kind: str  # hf (a local transformers model) | openai (an OpenAI-compatible server)
    # hf
    model: str | Path | None = None  # a folder or a hub id; once made, the resolved folder
    adapter: str | Path | None = None  # a `navcot finetune` run, a peft adapter folder or a hub id
    dtype: str = "auto"
    device: str = "auto"
    threads: int | None = None
    batch_size: int | None = None  # rows per decoding call at most (None: what the memory budget allows)
    prefix_cache_mb: float = 1024
    lookahead: int = 8
    views: str | Path | None = None  # --observations images|both: the folder of views (a vision model only)
    image_size: int = 224  # with views: a view's longer side in pixels
    # openai
    base_url: str | None = None
    served_model: str | None = None  # None: the one model the server serves
    flavour: str = "auto"  # auto (read from /v1/models) or a models.flavours name
    api: str = "completions"  # completions (the prompt as text) | chat (the server's chat template)
    system_prompt: str | None = None  # chat only
    concurrency: int = 8
    server_timeout: float | None = None  # seconds of retries before giving up (None: DEADLINE_S; at start STARTUP_S)
    max_request_mb: float | None = None  # a request body's cap (None: server_images.MAX_REQUEST_MB)

    def __post_init__(self):
        if self.kind == "hf":
            self._check_local()
            self._resolve_local()
        elif self.kind == "openai":
            self._check_server()
        else:
            raise NavcotError(f"unknown backend {self.kind!r} (choose {' or '.join(KINDS)})")

    def _check_local(self) -> None:
        if not self.model:
            raise NavcotError("--backend hf needs --model (a local model folder or hub id)")
        if self.base_url:
            raise NavcotError("--base-url needs --backend openai")
        if self.served_model:
            raise NavcotError("--served-model needs --backend openai (hf takes the model itself with --model)")
        if self.max_request_mb is not None:
            raise NavcotError("--max-request-mb needs --backend openai (a local model is sent no request)")
        if self.lookahead < 0 or self.prefix_cache_mb < 0:
            raise NavcotError(
                f"--lookahead ({self.lookahead}) and --prefix-cache-mb ({self.prefix_cache_mb}) must be >= 0"
            )

    def _resolve_local(self) -> None:
        from .weights.hub import resolve_model
        from .weights.placement import pick_device, pick_dtype

        device = pick_device(self.device, check=False)  # checked when the model loads
        resolved = dict(
            model=resolve_model(self.model, "--model"),
            adapter=resolve_model(self.adapter, "--adapter") if self.adapter else None,
            device=device,
            dtype=pick_dtype(self.dtype, device),
        )
        for name, v in resolved.items():
            object.__setattr__(self, name, v)
        if self.views is not None and (self.model / "config.json").is_file() and not self.vision:
            raise NavcotError(
                f"--observations images needs a vision-language model: {self.model} is text-only "
                "(its config.json has no vision_config)"
            )

    @property
    def vision(self) -> bool:
        """A local vision-language model (built as `hf_vision.VisionBackend`)."""
        from .weights.vision_inputs import is_vision_model

        return self.kind == "hf" and is_vision_model(self.model)

    def _check_server(self) -> None:
        if not self.base_url:
            raise NavcotError("--backend openai needs --base-url URL (an OpenAI-compatible server)")
        if self.model or self.adapter:
            raise NavcotError(
                f"{'--model' if self.model else '--adapter'} needs --backend hf (a server knows its model "
                "by --served-model)"
            )
        if self.flavour != "auto":
            flavour_named(self.flavour)
        if self.api not in APIS:
            raise NavcotError(f"--api {self.api!r}: choose from {', '.join(APIS)}")
        if self.system_prompt and self.api != "chat":
            raise NavcotError("--system-prompt needs --api chat")
        if self.views is not None and self.api != "chat":  # /v1/completions takes a prompt of text only
            raise NavcotError(
                "--observations images|both needs --api chat with --backend openai (a server takes images as chat "
                "image_url parts; /v1/completions carries text only)"
            )
        if self.max_request_mb is not None and not self.max_request_mb > 0:
            raise NavcotError(f"--max-request-mb must be > 0, got {self.max_request_mb}")
        if self.concurrency < 1:
            raise NavcotError(f"--concurrency must be >= 1, got {self.concurrency}")
        if self.server_timeout is not None and self.server_timeout <= 0:
            raise NavcotError(f"--server-timeout must be > 0 seconds, got {self.server_timeout}")
        if not self.base_url.startswith(("http://", "https://")):
            raise NavcotError(f"--base-url {without_userinfo(self.base_url)!r}: expected http://HOST:PORT/v1")
        if has_userinfo(self.base_url):  # it would be printed in every message that names the server
            raise NavcotError(
                f"--base-url {without_userinfo(self.base_url)!r} holds credentials (user:password@): give the "
                "key in $OPENAI_API_KEY, never in the address"
            )

    @property
    def deadline(self) -> float:
        """Seconds a server request is retried for (a restart takes less than the default)."""
        return DEADLINE_S if self.server_timeout is None else self.server_timeout

    @property
    def startup(self) -> float:
        """Seconds a server that has never answered is waited for (a closed port fails fast by default)."""
        from .backends import openai_compat

        return openai_compat.STARTUP_S if self.server_timeout is None else self.server_timeout


def backend_arguments(spec: BackendSpec) -> dict:
    """The registry constructor's arguments for `spec` (`get_backend(registry_name(spec), **them)`)."""
    if spec.kind == "hf":  # a local model: text (hf_local) or vision-language (hf_vision)
        local = dict(
            model_path=spec.model,
            adapter=spec.adapter,
            dtype=spec.dtype,
            device=spec.device,
            threads=spec.threads,
            batch_size=spec.batch_size,
        )
        if spec.vision:
            return {**local, "views": spec.views, "image_size": spec.image_size}
        return {**local, "prefix_cache_mb": spec.prefix_cache_mb, "lookahead": spec.lookahead}
    server = dict(
        base_url=spec.base_url,
        model=spec.served_model,
        api=spec.api,
        server=spec.flavour,
        system_prompt=spec.system_prompt,
        concurrency=spec.concurrency,
        deadline=spec.deadline,
        startup=spec.startup,
    )
    if spec.views is not None:  # images as chat parts (server_images)
        server.update(views=str(spec.views), image_size=spec.image_size)
    if spec.max_request_mb is not None:
        server["max_request_mb"] = spec.max_request_mb
    return server


def registry_name(spec: BackendSpec) -> str:
    """The `models.BACKENDS` name that serves `spec`: hf-vision for a local vision-language model."""
    return "hf-vision" if spec.vision else spec.kind


def build_backend(spec: BackendSpec) -> LazyBackend:
    """The backend `spec` asks for; it loads (or connects) when first used."""
    return LazyBackend(spec)


class LazyBackend:
    """A spec's backend, built through the registry (`models.get_backend`) on its first call; `loaded` says
    whether it was. Until then `name` is "<kind>(not loaded)"; afterwards attributes the backend has (counters
    such as `truncated`, `suggested_batch`) are its own."""

    def __init__(self, spec: BackendSpec):
        from ..files.fingerprint import backend_settings

        self.spec, self._inner = spec, None
        self._args = backend_arguments(spec)
        self.name = f"{spec.kind}(not loaded)"
        self._settings = None
        if spec.kind == "hf":  # from the arguments: known without loading anything
            cls = _backend_class(registry_name(spec))
            self._settings = backend_settings(spec.kind, _with_defaults(cls, self._args), cls.NOT_DECIDING)

    @property
    def settings(self) -> dict:
        """The resume fingerprint; a server's is what it says it serves, so reading it connects."""
        if self._settings is None:
            self._settings = self._build().settings
        return self._settings

    @property
    def loaded(self) -> bool:
        return self._inner is not None

    def _build(self) -> Backend:
        if self._inner is None:
            from . import get_backend  # looked up now: a test may stand a fake backend in for the registry's

            self._inner = get_backend(registry_name(self.spec), **self._args)
            self.name = self._inner.name
        return self._inner

    def load(self) -> Backend:
        return self._build()

    def generate(self, prompts, max_new_tokens, stop=None, letters=None, **sampled) -> list[Generation]:
        return self.load().generate(prompts, max_new_tokens, stop, letters, **sampled)

    def answer_logprobs(self, prefixes, answers) -> list[list[float]]:
        return self.load().answer_logprobs(prefixes, answers)

    def pick_letter(self, prefixes, letters) -> list[str | None]:
        return self.load().pick_letter(prefixes, letters)

    def __getattr__(self, attr):
        inner = self.__dict__.get("_inner")
        if inner is None or attr.startswith("_"):
            raise AttributeError(attr)
        return getattr(inner, attr)


def _backend_class(kind: str):
    module, cls = BACKENDS[kind].split(":")
    return getattr(importlib.import_module(module), cls)


def _with_defaults(cls, args: dict) -> dict:
    """`args` as the constructor sees them: every parameter, in its order, defaults filled in."""
    bound = inspect.signature(cls.__init__).bind(None, **args)
    bound.apply_defaults()
    out = dict(bound.arguments)
    out.pop(next(iter(out)))  # self
    return out
