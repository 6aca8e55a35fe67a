"""How fast does a backbone learn to pick the option? Teacher-forced letter accuracy during training.

Trains a model folder (`navcot init-model`) on build-sft records the way `navcot finetune --method full`
does (its AdamW groups and `lr_at` schedule, warm-up 10% as the demo's, clip 2),
and every `--every` steps reads, by logits, the letter the model puts after the gold completion's
"Action:" (dap) or "Filtered observation:" (cot: the filter step given the gold imagination), on 400
shuffled held-out records. `--prompt-loss-weight W` adds W x the loss on the prompt tokens. The README's
learning-curve table ("The synthetic world: does the chain teach?") came from runs like:

    python bench/learning_curve.py --model runs/x/model --train runs/x/sft_dap_train.jsonl \
        --eval runs/x/sft_dap_val_unseen.jsonl --task dap --steps 1250 --batch 16

`--recall-only` (cot) cuts each record to its options and gold imagination: the word-to-letter recall
alone, which a model from scratch learns abruptly (the README's "does the chain teach?"):

    python bench/learning_curve.py --model runs/x/model --train runs/x/sft_train.jsonl \
        --eval runs/x/sft_val_unseen.jsonl --task cot --recall-only --steps 2500 --batch 64 --every 250

Prints chance (the mean of 1 / options), one line per probe (step, seconds, last loss, accuracy), and at the
end the accuracy by options offered and the right letter's place.
"""

from __future__ import annotations

