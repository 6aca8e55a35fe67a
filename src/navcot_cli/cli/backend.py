"""The model options of `navcot rollout` and `navcot extract-landmarks`, made into one checked BackendSpec.

Both commands call `backend_spec` with what their options say; the spec checks them (one
`Error:` line) and resolves the model and device once, before anything loads. The option aliases
themselves are in `options` (`--base-url`, `--server`, `--api`, ...).
"""

from __future__ import annotations

from ..errors import NavcotError


def server_options(o) -> dict:
    """The server options both commands share (`--base-url`, `--served-model`, `--server`, `--api`,
    `--system-prompt`, `--concurrency`, `--server-timeout`, `--max-request-mb`), as BackendSpec fields."""
    return dict(
        base_url=o.base_url,
        served_model=o.served_model,
        flavour=o.server.value,
        api=o.api.value,
        system_prompt=o.system_prompt,
        concurrency=o.concurrency,
        server_timeout=o.server_timeout,
        max_request_mb=o.max_request_mb,
    )


def backend_spec(backend: str, **options):
    """The `models.spec.BackendSpec` for `--backend hf|openai` with these options (its field names); None
    for a backend that asks no model (extract-landmarks' offline), which then takes no model option."""
    from ..models.spec import KINDS, BackendSpec

    if backend in KINDS:
        return BackendSpec(backend, **options)
    if options.get("model"):
        raise NavcotError(f"--model needs --backend hf (the {backend} backend takes no model folder)")
    if options.get("base_url"):
        raise NavcotError("--base-url needs --backend openai")
    if options.get("served_model"):
        raise NavcotError("--served-model needs --backend openai (hf takes the model itself with --model)")
    if options.get("max_request_mb") is not None:
        raise NavcotError("--max-request-mb needs --backend openai")
    return None
