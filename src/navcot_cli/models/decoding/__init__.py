"""How a local model decodes: the batched greedy loop with its prefix cache, key/value buffers and n-gram
drafts, seeded sampling, and the scoring of fixed answers (a verifier's True/False, the offered letters)."""
