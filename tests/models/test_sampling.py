"""Sampled decoding in the hf backend: seeded per prompt (batching, draft lookahead and the prefix cache do not
change what a prompt draws), the letter still constrained, and the verifier's answer log-probabilities equal to
a plain forward's."""

from __future__ import annotations

import math

import pytest

torch = pytest.importorskip("torch")

from navcot_cli.errors import NavcotError  # noqa: E402
from navcot_cli.models.backends.hf_local import TransformersBackend  # noqa: E402
from navcot_cli.models.decoding.sampling import (  # noqa: E402
    NUCLEUS_FIRST_LOOK,
    Sampling,
    draw,
    nucleus_probs,
    row_seed,
    sample_token,
)

PROMPTS = [
    "Input: Instruction: walk to the kitchen and stop. Observation: [A. stop, B. turn left to <a kitchen>]. Output:",
    "Input: Instruction: go up the stairs. Observation: [A. stop, B. go up to <stairs>, C. go back to <a door>]. "
    "Output:",
]
HOT = Sampling(temperature=1.5, top_p=1.0)


@pytest.fixture(scope="module")
def tiny_model(tmp_path_factory):
    from navcot_cli.models.weights.tiny import make_tiny_llama

    texts = PROMPTS * 10 + ["Imagination: kitchen. Filtered observation: B matches the imagination. Action: B."] * 20
    return make_tiny_llama(tmp_path_factory.mktemp("models") / "tiny", texts, seed=0)


def _texts(gens):
    return [g.text for g in gens]


def test_sample_token_honours_allowed_and_top_p():
    g = torch.Generator().manual_seed(0)
    logits = torch.tensor([0.0, 3.0, 1.0, 2.9])
    assert {sample_token(logits, HOT, g, allowed=[0, 2]) for _ in range(50)} <= {0, 2}
    # a nucleus this small keeps only the most likely token: sampling is greedy
    assert {sample_token(logits, Sampling(1.0, 1e-6), g) for _ in range(20)} == {1}
    with pytest.raises(NavcotError):
        Sampling(temperature=0)
    with pytest.raises(NavcotError):
        Sampling(top_p=1.5)
    assert row_seed(0, "1_0", 2, 3) == row_seed(0, "1_0", 2, 3) != row_seed(1, "1_0", 2, 3)


def _nucleus_one_row(logits, sampling):
    """The nucleus as the textbook writes it, one row, one full sort (what nucleus_probs must equal)."""
    probs = torch.softmax(logits.float() / sampling.temperature, dim=-1)
    if sampling.top_p >= 1:
        return probs
    p, idx = probs.sort(descending=True)
    p[p.cumsum(0) - p >= sampling.top_p] = 0.0
    return torch.zeros_like(probs).scatter_(0, idx, p)


# flat and mixed logits: nuclei past the first look (the whole-sort path); peaked: within it
@pytest.mark.parametrize("scale, past_first_look", [(0.05, True), (1.0, True), (6.0, False)])
def test_batched_nucleus_and_draw_equal_one_row_sort_and_multinomial(scale, past_first_look):
    g = torch.Generator().manual_seed(3)
    logits = torch.randn(6, 3, 874, generator=g) * scale
    for sampling in (Sampling(0.8, 0.95), Sampling(1.5, 0.5), Sampling(0.3, 1.0)):
        batched = nucleus_probs(logits, sampling)
        for b in range(6):
            for j in range(3):
                want = _nucleus_one_row(logits[b, j], sampling)
                assert torch.equal(batched[b, j], want)
                seed = row_seed(0, b, j)
                drawn = draw(batched[b, j], torch.Generator().manual_seed(seed))
                assert drawn == int(torch.multinomial(want, 1, generator=torch.Generator().manual_seed(seed)))
    kept = (nucleus_probs(logits, Sampling(1.0, 0.99)) > 0).sum(-1)
    assert bool((kept > NUCLEUS_FIRST_LOOK).any()) == past_first_look


