"""The decoding loop of `prefix_cache.generate_greedy`: a prefilled batch decoded together, greedily.

Why: decoding one token per forward leaves the device mostly idle on a small batch, and a finished
row would otherwise go on costing a row of every forward. So each step reads, for every row, its
last token and up to `lookahead` draft tokens (`ngram_drafts`: the CoT repeats earlier wording) in
one forward, and keeps the drafts the model itself picks: the output is plain greedy decoding's,
same tokens and same tie-breaking, in fewer forwards. A row stops at eos, at its token budget, or
when `control` says it is finished, and finished rows leave the batch.

With `sampling`, each token is drawn instead, from the prompt's own seeded generator: the nucleus of every row
and draft position a step read is made in one batched call (`sampling.nucleus_probs`), each row draws from its
own (`sampling.sampled_pick`: `draw`, or `sample_token` where the letter is constrained). A draft is kept when the drawn
token equals it, so drafts save forwards without changing what is drawn: each prompt still draws once per
token it writes, in order.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .kv_buffer import Batch, buffer_cache
from .ngram_drafts import NgramPool, PromptLookup
from .sampling import Sampling, nucleus_probs, sampled_pick

if TYPE_CHECKING:
    from .prefix_cache import DecodeControl

# Finished rows leave the batch once at most this share of its rows still decodes: leaving copies the
# whole cache, which is not worth doing for every row that finishes.
LEAVE_AT_ALIVE_SHARE = 0.75
# A buffer too narrow for a step's drafts grows by at least 1/GROWTH_DIVISOR of its width, so it is
# copied a few times per call rather than at every step.
GROWTH_DIVISOR = 2


class DecodeLoop:
    """Decodes a prefilled batch together. Each step appends every row's pending token, lets finished
    rows leave, and reads each row's last token and its draft tokens in one forward; the drafts the
    model agrees with are kept, and its own choice where they go wrong becomes the row's pending token."""

    def __init__(
        self,
        model,
        kw: str | None,  # the name the model's forward takes the cache under
        batch: Batch,
        control: DecodeControl | None,
        eos_id: int | None,
        pad_id: int,
        max_new_tokens: int,
        sampling: Sampling | None = None,
        seeds: list[int] | None = None,  # with sampling: one per prompt
    ):
        import torch

        self.model, self.kw, self.prompts = model, kw, batch.prompts
        self.control, self.eos_id, self.pad_id, self.max_new_tokens = control, eos_id, pad_id, max_new_tokens
        self.cache = buffer_cache(model, batch.kv, batch.width)
        self.mask, self.width = batch.mask, batch.width
        self.rows = list(batch.order)  # batch position -> prompt index
        self.alive = [True] * len(self.rows)
        self.pending: list = []  # each row's next token and whether it was forced, not yet appended
        self.nxt_pos = torch.tensor([len(self.prompts[i]) for i in self.rows], device=model.device)
        self.gen: list[list[int]] = [[] for _ in self.prompts]
        self.forced: set[int] = set()
        self.sampling = sampling
        self.generators = {}
        if sampling is not None:
            for i in self.rows:
                self.generators[i] = torch.Generator().manual_seed(seeds[i])

    def run(self, first_logits, lookahead: int, pool: NgramPool | None) -> tuple[list[list[int]], set[int]]:
        """What each prompt generates, and the prompts where `allowed` overrode the model's choice."""
        probs = self._probs(first_logits, [(b, None) for b in range(len(self.rows))])
        self.pending = [self._pick(i, first_logits[b], probs.get((b, None))) for b, i in enumerate(self.rows)]
        lookups = {i: PromptLookup(self.prompts[i], pool) for i in self.rows} if lookahead else {}
        while True:
            self._append_pending()
            if not any(self.alive):
                return self.gen, self.forced
            if sum(self.alive) <= LEAVE_AT_ALIVE_SHARE * len(self.rows):
                self._drop_finished_rows()
            # prompt lookup: guess the next tokens from where the text so far last occurred (the CoT
            # repeats the in-context example's wording); one forward checks them all, and only those
            # the model itself would have chosen are kept, so the output is plain greedy decoding's
            drafts = [
                lookups[i].propose(self.gen[i], min(lookahead, self.max_new_tokens - len(self.gen[i]) - 1))
                if lookahead and self.alive[b]
                else []
                for b, i in enumerate(self.rows)
            ]
            q = 1 + max(len(d) for d in drafts)
            verify = self._forward(drafts, q)
            self._keep_agreed_drafts(verify, drafts, q)
            self.width += q

    def _probs(self, logits, where: list[tuple[int, int | None]]) -> dict:
        """Sampling: the nucleus probabilities at every (row, draft position) a step may draw from, made in one
        batched call (per token, one row's softmax, sort and nucleus cost more than the model's forward here);
        position None: `logits` has no draft axis."""
        import torch

        if self.sampling is None or not where:
            return {}
        rows = [logits[b] if j is None else logits[b, j] for b, j in where]
        return dict(zip(where, nucleus_probs(torch.stack(rows), self.sampling)))

    def _pick(self, i: int, row_logits, row_probs=None) -> tuple[int, bool]:
        """The greedy (or sampled) token for prompt i now, among the allowed ones, and whether the constraint
        changed it (the model's own first choice was not allowed). `row_probs`: this position's nucleus
        probabilities, made beforehand for the whole step (sampling without a constraint draws from them)."""
        allowed = self.control.allowed(i, self.gen[i]) if self.control else None
        if self.sampling is not None:
            return sampled_pick(row_logits, self.sampling, self.generators[i], allowed, row_probs)
        tok = int(row_logits.argmax())
        if allowed and tok not in allowed:
            return allowed[int(row_logits[allowed].argmax())], True
        return tok, False

    def _finished(self, i: int, tok: int) -> bool:
        """Whether prompt i stops after writing `tok`: eos, its token budget, or `control` says so."""
        gen = self.gen[i]
        return (
            tok == self.eos_id
            or len(gen) >= self.max_new_tokens
            or bool(self.control and self.control.finished(i, gen))
        )

    def _append_pending(self) -> None:
        """Each decoding row writes its pending token, then stops if that finished it."""
        for b, i in enumerate(self.rows):
            if not self.alive[b]:
                continue
            if self.pending[b] is None:  # finished while its drafts were verified
                self.alive[b] = False
                continue
            tok, f = self.pending[b]
            self.gen[i].append(tok)
            if f:
                self.forced.add(i)
            self.alive[b] = not self._finished(i, tok)

    def _drop_finished_rows(self) -> None:
        """Finished rows leave the batch: its cache, mask and positions keep only the decoding rows."""
        import torch

        keep = [b for b in range(len(self.rows)) if self.alive[b]]
        idx = torch.tensor(keep, device=self.model.device)
        self.cache.batch_select_indices(idx)
        self.mask, self.nxt_pos = self.mask[idx], self.nxt_pos[idx]
        self.rows, self.alive = [self.rows[b] for b in keep], [True] * len(keep)

    def _forward(self, drafts: list[list[int]], q: int):
        """One forward over each row's last token and its drafts, `q` columns wide: the logits (rows, q, V),
        position j predicting the token after the row's j-th input."""
        import torch

        if self.width + q > self.mask.shape[1]:
            extra = max(q, self.mask.shape[1] // GROWTH_DIVISOR)
            self.mask = torch.cat([self.mask, self.mask.new_zeros((self.mask.shape[0], extra))], dim=1)
            for layer in self.cache.layers:
                layer.grow(extra)
        tok = torch.full((len(self.rows), q), self.pad_id, dtype=torch.long)
        for b, (i, d) in enumerate(zip(self.rows, drafts)):
            if self.alive[b]:  # a finished row still in the batch reads a masked pad
                tok[b, : 1 + len(d)] = torch.tensor([self.gen[i][-1], *d])
                self.mask[b, self.width : self.width + 1 + len(d)] = 1
        out = self.model(
            input_ids=tok.to(self.model.device),
            attention_mask=self.mask[:, : self.width + q],
            position_ids=self.nxt_pos.unsqueeze(1) + torch.arange(q, device=self.model.device),
            **{self.kw: self.cache},
            use_cache=True,
            logits_to_keep=q,
        )
        return out.logits

    def _keep_agreed_drafts(self, verify, drafts: list[list[int]], q: int) -> None:
        """Each row keeps the drafts the model agrees with; the rest are masked out, and positions move on."""
        import torch

        self.pending = [None] * len(self.rows)
        probs = self._probs(verify, [(b, j) for b, d in enumerate(drafts) if self.alive[b] for j in range(len(d) + 1)])
        accepted = []
        for b, (i, d) in enumerate(zip(self.rows, drafts)):
            m = self._accept(verify, probs, b, i, d) if self.alive[b] else 0
            accepted.append(m)
            self.mask[b, self.width + 1 + m : self.width + q] = 0  # rejected guesses stay in the cache, masked out
        self.nxt_pos = self.nxt_pos + 1 + torch.tensor(accepted, device=self.model.device)

    def _accept(self, verify, probs: dict, b: int, i: int, d: list[int]) -> int:
        """How many of row b's drafts `d` the model itself picks (appended to prompt i's tokens); its
        own choice where they go wrong becomes the row's pending token."""
        m = 0
        for j in range(len(d) + 1):
            t, f = self._pick(i, verify[b, j], probs.get((b, j)))
            if j == len(d) or t != d[j]:
                self.pending[b] = (t, f)
                break
            self.gen[i].append(t)
            m += 1
            if f:
                self.forced.add(i)
            if self._finished(i, t):
                break
        return m
