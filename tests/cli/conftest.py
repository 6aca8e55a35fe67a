"""The command-line tests' shared fixtures."""

from bad_input_world import inputs  # noqa: F401  (the session's bad-input world)
