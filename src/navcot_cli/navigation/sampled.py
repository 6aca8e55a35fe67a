"""Generate, then select: K sampled chains of thought per decision, one action chosen by vote or by DV-VLN's
two verifiers (`selection`, `text.verify_prompts`).

API (used by `agent.step_batch` when --samples > 1 or --temperature > 0)::

    decide_sampled(backend, prompts, options, names, cfg, contexts, landmarks=None, verifier=None) -> list[Decision]

`names[i]` = (instr_id, step) names prompt i; sample k of it draws from its own generator seeded with
`row_seed(cfg.seed, instr_id, step, k)`, so a rerun, a resumed run or another batch size draws the same
chains. Each sample is resolved to a letter exactly as a greedy answer is (`decision.decide`: parsed,
constrained or scored), then --select picks one:
  vote    the letter most samples chose (self-consistency, DV-VLN's sampling-only baseline)
  verify  TFV for every distinct candidate letter (P(True) vs P(False) from the model's log-probabilities of
          the two answers "True." and "False.", tokenised as finetune tokenises a completion) and MEV (the
          instruction with one landmark masked, `--landmarks`; the model's greedy answer must name it),
          summed over the samples that chose the letter (`selection.verify`)
The verifier prompts go to `verifier` (rollout --verifier-model/--verifier-adapter: another model or adapter,
with its own tokenizer, trained with `build-sft --tasks tfv,mev`), else to the agent's own backend (one adapter
can learn cot, tfv and mev together, `build-sft --tasks cot,tfv,mev`). A decision's TFV prompts (one per
distinct letter) are scored in one `answer_logprobs` call and its MEV prompts generated in one `generate` call.
The decision keeps every sample and the selection.
"""

from __future__ import annotations

from collections.abc import Sequence

from ..models.decoding.sampling import Sampling, row_seed
from ..records import SampledChain, Selection, VerifierCheck
from ..text.verify_prompts import (
    choose_masked_entity,
    mask_entity,
    mev_prompt,
    mev_recovered,
    tfv_prompt,
    tfv_target,
)
from .decision import Decision, decide
from .selection import Check, Choice, verify, vote

MEV_NEW_TOKENS = 12  # a landmark is a few words


def decide_sampled(
    backend, prompts, options, names, cfg, contexts=None, landmarks=None, verifier=None
) -> list[Decision]:
    """One Decision per prompt, chosen among cfg.samples sampled chains (see the module docstring).

    contexts[i] = (instruction, history, observation_last) of prompt i, for the verifier prompts (the last: the
    CoT template's field order); landmarks: instr_id -> list;
    verifier: the backend TFV and MEV ask (None: `backend`)."""
    judge = backend if verifier is None else verifier
    k = cfg.samples
    wide = [p for p in prompts for _ in range(k)]
    wide_opts = [o for o in options for _ in range(k)]
    seeds = [row_seed(cfg.seed, *names[i], s) for i in range(len(prompts)) for s in range(k)]
    letters = [[o.letter for o in opts] for opts in wide_opts]
    sampling = Sampling(cfg.temperature, cfg.top_p, draws=k)
    gens = backend.generate(wide, cfg.max_new_tokens, letters=letters, sampling=sampling, seeds=seeds)
    each = decide(backend, wide, wide_opts, cfg.mode, cfg.max_new_tokens, gens=gens)
    out = []
    for i in range(len(prompts)):
        samples = each[i * k : (i + 1) * k]
        actions = [d.action for d in samples]
        if cfg.select == "verify":
            checks = verifier_checks(judge, options[i], actions, samples, contexts[i], names[i], landmarks)
            choice = verify(actions, checks)
        else:
            checks, choice = {}, vote(actions)
        out.append(_chosen(samples, choice, checks, cfg.select))
    return out


def _chosen(samples: Sequence[Decision], choice: Choice, checks: dict, method: str) -> Decision:
    """The decision taken: the first sample that chose the selected letter, carrying all samples and why
    (as the step record's `samples` and `selection`)."""
    first = next(d for d in samples if d.action == choice.action)
    verified = method == "verify"
    selection = Selection(
        method,
        choice.votes,
        choice.majority,
        choice.overruled,
        scores=choice.scores if verified else None,
        checks={a: VerifierCheck(c.tfv_p_true, c.tfv_ok, c.mev_answer, c.mev_ok) for a, c in sorted(checks.items())}
        if verified
        else None,
    )
    chains = tuple(SampledChain(d.raw_output, d.parsed, d.action, d.resolution) for d in samples)
    return Decision(first.raw_output, first.parsed, choice.action, first.resolution, chains, selection)


def _true_share(logp_true: float, logp_false: float) -> float:
    """P(True) / (P(True) + P(False)) from the two log-probabilities, without overflow for any gap. A server
    gives only its top tokens: an answer outside them is -inf, and with both outside they count as equal."""
    import math

    if logp_true == logp_false == float("-inf"):
        return 0.5
    gap = logp_false - logp_true
    if gap > 0:
        e = math.exp(-gap)
        return e / (1.0 + e)
    return 1.0 / (1.0 + math.exp(gap))


def verifier_checks(backend, options, actions, samples, context, name, landmarks) -> dict[str, Check]:
    """TFV (and MEV, when the episode has landmarks) for each distinct candidate letter."""
    instruction, history, observation_last = context
    distinct = list(dict.fromkeys(actions))
    by_letter = {o.letter: o for o in options}
    tfv = backend.answer_logprobs(
        [tfv_prompt(instruction, options, history, by_letter[a], observation_last) for a in distinct],
        [tfv_target(True), tfv_target(False)],
    )
    p_true = [_true_share(t, f) for t, f in tfv]
    entity = choose_masked_entity((landmarks or {}).get(name[0], []), [d.parsed.imagination for d in samples])
    masked = mask_entity(instruction, entity) if entity else None
    answers: list[str | None] = [None] * len(distinct)
    if masked is not None:
        gens = backend.generate(
            [mev_prompt(masked, options, history, by_letter[a], observation_last) for a in distinct],
            MEV_NEW_TOKENS,
            stop=["\n"],
        )
        answers = [g.text for g in gens]
    return {
        a: Check(p, ans, None if ans is None else mev_recovered(ans, entity))
        for a, p, ans in zip(distinct, p_true, answers)
    }
