"""The OpenAI-compatible servers navcot knows, one entry each: everything a request or an answer does
differently on that server. Adding a server is adding an entry here (and its request-body test,
tests/models/test_servers_bodies.py); `--server` offers the entries' names, plus `auto`.

Each entry says:
- `greedy`: every sampling knob the server documents, set to greedy (llama.cpp applies `repeat_penalty`
  1.1 unless told otherwise, which changed 130 of 136 actions of a finetuned model in a measured run);
- `owners`: the `/v1/models` `owned_by` values that name it (`--server auto`);
- `letter`: the request fields that make the server's next output one of the offered letters (optionally
  after a space), and `letter_apis` the routes that take them;
- `max_stop`: how many stop strings a request may carry (None: any number);
- `continue_fields`: what makes the server continue a final assistant message instead of starting a new turn;
- `stop_reasons`: the `finish_reason` of an answer that ended at a stop string (or eos), not at the budget;
- sampling (`rollout --samples`, `models.server_sampling`): `samples_in_one_request` (the server honours `n`;
  else one request per sample, each with its own seed), `top_p_open` (`top_p` must be below 1 when sent);
- `top_logprobs`: the routes whose answers carry the first token's most likely tokens (TFV reads P(True) from
  them) and how many the server gives at most (None: as many as asked); `n_probs`: llama.cpp's own name too.
Standard library only: the CLI builds its `--server` choices from here without importing a backend.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from ...errors import NavcotError

LetterFields = Callable[[Sequence[str], Mapping[str, list[int]] | None], dict]  # (letters, token ids) -> fields


@dataclass(frozen=True)
class Flavour:
    name: str
    greedy: Mapping[str, object]
    owners: tuple[str, ...]
    letter: LetterFields
    letter_apis: tuple[str, ...] = ("completions", "chat")
    letter_needs_token_ids: bool = False  # the fields name token ids (OpenAI's logit_bias): tiktoken must know them
    owner_is_model_id: bool = False  # `owned_by` is the served model's own id, not a server name
    max_stop: int | None = None
    continue_fields: Mapping[str, object] = field(default_factory=dict)
    stop_reasons: frozenset[str] = frozenset({"stop"})
    keeps_created: bool = False  # `/v1/models` `created` is the model's release, not the time of the request
    samples_in_one_request: bool = True  # `n` samples per request (llama.cpp refuses n != 1, TGI ignores it)
    top_p_open: bool = False  # top_p must be < 1 when given (TGI): the whole distribution is sent as no top_p
    top_logprobs: Mapping[str, int | None] = field(default_factory=lambda: {"completions": None, "chat": None})
    n_probs: bool = False  # llama.cpp's server counts the top tokens in `n_probs` (llama-cpp-python: `logprobs`)

    def constrains(self, api: str, token_ids: Mapping[str, list[int]] | None) -> bool:
        """Whether this server can constrain the letter on `api` (with these token ids, where it needs them)."""
        return api in self.letter_apis and (not self.letter_needs_token_ids or bool(token_ids))

    def sampled(self, temperature: float, top_p: float, seed: int) -> dict:
        """The fields that turn `greedy` into temperature / top-p sampling seeded by `seed` (the other knobs
        stay off, as in the local sampler)."""
        fields: dict = {"temperature": temperature, "seed": seed}
        if top_p < 1 or not self.top_p_open:
            fields["top_p"] = top_p
        return fields

    def logprob_fields(self, api: str, n: int) -> dict | None:
        """The fields that make an answer carry its first token's `n` most likely tokens; None: `api` cannot."""
        if api not in self.top_logprobs:
            return None
        cap = self.top_logprobs[api]
        n = n if cap is None else min(n, cap)
        fields: dict = {"logprobs": n} if api == "completions" else {"logprobs": True, "top_logprobs": n}
        if self.n_probs:
            fields["n_probs"] = n
        return fields


def _regex(letters: Sequence[str]) -> str:
    return " ?(" + "|".join(letters) + ")"


