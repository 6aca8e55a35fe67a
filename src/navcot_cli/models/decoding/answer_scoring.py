"""The log-probability a local causal LM gives each of a few fixed answers after a prompt (the TFV verifier's
"True." vs "False.").

API (used by the hf backend's `answer_logprobs`)::

    answer_logprobs(model, tok, prefixes, answers, max_len) -> list[list[float]]   [prefix][answer]
    per_prefix(scores, prefixes, answers) -> list[list[float]]   flat scores split per prefix, checked finite

Each (prefix, answer) is tokenised as finetune tokenises a (prompt, completion) pair (`training.sft_data.encode`:
`<s>` + the prompt's tokens + the completion's tokens, each tokenised alone), so the verifier is asked at exactly
the tokens it was trained on; the score is the sum of the answer tokens' log-probabilities, teacher-forced in one
forward. A prefix longer than the model's window loses its start, as a rollout prompt does.
"""

from __future__ import annotations

from collections.abc import Sequence

from ...errors import NavcotError

# rows per forward: the verifier's prompts are a few per decision, so this only bounds memory
ROWS_PER_FORWARD = 16


def _rows(tok, prefixes: Sequence[str], answers: Sequence[str], max_len: int) -> list[tuple[list[int], int]]:
    """Token ids of every (prefix, answer) and where the answer starts."""
    bos = [tok.bos_token_id] if tok.bos_token_id is not None else []
    ans = [tok(a, add_special_tokens=False)["input_ids"] for a in answers]
    rows = []
    for p in prefixes:
        own = tok(p, add_special_tokens=False)["input_ids"]
        for a in ans:
            keep = max(1, max_len - len(bos) - len(a))
            ids = bos + own[-keep:] + a
            rows.append((ids, len(ids) - len(a)))
    return rows


def answer_logprobs(model, tok, prefixes: Sequence[str], answers: Sequence[str], max_len: int) -> list[list[float]]:
    """Sum of the answer tokens' log-probabilities for every (prefix, answer) pair."""
    import torch

    rows = _rows(tok, prefixes, answers, max_len)
    pad = tok.pad_token_id if tok.pad_token_id is not None else 0
    scores: list[float] = []
    with torch.inference_mode():
        for s in range(0, len(rows), ROWS_PER_FORWARD):
            chunk = rows[s : s + ROWS_PER_FORWARD]
            width = max(len(ids) for ids, _ in chunk)
            ids = torch.full((len(chunk), width), pad, dtype=torch.long)
            mask = torch.zeros((len(chunk), width), dtype=torch.long)
            for r, (x, _) in enumerate(chunk):  # right-padded: positions count from 0 in every row
                ids[r, : len(x)] = torch.tensor(x)
                mask[r, : len(x)] = 1
            logits = model(input_ids=ids.to(model.device), attention_mask=mask.to(model.device)).logits
            for r, (x, a) in enumerate(chunk):
                # only the answer's positions go to float32: a full-vocabulary softmax of the prompt is not needed
                logp = torch.log_softmax(logits[r, a - 1 : len(x) - 1].float(), -1)
                tgt = torch.tensor(x[a:], device=logp.device)
                scores.append(float(logp.gather(1, tgt[:, None]).sum()))
    return per_prefix(scores, len(prefixes), len(answers))


def per_prefix(scores: list[float], prefixes: int, answers: int) -> list[list[float]]:
    """The flat (prefix, answer) scores as [prefix][answer], refused in one line when one is not finite."""
    if not all(v == v and abs(v) != float("inf") for v in scores):
        raise NavcotError("TFV: the model's log-probabilities are not finite (NaN or inf): try --dtype float32")
    return [scores[i * answers : (i + 1) * answers] for i in range(prefixes)]
