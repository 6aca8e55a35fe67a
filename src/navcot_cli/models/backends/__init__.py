"""The backends a stage talks to a model through: a local causal LM (`hf_local`) or vision-language model
(`hf_vision`), any OpenAI-compatible server (`openai_compat`, one entry per server in `flavours`), the
answer cache and the deterministic fake; built from a `models.spec.BackendSpec`."""
