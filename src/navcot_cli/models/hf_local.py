"""A transformers causal LM from a local folder, batched, greedy, left-padded.

Left padding keeps every prompt's last token at the same position, so one
`generate` call serves a whole batch; the prompt tokens are sliced off and
each answer is cut at the first stop string.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import NavcotError
from .base import cut_at_stop


class HFLocalBackend:
    def __init__(self, model_path: str | Path, device: str = "cpu", dtype: str = "float32", batch_size: int = 8):
        import torch
        from transformers import AutoModelForCausalLM, AutoTokenizer

        path = Path(model_path)
        if not (path / "config.json").exists():
            raise NavcotError(f"{path}: not a transformers model folder (no config.json)")
        self.name = f"hf:{path.resolve()}"
        self.device = device
        self.batch_size = batch_size
        self.tok = AutoTokenizer.from_pretrained(path)
        self.tok.padding_side = "left"
        if self.tok.pad_token is None:  # Llama tokenizers ship without one
            self.tok.pad_token = self.tok.eos_token or self.tok.unk_token
        self.model = AutoModelForCausalLM.from_pretrained(path, dtype=getattr(torch, dtype)).to(device).eval()
        self._torch = torch

    def generate(self, prompts: list[str], max_new_tokens: int, stop: list[str] | None = None) -> list[str]:
        out: list[str] = []
        for i in range(0, len(prompts), self.batch_size):
            chunk = prompts[i : i + self.batch_size]
            enc = self.tok(chunk, return_tensors="pt", padding=True).to(self.device)
            with self._torch.no_grad():
                gen = self.model.generate(
                    **enc,
                    max_new_tokens=max_new_tokens,
                    do_sample=False,
                    pad_token_id=self.tok.pad_token_id,
                )
            new = gen[:, enc["input_ids"].shape[1] :]  # (B, T_new)
            for row in self.tok.batch_decode(new, skip_special_tokens=True):
                out.append(cut_at_stop(row, stop))
        return out
