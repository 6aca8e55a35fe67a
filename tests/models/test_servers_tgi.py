"""Hugging Face text-generation-inference (TGI), the flavour registry's newest entry, against its documented
fields (its router source: router/src/lib.rs, server.rs, validation.rs; the guidance docs,
https://huggingface.co/docs/text-generation-inference/basic_tutorials/using_guidance):
- greedy is `temperature: 0` (do_sample off); `top_p` must be in (0, 1) and `top_k` > 0 when given, and the
  chat route turns `presence_penalty` x into `repetition_penalty` x + 2, so none of them is sent;
- the letter: `"response_format": {"type": "regex", "value": ...}` on /v1/chat/completions; /v1/completions
  takes no grammar, so there the letter is not constrained;
- `/v1/models` says `owned_by: <the model id>` (`created: 0`); at most `--max-stop-sequences` (4) stop strings;
- an answer that ends at a stop string says `finish_reason: "stop_sequence"`;
- a final assistant message is continued as it is (no `continue_final_message` field).
"""

from __future__ import annotations

import re

from navcot_cli.models.backends.flavours import FLAVOURS, flavour_of
from navcot_cli.models.backends.openai_compat import OpenAIBackend

MODEL = "meta-llama/Llama-3.1-8B-Instruct"
REJECTED_OR_REMAPPED = ("top_p", "top_k", "typical_p", "presence_penalty", "min_p")


def tgi(stand_in, **kw):
    return stand_in(owner=MODEL, models=(MODEL,), stop_reason="stop_sequence", **kw)


def test_auto_reads_tgi_from_owned_by_being_the_model_id(stand_in):
    srv = tgi(stand_in)
    be = OpenAIBackend(srv.url, api="chat")  # --server auto
    assert be.server == "tgi" and be.detected and be.model == MODEL
    assert flavour_of(MODEL, MODEL) is FLAVOURS["tgi"] and flavour_of("acme", MODEL) is None
    assert flavour_of("vllm", "vllm") is FLAVOURS["vllm"]  # a server's own name first


def test_chat_step_is_cot_then_a_regex_constrained_letter(stand_in):
    srv = tgi(stand_in)
    be = OpenAIBackend(srv.url, api="chat", system_prompt="You navigate.")
    assert be.constrains
    gens = be.generate(["Instruction: go.\nAnswer:"], 48, letters=[["A", "B", "C"]])
    assert gens[0].text == "Imagination: a door. Filtered observation: B fits. Action: B" and gens[0].constrained
    (r1, cot), (r2, letter) = srv.bodies  # "stop_sequence" read as the CoT's end: the letter was asked
    assert r1 == r2 == "/v1/chat/completions"
    assert cot["stop"] == ["Action:"] and cot["max_tokens"] == 48 and "response_format" not in cot
    assert letter["response_format"] == {"type": "regex", "value": " ?(A|B|C)"} and letter["max_tokens"] == 2
    regex = letter["response_format"]["value"]
    assert re.fullmatch(regex, " C") and re.fullmatch(regex, "A") and not re.fullmatch(regex, " D")
    assert letter["messages"][-1] == {
        "role": "assistant",
        "content": "Imagination: a door. Filtered observation: B fits. Action:",
    }
    assert "continue_final_message" not in letter and "add_generation_prompt" not in letter
    for body in (cot, letter):
        assert body["temperature"] == 0 and body["model"] == MODEL
        assert {k: body[k] for k in FLAVOURS["tgi"].greedy} == FLAVOURS["tgi"].greedy
        assert not any(k in body for k in REJECTED_OR_REMAPPED), body


def test_pick_letter_is_one_constrained_chat_request(stand_in):
    srv = tgi(stand_in)
    be = OpenAIBackend(srv.url, api="chat", server="tgi")
    assert be.pick_letter(["x Action:"], [["A", "B"]]) == ["B"]
    ((route, body),) = srv.bodies
    assert route == "/v1/chat/completions" and body["response_format"]["value"] == " ?(A|B)"


def test_completions_take_no_grammar_so_the_letter_is_not_constrained(stand_in):
    srv = tgi(stand_in)
    be = OpenAIBackend(srv.url)  # --api completions
    assert be.server == "tgi" and not be.constrains
    be.generate(["p"], 16, letters=[["A", "B"]])
    ((route, body),) = srv.bodies
    assert route == "/v1/completions" and body["prompt"] == "p"
    assert "response_format" not in body and "grammar" not in body and body["temperature"] == 0


def test_at_most_four_stop_strings(stand_in):
    srv = tgi(stand_in, cot="echo")
    OpenAIBackend(srv.url, api="chat").generate(["p"], 8, stop=["\n\n", "###", "Q:", "Instruction:", "Options:"])
    ((_, body),) = srv.bodies
    assert body["stop"] == ["\n\n", "###", "Q:", "Instruction:"]


def test_the_fingerprint_keeps_what_tgi_says_it_serves(stand_in):
    srv = tgi(stand_in)
    s = OpenAIBackend(srv.url, api="chat").settings
    assert s["server"] == "tgi" and s["served"] == {"id": MODEL, "object": "model", "owned_by": MODEL}