VLLM = Flavour(
    "vllm",
    # vllm.SamplingParams (https://docs.vllm.ai/en/v0.8.3/api/inference_params.html); top_k -1: all tokens
    greedy={
        "temperature": 0,
        "top_p": 1,
        "top_k": -1,
        "min_p": 0,
        "repetition_penalty": 1.0,
        "presence_penalty": 0,
        "frequency_penalty": 0,
        "seed": 0,
    },
    owners=("vllm",),
    # >= 0.12 (`guided_choice` before): https://docs.vllm.ai/en/latest/features/structured_outputs/
    letter=lambda letters, ids: {"structured_outputs": {"choice": [f" {L}" for L in letters] + list(letters)}},
    continue_fields={"continue_final_message": True, "add_generation_prompt": False},
    top_logprobs={"completions": 20, "chat": 20},  # more is refused unless the server raised --max-logprobs (20)
)
SGLANG = Flavour(
    "sglang",
    # https://docs.sglang.io/basic_usage/sampling_params.html
    greedy={
        "temperature": 0,
        "top_p": 1,
        "top_k": -1,
        "min_p": 0,
        "repetition_penalty": 1.0,
        "presence_penalty": 0,
        "frequency_penalty": 0,
    },
    owners=("sglang",),
    letter=lambda letters, ids: {"regex": _regex(letters)},
    continue_fields={"continue_final_message": True, "add_generation_prompt": False},
)
LLAMACPP = Flavour(
    "llamacpp",
    # llama-cpp-python's server (CreateCompletionRequest); min_p 0.05 and repeat_penalty 1.1 unless told
    greedy={
        "temperature": 0,
        "top_p": 1,
        "top_k": 0,
        "min_p": 0,
        "typical_p": 1,
        "repeat_penalty": 1.0,
        "presence_penalty": 0,
        "frequency_penalty": 0,
        "mirostat_mode": 0,
        "seed": 0,
    },
    owners=("llamacpp", "me"),  # llama-cpp-python says "me"
    letter=lambda letters, ids: {"grammar": 'root ::= " "? (' + " | ".join(f'"{L}"' for L in letters) + ")"},  # GBNF
    # llama.cpp's server answers n != 1 with "Only one completion choice is allowed"; llama-cpp-python ignores n
    samples_in_one_request=False,
    n_probs=True,
)
OPENAI = Flavour(
    "openai",
    greedy={"temperature": 0, "top_p": 1, "presence_penalty": 0, "frequency_penalty": 0, "seed": 0},
    owners=("openai", "system", "openai-internal"),
    # token id -> bias (https://platform.openai.com/docs/api-reference/completions/create)
    letter=lambda letters, ids: {"logit_bias": {str(t): 100 for L in letters for t in ids.get(L, [])}} if ids else {},
    letter_needs_token_ids=True,
    max_stop=4,  # OpenAI takes at most four
    keeps_created=True,
    top_logprobs={"completions": 5, "chat": 20},  # the API's maxima
)
# Hugging Face text-generation-inference >= 2.3 (the first with /v1/models), from its router source
# (router/src/lib.rs, server.rs, validation.rs at db931fc):
# - `temperature: 0` is its greedy switch on both routes (`Some(0.0) => (false, None)`: do_sample off). Nothing
#   else is sent as "off": `top_p` must be in (0, 1) and `top_k` > 0 when given, and the chat route turns
#   `presence_penalty` x into `repetition_penalty` x + 2.
# - the letter: `"response_format": {"type": "regex", "value": ...}` on /v1/chat/completions (>= 2.1, TGI #2046;
#   the native /generate takes the same object as `parameters.grammar`,
#   https://huggingface.co/docs/text-generation-inference/basic_tutorials/using_guidance). Its
#   /v1/completions has no grammar field: there the letter is rated by the caller, not constrained.
# - `/v1/models` says `owned_by: <the model id>`; `--max-stop-sequences` defaults to 4; a stop string ends an
#   answer with `finish_reason: "stop_sequence"`; a final assistant message is continued as it is (>= 3.0, TGI
#   #2733: no field asks for it).
# - sampling: `seed` on both routes; `n` is documented UNUSED (one choice comes back), so one request per sample;
#   chat's `logprobs` + `top_logprobs` (at most --max-top-n-tokens, 5 by default); no logprobs on /v1/completions.
TGI = Flavour(
    "tgi",
    greedy={"temperature": 0, "repetition_penalty": 1.0, "frequency_penalty": 0},
    owners=(),
    owner_is_model_id=True,
    letter=lambda letters, ids: {"response_format": {"type": "regex", "value": _regex(letters)}},
    letter_apis=("chat",),
    max_stop=4,
    stop_reasons=frozenset({"stop", "stop_sequence"}),
    samples_in_one_request=False,
    top_p_open=True,
    top_logprobs={"chat": 5},
)

FLAVOURS: dict[str, Flavour] = {f.name: f for f in (VLLM, SGLANG, LLAMACPP, OPENAI, TGI)}


def flavour_named(name: str) -> Flavour:
    """The entry called `name` (what --server gives)."""
    if name not in FLAVOURS:
        raise NavcotError(f"--server {name!r}: choose from auto, {', '.join(FLAVOURS)}")
    return FLAVOURS[name]


def flavour_of(owner: str, model_id: str) -> Flavour | None:
    """The server a `/v1/models` entry's `owned_by` names (`--server auto`), or None."""
    for f in FLAVOURS.values():
        if owner.lower() in f.owners:
            return f
    return next((f for f in FLAVOURS.values() if f.owner_is_model_id and owner and owner == model_id), None)
