"""A local vision-language model: transformers' AutoModelForImageTextToText + AutoProcessor, as the `hf` backend.

`--backend hf` builds this class instead of `hf_local.TransformersBackend` when the model's config.json
has a `vision_config` (`is_vision_model`): Qwen2-VL, Qwen2.5-VL, LLaVA, Idefics3 / SmolVLM, Gemma-3,
... A prompt shows a view as `<|view:scan/viewpoint/view|>` (`text.observations`); each marker becomes the
family's image text (`IMAGE_TEXT`, else the processor's `image_token`), which the processor expands to
as many image tokens as the picture has patches, and the view's image is read from the folder of views
(`env.views`), its longer side resized to `image_size`. A prompt without markers is plain text (a VLM
given captions).

Decoding: transformers' `generate`, greedy, a batch of rows left-padded, under the same rules as the
text backend (`hf_local.RowControl`): after "Action:" only the offered letters' tokens may come (a logits
processor), and each row stops at its own `Action: X`, stop string or eos (a stopping criterion).

What the prefix cache cannot share here, so it is off: the text backend's cache keys key/value blocks by
token ids, and every image is the same run of image-token ids whatever the picture shows, so a block after
an image would hand one view's keys to another view; and Qwen2-VL's M-RoPE gives the tokens after an
image positions that depend on the image's grid, not on their count. Only the text before a prompt's first
image (the in-context example and the instruction, text alone) could be shared as it is; blocks after an
image only with the images' content hashes in their keys.

Sampled chains (`--temperature`, `--samples`): the same `generate`, each row's token drawn by a logits processor
from the row's own seeded generator (`vision_sampling`), so a row's chain does not depend on its batch.
Verification (`--select verify`): `answer_logprobs` scores TFV's answers through the processor, the prefix's
views shown (`vision_scoring`); MEV's answer is a greedy `generate`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ...errors import NavcotError
from ...files.fingerprint import backend_settings
from ..base import Generation, finish_text
from ..weights.vision_inputs import image_text, prompt_inputs


class VisionBackend:
    # arguments that change no answer (left out of resume fingerprints)
    NOT_DECIDING = frozenset({"threads", "batch_size"})

    def __init__(
        self,
        model_path: str | Path,
        adapter: str | Path | None = None,
        dtype: str = "auto",
        device: str = "auto",
        threads: int | None = None,
        batch_size: int | None = None,
        views: str | Path | None = None,
        image_size: int = 224,
    ):
        import torch

        from ..weights.hub import model_label, resolve_model
        from ..weights.placement import pick_device, pick_dtype
        from ..weights.vision_plan import step_image_tokens

        self.device = pick_device(device)
        self.dtype = pick_dtype(dtype, self.device)
        model_dir = resolve_model(model_path, "--model")
        adapter_dir = resolve_model(adapter, "--adapter") if adapter else None
        self.views, self.image_size = (Path(views) if views else None), image_size
        args = dict(model_path=model_dir, adapter=adapter_dir, dtype=self.dtype, device=self.device, threads=threads)
        args.update(batch_size=batch_size, views=self.views, image_size=image_size)
        self.settings = backend_settings("hf", args, self.NOT_DECIDING)
        if threads:
            torch.set_num_threads(threads)
        self.model, self.processor = load_vision_model(model_dir, adapter_dir, getattr(torch, self.dtype), self.device)
        self.name = f"hf:{model_label(model_dir)}" + (f"+{model_label(adapter_dir)}" if adapter_dir else "")
        self._setup(batch_size)
        # a step's image tokens, as the plan counts them (the folder's processor files: read once, not per call)
        self.step_images = step_image_tokens(model_dir, self.model.config, image_size) if self.views else 0

    def _setup(self, batch_size: int | None) -> None:
        from .hf_local import letter_token_table

        self.tok = self.processor.tokenizer
        if self.tok.pad_token_id is None:
            self.tok.pad_token = self.tok.eos_token or self.tok.unk_token
        self.tok.padding_side = "left"  # generate appends on the right
        self.batch_size = batch_size
        self.truncated = 0  # never: an image cut in half is no image (the counter rollout reports)
        self.image_text = image_text(self.processor, self.model.config.model_type)
        self._letter_ids = letter_token_table(self.tok)

    def suggested_batch(self, prompt_tokens: int = 1024, max_new_tokens: int = 64) -> int:
        """Rows per generate call and episodes in flight: --batch-size, else what the free memory holds for a
        step of `prompt_tokens` text tokens and its views' image tokens (the plan's formula, `vision_rows`)."""
        from ..weights.placement import free_memory_bytes
        from ..weights.vision_plan import vision_rows

        free, longest = free_memory_bytes(self.device), prompt_tokens + self.step_images
        return vision_rows(self.model.config, self.dtype, free, longest, max_new_tokens, self.batch_size)

    def inputs(self, prompts: Sequence[str]) -> dict:
        """The processor's tensors for these prompts: markers made image text, their views loaded."""
        return prompt_inputs(self.processor, self.image_text, self.views, self.image_size, prompts)

    def _decode(self, prompts: Sequence[str], max_new_tokens: int, control, sampling=None, seeds=None):
        """All rows, in generate calls of at most suggested_batch() rows (with `sampling`: one seed per row)."""
        import torch

        from ..decoding.hf_generate import generate_from_inputs
        from ..decoding.prefix_cache import GreedyResult
        from .hf_local import SubControl, say_once

        oom = getattr(torch, "OutOfMemoryError", torch.cuda.OutOfMemoryError)
        step, i = self.suggested_batch(), 0
        tokens, forced, logits = [], set(), []
        while i < len(prompts):
            sub = SubControl(control, i) if control is not None else None
            chunk = prompts[i : i + step]
            try:
                res = generate_from_inputs(
                    self.model,
                    self.inputs(chunk),
                    max_new_tokens,
                    sub,
                    self.tok.eos_token_id,
                    self.tok.pad_token_id,
                    sampling,
                    seeds[i : i + step] if seeds is not None else None,
                )
            except oom:  # as the text backend: calls half as wide from now on (each row's answer is its own)
                if step == 1:
                    raise NavcotError("out of memory decoding a single prompt with its views: use a smaller "
                                      "--image-size or --dtype, or a bigger device") from None  # fmt: skip
                step = self.batch_size = max(1, step // 2)
                if torch.cuda.is_available():
                    torch.cuda.empty_cache()
                say_once(f"out of memory: decoding at most {step} rows at once from now on")
                continue
            tokens += res.tokens
            forced |= {i + r for r in res.forced}
            if res.last_logits is not None:
                logits.append(res.last_logits)
            i += len(chunk)
        return GreedyResult(tokens, torch.cat(logits) if logits else None, forced)

    def generate(self, prompts, max_new_tokens, stop=None, letters=None, sampling=None, seeds=None) -> list[Generation]:
        """Greedy continuations (with `letters`: the constrained letter after "Action:", each row ending there);
        with `sampling` (and one seed per prompt) sampled ones (`models.sampling`)."""
        from .hf_local import RowControl

        if sampling is not None and (seeds is None or len(seeds) != len(prompts)):
            raise ValueError("sampling needs one seed per prompt")
        control = RowControl(self.tok, prompts, letters, stop, self._letter_ids)
        res = self._decode(list(prompts), max_new_tokens, control, sampling, seeds)
        out = []
        for r, ids in enumerate(res.tokens):
            if self.tok.eos_token_id in ids:
                ids = ids[: ids.index(self.tok.eos_token_id)]
            text = self.tok.decode(ids, skip_special_tokens=True)
            want = letters[r] if letters is not None else None
            out.append(Generation(finish_text(text, stop, want), constrained=r in res.forced))
        return out

    def pick_letter(self, prefixes, letters) -> list[str | None]:
        from .hf_local import best_letter

        res = self._decode(list(prefixes), 0, None)
        return [best_letter(res.last_logits[i], ls, self._letter_ids) for i, ls in enumerate(letters)]

    def answer_logprobs(self, prefixes, answers) -> list[list[float]]:
        """log P(answer | prefix) for every prefix and answer, each prefix shown with its views (TFV)."""
        from ..decoding.vision_scoring import vision_answer_logprobs

        return vision_answer_logprobs(self, prefixes, answers)


def load_vision_model(model_dir: Path, adapter_dir: Path | None, dtype, device: str):
    """(model, processor), the weights straight onto `device` in `dtype`; a peft adapter merged in."""
    from transformers import AutoModelForImageTextToText, AutoProcessor

    from ..weights.trained_runs import is_navcot_run

    try:
        processor = AutoProcessor.from_pretrained(model_dir)
        model = AutoModelForImageTextToText.from_pretrained(model_dir, dtype=dtype, device_map={"": device})
    except (OSError, ValueError, KeyError, TypeError) as e:  # unknown architecture, no processor files, ...
        first = str(e).strip().splitlines()[0][:200] if str(e).strip() else type(e).__name__
        raise NavcotError(f"{model_dir}: transformers cannot load it as a vision-language model ({first})") from None
    if adapter_dir and is_navcot_run(adapter_dir):  # `navcot finetune` output: bias, lora or a full model
        from ..weights.vision_methods import load_vision_run

        model = load_vision_run(model, adapter_dir, dtype, device)
    elif adapter_dir:
        if not (adapter_dir / "adapter_config.json").exists():
            raise NavcotError(f"{adapter_dir}: a vision model takes a peft adapter folder (adapter_config.json)")
        from peft import PeftModel

        model = PeftModel.from_pretrained(model, adapter_dir).merge_and_unload()
    return model.eval(), processor
