"""A model's files and parameters before it decodes: hub ids and the cache, model folder checks, PEFT methods
and finished finetune runs, the embedded tiny backbones, device and dtype placement, memory plans
(`--dry-run`), sentence embedders, and what a vision-language model is shown (`vision_inputs`)."""