import argparse
import random
import time
from collections import Counter


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--train", required=True)
    ap.add_argument("--eval", required=True)
    ap.add_argument("--task", default="dap", choices=("dap", "cot"))
    ap.add_argument("--steps", type=int, default=1250)
    ap.add_argument("--every", type=int, default=250)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--prompt-loss-weight", type=float, default=0.0)
    ap.add_argument(
        "--recall-only",
        action="store_true",
        help="cot: keep only the options and the gold imagination (the word-to-letter recall, ~55 tokens)",
    )
    a = ap.parse_args()

    import torch
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from navcot_cli.training.finetune import FinetuneConfig, _param_groups, lr_at
    from navcot_cli.training.sft_data import collate, encode_all, global_batch_indices, load_examples
    from navcot_cli.training.shortcuts import direction_key, direction_rule_accuracy

    torch.set_flush_denormal(True)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    tok = AutoTokenizer.from_pretrained(a.model)
    model = AutoModelForCausalLM.from_pretrained(a.model, dtype=torch.float32)
    shape = recall_only if a.recall_only else (lambda e: e)
    train_rows = [shape(e) for e in load_examples(a.train, tasks=(a.task,))]
    train = [(ids, lab) for ids, lab, _ in encode_all(tok, train_rows, 400)]
    held = [shape(e) for e in load_examples(a.eval, tasks=(a.task,))]
    random.Random(0).shuffle(held)
    held = held[:400]

    cut = "Filtered observation:" if a.task == "cot" else "Action:"
    probes = []  # (token ids up to the letter, the offered letters' token ids, index of the right one)
    for e in held:
        pre = e.completion[: e.completion.find(cut) + len(cut)]
        ids = (
            [tok.bos_token_id]
            + tok(e.prompt, add_special_tokens=False)["input_ids"]
            + tok(pre, add_special_tokens=False)["input_ids"]
        )  # as training tokenizes them: apart
        letters = [tok(" " + L, add_special_tokens=False)["input_ids"][-1] for L in e.letters]
        probes.append((ids, letters, e.letters.index(e.action)))

    def accuracy(by_position: Counter | None = None) -> float:
        """Held-out letter accuracy; `by_position` counts [(options, right index, "n" | "ok")] as well."""
        model.eval()
        right = 0
        with torch.no_grad():
            for j in range(0, len(probes), 32):
                chunk = probes[j : j + 32]
                T = max(len(p[0]) for p in chunk)
                ids = torch.tensor([p[0] + [tok.pad_token_id] * (T - len(p[0])) for p in chunk])
                att = torch.tensor([[1] * len(p[0]) + [0] * (T - len(p[0])) for p in chunk])
                logits = model(input_ids=ids, attention_mask=att).logits
                for k, (seq, letters, want) in enumerate(chunk):
                    ok = int(logits[k, len(seq) - 1, letters].argmax()) == want
                    right += ok
                    if by_position is not None:
                        by_position[(len(letters), want, "n")] += 1
                        by_position[(len(letters), want, "ok")] += ok
        model.train()
        return right / len(probes)

    # finetune's own optimizer groups and schedule (warm-up 10% here, as the demo trains)
    schedule = FinetuneConfig(model=a.model, out="-", lr=a.lr, warmup_frac=0.1)
    opt = torch.optim.AdamW(_param_groups(model, schedule.weight_decay), lr=a.lr, betas=(0.9, 0.95))
    print(
        f"chance {sum(1 / len(e.letters) for e in held) / len(held):.3f}, direction-only rule "
        f"{direction_rule_accuracy(map(direction_key, train_rows), map(direction_key, held))[0]:.3f} of the moves "
        "(training.shortcuts), "
        f"{len(train)} training records",
        flush=True,
    )
    t0 = time.time()
    for step in range(a.steps):
        for g in opt.param_groups:
            g["lr"] = lr_at(step, a.steps, schedule)
        ids, att, lab = collate(
            [train[i] for i in global_batch_indices(len(train), step, a.batch, 0)], tok.pad_token_id
        )
        logits = model(input_ids=ids, attention_mask=att).logits[:, :-1].reshape(-1, model.config.vocab_size)
        loss = torch.nn.functional.cross_entropy(logits, lab[:, 1:].reshape(-1), ignore_index=-100)
        if a.prompt_loss_weight > 0:  # the prompt's tokens too (an in-domain language-model loss)
            prompt = torch.where((lab == -100) & (att == 1), ids, torch.full_like(ids, -100))[:, 1:].reshape(-1)
            loss = loss + a.prompt_loss_weight * torch.nn.functional.cross_entropy(logits, prompt, ignore_index=-100)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 2.0)
        opt.step()
        opt.zero_grad()
        if (step + 1) % a.every == 0:
            print(
                f"step {step + 1}  {time.time() - t0:.0f} s  loss {loss.item():.3f}  letter accuracy {accuracy():.3f}",
                flush=True,
            )
    print_by_position(accuracy)


def print_by_position(accuracy) -> None:
    """The last probe again, by options offered and the right letter's place: where the letter is lost
    (README: on the mini backbone, B of four is right 7 times in 39, D of four 44 in 52)."""
    counts: Counter = Counter()
    accuracy(counts)
    for n in sorted({k[0] for k in counts}):
        cells = [
            f"{'ABCDEFGH'[w]} {counts[(n, w, 'ok')]}/{counts[(n, w, 'n')]}" for w in range(n) if counts[(n, w, "n")]
        ]
        print(f"  {n} options: " + "  ".join(cells))
    moves = [k for k in counts if k[1] > 0 and k[2] == "n"]
    right = sum(counts[(n, w, "ok")] for n, w, _ in moves)
    print(f"  on the moves (not stop): {right / max(1, sum(counts[k] for k in moves)):.3f}")


def recall_only(e):
    """A cot record cut to its recall: `Observation: [...]. Imagination: X.` -> ` Filtered observation: ...`."""
    import dataclasses

    query = e.prompt[e.prompt.rindex("Input: Instruction: ") :]
    observation = "Observation: [" + query.split("Observation: [", 1)[1].split("]. History:", 1)[0] + "]."
    imagination, rest = e.completion.split(" Filtered observation:", 1)
    return dataclasses.replace(e, prompt=f"{observation} {imagination}", completion=" Filtered observation:" + rest)


if __name__ == "__main__":
    main()
