"""`finetune --eval` on a vision-language model: the numbers of a text run's eval (`sft_eval`: loss, action and
imagination accuracy, each answer against its target), on a seeded sample of the held-out records.

The loss is teacher forced on the batches training makes (`vision_sft.collate_vision`: the prompt with its
views through the processor, the completion's tokens after it); the answers are the greedy ones the vision
backend writes at rollout for the same prompt text and views (`hf_vision.prompt_inputs`, then transformers'
`generate` as `hf_generate.generate_from_inputs` runs it), unconstrained, so a wrong format shows.
"""

from __future__ import annotations

ROWS = 8  # records per forward and per generate call


def evaluate_vision(model, processor, vision, records: list, limit: int | None, gen_tokens: int, seed: int = 0) -> dict:
    """The eval metrics of `model` on `records` (`vision`: the run's `VisionInputs`)."""
    import torch

    from ..models.base import IGNORE
    from ..models.decoding.hf_generate import generate_from_inputs
    from ..models.weights.vision_inputs import collate_vision, image_text, prompt_inputs
    from .sft_eval import eval_sample, score_answers

    exs = eval_sample(records, limit, seed)
    tok, shown = processor.tokenizer, image_text(processor, vision.model_type)
    side, tok.padding_side = tok.padding_side, "left"  # generate appends on the right
    total, count, answers = 0.0, 0, []
    try:
        with torch.no_grad():
            for j in range(0, len(exs), ROWS):
                chunk = exs[j : j + ROWS]
                batch = collate_vision(processor, vision.model_type, chunk, vision.views, vision.image_size)
                n = int((batch["labels"][:, 1:] != IGNORE).sum())  # the tokens the mean loss is over
                total += float(model(**{k: v.to(model.device) for k, v in batch.items()}).loss) * n
                count += n
                inputs = prompt_inputs(processor, shown, vision.views, vision.image_size, [e.prompt for e in chunk])
                res = generate_from_inputs(model, inputs, gen_tokens, None, tok.eos_token_id, tok.pad_token_id)
                for ids in res.tokens:
                    ids = ids[: ids.index(tok.eos_token_id)] if tok.eos_token_id in ids else ids
                    answers.append(tok.decode(ids, skip_special_tokens=True))
    finally:
        tok.padding_side = side
    return score_answers(exs, answers, total / max(1, count))