def test_same_seed_same_text_whatever_the_batch_lookahead_or_cache(tiny_model):
    seeds = [row_seed(7, i) for i in range(4)]
    wide = [PROMPTS[0], PROMPTS[0], PROMPTS[1], PROMPTS[1]]  # two samples of each prompt
    be = TransformersBackend(tiny_model, threads=1)
    a = _texts(be.generate(wide, 24, sampling=HOT, seeds=seeds))
    assert a == _texts(be.generate(wide, 24, sampling=HOT, seeds=seeds))  # rerun (the cache is warm now)
    alone = TransformersBackend(tiny_model, threads=1, batch_size=1, lookahead=0, prefix_cache_mb=0)
    assert a == _texts(alone.generate(wide, 24, sampling=HOT, seeds=seeds))
    assert a[2:] == _texts(be.generate(wide[2:], 24, sampling=HOT, seeds=seeds[2:]))  # without the other rows
    assert a[0] != a[1] or a[2] != a[3]  # two seeds of one prompt draw different chains
    other = _texts(be.generate(wide, 24, sampling=HOT, seeds=[row_seed(8, i) for i in range(4)]))
    assert other != a


def test_a_tiny_nucleus_is_greedy_and_the_letter_stays_constrained(tiny_model):
    be = TransformersBackend(tiny_model, threads=1)
    greedy = _texts(be.generate(PROMPTS, 16))
    assert greedy == _texts(be.generate(PROMPTS, 16, sampling=Sampling(1.0, 1e-6), seeds=[1, 2]))
    prompts = [p + " Imagination: kitchen. Filtered observation: B matches the imagination. Action:" for p in PROMPTS]
    letters = [["A", "B"], ["A", "C"]]
    for s in range(5):
        gens = be.generate(prompts, 2, letters=letters, sampling=HOT, seeds=[s, s + 100])
        for g, ls in zip(gens, letters):
            assert g.text.strip()[:1] in ls, g.text


def test_answer_logprobs_score_the_tokens_finetune_trains_on(tiny_model):
    """TFV is asked at exactly the tokens finetune's encode() makes of (prompt, "True."), and the score equals
    a plain forward's log-probabilities of the answer tokens."""
    from navcot_cli.training.sft_data import encode

    be = TransformersBackend(tiny_model, threads=1)
    answers = ["True.", "False."]
    got = be.answer_logprobs(PROMPTS, answers)
    tok, model = be.tok, be.model
    for p, row in zip(PROMPTS, got):
        for ans, lp in zip(answers, row):
            ids, labels, _ = encode(tok, p, ans, 4096)
            ids, labels = ids[:-1], labels[:-1]  # without the eos
            with torch.inference_mode():
                logp = torch.log_softmax(model(input_ids=torch.tensor([ids])).logits[0].float(), -1)
            want = sum(float(logp[t - 1, ids[t]]) for t in range(len(ids)) if labels[t] != -100)
            assert math.isclose(lp, want, rel_tol=1e-4, abs_tol=1e-4)
        assert row[0] != row[1]


def test_a_model_the_loop_does_not_run_samples_through_generate_the_loops_way(tiny_model, tmp_path):
    """Issue 36: the synthetic demo's mini-conv backbone (LFM2 convolution layers) decodes with transformers'
    generate, and sampling was refused there, so generate-then-verify never ran on the one backbone shown to
    learn. It samples now, each row from its own generator: the same texts whatever the batch, and for a model
    both paths run, generate's draws are the loop's."""
    from navcot_cli.models.weights.tiny import make_tiny_llama

    texts = PROMPTS * 10 + ["Imagination: kitchen. Filtered observation: B matches the imagination. Action: B."] * 20
    conv = make_tiny_llama(tmp_path / "conv", texts, seed=0, num_layers=3, conv_layers=2, conv_kernel=4)
    seeds = [row_seed(7, i) for i in range(4)]
    wide = [PROMPTS[0], PROMPTS[0], PROMPTS[1], PROMPTS[1]]
    be = TransformersBackend(conv, threads=1)
    assert be.decoding(64, 24) != "loop"  # the conv layers: transformers' generate
    a = _texts(be.generate(wide, 24, sampling=HOT, seeds=seeds))
    assert a == _texts(TransformersBackend(conv, threads=1, batch_size=1).generate(wide, 24, sampling=HOT, seeds=seeds))
    assert a[0] != a[1] or a[2] != a[3]
    # on an all-attention model, generate's sampled rows equal the loop's (the same per-row draws)
    loop = TransformersBackend(tiny_model, threads=1)
    assert loop.decoding(64, 24) == "loop"
    by_loop = _texts(loop.generate(wide, 24, sampling=HOT, seeds=seeds))
    loop.decoding = lambda *a: "generate (forced by the test)"
    assert _texts(loop.generate(wide, 24, sampling=HOT, seeds=seeds)) == by_loop
